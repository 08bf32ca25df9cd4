//! The RR100 robot: its parameters, the action pipeline of the paper and a kinematic model of its motion.
//!
//! The action pipeline turns a policy's normalised action `(a0, a1)` into the targets of the eight servos, in the
//! order the paper's simulator applies it: clip, scale, rate limit, double-Ackermann mapping (paper eq. 1-4).
//! Physics backends (in `sim-proc`) and the kinematic backend here implement [`Plant`], so the task layer runs
//! unchanged on either, and on the real robot behind the bridge.
//!
//! Frames: x forward, y to the left, yaw counter-clockwise. A positive steering angle turns the wheel to the
//! left; with `phi_c >= 0` the robot turns left, so the left wheels are the inner ones.

use serde::{Deserialize, Serialize};

use crate::error::Error;
use crate::scene::Obstacle;

/// Wheel order used in every per-wheel array: front-left, front-right, rear-left, rear-right.
pub const FL: usize = 0;
pub const FR: usize = 1;
pub const RL: usize = 2;
pub const RR: usize = 3;

/// Geometry and actuation limits of the robot as the action pipeline and the kinematic model see them.
///
/// Defaults are the RR100's, from the paper and the authors' URDF. The physical axle positions of the URDF differ
/// from `l`/`w` used by the mapping; those belong to the physics backend's configuration, not here.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotParams {
    /// Half wheelbase l: distance from the centre to each axle (m). The paper's "L" in eq. 1-4.
    pub l: f64,
    /// Steering track W: lateral distance between left and right wheels (m).
    pub w: f64,
    /// Wheel radius r (m).
    pub r: f64,
    /// Scale of a0: omega_c = a0 * max_omega_c (rad/s).
    pub max_omega_c: f64,
    /// Scale of a1: phi_c = a1 * max_phi_c (rad).
    pub max_phi_c: f64,
    /// Rate limit of omega_c (rad/s^2).
    pub max_omega_c_accel: f64,
    /// Rate limit of phi_c (rad/s).
    pub max_phi_c_rate: f64,
    /// Control period: one action lasts dt seconds (s).
    pub dt: f64,
    /// Mechanical travel of each steering joint, +- this value (rad).
    pub steering_travel: f64,
    /// Maximum rate of each steering servo (rad/s).
    pub steering_max_rate: f64,
}

impl Default for RobotParams {
    // The URDF's steering rate limit is the decimal 3.14, not pi.
    #[allow(clippy::approx_constant)]
    fn default() -> Self {
        Self {
            l: 0.25,
            w: 0.60,
            r: 0.21,
            max_omega_c: std::f64::consts::PI,
            max_phi_c: 0.347,
            max_omega_c_accel: 2.0 * std::f64::consts::PI,
            max_phi_c_rate: std::f64::consts::PI / 6.0,
            dt: 1.0 / 40.0,
            steering_travel: 0.57,
            steering_max_rate: 3.14,
        }
    }
}

impl RobotParams {
    /// Minimum turning radius of the centre, R_min = l / tan(max_phi_c) (m).
    pub fn min_turning_radius(&self) -> f64 {
        self.l / self.max_phi_c.tan()
    }

    /// Top speed of the centre, r * max_omega_c (m/s).
    pub fn top_speed(&self) -> f64 {
        self.r * self.max_omega_c
    }
}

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

/// What a plant reports after a step: the centre's pose and velocity in the plant's world frame (the robot's pose
/// at the plant's last reset) and the joint states.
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
///
/// `step` receives both the centre command and the servo targets derived from it: a physics backend drives its
/// servos with `targets` and may ignore `cmd`; the kinematic model integrates `cmd` exactly (recovering
/// `(omega_c, phi_c)` from the targets would be lossy). The two always come from the same [`ActionPipeline`] step.
pub trait Plant {
    /// Puts the robot at the origin with yaw 0, all joints at rest.
    fn reset(&mut self);
    /// Applies the servo targets and advances the plant by one control period (1/40 s by default).
    fn step(&mut self, cmd: &CentreCommand, targets: &WheelTargets);
    /// The state after the last reset or step.
    fn state(&self) -> RobotState;
    /// Puts this episode's own obstacles (world frame) into the plant, in place of the last episode's; the
    /// run's fixed ones stay. Called after a reset, when the episode's goal is known. A plant without contacts
    /// (the kinematic model) ignores them: the env measures collisions itself.
    fn set_episode_obstacles(&mut self, _obstacles: &[Obstacle]) {}
}

