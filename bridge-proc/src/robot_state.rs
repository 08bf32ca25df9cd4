//! The robot's state as the policy saw it in simulation, rebuilt from what a ROS robot publishes.
//!
//! Odometry gives the centre's pose in the odometry frame and, as ROS defines it, its twist in the body frame;
//! joint states give the front wheels' speeds and the front steering angles and rates. [`RobotState`] wants the
//! velocity in the world (odometry) frame, so the twist is rotated by the yaw. The episode frame of
//! `shared::task` (the robot's pose when the goal was set) is then applied by [`Episode`].

use shared::observation::{ObsField, ObservationLayout};
use shared::observation::Readings;
use shared::robot::{FL, FR, RobotState};
use shared::task::{GoalError, GoalKind, Pose2, wrap_angle};

/// Whether the bridge can fill `field`: the paper's fields from odometry and the front joints, which is what a
/// ROS robot publishes to it, the goal heading from the goal pose it was sent, the previous command from what it
/// sent, and a range scan from the robot's laser (`crate::scan`); a layout with another (the rear joints) is
/// refused by the bridge's config.
pub fn observed(field: ObsField) -> bool {
    matches!(field, ObsField::GoalHeading | ObsField::PreviousCommand | ObsField::RangeScan)
        || ObservationLayout::paper().fields().contains(&field)
}

/// The fields of a nav_msgs/Odometry the bridge uses.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Odometry {
    pub x: f64,
    pub y: f64,
    /// Orientation quaternion (x, y, z, w).
    pub orientation: [f64; 4],
    /// Linear velocity in the body frame (child_frame_id).
    pub body_vx: f64,
    pub body_vy: f64,
    pub yaw_rate: f64,
}

/// The front wheels' joint values, [FL, FR].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrontJoints {
    pub wheel_speed: [f64; 2],
    pub steer: [f64; 2],
    pub steer_rate: [f64; 2],
}

/// A joint state message that lacks what the observation needs; names the joint and the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JointStateError {
    #[error(
        "joint states have no joint named {joint:?} (config key {key}); names present: {present:?}"
    )]
    MissingJoint {
        joint: String,
        key: &'static str,
        present: Vec<String>,
    },
    #[error(
        "joint states carry no {field} for joint {joint:?} ({len} {field} values for {names} names)"
    )]
    MissingField {
        joint: String,
        field: &'static str,
        len: usize,
        names: usize,
    },
}

/// Yaw (rotation about z) of a unit quaternion (x, y, z, w); a non-unit one is normalised by atan2.
pub fn yaw_of_quaternion(q: [f64; 4]) -> f64 {
    let [x, y, z, w] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// The quaternion of a pure yaw rotation (x, y, z, w).
pub fn quaternion_of_yaw(yaw: f64) -> [f64; 4] {
    let (s, c) = (0.5 * yaw).sin_cos();
    [0.0, 0.0, s, c]
}

/// Picks the front wheel speeds (velocities of `wheel_joints`) and steering angles and rates (positions and
/// velocities of `steering_joints`) out of a sensor_msgs/JointState.
pub fn front_joints(
    names: &[String],
    position: &[f64],
    velocity: &[f64],
    wheel_joints: &[String; 2],
    steering_joints: &[String; 2],
) -> Result<FrontJoints, JointStateError> {
    let index = |joint: &String, key: &'static str| {
        names
            .iter()
            .position(|n| n == joint)
            .ok_or_else(|| JointStateError::MissingJoint {
                joint: joint.clone(),
                key,
                present: names.to_vec(),
            })
    };
    let field = |values: &[f64], i: usize, joint: &String, field: &'static str| {
        values
            .get(i)
            .copied()
            .ok_or_else(|| JointStateError::MissingField {
                joint: joint.clone(),
                field,
                len: values.len(),
                names: names.len(),
            })
    };
    let mut joints = FrontJoints::default();
    for side in 0..2 {
        let wheel = &wheel_joints[side];
        let i = index(wheel, "ros.wheel_joints")?;
        joints.wheel_speed[side] = field(velocity, i, wheel, "velocity")?;
        let steering = &steering_joints[side];
        let i = index(steering, "ros.steering_joints")?;
        joints.steer[side] = field(position, i, steering, "position")?;
        joints.steer_rate[side] = field(velocity, i, steering, "velocity")?;
    }
    Ok(joints)
}

