//! The reaching task: where goals come from, what the robot observes, and when an episode ends.
//!
//! A goal is a position (the paper: reached "regardless of orientation") or a pose, position and heading
//! (`task.goal = "pose"`, the paper's future work: docking at a charger). A pose is reached when the position
//! error is below `d_th` and the heading error below `heading_th`; `require_stop` also asks for a stopped robot
//! and `hold_steps` for the pose to be held that many consecutive steps ([`SuccessTest`]).
//!
//! Everything here is pure and frame-explicit so that the env, the replay relabelling (HER) and the evaluation
//! agree. Two frames exist:
//!
//! - the plant's world frame, in which a [`crate::robot::Plant`] reports its state;
//! - the episode frame: the robot's pose at the moment the current goal was drawn (x forward, y left). The
//!   observation, the goal, the workspace square and all metrics are in this frame. In reset mode it is the
//!   robot's pose after the reset; in continual mode it is re-anchored to the robot's pose each time a new goal is
//!   drawn, so every goal is sampled relative to where the robot is then.
//!
//! Goal sampling is reproducible on every machine: a ChaCha8 stream seeded from the 64-bit seed (little-endian
//! in the first 8 bytes of the 32-byte key), raw `u64`s mapped to `[0, 1)` by taking their top 53 bits, and
//! rejection of goals closer than `d_th` to the robot. No distribution code of `rand` is involved.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::error::Error;
use crate::observation::ObservationLayout;
use crate::robot::RobotState;

/// How episodes follow each other.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EpisodeMode {
    /// The robot is put back at the origin, at rest, before every goal (training, settings i-iii).
    Reset,
    /// No reset between goals: each new goal is drawn in the robot's current pose frame (setting iv, table II).
    Continual,
}

/// What a goal is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GoalKind {
    /// A position, reached with any heading (the paper).
    #[default]
    Position,
    /// A position and a heading (docking, parking).
    Pose,
}

/// The task's constants (the paper's; for pose goals, `docs/pose.md`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskConfig {
    /// Success radius d_th (m): the episode terminates when the centre is closer than this to the goal.
    pub d_th: f64,
    /// Goals are uniform in [-goal_half_size, goal_half_size]^2 (m).
    pub goal_half_size: f64,
    /// Leaving [-workspace_half_size, workspace_half_size]^2 truncates the episode (m). The square is fixed in
    /// the world (the pose at the run's first reset), where the simulator's walls stand, in every mode.
    pub workspace_half_size: f64,
    /// Continual mode: a goal drawn in the robot's current frame is redrawn until it lies at least this far (m)
    /// inside the workspace square, so no goal sits behind a wall and the robot has room to turn there.
    pub continual_wall_margin: f64,
    /// Time limit in control steps; reaching it truncates.
    pub max_episode_steps: u32,
    pub mode: EpisodeMode,
    /// Seed of the goal sequence.
    pub seed: u64,
    /// What the robot observes: the paper's 14 values (`"paper"`), the pose task's 15 (`"pose"`) or a list of
    /// fields (see [`crate::observation`]).
    pub observation: ObservationLayout,
    /// A position goal (the paper) or a pose goal, whose heading is uniform in (-pi, pi].
    pub goal: GoalKind,
    /// Pose goals: the heading error must be below this (rad) for success.
    pub heading_th: f64,
    /// Pose goals: success also needs the centre's speed below `stop_speed`.
    pub require_stop: bool,
    /// The speed (m/s) under which the robot counts as stopped.
    pub stop_speed: f64,
    /// Success needs the goal held this many consecutive steps (1: reached once).
    pub hold_steps: u32,
    /// Training only: a share of the goals drawn close to the robot ([`NearGoals`]; none by default).
    pub near_goals: NearGoals,
}

