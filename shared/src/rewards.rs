//! The nine reward functions of the paper and its baselines, and three for pose goals, chosen by
//! name.
//!
//! Each is a pure function of the goal offset in the robot's current frame (dx, dy = goal minus robot centre,
//! d = |(dx, dy)|, theta = atan2(dy, dx)) and its constants, except FastRLap, which also needs the velocity and a
//! short history of positions: [`FastRlapState`] holds that history. The pose rewards also read the heading
//! error, and the Reeds-Shepp potential the robot's pose before and after the step, so every reward but
//! FastRLap can be recomputed from a stored (observation, next observation) pair, which HER needs. [`Reward`]
//! binds a chosen function to its constants, the run's [`GoalContext`] and its state for an env.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::Error;
use crate::reeds_shepp;
use crate::task::{GoalError, GoalKind, Pose2, SuccessTest, TaskConfig};

/// Which reward function an env computes: `reward.name` of the config, and a command-line value (by the same
/// names, in configs, policy files and on the command line alike).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RewardKind {
    Hs,
    Es,
    Ch,
    Cl,
    Euclid,
    Exp,
    Car,
    #[value(name = "fastrlap")]
    FastRlap,
    Sparse,
    /// HS with a heading term, for pose goals.
    #[value(name = "hs_pose")]
    HsPose,
    /// A step penalty shaped by the Reeds-Shepp distance to the goal pose (potential-based).
    #[value(name = "rs_potential")]
    RsPotential,
    /// highway-env's parking reward: a weighted L1 pose error to a power below 1.
    Parking,
}

impl RewardKind {
    /// Every valid name: the paper's and its baselines' rewards, then the pose rewards.
    pub const NAMES: [&'static str; 12] = [
        "hs", "es", "ch", "cl", "euclid", "exp", "car", "fastrlap", "sparse", "hs_pose", "rs_potential", "parking",
    ];
    const ALL: [RewardKind; 12] = [
        RewardKind::Hs,
        RewardKind::Es,
        RewardKind::Ch,
        RewardKind::Cl,
        RewardKind::Euclid,
        RewardKind::Exp,
        RewardKind::Car,
        RewardKind::FastRlap,
        RewardKind::Sparse,
        RewardKind::HsPose,
        RewardKind::RsPotential,
        RewardKind::Parking,
    ];

    /// Whether the reward reads the goal heading (and so needs a pose task).
    pub fn needs_pose(self) -> bool {
        matches!(self, RewardKind::HsPose | RewardKind::RsPotential | RewardKind::Parking)
    }

    /// The reward of a name; an unknown name is an error listing the valid ones.
    pub fn from_name(name: &str) -> Result<Self, Error> {
        Self::NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| Self::ALL[i])
            .ok_or_else(|| Error::UnknownReward {
                name: name.to_string(),
                valid: Self::NAMES.join(", "),
            })
    }

    pub fn name(self) -> &'static str {
        Self::NAMES[Self::ALL
            .iter()
            .position(|k| *k == self)
            .expect("every kind is listed")]
    }
}

// By name, and through [`RewardKind::from_name`] so that a config with an unknown name gets its error (with
// the valid names) rather than serde's.
impl Serialize for RewardKind {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for RewardKind {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        Self::from_name(&name).map_err(serde::de::Error::custom)
    }
}