/// Names of the action components, used in error messages.
pub const ACTION_NAMES: [&str; 2] = ["a0 (omega_c)", "a1 (phi_c)"];
/// Action width (a0 scales omega_c, a1 scales phi_c).
pub const ACTION_DIM: usize = ACTION_NAMES.len();

/// Relative slack when a rate-limited command reaches its target, so that accumulated rounding of
/// `n * max_step` does not cost one extra step.
const RATE_LIMIT_SNAP: f64 = 1e-9;

/// Steps 1-2 of the action pipeline: clip, scale, rate limit. Holds the previously applied command.
#[derive(Clone, Debug)]
pub struct ActionPipeline {
    params: RobotParams,
    previous: CentreCommand,
}

impl ActionPipeline {
    pub fn new(params: RobotParams) -> Self {
        Self {
            params,
            previous: CentreCommand::default(),
        }
    }

    /// Forgets the previous command: the next one is rate limited against zero.
    pub fn reset(&mut self) {
        self.previous = CentreCommand::default();
    }

    /// Makes `command` the one applied at the last step, when something after the pipeline changed it (the
    /// collision monitor, [`crate::shield`]), so that the next command is rate limited from what was sent.
    pub fn replace_previous(&mut self, command: CentreCommand) {
        self.previous = command;
    }

    /// The command applied at the last step (zero after a reset).
    pub fn previous(&self) -> CentreCommand {
        self.previous
    }

    pub fn params(&self) -> &RobotParams {
        &self.params
    }

    /// Turns a normalised action into the applied centre command and remembers it.
    ///
    /// A non-finite component is rejected before anything changes, with an error naming the component.
    pub fn apply(&mut self, action: [f32; 2]) -> Result<CentreCommand, Error> {
        for (i, &a) in action.iter().enumerate() {
            if !a.is_finite() {
                return Err(Error::NonFiniteAction {
                    component: ACTION_NAMES[i],
                    value: a,
                });
            }
        }
        let p = &self.params;
        let target_omega_c = (action[0] as f64).clamp(-1.0, 1.0) * p.max_omega_c;
        let target_phi_c = (action[1] as f64).clamp(-1.0, 1.0) * p.max_phi_c;
        let cmd = CentreCommand {
            omega_c: rate_limit(
                self.previous.omega_c,
                target_omega_c,
                p.max_omega_c_accel * p.dt,
            ),
            phi_c: rate_limit(self.previous.phi_c, target_phi_c, p.max_phi_c_rate * p.dt),
        };
        self.previous = cmd;
        Ok(cmd)
    }
}

/// Moves `previous` toward `target` by at most `max_step`.
fn rate_limit(previous: f64, target: f64, max_step: f64) -> f64 {
    let change = target - previous;
    if change.abs() <= max_step * (1.0 + RATE_LIMIT_SNAP) {
        target
    } else {
        previous + max_step.copysign(change)
    }
}

/// Step 3 of the action pipeline: double-Ackermann mapping of the centre command to the eight servo targets
/// (paper eq. 1-4 with L = l).
///
/// Eq. 3-4 are evaluated in a form multiplied through by sin|phi_c| (the distances to the instantaneous centre of
/// rotation, scaled), which is algebraically identical, finite at phi_c = 0 and gives ratios of exactly 1 there.
/// phi_c >= 0 makes the left wheels inner; rear wheels take the opposite steering angles of the front ones;
/// front and rear wheels of a side spin at the same speed.
pub fn double_ackermann(params: &RobotParams, cmd: &CentreCommand) -> WheelTargets {
    let (l, w) = (params.l, params.w);
    let (s, c) = cmd.phi_c.abs().sin_cos();
    // Eq. 1-2 on |phi_c|; atan2 keeps the angle right even past the point where the denominator changes sign.
    let phi_i = (2.0 * l * s).atan2(2.0 * l * c - w * s);
    let phi_o = (2.0 * l * s).atan2(2.0 * l * c + w * s);
    // Eq. 3-4: |ICR - wheel| / |ICR - virtual centre wheel|, with the ICR at distance l*cos/sin beside the centre.
    let ratio_i = ((l * c - 0.5 * w * s).powi(2) + (l * s).powi(2)).sqrt() / l;
    let ratio_o = ((l * c + 0.5 * w * s).powi(2) + (l * s).powi(2)).sqrt() / l;
    let (omega_i, omega_o) = if cmd.phi_c == 0.0 {
        (cmd.omega_c, cmd.omega_c)
    } else {
        (cmd.omega_c * ratio_i, cmd.omega_c * ratio_o)
    };
    let (phi_l, phi_r, omega_l, omega_r) = if cmd.phi_c >= 0.0 {
        (phi_i, phi_o, omega_i, omega_o)
    } else {
        (-phi_o, -phi_i, omega_o, omega_i)
    };
    WheelTargets {
        speed: [omega_l, omega_r, omega_l, omega_r],
        steer: [phi_l, phi_r, -phi_l, -phi_r],
    }
}

