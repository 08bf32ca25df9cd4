//! The physical description of the RR100 and of its arena that the rapier3d backend builds its world from.
//!
//! The robot's wheel radius, steering travel and steering rate are not here: they are `shared`'s
//! [`shared::robot::RobotParams`], one source for the action pipeline, the kinematic model and this world.
//!
//! Everything here is a default taken from SPEC §1 (the authors' URDF and PyBullet env) or, where SPEC is
//! silent, a documented choice of this backend (servo gains, collision box height, settling time). The
//! values are plain data so a run's configuration can override any of them; [`RapierParams::validate`]
//! refuses values that would build a broken world, naming the offending key.

use serde::{Deserialize, Serialize};

/// Parameters of the rapier3d world: robot geometry and masses, servos, ground and walls, time stepping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RapierParams {
    /// Physics time step (s); the authors' PyBullet env steps at 1/240 s.
    pub physics_dt: f64,
    /// Physics steps per action (6 at 1/240 s gives the 40 Hz control period).
    pub steps_per_action: usize,
    /// Solver iterations (rapier's substeps) per physics step.
    pub solver_iterations: usize,
    /// Gravity (m/s^2, pointing down the world z axis).
    pub gravity: f64,

    /// Shape through which each wheel touches the world (see the `rapier_plant` module doc for why a sphere).
    pub wheel_shape: WheelShape,
    /// Wheel width (m) when the wheel is a cylinder.
    pub wheel_width: f64,
    /// Mass of one wheel body (kg). SPEC's corner is a 5 kg knuckle and a 0.1 kg wheel; the default splits
    /// those 5.1 kg evenly between the two bodies (see the `rapier_plant` module doc).
    pub wheel_mass: f64,
    /// Front axle position from the chassis origin (m, forward positive), as in the URDF.
    pub front_axle_x: f64,
    /// Rear axle position from the chassis origin (m, forward positive), as in the URDF.
    pub rear_axle_x: f64,
    /// Physical track between left and right wheel centres (m), as in the URDF.
    pub physical_track: f64,

    /// Chassis mass (kg).
    pub chassis_mass: f64,
    /// Chassis principal inertia about its centre of mass, [xx, yy, zz] (kg m^2).
    pub chassis_inertia: [f64; 3],
    /// Chassis centre of mass height above the chassis origin (wheel-centre height) (m). SPEC is silent:
    /// the URDF's inertial origin is taken at the link origin.
    pub chassis_com_height: f64,
    /// Chassis collision box [length, width, height] (m).
    pub chassis_size: [f64; 3],
    /// Height of the underside of the chassis box above the ground (m). SPEC is silent; it matters only for
    /// wall contact and tipping, since the box never touches the ground while the wheels carry the robot.
    pub chassis_ground_clearance: f64,

    /// Mass of one steering knuckle (kg); see `wheel_mass`.
    pub knuckle_mass: f64,
    /// Principal inertia of one steering knuckle, [xx, yy, zz] (kg m^2). SPEC is silent: a 5 kg part the size
    /// of a hub.
    pub knuckle_inertia: [f64; 3],

    /// Steering servo's torque limit (N m).
    pub steer_max_torque: f64,
    /// Passive damping of the steering joint (N m s/rad), added to the servo's own damping.
    pub steer_joint_damping: f64,
    /// Proportional gain of the steering servo (1/s): rate command = gain * angle error, clipped to the max rate.
    pub steer_position_gain: f64,
    /// Wheel velocity servo's torque limit (N m).
    pub wheel_max_torque: f64,
    /// Stiffness of the velocity servos' tracking (rapier acceleration-based motor damping, 1/s).
    pub servo_velocity_gain: f64,

    /// Lateral friction of the ground.
    pub ground_friction: f64,
    /// Lateral friction of the wheels; PyBullet multiplies it with the ground's.
    pub wheel_friction: f64,
    /// Lateral friction of the walls and chassis (PyBullet's default body friction).
    pub wall_friction: f64,
    /// Distance of each wall from the start position (m): walls at +-4 m.
    pub wall_distance: f64,
    /// Wall thickness (m) and height (m).
    pub wall_thickness: f64,
    pub wall_height: f64,

    /// Physics steps with zero command run once after building the world so that reset starts from a robot
    /// resting on its wheels rather than one dropped onto them.
    pub settle_steps: usize,
}

