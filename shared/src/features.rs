//! What the networks see of an observation: the input features of actor and critics.
//!
//! The env, the wire protocol, the replay buffer and HER all keep the SPEC's 14-value observation, in the
//! episode frame. The networks may see it through a fixed, parameter-free transform applied to each row before
//! their first layer. It exists because the task is invariant to where the robot stands and which way it faces,
//! while the paper's observation is not: goal and robot positions are in the episode frame, so a network must
//! learn to rotate `goal - robot` by the yaw before it knows whether the goal is ahead or beside it. The rewards
//! themselves are written in the robot's frame (SPEC section 3).
//!
//! - [`InputFeatures::Raw`]: the observation itself (the paper).
//! - [`InputFeatures::Egocentric`]: the goal in the robot's frame and its distance, the velocity in the robot's
//!   frame, the heading as cos/sin, plus the robot's position (the walls are fixed in the episode frame) and the
//!   joint states unchanged. 16 values, all continuous (no angle wrap).
//!
//! The transform is a pure function of one row, so relabelling a goal in the replay buffer (HER) needs no change:
//! the features of the relabelled row are computed when the batch is drawn. The policy file names the transform,
//! and the deployed actor applies the same code.

use serde::{Deserialize, Serialize};

use crate::task::{DESIRED_GOAL, OBS_DIM, YAW};

/// Which input transform the networks use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum InputFeatures {
    /// The 14-value observation as the env gives it (SPEC section 2; the paper).
    #[default]
    #[serde(rename = "raw")]
    Raw,
    /// 16 values: the goal in the robot's frame, its distance, the pose, the joints and the robot-frame velocity.
    #[serde(rename = "egocentric")]
    Egocentric,
}

/// Names of the egocentric features, in order.
pub const EGOCENTRIC_NAMES: [&str; EGOCENTRIC_DIM] = [
    "goal forward (robot frame)",
    "goal left (robot frame)",
    "goal distance",
    "robot x",
    "robot y",
    "cos yaw",
    "sin yaw",
    "wheel speed FL",
    "wheel speed FR",
    "steering angle FL",
    "steering angle FR",
    "steering rate FL",
    "steering rate FR",
    "forward speed",
    "lateral speed",
    "yaw rate",
];

/// Number of egocentric features.
pub const EGOCENTRIC_DIM: usize = 16;

impl InputFeatures {
    /// Values per row that the networks receive.
    pub fn dim(self) -> usize {
        match self {
            InputFeatures::Raw => OBS_DIM,
            InputFeatures::Egocentric => EGOCENTRIC_DIM,
        }
    }

    /// The name used in configs and policy files.
    pub fn name(self) -> &'static str {
        match self {
            InputFeatures::Raw => "raw",
            InputFeatures::Egocentric => "egocentric",
        }
    }

    /// The transform named `name`, or `None`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "raw" => Some(InputFeatures::Raw),
            "egocentric" => Some(InputFeatures::Egocentric),
            _ => None,
        }
    }

    /// Writes the features of one observation into `out` (`self.dim()` values).
    pub fn row(self, obs: &[f32], out: &mut [f32]) {
        debug_assert_eq!(obs.len(), OBS_DIM);
        debug_assert_eq!(out.len(), self.dim());
        match self {
            InputFeatures::Raw => out.copy_from_slice(obs),
            InputFeatures::Egocentric => egocentric(obs, out),
        }
    }

    /// Transforms `rows` observations (`rows * OBS_DIM` values, row-major) into `out` (`rows * self.dim()`).
    pub fn rows(self, obs: &[f32], out: &mut [f32]) {
        let dim = self.dim();
        debug_assert_eq!(obs.len() % OBS_DIM, 0);
        debug_assert_eq!(out.len(), obs.len() / OBS_DIM * dim);
        for (o, f) in obs.chunks_exact(OBS_DIM).zip(out.chunks_exact_mut(dim)) {
            self.row(o, f);
        }
    }
}