/// Constants of the rewards, with the name of the one in use.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Which of the twelve (by one of [`RewardKind::NAMES`] in TOML).
    pub name: RewardKind,
    /// c of HS (fig. 3 of the paper; the authors' code ran 1).
    pub hs_c: f64,
    /// c of ES.
    pub es_c: f64,
    /// c of Cl.
    pub cl_c: f64,
    /// K of Exp.
    pub exp_k: f64,
    /// lambda_d of Exp.
    pub exp_lambda_d: f64,
    /// lambda_t of Exp.
    pub exp_lambda_t: f64,
    /// c1 of Car.
    pub car_c1: f64,
    /// c2 of Car.
    pub car_c2: f64,
    /// Overall factor of Car, as the authors ported it.
    pub car_scale: f64,
    /// FastRLap's bonus on success.
    pub fastrlap_success_bonus: f64,
    /// FastRLap's penalty when stuck.
    pub fastrlap_stuck_penalty: f64,
    /// Number of past positions FastRLap's stuck rule looks at.
    pub fastrlap_stuck_window: usize,
    /// Stuck when the Frobenius norm of (p - past positions) is below this (m).
    pub fastrlap_stuck_norm: f64,
    /// Weight of the heading error in `hs_pose` (per rad).
    pub hs_heading_w: f64,
    /// Scale of the Reeds-Shepp potential of `rs_potential` (per m of path).
    pub rs_scale: f64,
    /// Weight of the heading terms of `parking` (per unit of |1 - cos e| + |sin e|).
    pub parking_heading_w: f64,
    /// The power p of `parking`.
    pub parking_p: f64,
    /// A cost of time for `hs_pose` and `parking`: paid on every step that ends off the goal pose. Without
    /// it, a robot parked a little off the pose loses only that small offset per step, hardly more than the
    /// maneuver that would finish costs, and a deterministic policy learns to stop there.
    pub pose_step_cost: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            name: RewardKind::Hs,
            hs_c: 2.0,
            es_c: 4.0,
            cl_c: 3.0,
            exp_k: 0.5,
            exp_lambda_d: 0.8,
            exp_lambda_t: 0.2,
            car_c1: 0.01,
            car_c2: 1.5,
            car_scale: 0.01,
            fastrlap_success_bonus: 100.0,
            fastrlap_stuck_penalty: 100.0,
            fastrlap_stuck_window: 100,
            fastrlap_stuck_norm: 1.0,
            hs_heading_w: 1.0,
            rs_scale: 10.0,
            parking_heading_w: 0.5,
            parking_p: 0.5,
            pose_step_cost: 0.0,
        }
    }
}

/// What the pose rewards need of the run beyond their constants: the success test, the discount the shaping
/// must use to keep the optimal policy, and the robot's turning radius for Reeds-Shepp lengths.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalContext {
    pub kind: GoalKind,
    pub d_th: f64,
    pub heading_th: f64,
    /// learner.gamma.
    pub gamma: f64,
    /// The centre's minimum turning radius (m).
    pub turning_radius: f64,
}

impl GoalContext {
    /// The context of a run.
    pub fn of(config: &crate::config::Config) -> Self {
        Self::new(&config.task, config.learner.gamma, config.robot.min_turning_radius())
    }

    pub fn new(task: &TaskConfig, gamma: f64, turning_radius: f64) -> Self {
        Self {
            kind: task.goal,
            d_th: task.d_th,
            heading_th: task.heading_th,
            gamma,
            turning_radius,
        }
    }

    /// The pose test without stop or hold: what a reward can see of one step.
    pub fn at_goal(&self, e: &GoalError) -> bool {
        SuccessTest {
            kind: self.kind,
            d_th: self.d_th,
            heading_th: self.heading_th,
            stop_speed: None,
        }
        .at_goal(e)
    }
}

impl Default for GoalContext {
    /// The paper's position task with the default robot.
    fn default() -> Self {
        Self::new(
            &TaskConfig::default(),
            0.99,
            crate::robot::RobotParams::default().min_turning_radius(),
        )
    }
}

/// HS-pose: `hourglass(dx, dy, c) - w * |e_psi|`, e_psi the goal heading minus the robot's in (-pi, pi].
///
/// HS keeps its shape for the position; the heading term pays for every radian still to turn, everywhere, so a
/// policy that arrives at the right heading earns more on the way.
pub fn hourglass_pose(dx: f64, dy: f64, heading_error: f64, c: f64, w: f64) -> f64 {
    hourglass(dx, dy, c) - w * heading_error.abs()
}

/// Parking (highway-env's `ParkingEnv.compute_reward`, Leurent 2018, in the robot's frame):
/// `-(|dx| + |dy| + w (|1 - cos e_psi| + |sin e_psi|))^p`. A power below 1 makes the reward steepest at the goal,
/// where a pose must be met precisely.
pub fn parking(dx: f64, dy: f64, heading_error: f64, w: f64, p: f64) -> f64 {
    let error = dx.abs() + dy.abs() + w * ((1.0 - heading_error.cos()).abs() + heading_error.sin().abs());
    -error.powf(p)
}

/// The Reeds-Shepp potential `Phi(s) = -scale * L_RS(s, goal)`: minus the length (m) of the shortest path of
/// the turning radius from the robot's pose to the goal pose, both in one frame.
pub fn rs_potential(robot: Pose2, goal: Pose2, turning_radius: f64, scale: f64) -> f64 {
    let local = robot.point_to_local(goal.position());
    let heading = crate::task::wrap_angle(goal.yaw - robot.yaw);
    -scale * reeds_shepp::shortest_length(local[0], local[1], heading, turning_radius)
}

