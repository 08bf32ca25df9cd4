//! The reaching task: where goals come from, what the robot observes, and when an episode ends.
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

/// The task's constants (SPEC section 2).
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
    /// What the robot observes: the paper's 14 values (`"paper"`) or a list of fields (see
    /// [`crate::observation`]).
    pub observation: ObservationLayout,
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
        })
    }

    /// The next goal, in the frame of the robot when it is drawn.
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
        let obs = layout.observe(&s, [3.0, 4.0]).unwrap();
        let want: Vec<f32> = (1..=14).map(|v| v as f32).collect();
        assert_eq!(obs, want);
        let bad = RobotState { vy: f64::NAN, ..s };
        let e = layout.observe(&bad, [3.0, 4.0]).unwrap_err();
        assert!(e.to_string().contains("centre vy"), "{e}");
        let huge = RobotState { x: 1e300, ..s };
        assert!(
            layout.observe(&huge, [0.0, 0.0]).is_err(),
            "f32 overflow is non-finite too"
        );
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