fn egocentric(obs: &[f32], out: &mut [f32]) {
    let (x, y) = (obs[0] as f64, obs[1] as f64);
    let (gx, gy) = (
        obs[DESIRED_GOAL.start] as f64,
        obs[DESIRED_GOAL.start + 1] as f64,
    );
    let (s, c) = (obs[YAW] as f64).sin_cos();
    let (dx, dy) = (gx - x, gy - y);
    let (vx, vy) = (obs[10] as f64, obs[11] as f64);
    let values = [c * dx + s * dy, -s * dx + c * dy, dx.hypot(dy), x, y, c, s];
    for (o, v) in out.iter_mut().zip(values) {
        *o = v as f32;
    }
    out[7..13].copy_from_slice(&obs[4..10]);
    out[13] = (c * vx + s * vy) as f32;
    out[14] = (-s * vx + c * vy) as f32;
    out[15] = obs[13];
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::RobotState;
    use crate::task::{goal_in_robot_frame, observation};

    fn state(x: f64, y: f64, yaw: f64, vx: f64, vy: f64) -> RobotState {
        RobotState {
            x,
            y,
            yaw,
            vx,
            vy,
            ..RobotState::default()
        }
    }

    #[test]
    fn egocentric_goal_is_the_rewards_robot_frame_goal() {
        for &(x, y, yaw) in &[
            (0.0, 0.0, 0.0),
            (1.0, -0.5, 2.5),
            (-1.5, 1.2, -3.0),
            (0.3, 0.2, 1.57),
        ] {
            let s = state(x, y, yaw, 0.0, 0.0);
            let goal = [0.7, -1.3];
            let obs = observation(&s, goal).unwrap();
            let mut f = [0f32; EGOCENTRIC_DIM];
            InputFeatures::Egocentric.row(&obs, &mut f);
            let want = goal_in_robot_frame(&s, goal);
            assert!((f[0] as f64 - want[0]).abs() < 1e-5 && (f[1] as f64 - want[1]).abs() < 1e-5);
            assert!((f[2] as f64 - want[0].hypot(want[1])).abs() < 1e-5);
            assert_eq!((f[3], f[4]), (x as f32, y as f32));
        }
    }

    #[test]
    fn egocentric_velocity_is_forward_and_lateral() {
        // Facing +y and driving along +y: all of it is forward speed.
        let obs = observation(
            &state(0.0, 0.0, std::f64::consts::FRAC_PI_2, 0.0, 0.5),
            [1.0, 1.0],
        )
        .unwrap();
        let mut f = [0f32; EGOCENTRIC_DIM];
        InputFeatures::Egocentric.row(&obs, &mut f);
        assert!((f[13] - 0.5).abs() < 1e-6 && f[14].abs() < 1e-6, "{f:?}");
        assert!(f[5].abs() < 1e-6 && (f[6] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn features_do_not_depend_on_where_the_episode_frame_is() {
        // The same relative situation seen from two episode frames: every feature but the position agrees.
        let a = observation(&state(0.0, 0.0, 0.0, 0.3, 0.0), [1.0, 0.5]).unwrap();
        let (yaw, px, py) = (1.1f64, 0.4, -0.8);
        let (s, c) = yaw.sin_cos();
        let goal = [px + c * 1.0 - s * 0.5, py + s * 1.0 + c * 0.5];
        let b = observation(&state(px, py, yaw, 0.3 * c, 0.3 * s), goal).unwrap();
        let (mut fa, mut fb) = ([0f32; EGOCENTRIC_DIM], [0f32; EGOCENTRIC_DIM]);
        InputFeatures::Egocentric.row(&a, &mut fa);
        InputFeatures::Egocentric.row(&b, &mut fb);
        for i in [0, 1, 2, 13, 14] {
            assert!(
                (fa[i] - fb[i]).abs() < 1e-5,
                "feature {i} ({}): {fa:?} vs {fb:?}",
                EGOCENTRIC_NAMES[i]
            );
        }
    }

    #[test]
    fn raw_is_the_identity_and_rows_transform_each_row() {
        let obs: Vec<f32> = (0..2 * OBS_DIM).map(|i| i as f32 * 0.1).collect();
        let mut raw = vec![0f32; 2 * OBS_DIM];
        InputFeatures::Raw.rows(&obs, &mut raw);
        assert_eq!(raw, obs);
        let mut ego = vec![0f32; 2 * EGOCENTRIC_DIM];
        InputFeatures::Egocentric.rows(&obs, &mut ego);
        let mut second = [0f32; EGOCENTRIC_DIM];
        InputFeatures::Egocentric.row(&obs[OBS_DIM..], &mut second);
        assert_eq!(&ego[EGOCENTRIC_DIM..], &second);
    }

    #[test]
    fn names_round_trip() {
        for f in [InputFeatures::Raw, InputFeatures::Egocentric] {
            assert_eq!(InputFeatures::from_name(f.name()), Some(f));
        }
        assert_eq!(InputFeatures::from_name("ego"), None);
    }
}