/// RS-potential: `-[not at the goal pose] + gamma * Phi(s') - Phi(s)`, the sparse step penalty with
/// potential-based shaping (Ng et al. 1999: the shaping term keeps the optimal policy). A step that shortens the
/// Reeds-Shepp path by dL earns about `scale * dL`.
pub fn rs_potential_reward(
    previous: Pose2,
    pose: Pose2,
    goal: Pose2,
    at_goal: bool,
    gamma: f64,
    turning_radius: f64,
    scale: f64,
) -> f64 {
    let step = if at_goal { 0.0 } else { -1.0 };
    step + gamma * rs_potential(pose, goal, turning_radius, scale)
        - rs_potential(previous, goal, turning_radius, scale)
}

/// HS, hourglass (paper table I, the ManeuverNet reward):
/// `-sqrt(dx^2 + (c*(dy + sign(dy)*max(0, |dy| - |dx|)))^2)`.
///
/// Lateral error counts double once it exceeds the longitudinal one. The paper's "±" is sign(dy). At
/// dy = 0 the max term is 0, so the value of sign(0) does not matter; it is taken as 0.
pub fn hourglass(dx: f64, dy: f64, c: f64) -> f64 {
    let sign_dy = if dy > 0.0 {
        1.0
    } else if dy < 0.0 {
        -1.0
    } else {
        0.0
    };
    let lateral = dy + sign_dy * (dy.abs() - dx.abs()).max(0.0);
    -(dx * dx + (c * lateral).powi(2)).sqrt()
}

/// ES, ellipse (paper table I): `-sqrt(dx^2 + (c*dy)^2)`.
pub fn ellipse(dx: f64, dy: f64, c: f64) -> f64 {
    -(dx * dx + (c * dy).powi(2)).sqrt()
}

/// Ch, Chebyshev (paper table I): `-max(|dx|, |dy|)`.
pub fn chebyshev(dx: f64, dy: f64) -> f64 {
    -dx.abs().max(dy.abs())
}

/// Cl, clover (paper table I, literal): `atan(dy/dx) * c * exp(d_th - d)` if `dy > d_th`, else `-d`.
///
/// atan(dy/dx) is the one-argument arctangent, in (-pi/2, pi/2). At dx = 0 (of either sign) the branch has
/// dy > d_th > 0, so dy/dx is taken as +infinity and atan as +pi/2, independent of the sign of zero.
pub fn clover(dx: f64, dy: f64, d_th: f64, c: f64) -> f64 {
    let d = dx.hypot(dy);
    if dy > d_th {
        let angle = if dx == 0.0 {
            std::f64::consts::FRAC_PI_2
        } else {
            (dy / dx).atan()
        };
        angle * c * (d_th - d).exp()
    } else {
        -d
    }
}

/// Euclid, the standard DRL reward: `-d`.
pub fn euclid(dx: f64, dy: f64) -> f64 {
    -dx.hypot(dy)
}

/// Exp (Soualhi et al. 2025): `lambda_d*exp(-K*d) + lambda_t*exp(-K*|theta|)`, theta = atan2(dy, dx).
pub fn exponential(dx: f64, dy: f64, k: f64, lambda_d: f64, lambda_t: f64) -> f64 {
    let d = dx.hypot(dy);
    let theta = dy.atan2(dx);
    lambda_d * (-k * d).exp() + lambda_t * (-k * theta.abs()).exp()
}

/// Car (Lazzaroni et al. 2022, as the authors ported it, no collision term):
/// `scale*(-c1*D^2 - c2*(1 - cos(theta)/(D + 1)))`, D = |dx| + |dy|, theta = atan2(dy, dx).
pub fn car(dx: f64, dy: f64, c1: f64, c2: f64, scale: f64) -> f64 {
    let manhattan = dx.abs() + dy.abs();
    let theta = dy.atan2(dx);
    scale * (-c1 * manhattan * manhattan - c2 * (1.0 - theta.cos() / (manhattan + 1.0)))
}

/// Sparse (for HER): `-[d > d_th]`. Recomputable from an (achieved, desired) pair alone, which HER needs.
/// At exactly d = d_th it is 0 although success needs d < d_th (the boundary has measure zero).
pub fn sparse(achieved: [f32; 2], desired: [f32; 2], d_th: f64) -> f32 {
    let d = ((achieved[0] - desired[0]) as f64).hypot((achieved[1] - desired[1]) as f64);
    if d > d_th { -1.0 } else { 0.0 }
}