/// Training goals drawn close to the robot, which the paper's goal space hardly holds: the last few centimetres
/// and degrees of a pose. A deterministic pose policy that misses stops there, 10-15 cm and 0.2-0.3 rad off, and
/// stays until the time limit, because it has hardly ever started an episode at rest that close to a goal: a
/// goal of the 4 x 4 m square lies within 0.4 m of the start once in 34 draws, and within 0.6 rad of the robot's
/// heading in a fifth of those. A share `share` of the episodes' goals lie uniformly in the disc of radius
/// `radius` (outside `d_th`), with a heading within `heading` rad of the robot's. Every evaluation draws the
/// paper's goals, whatever this says.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NearGoals {
    /// Share of the goals drawn near (0: the paper's goals only).
    pub share: f64,
    /// Largest distance of a near goal (m).
    pub radius: f64,
    /// Largest heading difference of a near pose goal from the robot's heading (rad).
    pub heading: f64,
}

impl Default for NearGoals {
    fn default() -> Self {
        Self { share: 0.0, radius: 0.4, heading: 0.6 }
    }
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            d_th: 0.15,
            goal_half_size: 2.0,
            workspace_half_size: 4.0,
            continual_wall_margin: 0.7,
            max_episode_steps: 800,
            mode: EpisodeMode::Reset,
            seed: 9527,
            observation: ObservationLayout::paper(),
            goal: GoalKind::Position,
            heading_th: 0.2,
            require_stop: false,
            stop_speed: 0.05,
            hold_steps: 1,
            near_goals: NearGoals::default(),
        }
    }
}

/// A planar pose.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl Pose2 {
    /// A position goal: the heading is not part of it and is 0.
    pub fn at(p: [f64; 2]) -> Self {
        Self {
            x: p[0],
            y: p[1],
            yaw: 0.0,
        }
    }

    pub fn position(&self) -> [f64; 2] {
        [self.x, self.y]
    }

    pub fn of(state: &RobotState) -> Self {
        Self {
            x: state.x,
            y: state.y,
            yaw: state.yaw,
        }
    }

    /// A point given in the outer frame, expressed in this pose's frame.
    pub fn point_to_local(&self, p: [f64; 2]) -> [f64; 2] {
        self.vector_to_local([p[0] - self.x, p[1] - self.y])
    }

    /// A free vector given in the outer frame, expressed in this pose's frame.
    pub fn vector_to_local(&self, v: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
    }

    /// A point given in this pose's frame, expressed in the outer frame.
    pub fn point_to_outer(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        [self.x + c * p[0] - s * p[1], self.y + s * p[0] + c * p[1]]
    }

    /// A robot state given in the outer frame, with pose and velocities expressed in this pose's frame.
    /// Joint states do not depend on the frame.
    pub fn state_to_local(&self, state: &RobotState) -> RobotState {
        let [x, y] = self.point_to_local([state.x, state.y]);
        let [vx, vy] = self.vector_to_local([state.vx, state.vy]);
        RobotState {
            x,
            y,
            yaw: wrap_angle(state.yaw - self.yaw),
            vx,
            vy,
            ..*state
        }
    }
}

impl From<[f64; 2]> for Pose2 {
    /// A position goal (heading 0).
    fn from(p: [f64; 2]) -> Self {
        Self::at(p)
    }
}

/// An angle mapped to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let w = a - two_pi * (a / two_pi).round();
    if w <= -std::f64::consts::PI {
        w + two_pi
    } else {
        w
    }
}