/// The robot's state in the odometry frame. Rear joints are not observed and stay zero.
pub fn robot_state(odometry: &Odometry, joints: &FrontJoints) -> RobotState {
    let yaw = yaw_of_quaternion(odometry.orientation);
    let (s, c) = yaw.sin_cos();
    let mut state = RobotState {
        x: odometry.x,
        y: odometry.y,
        yaw,
        vx: c * odometry.body_vx - s * odometry.body_vy,
        vy: s * odometry.body_vx + c * odometry.body_vy,
        yaw_rate: odometry.yaw_rate,
        ..RobotState::default()
    };
    for (side, wheel) in [FL, FR].into_iter().enumerate() {
        state.wheel_speed[wheel] = joints.wheel_speed[side];
        state.steer[wheel] = joints.steer[side];
        state.steer_rate[wheel] = joints.steer_rate[side];
    }
    state
}

/// A goal as an operator gives it: a position, and for a pose goal a heading (m, rad, in the frame it came in).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Goal {
    pub position: [f64; 2],
    pub heading: Option<f64>,
}

impl Goal {
    pub fn is_finite(&self) -> bool {
        self.position.iter().chain(self.heading.as_ref()).all(|v| v.is_finite())
    }

    /// The goal as a policy of the task `kind` needs it: a pose policy refuses a goal without a heading (the
    /// error says what to send), a position policy drops the heading.
    pub fn for_task(self, kind: GoalKind) -> Result<Goal, String> {
        match (kind, self.heading) {
            (GoalKind::Pose, None) => Err(format!(
                "goal ({}, {}) has no heading, and the policy drives to poses (task.goal = \"pose\"): send a \
                 geometry_msgs/PoseStamped (ros.goal_pose_topic) or --goal x,y,heading",
                self.position[0], self.position[1]
            )),
            (GoalKind::Position, Some(_)) => Ok(Goal { heading: None, ..self }),
            _ => Ok(self),
        }
    }
}

/// One goal being driven to: the episode frame (the robot's pose when the goal was set, in the odometry frame)
/// and the goal in that frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Episode {
    pub anchor: Pose2,
    pub goal: [f64; 2],
    /// A pose goal's heading in the episode frame.
    pub goal_heading: Option<f64>,
    /// Control steps taken toward this goal.
    pub steps: u32,
    /// Consecutive steps at the goal (`task.hold_steps`).
    pub held: u32,
}

impl Episode {
    /// A goal given relative to the robot (body frame) at `robot`'s pose.
    pub fn relative(robot: &RobotState, goal: Goal) -> Self {
        Self {
            anchor: Pose2::of(robot),
            goal: goal.position,
            goal_heading: goal.heading.map(wrap_angle),
            steps: 0,
            held: 0,
        }
    }

    /// A goal given in the odometry frame, anchored at `robot`'s pose.
    pub fn world(robot: &RobotState, goal: Goal) -> Self {
        let anchor = Pose2::of(robot);
        Self {
            anchor,
            goal: anchor.point_to_local(goal.position),
            goal_heading: goal.heading.map(|h| wrap_angle(h - anchor.yaw)),
            steps: 0,
            held: 0,
        }
    }

    /// The goal pose in the episode frame (heading 0 for a position goal).
    pub fn goal_pose(&self) -> Pose2 {
        Pose2 {
            x: self.goal[0],
            y: self.goal[1],
            yaw: self.goal_heading.unwrap_or(0.0),
        }
    }

    /// How far the robot is from the goal; the heading counts for a pose goal.
    pub fn error(&self, robot: &RobotState) -> GoalError {
        let kind = if self.goal_heading.is_some() { GoalKind::Pose } else { GoalKind::Position };
        GoalError::between(Pose2::of(&self.local_state(robot)), self.goal_pose(), kind)
    }

    /// The robot's state in the episode frame.
    pub fn local_state(&self, robot: &RobotState) -> RobotState {
        self.anchor.state_to_local(robot)
    }

    /// Distance from the robot centre to the goal.
    pub fn distance(&self, robot: &RobotState) -> f64 {
        let local = self.local_state(robot);
        (self.goal[0] - local.x).hypot(self.goal[1] - local.y)
    }

