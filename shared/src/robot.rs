//! The RR100 robot: its parameters, the action pipeline of the paper and a kinematic model of its motion.
//!
//! The action pipeline turns a policy's normalised action `(a0, a1)` into the targets of the eight servos, in the
//! order the paper's simulator applies it: clip, scale, rate limit, double-Ackermann mapping (paper eq. 1-4).
//! Physics backends (in `sim-proc`) and the kinematic backend here implement [`Plant`], so the task layer runs
//! unchanged on either, and on the real robot behind the bridge.

/// Wheel order used in every per-wheel array: front-left, front-right, rear-left, rear-right.
pub const FL: usize = 0;
pub const FR: usize = 1;
pub const RL: usize = 2;
pub const RR: usize = 3;

/// The command of the virtual centre wheel after scaling and rate limiting.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CentreCommand {
    /// Spinning speed of the virtual centre wheel (rad/s).
    pub omega_c: f64,
    /// Steering angle of the virtual centre wheel (rad).
    pub phi_c: f64,
}

/// Targets for the eight servos, in wheel order [FL, FR, RL, RR].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelTargets {
    /// Wheel spinning speeds (rad/s).
    pub speed: [f64; 4],
    /// Steering angles about the vertical axis (rad), positive to the left.
    pub steer: [f64; 4],
}

/// What a plant reports after a step: the centre's pose and velocity in the world frame (the robot's pose at
/// the start of the episode) and the joint states.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RobotState {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub vx: f64,
    pub vy: f64,
    pub yaw_rate: f64,
    /// Measured wheel speeds (rad/s), [FL, FR, RL, RR].
    pub wheel_speed: [f64; 4],
    /// Measured steering angles (rad), [FL, FR, RL, RR].
    pub steer: [f64; 4],
    /// Measured steering rates (rad/s), [FL, FR, RL, RR].
    pub steer_rate: [f64; 4],
}

/// A thing that moves the robot: the kinematic model here, rapier3d physics in `sim-proc`, or the real robot.
pub trait Plant {
    /// Puts the robot at the origin with yaw 0, all joints at rest.
    fn reset(&mut self);
    /// Applies the servo targets and advances the plant by one control period (1/40 s by default).
    fn step(&mut self, targets: &WheelTargets);
    /// The state after the last reset or step.
    fn state(&self) -> RobotState;
}
