//! The robot's outline among obstacles: the chassis and the four steered wheels.

use crate::config::Config;
use crate::geometry::{Polygon, transform};
use crate::robot::{FL, FR, RL, RR, RobotState};

/// The robot's outline in its own frame: the chassis and the four wheels, each a box, about the robot's centre
/// (midway between the axles: the position both backends report). The front wheels reach past the chassis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// Chassis length and width (m).
    pub chassis: [f64; 2],
    /// The chassis box's centre ahead of the robot's centre (m; the URDF's axles are not centred on it).
    pub chassis_ahead: f64,
    /// A wheel's outline from above: its diameter and its width (m).
    pub wheel: [f64; 2],
    /// Wheel centres ahead of the robot's centre (front axle, rear axle; m).
    pub axles: [f64; 2],
    /// Distance between the left and right wheel centres (m).
    pub track: f64,
}

impl Default for Footprint {
    /// The RR100's: the physics config's chassis, axles and wheels.
    fn default() -> Self {
        Self::of(&Config::default())
    }
}

impl Footprint {
    /// The robot's outline as the config's physics section builds its body.
    pub fn of(config: &Config) -> Self {
        let p = &config.physics;
        let centre = (p.front_axle_x + p.rear_axle_x) / 2.0;
        Self {
            chassis: [p.chassis_size[0], p.chassis_size[1]],
            chassis_ahead: -centre,
            wheel: [2.0 * config.robot.r, p.rapier.wheel_width],
            axles: [p.front_axle_x - centre, p.rear_axle_x - centre],
            track: p.track,
        }
    }

    /// The chassis and the four wheels of a robot in `state` (world frame), wheels turned by their steering.
    pub fn bodies(&self, state: &RobotState) -> [Polygon; 5] {
        let centre = [state.x, state.y];
        let wheel = |i: usize, ahead: f64, left: f64| {
            let at = transform([ahead, left], state.yaw, centre);
            Polygon::rectangle(at, state.yaw + state.steer[i], self.wheel)
        };
        let half = self.track / 2.0;
        [
            Polygon::rectangle(transform([self.chassis_ahead, 0.0], state.yaw, centre), state.yaw, self.chassis),
            wheel(FL, self.axles[0], half),
            wheel(FR, self.axles[0], -half),
            wheel(RL, self.axles[1], half),
            wheel(RR, self.axles[1], -half),
        ]
    }
}