/// One control period of the ideal kinematic model: the centre moves as a unicycle with
/// v = r*omega_c*cos(phi_c) and yaw rate r*omega_c*sin(phi_c)/l, integrated exactly along the arc; the joints
/// take their targets at once and the steering rates are the change of angle over the step.
pub fn kinematic_step(
    state: &RobotState,
    cmd: &CentreCommand,
    params: &RobotParams,
    dt: f64,
) -> RobotState {
    let targets = double_ackermann(params, cmd);
    let v = params.r * cmd.omega_c * cmd.phi_c.cos();
    let yaw_rate = params.r * cmd.omega_c * cmd.phi_c.sin() / params.l;
    let half_turn = 0.5 * yaw_rate * dt;
    // Chord of a constant-curvature arc: length v*dt*sinc(half_turn), direction yaw + half_turn.
    let sinc = if half_turn.abs() < 1e-9 {
        1.0
    } else {
        half_turn.sin() / half_turn
    };
    let chord_heading = state.yaw + half_turn;
    let yaw = state.yaw + yaw_rate * dt;
    let mut steer_rate = [0.0; 4];
    for (k, rate) in steer_rate.iter_mut().enumerate() {
        *rate = (targets.steer[k] - state.steer[k]) / dt;
    }
    RobotState {
        x: state.x + v * dt * sinc * chord_heading.cos(),
        y: state.y + v * dt * sinc * chord_heading.sin(),
        yaw,
        vx: v * yaw.cos(),
        vy: v * yaw.sin(),
        yaw_rate,
        wheel_speed: targets.speed,
        steer: targets.steer,
        steer_rate,
    }
}

/// The ideal kinematic robot: fast, exact and deterministic, used by the learner's in-process training loop
/// and by tests. It integrates the centre command; the `targets` given to `step` are ignored because they are a
/// function of the command (see [`Plant`]).
#[derive(Clone, Debug)]
pub struct KinematicPlant {
    params: RobotParams,
    state: RobotState,
}

impl KinematicPlant {
    pub fn new(params: RobotParams) -> Self {
        Self {
            params,
            state: RobotState::default(),
        }
    }
}

impl Plant for KinematicPlant {
    fn reset(&mut self) {
        self.state = RobotState::default();
    }

    fn step(&mut self, cmd: &CentreCommand, _targets: &WheelTargets) {
        self.state = kinematic_step(&self.state, cmd, &self.params, self.params.dt);
    }

