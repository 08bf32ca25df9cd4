//! The bridge's configuration: one TOML file of its own, whose defaults are the RR100's ROS interface (as the
//! authors' `rr100_rl` controller uses it) and the paper's robot and task constants (`shared::robot`, `shared::task`).
//!
//! Sections: `[ros]` (ROS version, master or DDS domain, topics, frames, joint names), `[safety]` (watchdog
//! limits), `[robot]` and `[task]` (the same tables as a run's config, checked by `shared::config`), `[protocol]`
//! (iceoryx2 service sizes; they must match the actor's). An unknown key, a wrong type or a value out of range is
//! an error naming the key. `ros.version` picks the defaults of the other `[ros]` keys: ROS 2's rviz sends goal
//! poses on `/goal_pose` where ROS 1's sent them on `/move_base_simple/goal`.

use std::path::Path;
use std::time::Duration;

use protocol::ProtocolConfig;
use serde::{Deserialize, Serialize};
use shared::robot::RobotParams;
use shared::task::TaskConfig;

/// A configuration error; always names the key.
#[derive(Debug, thiserror::Error)]
#[error("bridge config key `{key}`: {message}")]
pub struct ConfigError {
    pub key: String,
    pub message: String,
}

impl ConfigError {
    fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            message: message.into(),
        }
    }
}

/// How the bridge commands the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandKind {
    /// geometry_msgs/Twist of the centre (linear.x = v, angular.z = yaw rate) for the robot's own
    /// four-wheel-steering controller, which does the double-Ackermann mapping (the RR100's `/cmd_vel`).
    Twist,
    /// sensor_msgs/JointState with the eight servo targets of the bridge's double-Ackermann mapping: steering
    /// angles as positions, wheel speeds as velocities (for per-joint controllers).
    JointTargets,
}

/// The robot's ROS interface. Defaults: the RR100 as the authors drive it (`rr100_rl/config/controller_real.yaml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosConfig {
    /// 1: ROS 1 (a master, TCPROS; roslibrust). 2: ROS 2 (DDS; ros2-client with RustDDS).
    pub version: u8,
    /// ROS 1: the ROS master; empty: `ROS_MASTER_URI` of the environment, else `http://127.0.0.1:11311`.
    pub master_uri: String,
    /// ROS 2: the DDS domain; absent: `ROS_DOMAIN_ID` of the environment, else 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub domain_id: Option<u16>,
    /// ROS 2: take time from a simulator's `/clock` (rosgraph_msgs/Clock) for the stamps the bridge sends, and
    /// wait for it before driving; the odometry stamps pace the control steps either way.
    pub use_sim_time: bool,
    /// The bridge's node name.
    pub node_name: String,
    /// nav_msgs/Odometry of the robot centre (pose in `odom_frame`, twist in the body frame, as ROS defines it).
    pub odom_topic: String,
    /// sensor_msgs/JointState with the wheel speeds and steering angles and rates.
    pub joint_states_topic: String,
    /// sensor_msgs/LaserScan of the robot's planar laser; subscribed only when `task.observation` has a
    /// `range_scan`.
    pub scan_topic: String,
    /// The laser's mounting pose in `base_frame`: [x, y, yaw] (m, m, rad).
    pub scan_offset: [f64; 3],
    /// Where commands go (message type set by `command`).
    pub cmd_topic: String,
    pub command: CommandKind,
    /// geometry_msgs/PoseStamped goals (rviz's "2D Nav Goal"); empty: not subscribed.
    pub goal_pose_topic: String,
    /// geometry_msgs/PointStamped goals (rviz's "Publish Point"); empty: not subscribed.
    pub goal_point_topic: String,
    /// The odometry's world frame: goals stamped in it are fixed points of the world.
    pub odom_frame: String,
    /// The robot's body frame: goals stamped in it (or with an empty frame) are relative to the robot.
    pub base_frame: String,
    /// Joint names of the front-left and front-right wheels (their velocities are the wheel speeds).
    pub wheel_joints: [String; 2],
    /// Joint names of the front-left and front-right steering joints.
    pub steering_joints: [String; 2],
    /// With `command = "joint_targets"`: the eight joints commanded, steering FL, FR, RL, RR then wheels
    /// FL, FR, RL, RR.
    pub command_joints: [String; 8],
}