/// Sparse for pose goals (for HER): `-[not (d <= d_th and |e_psi| <= heading_th)]`, from the achieved and
/// desired (x, y, heading) as observations hold them.
pub fn sparse_pose(achieved: [f32; 3], desired: [f32; 3], d_th: f64, heading_th: f64) -> f32 {
    let position = sparse([achieved[0], achieved[1]], [desired[0], desired[1]], d_th);
    let heading = crate::task::wrap_angle(desired[2] as f64 - achieved[2] as f64);
    if position == 0.0 && heading.abs() <= heading_th { 0.0 } else { -1.0 }
}

/// FastRLap's velocity term (Stachowicz et al. 2023, as ported): `v . unit(goal - p)`, in one common frame.
/// Zero when the robot is on the goal.
pub fn fastrlap_progress(velocity: [f64; 2], position: [f64; 2], goal: [f64; 2]) -> f64 {
    let to_goal = [goal[0] - position[0], goal[1] - position[1]];
    let n = to_goal[0].hypot(to_goal[1]);
    if n == 0.0 {
        0.0
    } else {
        (velocity[0] * to_goal[0] + velocity[1] * to_goal[1]) / n
    }
}

/// FastRLap's memory: the positions of the last `window` steps of the episode.
#[derive(Clone, Debug)]
pub struct FastRlapState {
    past: VecDeque<[f64; 2]>,
    window: usize,
    stuck_norm: f64,
}

impl FastRlapState {
    pub fn new(window: usize, stuck_norm: f64) -> Self {
        Self {
            past: VecDeque::with_capacity(window + 1),
            window,
            stuck_norm,
        }
    }

    pub fn reset(&mut self) {
        self.past.clear();
    }

    /// Stuck rule: once `window` past positions exist, stuck when the Frobenius norm of the matrix of rows
    /// (p - p_k) over those past positions is below `stuck_norm`. Then `position` joins the history.
    pub fn observe(&mut self, position: [f64; 2]) -> bool {
        let stuck = self.past.len() == self.window && {
            let squared: f64 = self
                .past
                .iter()
                .map(|q| (position[0] - q[0]).powi(2) + (position[1] - q[1]).powi(2))
                .sum();
            squared.sqrt() < self.stuck_norm
        };
        if self.window > 0 {
            if self.past.len() == self.window {
                self.past.pop_front();
            }
            self.past.push_back(position);
        }
        stuck
    }
}

/// Everything a reward may look at after a step. `position`, `velocity` and `goal` share one frame (the
/// episode frame in [`crate::env::Env`]); dx, dy are in the robot frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardInput {
    pub dx: f64,
    pub dy: f64,
    pub d_th: f64,
    pub position: [f64; 2],
    pub velocity: [f64; 2],
    pub goal: [f64; 2],
    pub success: bool,
    /// The robot's pose before and after the step, and the goal pose (episode frame): the pose rewards.
    pub previous: Pose2,
    pub pose: Pose2,
    pub goal_pose: Pose2,
}

/// What a reward says about a step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardOutcome {
    pub reward: f64,
    /// FastRLap's stuck rule fired: the episode is truncated.
    pub stuck: bool,
}

/// A chosen reward with its constants and state.
#[derive(Clone, Debug)]
pub struct Reward {
    kind: RewardKind,
    config: RewardConfig,
    context: GoalContext,
    fastrlap: FastRlapState,
}

impl Reward {
    /// The reward of `config` for the paper's position task ([`GoalContext::default`]): figures and tests.
    pub fn new(config: &RewardConfig) -> Self {
        Self::with_context(config, GoalContext::default())
    }

    /// The reward of a run: its constants and its task.
    pub fn for_run(config: &crate::config::Config) -> Self {
        Self::with_context(&config.reward, GoalContext::of(config))
    }

    pub fn with_context(config: &RewardConfig, context: GoalContext) -> Self {
        let fastrlap = FastRlapState::new(config.fastrlap_stuck_window, config.fastrlap_stuck_norm);
        Self {
            kind: config.name,
            config: config.clone(),
            context,
            fastrlap,
        }
    }

    pub fn context(&self) -> &GoalContext {
        &self.context
    }

    pub fn kind(&self) -> RewardKind {
        self.kind
    }

    /// Forgets the state of the episode.
    pub fn reset(&mut self) {
        self.fastrlap.reset();
    }