impl Default for RapierParams {
    fn default() -> Self {
        Self {
            physics_dt: 1.0 / 240.0,
            steps_per_action: 6,
            solver_iterations: 4,
            gravity: 9.81,
            wheel_shape: WheelShape::Sphere,
            wheel_width: 0.1,
            wheel_mass: 2.55,
            front_axle_x: 0.30,
            rear_axle_x: -0.25,
            physical_track: 0.558,
            chassis_mass: 120.0,
            chassis_inertia: [2.56, 9.17, 8.18],
            chassis_com_height: 0.0,
            chassis_size: [0.90, 0.65, 0.80],
            chassis_ground_clearance: 0.25,
            knuckle_mass: 2.55,
            knuckle_inertia: [0.02, 0.02, 0.02],
            steer_max_torque: 10.0,
            steer_joint_damping: 0.7,
            steer_position_gain: 40.0,
            wheel_max_torque: 20.0,
            servo_velocity_gain: 2000.0,
            ground_friction: 3.0,
            wheel_friction: 0.5,
            wall_friction: 0.5,
            wall_distance: 4.0,
            wall_thickness: 0.05,
            wall_height: 1.0,
            settle_steps: 480,
        }
    }
}

/// Collision shape of a wheel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WheelShape {
    /// A sphere of the wheel radius: the same contact point and rolling radius on flat ground, stable contact.
    Sphere,
    /// The URDF's cylinder of the wheel radius and `wheel_width`.
    Cylinder,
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
    /// Point midway between the axles on the chassis' long axis: the centre whose pose the plant reports.
    /// With the URDF's asymmetric axles (+0.30, -0.25) it sits 2.5 cm ahead of the chassis origin.
    pub fn centre_x(&self) -> f64 {
        0.5 * (self.front_axle_x + self.rear_axle_x)
    }

    /// Duration of one action (s).
    pub fn action_period(&self) -> f64 {
        self.physics_dt * self.steps_per_action as f64
    }

    /// Checks every value that must be finite and positive, or in a given range.
    pub fn validate(&self) -> Result<(), BadParam> {
        let positive: [(&'static str, f64); 19] = [
            ("physics_dt", self.physics_dt),
            ("gravity", self.gravity),
            ("wheel_width", self.wheel_width),
            ("wheel_mass", self.wheel_mass),
            ("physical_track", self.physical_track),
            ("chassis_mass", self.chassis_mass),
            ("chassis_size[0]", self.chassis_size[0]),
            ("chassis_size[1]", self.chassis_size[1]),
            ("chassis_size[2]", self.chassis_size[2]),
            ("knuckle_mass", self.knuckle_mass),
            ("steer_max_torque", self.steer_max_torque),
            ("steer_position_gain", self.steer_position_gain),
            ("wheel_max_torque", self.wheel_max_torque),
            ("servo_velocity_gain", self.servo_velocity_gain),
            ("ground_friction", self.ground_friction),
            ("wheel_friction", self.wheel_friction),
            ("wall_distance", self.wall_distance),
            ("wall_thickness", self.wall_thickness),
            ("wall_height", self.wall_height),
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
        let non_negative: [(&'static str, f64); 6] = [
            ("chassis_inertia[0]", self.chassis_inertia[0]),
            ("chassis_inertia[1]", self.chassis_inertia[1]),
            ("chassis_inertia[2]", self.chassis_inertia[2]),
            ("steer_joint_damping", self.steer_joint_damping),
            ("wall_friction", self.wall_friction),
            ("chassis_ground_clearance", self.chassis_ground_clearance),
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
        for (i, value) in self.knuckle_inertia.iter().enumerate() {
            if !(value.is_finite() && *value > 0.0) {
                let key = [
                    "knuckle_inertia[0]",
                    "knuckle_inertia[1]",
                    "knuckle_inertia[2]",
                ][i];
                return Err(BadParam {
                    key,
                    value: value.to_string(),
                    reason: "must be finite and > 0",
                });
            }
        }
        for (key, value) in [
            ("front_axle_x", self.front_axle_x),
            ("rear_axle_x", self.rear_axle_x),
            ("chassis_com_height", self.chassis_com_height),
        ] {
            if !value.is_finite() {
                return Err(BadParam {
                    key,
                    value: value.to_string(),
                    reason: "must be finite",
                });
            }
        }
        if self.front_axle_x <= self.rear_axle_x {
            return Err(BadParam {
                key: "front_axle_x",
                value: self.front_axle_x.to_string(),
                reason: "must be ahead of rear_axle_x",
            });
        }
        if self.steps_per_action == 0 {
            return Err(BadParam {
                key: "steps_per_action",
                value: "0".into(),
                reason: "must be >= 1",
            });
        }
        if self.solver_iterations == 0 {
            return Err(BadParam {
                key: "solver_iterations",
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
    }

    #[test]
    fn a_bad_value_is_named() {
        let params = RapierParams {
            wheel_mass: f64::NAN,
            ..RapierParams::default()
        };
        let err = params.validate().unwrap_err();
        assert_eq!(err.key, "wheel_mass");
        assert!(err.to_string().contains("wheel_mass"));
        let params = RapierParams {
            steps_per_action: 0,
            ..RapierParams::default()
        };
        assert_eq!(params.validate().unwrap_err().key, "steps_per_action");
    }
}
