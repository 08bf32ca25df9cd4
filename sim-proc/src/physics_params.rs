//! The physical description of the RR100 and its arena that the rapier3d backend builds its world from.
//!
//! Two sources, one resolved view:
//! - the robot and physics sections of `shared`'s [`Config`] (the authors' model: masses, inertia, axles, servo forces,
//!   friction, time step) and the task's workspace (the walls stand at its border);
//! - [`RapierTuning`], the knobs only this backend has (solver iterations, wheel contact shape, servo gains,
//!   wall geometry...), read from the config's `[physics.rapier]` table.
//!
//! [`RapierParams`] is the flat result the plant reads. Its default is the default config resolved.

use shared::config::Config;
use shared::scene::Obstacle;

/// The tuning lives in `shared`'s config (`[physics.rapier]`), so every process parses the same file.
pub use shared::config::{RapierTuning, WheelShape};

/// Everything the rapier world is built from, resolved from the config and the tuning.
#[derive(Clone, Debug, PartialEq)]
pub struct RapierParams {
    /// Physics time step (s).
    pub physics_dt: f64,
    /// Physics steps per action.
    pub steps_per_action: usize,
    /// Gravity (m/s^2, pointing down the world z axis).
    pub gravity: f64,
    /// Front and rear axle positions from the chassis origin (m, forward positive), as in the URDF.
    pub front_axle_x: f64,
    pub rear_axle_x: f64,
    /// Physical track between left and right wheel centres (m), as in the URDF.
    pub physical_track: f64,
    /// Chassis mass (kg): `physics.chassis_mass` times `physics.rapier.chassis_mass_scale`, already applied.
    pub chassis_mass: f64,
    /// Chassis principal inertia about its centre of mass, [xx, yy, zz] (kg m^2), scaled with the mass (the
    /// same mass distribution).
    pub chassis_inertia: [f64; 3],
    /// Chassis collision box [length, width, height] (m).
    pub chassis_size: [f64; 3],
    /// Masses of one knuckle body and one wheel body (kg), after the split of [`RapierTuning::wheel_mass_share`].
    pub knuckle_mass: f64,
    pub wheel_mass: f64,
    /// Torque limits of the steering and wheel servos (N m).
    pub steer_max_torque: f64,
    pub wheel_max_torque: f64,
    /// Passive damping of the steering joint (N m s/rad).
    pub steer_joint_damping: f64,
    pub ground_friction: f64,
    pub wheel_friction: f64,
    /// Distance of each wall from the start position (m): the workspace border.
    pub wall_distance: f64,
    /// The static obstacles of `[scene]`, in the frame the plant reports (its origin is the resting robot's
    /// centre, `centre_x` ahead of the chassis origin).
    pub obstacles: Vec<Obstacle>,
    pub tuning: RapierTuning,
}

impl Default for RapierParams {
    fn default() -> Self {
        Self::from_config(&Config::default(), &RapierTuning::default())
    }
}

/// A parameter that cannot build a sound world.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("physics parameter `{key}` = {value}: {reason}")]
pub struct BadParam {
    pub key: &'static str,
    pub value: String,
    pub reason: &'static str,
}

impl RapierParams {
    /// Resolves the world's parameters from a run's config and the rapier tuning.
    pub fn from_config(config: &Config, tuning: &RapierTuning) -> Self {
        let p = &config.physics;
        let corner_mass = p.knuckle_mass + p.wheel_mass;
        let mass_scale = tuning.chassis_mass_scale;
        Self {
            physics_dt: p.timestep,
            steps_per_action: p.steps_per_action as usize,
            gravity: p.gravity,
            front_axle_x: p.front_axle_x,
            rear_axle_x: p.rear_axle_x,
            physical_track: p.track,
            chassis_mass: p.chassis_mass * mass_scale,
            chassis_inertia: p.chassis_inertia.map(|i| i * mass_scale),
            chassis_size: p.chassis_size,
            knuckle_mass: corner_mass * (1.0 - tuning.wheel_mass_share),
            wheel_mass: corner_mass * tuning.wheel_mass_share,
            steer_max_torque: p.steer_servo_force,
            wheel_max_torque: p.wheel_servo_force,
            steer_joint_damping: p.steer_damping,
            ground_friction: p.ground_friction,
            wheel_friction: p.wheel_friction,
            wall_distance: config.task.workspace_half_size,
            obstacles: config.scene.obstacles.clone(),
            tuning: tuning.clone(),
        }
    }

    /// Radius of the simulated wheels (m): the controller's nominal `robot_r` times
    /// `physics.rapier.wheel_radius_scale`. Only the physics uses it; the action pipeline keeps `robot.r`.
    pub fn physical_wheel_radius(&self, robot_r: f64) -> f64 {
        robot_r * self.tuning.wheel_radius_scale
    }

    /// Point midway between the axles on the chassis' long axis: the centre whose pose the plant reports.
    /// With the URDF's asymmetric axles (+0.30, -0.25) it sits 2.5 cm ahead of the chassis origin.
    pub fn centre_x(&self) -> f64 {
        0.5 * (self.front_axle_x + self.rear_axle_x)
    }

    /// Duration of one action (s).
    pub fn action_period(&self) -> f64 {
        self.physics_dt * self.steps_per_action as f64
    }