/// Maps a raw `u64` to `[0, 1)` using its top 53 bits (every result is exact in f64).
pub fn unit_interval(raw: u64) -> f64 {
    (raw >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The reproducible goal sequence of one env.
#[derive(Clone, Debug)]
pub struct GoalSampler {
    rng: ChaCha8Rng,
    goal_half_size: f64,
    d_th: f64,
    /// Near goals and their own stream, so that the paper's sequence is the same with them off.
    near: Option<(NearGoals, ChaCha8Rng)>,
}

impl GoalSampler {
    /// Goals uniform in `[-goal_half_size, goal_half_size]^2`, rejected when closer than `d_th` to the origin.
    pub fn new(seed: u64, goal_half_size: f64, d_th: f64) -> Result<Self, Error> {
        if !(d_th > 0.0 && d_th.is_finite()) {
            return Err(Error::config(
                "task.d_th",
                format!("must be > 0, got {d_th}"),
            ));
        }
        if !(goal_half_size > d_th && goal_half_size.is_finite()) {
            return Err(Error::config(
                "task.goal_half_size",
                format!("must be finite and > task.d_th = {d_th}, got {goal_half_size}"),
            ));
        }
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        Ok(Self {
            rng: ChaCha8Rng::from_seed(key),
            goal_half_size,
            d_th,
            near: None,
        })
    }

    /// The same sampler, with a share of its goals near the robot ([`NearGoals`]; off when the share is 0). The
    /// near goals come from a stream of their own (the seed in the key's second 8 bytes).
    pub fn with_near_goals(mut self, seed: u64, near: NearGoals) -> Self {
        if near.share > 0.0 {
            let mut key = [0u8; 32];
            key[8..16].copy_from_slice(&seed.to_le_bytes());
            self.near = Some((near, ChaCha8Rng::from_seed(key)));
        }
        self
    }

    /// The next goal of a task of `kind`, in the frame of the robot when it is drawn. A pose's heading is drawn
    /// after its position from the same stream, so a position task's sequence is unchanged.
    pub fn next(&mut self, kind: GoalKind) -> Pose2 {
        if let Some(goal) = self.next_near(kind) {
            return goal;
        }
        let p = self.next_goal();
        match kind {
            GoalKind::Position => Pose2::at(p),
            GoalKind::Pose => Pose2 {
                x: p[0],
                y: p[1],
                // pi - 2 pi u for u in [0, 1) is in (-pi, pi].
                yaw: std::f64::consts::PI - std::f64::consts::TAU * unit_interval(self.rng.next_u64()),
            },
        }
    }

    /// A near goal, when this draw is one of the near share.
    fn next_near(&mut self, kind: GoalKind) -> Option<Pose2> {
        let d_th = self.d_th;
        let (near, rng) = self.near.as_mut()?;
        if unit_interval(rng.next_u64()) >= near.share {
            return None;
        }
        loop {
            // Uniform in the disc: radius sqrt(u) R.
            let r = near.radius * unit_interval(rng.next_u64()).sqrt();
            let angle = std::f64::consts::TAU * unit_interval(rng.next_u64());
            let heading = near.heading * (2.0 * unit_interval(rng.next_u64()) - 1.0);
            if r >= d_th {
                let yaw = if kind == GoalKind::Pose { heading } else { 0.0 };
                return Some(Pose2 { x: r * angle.cos(), y: r * angle.sin(), yaw });
            }
        }
    }

    /// The next goal position, in the frame of the robot when it is drawn.
    pub fn next_goal(&mut self) -> [f64; 2] {
        loop {
            let x = self.goal_half_size * (2.0 * unit_interval(self.rng.next_u64()) - 1.0);
            let y = self.goal_half_size * (2.0 * unit_interval(self.rng.next_u64()) - 1.0);
            if x.hypot(y) >= self.d_th {
                return [x, y];
            }
        }
    }
}

/// Success: the centre is strictly closer than `d_th` to the goal, whatever the heading.
pub fn is_success(distance: f64, d_th: f64) -> bool {
    distance < d_th
}

/// How far a robot is from its goal: what the success test and the pose rewards read.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GoalError {
    /// The goal minus the robot centre, in the robot's frame (m).
    pub dx: f64,
    pub dy: f64,
    /// |(dx, dy)| (m).
    pub distance: f64,
    /// The goal heading minus the robot's, wrapped to (-pi, pi] (rad); 0 for a position goal.
    pub heading: f64,
}

impl GoalError {
    /// The error of a robot at `robot` towards `goal` (same frame); the heading counts only for pose goals.
    pub fn between(robot: Pose2, goal: Pose2, kind: GoalKind) -> Self {
        let [dx, dy] = robot.point_to_local(goal.position());
        Self {
            dx,
            dy,
            distance: dx.hypot(dy),
            heading: match kind {
                GoalKind::Position => 0.0,
                GoalKind::Pose => wrap_angle(goal.yaw - robot.yaw),
            },
        }
    }
}

/// The task's success test, without the hold: position within `d_th`, for pose goals the heading within
/// `heading_th`, and with `require_stop` a speed below `stop_speed`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SuccessTest {
    pub kind: GoalKind,
    pub d_th: f64,
    pub heading_th: f64,
    /// The speed limit when the robot must be stopped.
    pub stop_speed: Option<f64>,
}

