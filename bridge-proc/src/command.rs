//! What the bridge sends to the robot's controller for one applied centre command, and the stop command.
//!
//! The centre command comes out of `shared::robot::ActionPipeline` (clip, scale, rate limit), exactly as in the
//! simulator. The RR100's own four-wheel-steering controller takes the centre's twist on `/cmd_vel` and does the
//! double-Ackermann mapping itself; the twist is that of the simulator's kinematics, v = r*omega_c*cos(phi_c)
//! and yaw rate r*omega_c*sin(phi_c)/l, which is what the authors' `rr100_rl` sends. For per-joint controllers the
//! bridge maps with `shared::robot::double_ackermann` and sends the eight servo targets.

use shared::robot::{CentreCommand, RobotParams, WheelTargets, double_ackermann};

use crate::config::CommandKind;

/// One command for the robot.
#[derive(Clone, Debug, PartialEq)]
pub enum RobotCommand {
    /// Centre twist: forward speed v (m/s) and yaw rate (rad/s).
    Twist { v: f64, yaw_rate: f64 },
    /// Servo targets, wheel order [FL, FR, RL, RR].
    Joints(WheelTargets),
}

impl RobotCommand {
    /// The command that realises `cmd`.
    pub fn of(kind: CommandKind, cmd: &CentreCommand, params: &RobotParams) -> Self {
        match kind {
            CommandKind::Twist => {
                let (s, c) = cmd.phi_c.sin_cos();
                RobotCommand::Twist {
                    v: params.r * cmd.omega_c * c,
                    yaw_rate: params.r * cmd.omega_c * s / params.l,
                }
            }
            CommandKind::JointTargets => RobotCommand::Joints(double_ackermann(params, cmd)),
        }
    }

    /// Zero speed at once. Per joint, the wheels stop and the steering holds `steer` (turning wheels on a standing
    /// robot scrubs the tyres for nothing).
    pub fn stop(kind: CommandKind, steer: [f64; 4]) -> Self {
        match kind {
            CommandKind::Twist => RobotCommand::Twist {
                v: 0.0,
                yaw_rate: 0.0,
            },
            CommandKind::JointTargets => RobotCommand::Joints(WheelTargets {
                speed: [0.0; 4],
                steer,
            }),
        }
    }

    pub fn is_stop(&self) -> bool {
        match self {
            RobotCommand::Twist { v, yaw_rate } => *v == 0.0 && *yaw_rate == 0.0,
            RobotCommand::Joints(t) => t.speed.iter().all(|s| *s == 0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::robot::{RobotState, kinematic_step};

    #[test]
    fn the_twist_is_the_kinematic_models_motion() {
        let p = RobotParams::default();
        for (omega_c, phi_c) in [(2.0, 0.3), (-1.5, -0.2), (3.0, 0.0)] {
            let cmd = CentreCommand { omega_c, phi_c };
            let RobotCommand::Twist { v, yaw_rate } =
                RobotCommand::of(CommandKind::Twist, &cmd, &p)
            else {
                panic!("twist expected")
            };
            let s = kinematic_step(&RobotState::default(), &cmd, &p, p.dt);
            // The plant's velocity is in the world frame, rotated by the yaw after the step.
            let speed = s.vx * s.yaw.cos() + s.vy * s.yaw.sin();
            assert!((speed - v).abs() < 1e-12 && (s.yaw_rate - yaw_rate).abs() < 1e-12);
        }
    }

    #[test]
    fn joint_targets_are_the_double_ackermann_mapping() {
        let p = RobotParams::default();
        let cmd = CentreCommand {
            omega_c: 1.0,
            phi_c: p.max_phi_c,
        };
        let RobotCommand::Joints(t) = RobotCommand::of(CommandKind::JointTargets, &cmd, &p) else {
            panic!("joints expected")
        };
        assert!((t.steer[0] - 0.5685).abs() < 5e-5 && (t.steer[1] - 0.2470).abs() < 5e-5);
        assert_eq!(t.steer[2], -t.steer[0]);
    }

    #[test]
    fn stops_are_zero_speed_and_hold_the_steering() {
        assert!(RobotCommand::stop(CommandKind::Twist, [0.1; 4]).is_stop());
        let s = RobotCommand::stop(CommandKind::JointTargets, [0.1, 0.2, -0.1, -0.2]);
        assert!(s.is_stop());
        assert!(matches!(s, RobotCommand::Joints(t) if t.steer == [0.1, 0.2, -0.1, -0.2]));
        let p = RobotParams::default();
        let moving = CentreCommand {
            omega_c: 0.5,
            phi_c: 0.0,
        };
        assert!(!RobotCommand::of(CommandKind::Twist, &moving, &p).is_stop());
    }
}