    /// Checks what the config's own validation does not: the rapier tuning, and the resolved values a
    /// hand-built `RapierParams` may carry. Keys are config paths.
    pub fn validate(&self) -> Result<(), BadParam> {
        let t = &self.tuning;
        // First: a share outside (0, 1) shows up as a negative knuckle or wheel mass, which would name the
        // wrong key.
        if !(t.wheel_mass_share > 0.0 && t.wheel_mass_share < 1.0) {
            return Err(BadParam {
                key: "physics.rapier.wheel_mass_share",
                value: t.wheel_mass_share.to_string(),
                reason: "must be in (0, 1)",
            });
        }
        let positive: [(&'static str, f64); 18] = [
            ("physics.timestep", self.physics_dt),
            ("physics.gravity", self.gravity),
            ("physics.track", self.physical_track),
            ("physics.chassis_mass", self.chassis_mass),
            ("physics.chassis_size[0]", self.chassis_size[0]),
            ("physics.chassis_size[1]", self.chassis_size[1]),
            ("physics.chassis_size[2]", self.chassis_size[2]),
            ("physics.knuckle_mass", self.knuckle_mass),
            ("physics.wheel_mass", self.wheel_mass),
            ("physics.steer_servo_force", self.steer_max_torque),
            ("physics.wheel_servo_force", self.wheel_max_torque),
            ("physics.ground_friction", self.ground_friction),
            ("physics.wheel_friction", self.wheel_friction),
            ("task.workspace_half_size", self.wall_distance),
            ("physics.rapier.wheel_width", t.wheel_width),
            ("physics.rapier.steer_position_gain", t.steer_position_gain),
            ("physics.rapier.servo_velocity_gain", t.servo_velocity_gain),
            ("physics.rapier.wall_thickness", t.wall_thickness),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(BadParam {
                    key,
                    value: value.to_string(),
                    reason: "must be finite and > 0",
                });
            }
        }
        let non_negative: [(&'static str, f64); 10] = [
            ("physics.chassis_inertia[0]", self.chassis_inertia[0]),
            ("physics.chassis_inertia[1]", self.chassis_inertia[1]),
            ("physics.chassis_inertia[2]", self.chassis_inertia[2]),
            ("physics.steer_damping", self.steer_joint_damping),
            ("physics.rapier.wall_friction", t.wall_friction),
            ("physics.rapier.wall_height", t.wall_height),
            (
                "physics.rapier.chassis_ground_clearance",
                t.chassis_ground_clearance,
            ),
            ("physics.rapier.knuckle_inertia[0]", t.knuckle_inertia[0]),
            ("physics.rapier.knuckle_inertia[1]", t.knuckle_inertia[1]),
            ("physics.rapier.knuckle_inertia[2]", t.knuckle_inertia[2]),
        ];
        for (key, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(BadParam {
                    key,
                    value: value.to_string(),
                    reason: "must be finite and >= 0",
                });
            }
        }
        for (key, value) in [
            ("physics.front_axle_x", self.front_axle_x),
            ("physics.rear_axle_x", self.rear_axle_x),
            ("physics.rapier.chassis_com_height", t.chassis_com_height),
        ] {
            if !value.is_finite() {
                return Err(BadParam {
                    key,
                    value: value.to_string(),
                    reason: "must be finite",
                });
            }
        }
        // Factors on the nominal robot for robustness runs; the config's validation bounds them the same way.
        for (key, value, lo, hi, reason) in [
            (
                "physics.rapier.wheel_radius_scale",
                t.wheel_radius_scale,
                0.5,
                2.0,
                "must be in [0.5, 2] (a factor on the nominal wheel radius; 1 is neutral)",
            ),
            (
                "physics.rapier.chassis_mass_scale",
                t.chassis_mass_scale,
                0.25,
                4.0,
                "must be in [0.25, 4] (a factor on the nominal chassis mass; 1 is neutral)",
            ),
        ] {
            if !(value >= lo && value <= hi) {
                return Err(BadParam {
                    key,
                    value: value.to_string(),
                    reason,
                });
            }
        }
        if self.front_axle_x <= self.rear_axle_x {
            return Err(BadParam {
                key: "physics.front_axle_x",
                value: self.front_axle_x.to_string(),
                reason: "must be ahead of physics.rear_axle_x",
            });
        }
        if t.chassis_ground_clearance >= self.chassis_size[2] {
            return Err(BadParam {
                key: "physics.rapier.chassis_ground_clearance",
                value: t.chassis_ground_clearance.to_string(),
                reason: "must be below the chassis height physics.chassis_size[2]",
            });
        }
        if self.steps_per_action == 0 {
            return Err(BadParam {
                key: "physics.steps_per_action",
                value: "0".into(),
                reason: "must be >= 1",
            });
        }
        if t.solver_iterations == 0 {
            return Err(BadParam {
                key: "physics.rapier.solver_iterations",
                value: "0".into(),
                reason: "must be >= 1",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_give_the_40_hz_period() {
        let params = RapierParams::default();
        params.validate().unwrap();
        assert!((params.action_period() - 0.025).abs() < 1e-12);
        assert!((params.centre_x() - 0.025).abs() < 1e-12);
        assert!(
            (params.knuckle_mass + params.wheel_mass - 5.1).abs() < 1e-12,
            "the authors' corner mass kept"
        );
        assert_eq!(params.wall_distance, 4.0);
    }

    #[test]
    fn a_bad_value_is_named() {
        let mut params = RapierParams::default();
        params.tuning.wheel_mass_share = 1.0;
        let err = params.validate().unwrap_err();
        assert_eq!(err.key, "physics.rapier.wheel_mass_share");
        assert!(err.to_string().contains("wheel_mass_share"));
        let params = RapierParams {
            wheel_friction: f64::NAN,
            ..RapierParams::default()
        };
        assert_eq!(params.validate().unwrap_err().key, "physics.wheel_friction");
    }
}