    /// The observation of `layout` in the episode frame, with the bridge's other `readings` (the centre command
    /// it sent at the previous step); a non-finite value is an error naming it.
    pub fn observation(
        &self,
        layout: &ObservationLayout,
        robot: &RobotState,
        readings: &Readings,
    ) -> Result<Vec<f32>, shared::Error> {
        layout.observe(&self.local_state(robot), self.goal_pose(), readings)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::robot::{CentreCommand, RobotParams, kinematic_step};

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    fn rr100_joints() -> ([String; 2], [String; 2]) {
        (
            ["front_left_wheel".into(), "front_right_wheel".into()],
            [
                "front_left_steering_joint".into(),
                "front_right_steering_joint".into(),
            ],
        )
    }

    #[test]
    fn yaw_survives_the_quaternion_round_trip() {
        for yaw in [0.0, 0.3, -1.2, 3.0, -3.1] {
            assert!((yaw_of_quaternion(quaternion_of_yaw(yaw)) - yaw).abs() < 1e-12);
        }
    }

    #[test]
    fn joints_are_found_by_name_in_any_order() {
        let (wheels, steering) = rr100_joints();
        let n = names(&[
            "rear_left_wheel",
            "front_right_steering_joint",
            "front_left_wheel",
            "front_left_steering_joint",
            "front_right_wheel",
        ]);
        let position = [9.0, 0.2, 5.0, 0.3, 6.0];
        let velocity = [9.0, -0.5, 1.5, 0.7, 2.5];
        let j = front_joints(&n, &position, &velocity, &wheels, &steering).unwrap();
        assert_eq!(j.wheel_speed, [1.5, 2.5]);
        assert_eq!(j.steer, [0.3, 0.2]);
        assert_eq!(j.steer_rate, [0.7, -0.5]);
    }

    #[test]
    fn a_missing_joint_or_field_is_named() {
        let (wheels, steering) = rr100_joints();
        let n = names(&[
            "front_left_wheel",
            "front_right_wheel",
            "front_left_steering_joint",
        ]);
        let err = front_joints(&n, &[0.0; 3], &[0.0; 3], &wheels, &steering).unwrap_err();
        assert!(
            err.to_string().contains("front_right_steering_joint"),
            "{err}"
        );
        assert!(err.to_string().contains("ros.steering_joints"), "{err}");
        let n = names(&[
            "front_left_wheel",
            "front_right_wheel",
            "front_left_steering_joint",
            "front_right_steering_joint",
        ]);
        let err = front_joints(&n, &[0.0; 4], &[0.0; 2], &wheels, &steering).unwrap_err();
        assert!(
            err.to_string()
                .contains("velocity for joint \"front_left_steering_joint\""),
            "{err}"
        );
    }

    /// What the simulator's kinematic plant reports, published as ROS would (twist in the body frame) and read
    /// back, gives the same state.
    #[test]
    fn a_kinematic_state_published_as_ros_messages_is_read_back_exactly() {
        let p = RobotParams::default();
        let mut truth = RobotState {
            x: 1.0,
            y: -2.0,
            yaw: 2.5,
            ..Default::default()
        };
        for _ in 0..30 {
            truth = kinematic_step(
                &truth,
                &CentreCommand {
                    omega_c: 2.0,
                    phi_c: 0.25,
                },
                &p,
                p.dt,
            );
        }
        let (s, c) = truth.yaw.sin_cos();
        let odometry = Odometry {
            x: truth.x,
            y: truth.y,
            orientation: quaternion_of_yaw(truth.yaw),
            body_vx: c * truth.vx + s * truth.vy,
            body_vy: -s * truth.vx + c * truth.vy,
            yaw_rate: truth.yaw_rate,
        };
        let joints = FrontJoints {
            wheel_speed: [truth.wheel_speed[FL], truth.wheel_speed[FR]],
            steer: [truth.steer[FL], truth.steer[FR]],
            steer_rate: [truth.steer_rate[FL], truth.steer_rate[FR]],
        };
        let back = robot_state(&odometry, &joints);
        for (a, b) in [
            (back.x, truth.x),
            (back.y, truth.y),
            (shared::task::wrap_angle(back.yaw - truth.yaw), 0.0),
            (back.vx, truth.vx),
            (back.vy, truth.vy),
            (back.yaw_rate, truth.yaw_rate),
            (back.steer[FR], truth.steer[FR]),
            (back.wheel_speed[FL], truth.wheel_speed[FL]),
        ] {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
    }

    #[test]
    fn the_episode_frame_is_the_pose_where_the_goal_was_set() {
        let at_goal_time = RobotState {
            x: 2.0,
            y: 1.0,
            yaw: std::f64::consts::FRAC_PI_2,
            ..Default::default()
        };
        // One metre ahead of a robot facing +y in the odometry frame.
        let relative = Episode::relative(&at_goal_time, Goal { position: [1.0, 0.0], heading: None });
        let world = Episode::world(&at_goal_time, Goal { position: [2.0, 2.0], heading: None });
        assert!((world.goal[0] - 1.0).abs() < 1e-12 && world.goal[1].abs() < 1e-12);
        assert!((relative.distance(&at_goal_time) - 1.0).abs() < 1e-12);
        // The robot then moved half a metre along +y of the world, at 0.4 m/s.
        let later = RobotState {
            y: 1.5,
            vy: 0.4,
            ..at_goal_time
        };
        let obs = relative
            .observation(&ObservationLayout::paper(), &later, &Readings::default())
            .unwrap();
        assert!(
            (obs[0] - 0.5).abs() < 1e-6 && obs[1].abs() < 1e-6,
            "{obs:?}"
        );
        assert_eq!([obs[2], obs[3]], [1.0, 0.0]);
        assert!(
            (obs[10] - 0.4).abs() < 1e-6 && obs[11].abs() < 1e-6,
            "vx, vy in the episode frame"
        );
        assert!(obs[12].abs() < 1e-6, "yaw relative to the anchor");
        assert!((relative.distance(&later) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_pose_goal_keeps_its_heading_in_the_episode_frame() {
        let robot = RobotState { x: 2.0, y: 1.0, yaw: 1.0, ..Default::default() };
        // A heading of 2.5 rad in the odometry frame is 1.5 rad from a robot facing 1 rad; in the body frame
        // it is as given.
        let world = Episode::world(&robot, Goal { position: [2.0, 2.0], heading: Some(2.5) });
        assert!((world.goal_heading.unwrap() - 1.5).abs() < 1e-12);
        let relative = Episode::relative(&robot, Goal { position: [1.0, 0.0], heading: Some(-3.5) });
        assert!((relative.goal_heading.unwrap() - (2.0 * std::f64::consts::PI - 3.5)).abs() < 1e-12);
        let turned = RobotState { yaw: 1.0 + 1.4, ..robot };
        assert!((world.error(&turned).heading - 0.1).abs() < 1e-12);
        let obs = world.observation(&ObservationLayout::pose(), &robot, &Readings::default()).unwrap();
        assert!((obs[14] - 1.5).abs() < 1e-6, "the goal heading in the observation: {obs:?}");
        assert_eq!(Episode::relative(&robot, Goal { position: [1.0, 0.0], heading: None }).error(&turned).heading, 0.0);
    }

    #[test]
    fn a_goal_fits_the_task_or_says_what_to_send() {
        let point = Goal { position: [1.0, 0.5], heading: None };
        let pose = Goal { heading: Some(0.3), ..point };
        assert_eq!(pose.for_task(GoalKind::Pose), Ok(pose));
        assert_eq!(pose.for_task(GoalKind::Position), Ok(point), "a position policy drops the heading");
        assert_eq!(point.for_task(GoalKind::Position), Ok(point));
        let e = point.for_task(GoalKind::Pose).unwrap_err();
        assert!(e.contains("PoseStamped") && e.contains("x,y,heading"), "{e}");
        assert!(!Goal { heading: Some(f64::NAN), ..point }.is_finite());
    }

    #[test]
    fn a_non_finite_state_gives_an_error_naming_the_value() {
        let e = Episode::relative(&RobotState::default(), Goal { position: [1.0, 0.0], heading: None });
        let bad = RobotState {
            yaw_rate: f64::NAN,
            ..Default::default()
        };
        let err = e
            .observation(&ObservationLayout::paper(), &bad, &Readings::default())
            .unwrap_err();
        assert!(err.to_string().contains("yaw rate"), "{err}");
    }
}