    /// The reward of a step; FastRLap also updates its history.
    pub fn evaluate(&mut self, input: &RewardInput) -> RewardOutcome {
        if self.kind == RewardKind::FastRlap {
            let c = &self.config;
            let stuck = self.fastrlap.observe(input.position);
            let reward = fastrlap_progress(input.velocity, input.position, input.goal)
                + if input.success {
                    c.fastrlap_success_bonus
                } else {
                    0.0
                }
                - if stuck { c.fastrlap_stuck_penalty } else { 0.0 };
            return RewardOutcome { reward, stuck };
        }
        if self.kind == RewardKind::Sparse {
            // From the f32 position and goal, as an observation holds them, so that HER's recomputation from
            // the stored observation is bit-identical.
            let reward = match self.context.kind {
                GoalKind::Position => sparse(
                    input.position.map(|v| v as f32),
                    input.goal.map(|v| v as f32),
                    input.d_th,
                ),
                GoalKind::Pose => sparse_pose(
                    pose_f32(input.pose),
                    pose_f32(input.goal_pose),
                    input.d_th,
                    self.context.heading_th,
                ),
            };
            return RewardOutcome {
                reward: reward as f64,
                stuck: false,
            };
        }
        let reward = if self.kind.needs_pose() {
            self.goal_part(input.previous, input.pose, input.goal_pose)
        } else {
            self.position_part(input.dx, input.dy, input.d_th)
        };
        RewardOutcome {
            reward,
            stuck: false,
        }
    }

    /// The reward of a step from the robot's pose before and after it to a goal pose, all in one frame: every
    /// reward but FastRLap's motion terms. HER recomputes relabelled rows with it.
    pub fn goal_part(&self, previous: Pose2, pose: Pose2, goal: Pose2) -> f64 {
        let e = GoalError::between(pose, goal, self.context.kind);
        let c = &self.config;
        let time_cost = || {
            if self.context.at_goal(&e) {
                0.0
            } else {
                c.pose_step_cost
            }
        };
        match self.kind {
            RewardKind::HsPose => {
                hourglass_pose(e.dx, e.dy, e.heading, c.hs_c, c.hs_heading_w) - time_cost()
            }
            RewardKind::Parking => {
                parking(e.dx, e.dy, e.heading, c.parking_heading_w, c.parking_p) - time_cost()
            }
            RewardKind::RsPotential => rs_potential_reward(
                previous,
                pose,
                goal,
                self.context.at_goal(&e),
                self.context.gamma,
                self.context.turning_radius,
                c.rs_scale,
            ),
            RewardKind::Sparse => match self.context.kind {
                GoalKind::Position => self.position_part(e.dx, e.dy, self.context.d_th),
                GoalKind::Pose => {
                    sparse_pose(pose_f32(pose), pose_f32(goal), self.context.d_th, self.context.heading_th)
                        as f64
                }
            },
            _ => self.position_part(e.dx, e.dy, self.context.d_th),
        }
    }

    /// The part of the reward that depends on the goal offset alone (the whole reward, except for FastRLap,
    /// whose velocity and stuck terms need motion: there it is the success bonus `bonus*[d < d_th]`).
    pub fn position_part(&self, dx: f64, dy: f64, d_th: f64) -> f64 {
        let c = &self.config;
        match self.kind {
            RewardKind::Hs => hourglass(dx, dy, c.hs_c),
            RewardKind::Es => ellipse(dx, dy, c.es_c),
            RewardKind::Ch => chebyshev(dx, dy),
            RewardKind::Cl => clover(dx, dy, d_th, c.cl_c),
            RewardKind::Euclid => euclid(dx, dy),
            RewardKind::Exp => exponential(dx, dy, c.exp_k, c.exp_lambda_d, c.exp_lambda_t),
            RewardKind::Car => car(dx, dy, c.car_c1, c.car_c2, c.car_scale),
            RewardKind::FastRlap => {
                if dx.hypot(dy) < d_th {
                    c.fastrlap_success_bonus
                } else {
                    0.0
                }
            }
            RewardKind::Sparse => sparse([0.0, 0.0], [dx as f32, dy as f32], d_th) as f64,
            // The pose rewards at the goal heading.
            RewardKind::HsPose => hourglass(dx, dy, c.hs_c),
            RewardKind::Parking => parking(dx, dy, 0.0, c.parking_heading_w, c.parking_p),
            RewardKind::RsPotential => {
                let goal = Pose2::at([dx, dy]);
                let at = if dx.hypot(dy) < d_th { 0.0 } else { -1.0 };
                at - (1.0 - self.context.gamma) * rs_potential(Pose2::default(), goal, self.context.turning_radius, c.rs_scale)
            }
        }
    }
}