impl Default for RosConfig {
    fn default() -> Self {
        let s = |v: &str| v.to_string();
        Self {
            version: 1,
            master_uri: String::new(),
            domain_id: None,
            use_sim_time: false,
            node_name: s("maneuvernet_bridge"),
            odom_topic: s("/odometry/filtered"),
            joint_states_topic: s("/joint_states"),
            scan_topic: s("/scan"),
            scan_offset: [0.0; 3],
            cmd_topic: s("/cmd_vel"),
            command: CommandKind::Twist,
            goal_pose_topic: s("/move_base_simple/goal"),
            goal_point_topic: s("/clicked_point"),
            odom_frame: s("odom"),
            base_frame: s("base_link"),
            wheel_joints: [s("front_left_wheel"), s("front_right_wheel")],
            steering_joints: [
                s("front_left_steering_joint"),
                s("front_right_steering_joint"),
            ],
            command_joints: [
                s("front_left_steering_joint"),
                s("front_right_steering_joint"),
                s("rear_left_steering_joint"),
                s("rear_right_steering_joint"),
                s("front_left_wheel"),
                s("front_right_wheel"),
                s("rear_left_wheel"),
                s("rear_right_wheel"),
            ],
        }
    }
}

impl RosConfig {
    /// The master URI to use: the configured one, else `ROS_MASTER_URI`, else the local default.
    pub fn resolved_master_uri(&self) -> String {
        if !self.master_uri.is_empty() {
            return self.master_uri.clone();
        }
        std::env::var("ROS_MASTER_URI")
            .ok()
            .filter(|v| !v.is_empty())
            .unwrap_or_else(|| DEFAULT_MASTER_URI.to_string())
    }
}

impl RosConfig {
    /// The defaults of ROS `version`: the RR100's topics, with the goal topic of that version's rviz.
    pub fn defaults_of(version: u8) -> Self {
        let mut c = Self {
            version,
            ..Self::default()
        };
        if version == 2 {
            c.goal_pose_topic = "/goal_pose".to_string();
        }
        c
    }

    /// The DDS domain to join (ROS 2): the configured one, else `ROS_DOMAIN_ID`, else 0.
    pub fn resolved_domain_id(&self) -> Result<u16, ConfigError> {
        if let Some(id) = self.domain_id {
            return Ok(id);
        }
        match std::env::var("ROS_DOMAIN_ID") {
            Ok(v) if !v.trim().is_empty() => match v.trim().parse::<u16>() {
                Ok(id) if id <= MAX_DOMAIN_ID => Ok(id),
                _ => Err(ConfigError::new(
                    "ros.domain_id",
                    format!("unset, and ROS_DOMAIN_ID = {v:?} is not a domain id (0 to {MAX_DOMAIN_ID})"),
                )),
            },
            _ => Ok(0),
        }
    }

    /// Where the bridge's ROS graph is, for the log.
    pub fn describe_graph(&self) -> String {
        match self.version {
            1 => format!("the ROS master at {}", self.resolved_master_uri()),
            _ => match self.resolved_domain_id() {
                Ok(id) => format!("ROS 2 (DDS domain {id})"),
                Err(e) => format!("ROS 2 ({e})"),
            },
        }
    }
}

/// The largest DDS domain id: RTPS maps a domain to UDP ports 7400 + 250 * id, which stay below 65536 to 232.
pub const MAX_DOMAIN_ID: u16 = 232;

/// Where a ROS 1 master listens when nothing says otherwise.
pub const DEFAULT_MASTER_URI: &str = "http://127.0.0.1:11311";

/// The watchdog's limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// No action for this many control periods (robot.dt) while driving: stop.
    pub action_timeout_periods: f64,
    /// Odometry or joint states older than this (by the bridge's monotonic clock): stop.
    pub state_timeout_ms: u64,
    /// Run the bridge's threads (control loop, ROS client, DDS) under SCHED_FIFO at this priority, 1-49, so that
    /// other work on the robot's computer cannot delay a command or a stop; 0: the default scheduler.
    pub realtime_priority: u8,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            action_timeout_periods: 2.0,
            state_timeout_ms: 100,
            realtime_priority: 0,
        }
    }
}

/// The whole configuration of the bridge.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeConfig {
    pub ros: RosConfig,
    pub safety: SafetyConfig,
    pub robot: RobotParams,
    pub task: TaskConfig,
    pub protocol: ProtocolConfig,
    /// The collision monitor on the robot ([`shared::shield`]; the RR100's footprint), as the run used it.
    pub shield: shared::shield::ShieldConfig,
}