    fn state(&self) -> RobotState {
        self.state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FULL_LOCK_INNER: f64 = 0.5685;
    const FULL_LOCK_OUTER: f64 = 0.2470;

    fn params() -> RobotParams {
        RobotParams::default()
    }

    fn cmd(omega_c: f64, phi_c: f64) -> CentreCommand {
        CentreCommand { omega_c, phi_c }
    }

    /// Wheel positions in the body frame, wheel order.
    fn wheel_positions(p: &RobotParams) -> [[f64; 2]; 4] {
        [
            [p.l, 0.5 * p.w],
            [p.l, -0.5 * p.w],
            [-p.l, 0.5 * p.w],
            [-p.l, -0.5 * p.w],
        ]
    }

    #[test]
    fn straight_command_gives_equal_speeds_and_zero_angles() {
        let t = double_ackermann(&params(), &cmd(2.0, 0.0));
        assert_eq!(t.speed, [2.0; 4]);
        assert_eq!(t.steer, [0.0; 4]);
        let t = double_ackermann(&params(), &cmd(-1.5, -0.0));
        assert_eq!(t.speed, [-1.5; 4]);
        assert!(t.steer.iter().all(|a| *a == 0.0));
    }

    #[test]
    fn full_lock_gives_the_spec_inner_and_outer_angles() {
        let p = params();
        let t = double_ackermann(&p, &cmd(1.0, p.max_phi_c));
        assert!(
            (t.steer[FL] - FULL_LOCK_INNER).abs() < 5e-5,
            "inner {}",
            t.steer[FL]
        );
        assert!(
            (t.steer[FR] - FULL_LOCK_OUTER).abs() < 5e-5,
            "outer {}",
            t.steer[FR]
        );
        assert_eq!(t.steer[RL], -t.steer[FL]);
        assert_eq!(t.steer[RR], -t.steer[FR]);
        assert!(t.steer[FL] <= p.steering_travel);
    }

    #[test]
    fn literal_eq_3_4_agree_with_the_stable_form() {
        let p = params();
        let (l, w) = (p.l, p.w);
        for phi_c in [0.01, 0.1, 0.2, 0.347] {
            let t = double_ackermann(&p, &cmd(1.0, phi_c));
            let phi_i: f64 = t.steer[FL];
            let k = l * (std::f64::consts::FRAC_PI_2 - phi_i.abs()).tan();
            let den = ((k + 0.5 * w).powi(2) + l * l).sqrt();
            let omega_i = ((k).powi(2) + l * l).sqrt() / den;
            let omega_o = ((k + w).powi(2) + l * l).sqrt() / den;
            assert!((t.speed[FL] - omega_i).abs() < 1e-12);
            assert!((t.speed[FR] - omega_o).abs() < 1e-12);
        }
    }

    #[test]
    fn wheel_axes_meet_at_one_icr_and_speeds_are_proportional_to_distance() {
        let p = params();
        for phi_c in [0.05, 0.2, 0.347, -0.1, -0.347] {
            let c = cmd(2.5, phi_c);
            let t = double_ackermann(&p, &c);
            // The ICR lies on the lateral axis of the centre at y = l / tan(phi_c).
            let icr = [0.0, p.l / phi_c.tan()];
            let mut speed_over_distance = Vec::new();
            for (k, pos) in wheel_positions(&p).iter().enumerate() {
                let (s, co) = t.steer[k].sin_cos();
                // Distance from the ICR to the wheel's axis line (normal = rolling direction).
                let along_rolling = (icr[0] - pos[0]) * co + (icr[1] - pos[1]) * s;
                assert!(
                    along_rolling.abs() < 1e-12,
                    "wheel {k} axis misses the ICR by {along_rolling}"
                );
                let dist = ((icr[0] - pos[0]).powi(2) + (icr[1] - pos[1]).powi(2)).sqrt();
                speed_over_distance.push(t.speed[k] / dist);
            }
            // The virtual centre wheel sits at the front axle centre and spins at omega_c.
            let centre_dist = (p.l * p.l + icr[1] * icr[1]).sqrt();
            for q in speed_over_distance {
                assert!((q - c.omega_c / centre_dist).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn mirrored_steering_swaps_left_and_right() {
        let p = params();
        for phi_c in [0.03, 0.2, 0.347] {
            let a = double_ackermann(&p, &cmd(1.7, phi_c));
            let b = double_ackermann(&p, &cmd(1.7, -phi_c));
            for (l, r) in [(FL, FR), (RL, RR)] {
                assert_eq!(a.steer[l], -b.steer[r]);
                assert_eq!(a.steer[r], -b.steer[l]);
                assert_eq!(a.speed[l], b.speed[r]);
                assert_eq!(a.speed[r], b.speed[l]);
            }
            assert!(
                a.speed[FL] < a.speed[FR],
                "left wheels are inner when turning left"
            );
        }
    }

    fn steps_to_reach(
        pipeline: &mut ActionPipeline,
        action: [f32; 2],
        reached: impl Fn(CentreCommand) -> bool,
    ) -> usize {
        for n in 1..=1000 {
            if reached(pipeline.apply(action).unwrap()) {
                return n;
            }
        }
        panic!("target never reached");
    }

    #[test]
    fn rate_limits_take_20_and_27_steps() {
        let p = params();
        let mut pipe = ActionPipeline::new(p);
        assert_eq!(
            steps_to_reach(&mut pipe, [1.0, 0.0], |c| c.omega_c == p.max_omega_c),
            20
        );
        pipe.reset();
        assert_eq!(
            steps_to_reach(&mut pipe, [0.0, 1.0], |c| c.phi_c == p.max_phi_c),
            27
        );
        pipe.reset();
        let first = pipe.apply([-1.0, -1.0]).unwrap();
        assert!((first.omega_c + 2.0 * std::f64::consts::PI / 40.0).abs() < 1e-12);
        assert!((first.phi_c + std::f64::consts::PI / 6.0 / 40.0).abs() < 1e-12);
    }

    #[test]
    fn actions_are_clipped_before_scaling() {
        let mut pipe = ActionPipeline::new(params());
        for _ in 0..100 {
            pipe.apply([7.0, -3.0]).unwrap();
        }
        assert_eq!(pipe.previous(), cmd(std::f64::consts::PI, -0.347));
    }

    #[test]
    fn non_finite_action_is_an_error_naming_the_component() {
        let mut pipe = ActionPipeline::new(params());
        pipe.apply([0.5, 0.5]).unwrap();
        let before = pipe.previous();
        let err = pipe.apply([0.0, f32::NAN]).unwrap_err();
        assert!(err.to_string().contains("a1"), "{err}");
        let err = pipe.apply([f32::INFINITY, 0.0]).unwrap_err();
        assert!(err.to_string().contains("a0"), "{err}");
        assert_eq!(
            pipe.previous(),
            before,
            "a rejected action must not change the state"
        );
    }

    #[test]
    fn kinematic_model_moves_as_a_unicycle() {
        let p = params();
        let c = cmd(2.0, 0.3);
        let s = kinematic_step(&RobotState::default(), &c, &p, p.dt);
        let v = p.r * 2.0 * 0.3f64.cos();
        let w = p.r * 2.0 * 0.3f64.sin() / p.l;
        assert!((s.yaw_rate - w).abs() < 1e-12);
        assert!(((s.vx * s.vx + s.vy * s.vy).sqrt() - v).abs() < 1e-12);
        assert!((s.yaw - w * p.dt).abs() < 1e-12);
        // A full circle of the arc brings the centre back to the start.
        let mut st = RobotState::default();
        let period = 2.0 * std::f64::consts::PI / w;
        let n = 1000;
        for _ in 0..n {
            st = kinematic_step(&st, &c, &p, period / n as f64);
        }
        assert!(
            st.x.abs() < 1e-9 && st.y.abs() < 1e-9,
            "({}, {})",
            st.x,
            st.y
        );
        // The radius of that circle is v / w = l / tan(phi_c).
        let quarter = kinematic_step(&RobotState::default(), &c, &p, 0.5 * period);
        assert!((quarter.y - 2.0 * p.l / 0.3f64.tan()).abs() < 1e-9);
        assert!(quarter.x.abs() < 1e-9);
    }

    #[test]
    fn reversing_with_left_steering_backs_up_around_the_left_icr() {
        let p = params();
        let s = kinematic_step(&RobotState::default(), &cmd(-2.0, 0.2), &p, 0.5);
        assert!(s.x < 0.0, "moves backward: {s:?}");
        assert!(
            s.yaw < 0.0 && s.yaw_rate < 0.0,
            "a reversing left-steered robot yaws clockwise"
        );
        assert!(s.y > 0.0, "still circling the ICR on the left, backward");
        let mirrored = kinematic_step(&RobotState::default(), &cmd(-2.0, -0.2), &p, 0.5);
        assert!((mirrored.y + s.y).abs() < 1e-12 && (mirrored.yaw + s.yaw).abs() < 1e-12);
    }

    #[test]
    fn straight_motion_at_top_speed() {
        let p = params();
        let mut plant = KinematicPlant::new(p);
        let c = cmd(p.max_omega_c, 0.0);
        let t = double_ackermann(&p, &c);
        for _ in 0..40 {
            plant.step(&c, &t);
        }
        let s = plant.state();
        assert!((s.x - p.top_speed()).abs() < 1e-12);
        assert_eq!(s.y, 0.0);
        assert!((p.top_speed() - 0.66).abs() < 0.001);
        assert!((p.min_turning_radius() - 0.691).abs() < 0.001);
        plant.reset();
        assert_eq!(plant.state(), RobotState::default());
    }

    #[test]
    fn kinematic_joint_states_follow_targets_with_rates() {
        let p = params();
        let c = cmd(1.0, 0.2);
        let s = kinematic_step(&RobotState::default(), &c, &p, p.dt);
        let t = double_ackermann(&p, &c);
        assert_eq!(s.steer, t.steer);
        assert_eq!(s.wheel_speed, t.speed);
        for k in 0..4 {
            assert!((s.steer_rate[k] - t.steer[k] / p.dt).abs() < 1e-9);
        }
    }
}