/// A pose as an observation holds it: (x, y, heading) in f32.
fn pose_f32(p: Pose2) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.yaw as f32]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn names_round_trip_and_unknown_name_lists_the_valid_ones() {
        for name in RewardKind::NAMES {
            assert_eq!(RewardKind::from_name(name).unwrap().name(), name);
        }
        let e = RewardKind::from_name("hourglass").unwrap_err().to_string();
        assert!(
            e.contains("hourglass")
                && e.contains("hs, es, ch, cl, euclid, exp, car, fastrlap, sparse"),
            "{e}"
        );
        assert!(
            RewardKind::from_name("HS").is_err(),
            "names are case-sensitive"
        );
    }

    #[test]
    fn hourglass_both_branches_and_boundaries() {
        // |dy| <= |dx|: plain ellipse with c on dy.
        assert!(close(hourglass(3.0, 1.0, 2.0), -(9.0f64 + 4.0).sqrt()));
        // |dy| > |dx|: lateral becomes sign(dy)*(2|dy| - |dx|) = 3 for (1, 2), -3 for (1, -2).
        assert!(close(hourglass(1.0, 2.0, 2.0), -(1.0f64 + 36.0).sqrt()));
        assert!(close(hourglass(-1.0, -2.0, 2.0), -(1.0f64 + 36.0).sqrt()));
        // |dy| = |dx| lies on both branches: the extra term is 0.
        assert!(close(hourglass(2.0, 2.0, 2.0), -(4.0f64 + 16.0).sqrt()));
        // dy = 0: sign(0) multiplies max(0, -|dx|) = 0.
        assert!(close(hourglass(-1.5, 0.0, 2.0), -1.5));
        assert!(close(hourglass(0.0, -0.0, 2.0), 0.0));
        // dx = 0: lateral = 2*dy.
        assert!(close(hourglass(0.0, 0.5, 2.0), -2.0));
    }

    #[test]
    fn ellipse_chebyshev_euclid_at_hand_points() {
        assert!(close(ellipse(3.0, 1.0, 4.0), -5.0));
        assert!(close(chebyshev(-3.0, 2.0), -3.0));
        assert!(close(chebyshev(1.0, -4.0), -4.0));
        assert!(close(euclid(3.0, -4.0), -5.0));
    }

    #[test]
    fn clover_branches_boundary_and_dx_zero() {
        let (d_th, c) = (0.15, 3.0);
        // dy > d_th: atan(dy/dx) * c * exp(d_th - d).
        let want = (1.0f64).atan() * c * (d_th - 2f64.sqrt()).exp();
        assert!(close(clover(1.0, 1.0, d_th, c), want));
        // dx < 0 keeps the one-argument atan: negative.
        assert!(close(
            clover(-1.0, 1.0, d_th, c),
            -FRAC_PI_4 * c * (d_th - 2f64.sqrt()).exp()
        ));
        // dx = 0, either sign of zero: +pi/2.
        assert!(close(
            clover(0.0, 1.0, d_th, c),
            FRAC_PI_2 * c * (d_th - 1.0f64).exp()
        ));
        assert!(close(
            clover(-0.0, 1.0, d_th, c),
            FRAC_PI_2 * c * (d_th - 1.0f64).exp()
        ));
        // dy = d_th exactly is the "otherwise" branch.
        assert!(close(
            clover(0.2, 0.15, d_th, c),
            -(0.04f64 + 0.0225).sqrt()
        ));
        assert!(close(clover(1.0, -2.0, d_th, c), -5f64.sqrt()));
    }

    #[test]
    fn exponential_and_car_at_hand_points() {
        // Straight ahead at 2 m: theta = 0.
        assert!(close(
            exponential(2.0, 0.0, 0.5, 0.8, 0.2),
            0.8 * (-1.0f64).exp() + 0.2
        ));
        // Directly left at 1 m: theta = pi/2.
        assert!(close(
            exponential(0.0, 1.0, 0.5, 0.8, 0.2),
            0.8 * (-0.5f64).exp() + 0.2 * (-0.25 * PI).exp()
        ));
        // D = 3, theta = atan2(2, 1).
        let theta = 2f64.atan2(1.0);
        assert!(close(
            car(1.0, 2.0, 0.01, 1.5, 0.01),
            0.01 * (-0.09 - 1.5 * (1.0 - theta.cos() / 4.0))
        ));
        // On the goal: D = 0, theta = 0: 0.01*(-1.5*(1 - 1)) = 0.
        assert!(close(car(0.0, 0.0, 0.01, 1.5, 0.01), 0.0));
    }
    use std::f64::consts::PI;

    #[test]
    fn sparse_is_zero_inside_and_at_the_threshold() {
        assert_eq!(sparse([0.0, 0.0], [0.1, 0.0], 0.15), 0.0);
        assert_eq!(sparse([1.0, 1.0], [1.0, 1.2], 0.15), -1.0);
        assert_eq!(sparse([0.0, 0.0], [0.5, 0.0], 0.5), 0.0);
    }

    #[test]
    fn fastrlap_progress_success_and_stuck_rule() {
        assert!(close(
            fastrlap_progress([0.5, 0.0], [0.0, 0.0], [2.0, 0.0]),
            0.5
        ));
        assert!(close(
            fastrlap_progress([0.0, 0.5], [0.0, 0.0], [2.0, 0.0]),
            0.0
        ));
        assert!(close(
            fastrlap_progress([-0.3, 0.4], [1.0, 1.0], [1.0, 1.0]),
            0.0
        ));
        let config = RewardConfig {
            name: RewardKind::FastRlap,
            ..Default::default()
        };
        let mut reward = Reward::new(&config);
        let input = |x: f64, success| RewardInput {
            position: [x, 0.0],
            velocity: [0.1, 0.0],
            goal: [3.0, 0.0],
            success,
            ..Default::default()
        };
        // 100 steps at one point: no stuck verdict before the history is full.
        for _ in 0..100 {
            let o = reward.evaluate(&input(0.0, false));
            assert!(!o.stuck);
            assert!(close(o.reward, 0.1));
        }
        // The 101st: norm of 100 zero rows = 0 < 1: stuck, -100.
        let o = reward.evaluate(&input(0.0, false));
        assert!(o.stuck);
        assert!(close(o.reward, 0.1 - 100.0));
        // Moving 0.2 m away from all 100 identical past points: norm = 0.2*sqrt(100) = 2 >= 1: not stuck.
        let o = reward.evaluate(&input(0.2, false));
        assert!(!o.stuck);
        assert!(close(o.reward, 0.1));
        // Success adds the bonus.
        let o = reward.evaluate(&input(0.2, true));
        assert!(close(o.reward, 100.1));
        reward.reset();
        assert!(
            !reward.evaluate(&input(0.0, false)).stuck,
            "reset forgets the history"
        );
    }

    #[test]
    fn fastrlap_stuck_threshold_is_strict() {
        let mut s = FastRlapState::new(4, 1.0);
        for _ in 0..4 {
            assert!(!s.observe([0.0, 0.0]));
        }
        // Four rows of 0.5: norm = 1.0, not < 1.0.
        assert!(!s.observe([0.5, 0.0]));
        // Now history [0, 0, 0, 0.5]; p = 0.45: rows 0.45 x3 and 0.05: norm^2 = 0.61: stuck.
        assert!(s.observe([0.45, 0.0]));
    }

    #[test]
    fn pose_rewards_at_known_points() {
        // HS-pose: HS of (3, 1) with c = 2 is -sqrt(13); a heading error of -0.5 at w = 1 costs 0.5 more.
        assert!(close(hourglass_pose(3.0, 1.0, -0.5, 2.0, 1.0), -(13f64).sqrt() - 0.5));
        assert!(close(hourglass_pose(3.0, 1.0, 0.0, 2.0, 1.0), hourglass(3.0, 1.0, 2.0)));
        // A goal straight ahead with the robot's heading: the shortest path is the straight line.
        let r = 0.69;
        let ahead = Pose2 { x: 1.5, y: 0.0, yaw: 0.0 };
        assert!(close(rs_potential(Pose2::default(), ahead, r, 10.0), -15.0));
        // Behind the robot, same heading: straight back.
        let behind = Pose2 { x: -0.7, y: 0.0, yaw: 0.0 };
        assert!(close(rs_potential(Pose2::default(), behind, r, 1.0), -0.7));
        // Beside the robot, same heading: longer than the lateral distance.
        let beside = Pose2 { x: 0.0, y: 0.5, yaw: 0.0 };
        assert!(-rs_potential(Pose2::default(), beside, r, 1.0) > 1.0);
        // One step of 0.1 m straight towards it: -1 + gamma * (-14) + 15.
        let step = Pose2 { x: 0.1, y: 0.0, yaw: 0.0 };
        let f = rs_potential_reward(Pose2::default(), step, ahead, false, 0.99, r, 10.0);
        assert!((f - (-1.0 + 0.99 * -14.0 + 15.0)).abs() < 1e-9, "{f}");
        // At the goal the step penalty is 0.
        let f = rs_potential_reward(ahead, ahead, ahead, true, 1.0, r, 10.0);
        assert!(close(f, 0.0));
        // Parking: (3 + 1 + 0.5 (|1 - cos(pi/2)| + |sin(pi/2)|))^0.5 = 5^0.5.
        assert!(close(parking(3.0, -1.0, std::f64::consts::FRAC_PI_2, 0.5, 0.5), -(5f64).sqrt()));
        assert!(close(parking(0.0, 0.0, 0.0, 0.5, 0.5), 0.0));
        // Sparse for poses: inside both thresholds (inclusive, as the position's), else -1.
        assert_eq!(sparse_pose([0.0, 0.0, 3.1], [0.05, 0.0, -3.1], 0.1, 0.2), 0.0);
        assert_eq!(sparse_pose([0.0, 0.0, 0.0], [0.05, 0.0, 0.3], 0.1, 0.2), -1.0);
        assert_eq!(sparse_pose([0.0, 0.0, 0.0], [0.2, 0.0, 0.0], 0.1, 0.2), -1.0);
    }

    #[test]
    fn the_pose_step_cost_is_paid_off_the_goal_pose_only() {
        let task = TaskConfig { goal: GoalKind::Pose, d_th: 0.1, heading_th: 0.2, ..TaskConfig::default() };
        let context = GoalContext::new(&task, 0.99, 0.69);
        let goal = Pose2 { x: 1.0, y: 0.0, yaw: 0.5 };
        let near = Pose2 { x: 0.95, y: 0.0, yaw: 0.45 };
        let off = Pose2 { x: 0.8, y: 0.0, yaw: 0.5 };
        for name in [RewardKind::HsPose, RewardKind::Parking] {
            let reward = |cost: f64, pose: Pose2| {
                let config = RewardConfig { name, pose_step_cost: cost, ..Default::default() };
                Reward::with_context(&config, context).goal_part(Pose2::default(), pose, goal)
            };
            assert!(close(reward(1.5, off), reward(0.0, off) - 1.5), "{name:?} off the pose");
            assert!(close(reward(1.5, near), reward(0.0, near)), "{name:?} at the pose");
        }
        let err = crate::config::Config::load(None, &["reward.pose_step_cost=-1".into()]).unwrap_err();
        assert!(err.to_string().contains("reward.pose_step_cost"), "{err}");
    }

    #[test]
    fn a_pose_reward_of_a_step_is_what_goal_part_recomputes() {
        let task = TaskConfig { goal: GoalKind::Pose, ..TaskConfig::default() };
        let context = GoalContext::new(&task, 0.99, 0.69);
        for name in [RewardKind::HsPose, RewardKind::RsPotential, RewardKind::Parking, RewardKind::Sparse] {
            let mut reward = Reward::with_context(&RewardConfig { name, ..Default::default() }, context);
            let previous = Pose2 { x: 0.2, y: -0.1, yaw: 0.4 };
            let pose = Pose2 { x: 0.21, y: -0.095, yaw: 0.41 };
            let goal_pose = Pose2 { x: 1.0, y: 0.5, yaw: -2.0 };
            let e = GoalError::between(pose, goal_pose, GoalKind::Pose);
            let input = RewardInput {
                dx: e.dx,
                dy: e.dy,
                d_th: task.d_th,
                position: pose.position(),
                goal: goal_pose.position(),
                previous,
                pose,
                goal_pose,
                ..Default::default()
            };
            let stepped = reward.evaluate(&input).reward;
            assert_eq!(stepped, reward.goal_part(previous, pose, goal_pose), "{name:?}");
            assert!(stepped < 0.0, "{name:?}");
        }
    }

    #[test]
    fn every_reward_is_finite_on_a_grid_including_the_goal() {
        for name in RewardKind::NAMES {
            let r = Reward::new(&RewardConfig {
                name: RewardKind::from_name(name).unwrap(),
                ..Default::default()
            });
            for i in -4..=4 {
                for j in -4..=4 {
                    let v = r.position_part(i as f64 * 0.5, j as f64 * 0.5, 0.15);
                    assert!(v.is_finite(), "{name} at ({i}, {j})");
                }
            }
        }
    }
}