impl BridgeConfig {
    /// The configuration of an optional TOML file (defaults for everything it leaves out), validated.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|e| ConfigError::new("(file)", format!("{}: {e}", p.display())))?;
                Self::from_toml_str(&text)
            }
            None => {
                let config = Self::default();
                config.validate()?;
                Ok(config)
            }
        }
    }

    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let mut table: toml::Table =
            toml::from_str(text).map_err(|e| ConfigError::new("(toml syntax)", e.to_string()))?;
        // The `[ros]` keys a file leaves out take the defaults of its ROS version (a version of the wrong type is
        // left for the deserializer to report).
        let version = table
            .get("ros")
            .and_then(|r| r.get("version"))
            .and_then(toml::Value::as_integer)
            .and_then(|v| u8::try_from(v).ok())
            .unwrap_or(1);
        let defaults = toml::Table::try_from(RosConfig::defaults_of(version))
            .expect("the ROS defaults are representable in TOML");
        let ros = table
            .entry("ros")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let toml::Value::Table(given) = ros {
            for (key, value) in defaults {
                given.entry(key).or_insert(value);
            }
        }
        let config: Self =
            serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
                let key = e.path().to_string();
                ConfigError::new(
                    key,
                    e.into_inner().to_string().trim_end().replace('\n', " "),
                )
            })?;
        config.validate()?;
        Ok(config)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("every bridge config field is representable in TOML")
    }

    /// The run's config as far as the bridge has it: its robot, task and shield, the RR100's physics (the
    /// footprint the shield keeps clear).
    pub fn run_config(&self) -> shared::config::Config {
        shared::config::Config {
            robot: self.robot,
            task: self.task.clone(),
            shield: self.shield,
            ..Default::default()
        }
    }

    /// Checks every value, naming the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.run_config().validate().map_err(|e| match e {
            shared::Error::Config { key, message } => ConfigError::new(key, message),
            other => ConfigError::new("(robot/task)", other.to_string()),
        })?;
        if let Some(field) = self
            .task
            .observation
            .fields()
            .iter()
            .find(|&&f| !crate::robot_state::observed(f))
        {
            return Err(ConfigError::new(
                "task.observation",
                format!(
                    "lists `{}`, which a ROS robot does not publish to the bridge (it observes the fields of \
                     \"paper\", goal_heading, previous_command and range_scan)",
                    field.name(),
                ),
            ));
        }
        self.protocol
            .validate()
            .map_err(|e| ConfigError::new("protocol", e.to_string()))?;
        let s = &self.safety;
        if !(s.action_timeout_periods.is_finite() && s.action_timeout_periods >= 1.0) {
            return Err(ConfigError::new(
                "safety.action_timeout_periods",
                format!(
                    "must be a finite number >= 1, got {}",
                    s.action_timeout_periods
                ),
            ));
        }
        if s.realtime_priority > shared::config::MAX_REALTIME_PRIORITY {
            return Err(ConfigError::new(
                "safety.realtime_priority",
                format!(
                    "must be 1 to {} (SCHED_FIFO; above are the kernel's own threads), or 0 for the default \
                     scheduler, got {}",
                    shared::config::MAX_REALTIME_PRIORITY,
                    s.realtime_priority
                ),
            ));
        }
        if s.state_timeout_ms == 0 {
            return Err(ConfigError::new(
                "safety.state_timeout_ms",
                "must be > 0, got 0",
            ));
        }
        let r = &self.ros;
        match r.version {
            1 => {
                if r.domain_id.is_some() || r.use_sim_time {
                    let key = if r.use_sim_time { "ros.use_sim_time" } else { "ros.domain_id" };
                    return Err(ConfigError::new(
                        key,
                        "is a ROS 2 setting: set ros.version = 2 to drive a ROS 2 robot (ROS 1 stamps with the \
                         bridge's wall clock)",
                    ));
                }
            }
            2 => {
                if !r.master_uri.is_empty() {
                    return Err(ConfigError::new(
                        "ros.master_uri",
                        "is a ROS 1 setting: ROS 2 has no master (ros.version = 2 finds its peers by DDS \
                         discovery in ros.domain_id)",
                    ));
                }
                if let Some(id) = r.domain_id.filter(|&id| id > MAX_DOMAIN_ID) {
                    return Err(ConfigError::new(
                        "ros.domain_id",
                        format!("must be 0 to {MAX_DOMAIN_ID}, got {id}"),
                    ));
                }
                crate::ros2::check_names(r).map_err(|(key, why)| ConfigError::new(key, why))?;
            }
            v => {
                return Err(ConfigError::new(
                    "ros.version",
                    format!("must be 1 (ROS 1) or 2 (ROS 2), got {v}"),
                ));
            }
        }
        for (key, value) in [
            ("ros.node_name", &r.node_name),
            ("ros.odom_topic", &r.odom_topic),
            ("ros.joint_states_topic", &r.joint_states_topic),
            ("ros.cmd_topic", &r.cmd_topic),
            ("ros.odom_frame", &r.odom_frame),
            ("ros.base_frame", &r.base_frame),
        ] {
            if value.trim().is_empty() {
                return Err(ConfigError::new(key, "must not be empty"));
            }
        }
        if self.task.observation.scan().is_some() && r.scan_topic.trim().is_empty() {
            return Err(ConfigError::new(
                "ros.scan_topic",
                "must not be empty: task.observation has a range_scan, which the bridge reads from this topic",
            ));
        }
        if let Some(i) = r.scan_offset.iter().position(|v| !v.is_finite()) {
            return Err(ConfigError::new(
                format!("ros.scan_offset[{i}]"),
                format!("must be finite ([x, y, yaw] in m, m, rad), got {}", r.scan_offset[i]),
            ));
        }
        if !r.master_uri.is_empty() && !r.master_uri.starts_with("http://") {
            return Err(ConfigError::new(
                "ros.master_uri",
                format!("must be an http:// URI, got {:?}", r.master_uri),
            ));
        }
        for (key, names) in [
            ("ros.wheel_joints", &r.wheel_joints[..]),
            ("ros.steering_joints", &r.steering_joints[..]),
            ("ros.command_joints", &r.command_joints[..]),
        ] {
            if let Some(i) = names.iter().position(|n| n.trim().is_empty()) {
                return Err(ConfigError::new(format!("{key}[{i}]"), "must not be empty"));
            }
        }
        if r.wheel_joints.iter().any(|w| r.steering_joints.contains(w)) {
            return Err(ConfigError::new(
                "ros.wheel_joints",
                "a joint cannot be both a wheel and a steering joint",
            ));
        }
        Ok(())
    }

    /// The longest wait for an action while driving.
    pub fn action_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.safety.action_timeout_periods * self.robot.dt)
    }

    /// The oldest robot state the bridge drives on.
    pub fn state_timeout(&self) -> Duration {
        Duration::from_millis(self.safety.state_timeout_ms)
    }

    /// The control period, robot.dt.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.robot.dt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_rr100_interface_and_the_spec() {
        let c = BridgeConfig::load(None).unwrap();
        assert_eq!(c.ros.cmd_topic, "/cmd_vel");
        assert_eq!(c.ros.odom_topic, "/odometry/filtered");
        assert_eq!(c.ros.wheel_joints[0], "front_left_wheel");
        assert_eq!(c.ros.steering_joints[1], "front_right_steering_joint");
        assert_eq!(c.task.d_th, 0.15);
        assert_eq!(c.robot.dt, 1.0 / 40.0);
        assert_eq!(c.action_timeout(), Duration::from_millis(50));
    }

    #[test]
    fn a_file_overrides_and_round_trips() {
        let c = BridgeConfig::from_toml_str(
            "[ros]\ncmd_topic = \"/robot/cmd\"\ncommand = \"joint_targets\"\n[task]\nd_th = 0.2\n",
        )
        .unwrap();
        assert_eq!(c.ros.cmd_topic, "/robot/cmd");
        assert_eq!(c.ros.command, CommandKind::JointTargets);
        assert_eq!(c.task.d_th, 0.2);
        assert_eq!(BridgeConfig::from_toml_str(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn errors_name_the_key() {
        let cases = [
            ("[ros]\nodom_topik = \"/odom\"\n", "odom_topik"),
            ("[ros]\ncmd_topic = 3\n", "ros.cmd_topic"),
            ("[ros]\ncommand = \"wheels\"\n", "ros.command"),
            ("[ros]\nodom_topic = \"\"\n", "ros.odom_topic"),
            (
                "[ros]\nmaster_uri = \"127.0.0.1:11311\"\n",
                "ros.master_uri",
            ),
            (
                "[ros]\nwheel_joints = [\"a\", \"\"]\n",
                "ros.wheel_joints[1]",
            ),
            (
                "[safety]\naction_timeout_periods = 0.5\n",
                "safety.action_timeout_periods",
            ),
            (
                "[safety]\nstate_timeout_ms = 0\n",
                "safety.state_timeout_ms",
            ),
            ("[task]\nd_th = -1.0\n", "task.d_th"),
            ("[robot]\ndt = 0.0\n", "robot.dt"),
            (
                "[ros]\nscan_topic = \"\"\n[task]\n\
                 observation = [\"robot_position\", \"goal_position\", \"yaw\", \"range_scan\"]\n",
                "ros.scan_topic",
            ),
            ("[ros]\nscan_offset = [0.1, nan, 0.0]\n", "ros.scan_offset[1]"),
            ("[ros]\nversion = 3\n", "ros.version"),
            ("[safety]\nrealtime_priority = 70\n", "safety.realtime_priority"),
            ("[ros]\nversion = \"2\"\n", "ros.version"),
            ("[ros]\ndomain_id = 5\n", "ros.domain_id"),
            ("[ros]\nuse_sim_time = true\n", "ros.use_sim_time"),
            ("[ros]\nversion = 2\nmaster_uri = \"http://127.0.0.1:11311\"\n", "ros.master_uri"),
            ("[ros]\nversion = 2\ndomain_id = 233\n", "ros.domain_id"),
            ("[ros]\nversion = 2\nodom_topic = \"/odometry/filtered-1\"\n", "ros.odom_topic"),
            ("[ros]\nversion = 2\ncmd_topic = \"cmd//vel\"\n", "ros.cmd_topic"),
            ("[ros]\nversion = 2\nnode_name = \"1bridge\"\n", "ros.node_name"),
            ("[ros]\nscan_offset = [0.1, 0.0]\n", "ros.scan_offset"),
            // The rear joints are not published to the bridge.
            (
                "[task]\nobservation = [\"robot_position\", \"goal_position\", \"yaw\", \"rear_steering_angles\"]\n",
                "task.observation",
            ),
        ];
        for (text, key) in cases {
            let err = BridgeConfig::from_toml_str(text).unwrap_err();
            assert!(err.to_string().contains(key), "{text:?}: {err}");
        }
    }

    #[test]
    fn ros_2_takes_its_own_defaults_and_keys() {
        let c = BridgeConfig::from_toml_str("[ros]\nversion = 2\ndomain_id = 42\nuse_sim_time = true\n").unwrap();
        assert_eq!((c.ros.version, c.ros.domain_id, c.ros.use_sim_time), (2, Some(42), true));
        // rviz2's "2D Goal Pose" topic; the rest are the RR100's, as in ROS 1.
        assert_eq!(c.ros.goal_pose_topic, "/goal_pose");
        assert_eq!(c.ros.odom_topic, "/odometry/filtered");
        assert_eq!(c.ros.resolved_domain_id().unwrap(), 42);
        assert_eq!(BridgeConfig::from_toml_str(&c.to_toml()).unwrap(), c);
        // A topic the file sets is kept, and ROS 1 keeps rviz's.
        let c = BridgeConfig::from_toml_str("[ros]\nversion = 2\ngoal_pose_topic = \"/dock\"\n").unwrap();
        assert_eq!(c.ros.goal_pose_topic, "/dock");
        assert_eq!(BridgeConfig::load(None).unwrap().ros.goal_pose_topic, "/move_base_simple/goal");
    }

    #[test]
    fn a_range_scan_layout_is_read_from_the_scan_topic() {
        let c = BridgeConfig::from_toml_str(
            "[ros]\nscan_offset = [0.2, 0.0, 3.14159]\n[task]\nobservation = [\"robot_position\", \"goal_position\", \
             \"yaw\", { range_scan = { beams = 72, fov_deg = 270.0 } }]\n",
        )
        .unwrap();
        assert_eq!(c.ros.scan_topic, "/scan");
        assert_eq!(c.ros.scan_offset, [0.2, 0.0, 3.14159]);
        assert_eq!(c.task.observation.scan().map(|g| g.beams), Some(72));
        // Without a range_scan the topic is not used, so it may be empty.
        assert!(BridgeConfig::from_toml_str("[ros]\nscan_topic = \"\"\n").is_ok());
    }

    #[test]
    fn a_pose_task_is_accepted_its_goal_heading_comes_from_the_goal() {
        let c = BridgeConfig::from_toml_str("[task]\ngoal = \"pose\"\nobservation = \"pose\"\n").unwrap();
        assert_eq!(c.task.observation.len(), 15);
        // The bridge knows the command it sent: the layout that carries it is accepted too.
        let c = BridgeConfig::from_toml_str("[task]\ngoal = \"pose\"\nobservation = \"pose_command\"\n");
        assert_eq!(c.unwrap().task.observation.len(), 17);
    }
}