impl SuccessTest {
    pub fn of(task: &TaskConfig) -> Self {
        Self {
            kind: task.goal,
            d_th: task.d_th,
            heading_th: task.heading_th,
            stop_speed: task.require_stop.then_some(task.stop_speed),
        }
    }

    /// Whether the goal is at hand in this step: the pose test alone, without speed.
    pub fn at_goal(&self, e: &GoalError) -> bool {
        is_success(e.distance, self.d_th)
            && (self.kind == GoalKind::Position || e.heading.abs() < self.heading_th)
    }

    /// Whether this step counts towards success: at the goal, and stopped if that is required.
    pub fn reached(&self, e: &GoalError, speed: f64) -> bool {
        self.at_goal(e) && self.stop_speed.is_none_or(|limit| speed < limit)
    }
}

/// Whether a point of the episode frame lies outside the workspace square.
pub fn outside_workspace(p: [f64; 2], workspace_half_size: f64) -> bool {
    p[0].abs() > workspace_half_size || p[1].abs() > workspace_half_size
}

/// The goal minus the robot centre, in the robot's current frame (the dx, dy of the rewards).
/// `state` and `goal` are in the same frame.
pub fn goal_in_robot_frame(state: &RobotState, goal: [f64; 2]) -> [f64; 2] {
    Pose2::of(state).point_to_local(goal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::Readings;

    /// The first goals of seed 9527 with the default goal space and d_th = 0.15. A change of RNG, seeding or
    /// mapping changes these and fails here.
    const FIRST_GOALS_9527: [[f64; 2]; 5] = [
        [0.6956315665795065, -1.7396087479633753],
        [1.4118061732959046, -0.23573903338646884],
        [-1.3966350535573264, -1.3955729781013169],
        [-0.8014247571729802, 0.2571138007403415],
        [-1.0552413119617112, -1.6010625304119963],
    ];

    #[test]
    fn pinned_first_goals_of_seed_9527() {
        let mut g = GoalSampler::new(9527, 2.0, 0.15).unwrap();
        let goals: Vec<[f64; 2]> = (0..5).map(|_| g.next_goal()).collect();
        for (got, want) in goals.iter().zip(FIRST_GOALS_9527.iter()) {
            assert!(
                (got[0] - want[0]).abs() < 1e-12 && (got[1] - want[1]).abs() < 1e-12,
                "{goals:?}"
            );
        }
    }

    #[test]
    fn same_seed_same_goals_other_seed_other_goals() {
        let draw = |seed| {
            let mut g = GoalSampler::new(seed, 2.0, 0.15).unwrap();
            (0..50).map(|_| g.next_goal()).collect::<Vec<_>>()
        };
        assert_eq!(draw(10), draw(10));
        assert_ne!(draw(10), draw(52));
    }

    #[test]
    fn goals_stay_in_the_goal_space_and_outside_d_th() {
        let mut g = GoalSampler::new(1234, 2.0, 0.5).unwrap();
        let mut mean = [0.0; 2];
        let n = 20_000;
        for _ in 0..n {
            let p = g.next_goal();
            assert!(p[0].abs() <= 2.0 && p[1].abs() <= 2.0);
            assert!(p[0].hypot(p[1]) >= 0.5);
            mean[0] += p[0] / n as f64;
            mean[1] += p[1] / n as f64;
        }
        assert!(mean[0].abs() < 0.05 && mean[1].abs() < 0.05, "{mean:?}");
    }

    #[test]
    fn bad_sampler_parameters_are_errors_naming_the_key() {
        let e = GoalSampler::new(1, 2.0, 0.0).unwrap_err();
        assert!(e.to_string().contains("task.d_th"), "{e}");
        let e = GoalSampler::new(1, 2.0, -0.1).unwrap_err();
        assert!(e.to_string().contains("task.d_th"), "{e}");
        let e = GoalSampler::new(1, 0.1, 0.15).unwrap_err();
        assert!(e.to_string().contains("task.goal_half_size"), "{e}");
    }

    #[test]
    fn unit_interval_covers_zero_to_below_one() {
        assert_eq!(unit_interval(0), 0.0);
        assert!(unit_interval(u64::MAX) < 1.0);
        assert_eq!(unit_interval(1 << 63), 0.5);
    }

    #[test]
    fn frames_round_trip_and_rotate_the_right_way() {
        let pose = Pose2 {
            x: 1.0,
            y: 2.0,
            yaw: std::f64::consts::FRAC_PI_2,
        };
        // One metre ahead of a robot facing +y is at (1, 3).
        let ahead = pose.point_to_outer([1.0, 0.0]);
        assert!((ahead[0] - 1.0).abs() < 1e-12 && (ahead[1] - 3.0).abs() < 1e-12);
        let back = pose.point_to_local(ahead);
        assert!((back[0] - 1.0).abs() < 1e-12 && back[1].abs() < 1e-12);
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-15);
    }

    #[test]
    fn near_goals_are_their_share_close_by_and_leave_the_paper_sequence_alone() {
        let mut paper = GoalSampler::new(9527, 2.0, 0.10).unwrap();
        let mut off = paper.clone().with_near_goals(9527, NearGoals::default());
        let near = NearGoals { share: 0.25, radius: 0.4, heading: 0.6 };
        for _ in 0..50 {
            assert_eq!(paper.next(GoalKind::Pose), off.next(GoalKind::Pose));
        }
        let mut mixed = GoalSampler::new(9527, 2.0, 0.10).unwrap().with_near_goals(9527, near);
        let goals: Vec<Pose2> = (0..4000).map(|_| mixed.next(GoalKind::Pose)).collect();
        let close: Vec<&Pose2> = goals.iter().filter(|g| g.x.hypot(g.y) <= 0.4).collect();
        // A quarter near, and a paper goal lies within 0.4 m once in about 34 draws: 0.25 + 0.75 * 0.029.
        let share = close.len() as f64 / goals.len() as f64;
        assert!((0.25..0.30).contains(&share), "{share}");
        let near_ones = close.iter().filter(|g| g.yaw.abs() <= 0.6).count();
        assert!(near_ones as f64 > 0.24 * goals.len() as f64, "{near_ones}");
        assert!(goals.iter().all(|g| g.x.hypot(g.y) >= 0.10));
        let mut all = GoalSampler::new(1, 2.0, 0.10).unwrap().with_near_goals(1, NearGoals { share: 1.0, ..near });
        for _ in 0..200 {
            let g = all.next(GoalKind::Pose);
            let d = g.x.hypot(g.y);
            assert!((0.10..=0.4).contains(&d) && g.yaw.abs() <= 0.6, "{g:?}");
            assert_eq!(all.next(GoalKind::Position).yaw, 0.0);
        }
    }

    #[test]
    fn the_paper_observation_keeps_its_order_and_refuses_non_finite_values() {
        let s = RobotState {
            x: 1.0,
            y: 2.0,
            yaw: 13.0,
            vx: 11.0,
            vy: 12.0,
            yaw_rate: 14.0,
            wheel_speed: [5.0, 6.0, -1.0, -1.0],
            steer: [7.0, 8.0, -1.0, -1.0],
            steer_rate: [9.0, 10.0, -1.0, -1.0],
        };
        let layout = ObservationLayout::paper();
        let obs = layout.observe(&s, [3.0, 4.0], &Readings::default()).unwrap();
        let want: Vec<f32> = (1..=14).map(|v| v as f32).collect();
        assert_eq!(obs, want);
        let bad = RobotState { vy: f64::NAN, ..s };
        let e = layout.observe(&bad, [3.0, 4.0], &Readings::default()).unwrap_err();
        assert!(e.to_string().contains("centre vy"), "{e}");
        let huge = RobotState { x: 1e300, ..s };
        assert!(
            layout.observe(&huge, [0.0, 0.0], &Readings::default()).is_err(),
            "f32 overflow is non-finite too"
        );
    }

    #[test]
    fn pose_goals_keep_the_position_sequence_and_draw_headings_in_the_half_open_circle() {
        let mut positions = GoalSampler::new(9527, 2.0, 0.15).unwrap();
        let mut poses = GoalSampler::new(9527, 2.0, 0.15).unwrap();
        let first = poses.next(GoalKind::Pose);
        assert_eq!(first.position(), positions.next_goal());
        assert_eq!(positions.next(GoalKind::Position).yaw, 0.0);
        let (mut low, mut high) = (0, 0);
        for _ in 0..20_000 {
            let g = poses.next(GoalKind::Pose);
            assert!(g.yaw > -std::f64::consts::PI && g.yaw <= std::f64::consts::PI, "{}", g.yaw);
            low += (g.yaw < -2.0) as u32;
            high += (g.yaw > 2.0) as u32;
        }
        // P(yaw < -2) = P(yaw > 2) = (pi - 2) / (2 pi) = 0.18.
        for n in [low, high] {
            assert!((3300..4000).contains(&n), "{low} {high}");
        }
    }

    #[test]
    fn the_pose_test_needs_position_and_heading_and_a_stop_when_asked() {
        let task = TaskConfig {
            goal: GoalKind::Pose,
            d_th: 0.1,
            heading_th: 0.2,
            ..TaskConfig::default()
        };
        let robot = Pose2 { x: 1.0, y: 0.0, yaw: 3.0 };
        let at = |dx: f64, yaw: f64| GoalError::between(robot, Pose2 { x: 1.0 + dx, y: 0.0, yaw }, task.goal);
        let test = SuccessTest::of(&task);
        // Across the wrap: 3.0 to -3.1 is a turn of 0.18 rad, not 6.1.
        let e = at(0.05, -3.1);
        assert!((e.heading - (2.0 * std::f64::consts::PI - 6.1)).abs() < 1e-12, "{}", e.heading);
        assert!(test.reached(&e, 1.0));
        assert!(!test.reached(&at(0.05, 2.75), 0.0), "0.25 rad off");
        assert!(!test.reached(&at(0.1, 3.0), 0.0), "d = d_th is not success");
        let stop = SuccessTest::of(&TaskConfig { require_stop: true, ..task.clone() });
        assert!(stop.reached(&e, 0.049) && !stop.reached(&e, 0.05));
        // A position task ignores the heading.
        let position = SuccessTest::of(&TaskConfig { goal: GoalKind::Position, ..task });
        let e = GoalError::between(robot, Pose2 { x: 1.05, y: 0.0, yaw: 0.0 }, GoalKind::Position);
        assert_eq!(e.heading, 0.0);
        assert!(position.reached(&e, 1.0));
    }

    #[test]
    fn success_and_workspace_boundaries() {
        assert!(is_success(0.1499, 0.15));
        assert!(!is_success(0.15, 0.15));
        assert!(!outside_workspace([4.0, -4.0], 4.0));
        assert!(outside_workspace([4.0001, 0.0], 4.0));
        let s = RobotState {
            x: 1.0,
            y: 1.0,
            yaw: std::f64::consts::FRAC_PI_2,
            ..Default::default()
        };
        let d = goal_in_robot_frame(&s, [1.0, 3.0]);
        assert!((d[0] - 2.0).abs() < 1e-12 && d[1].abs() < 1e-12);
    }
}
