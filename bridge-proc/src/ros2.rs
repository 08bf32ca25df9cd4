//! ROS 2 for the bridge: a node of ros2-client on RustDDS (pure Rust, no ROS installation needed) with the same
//! topics and semantics as the ROS 1 node, and the QoS a ROS 2 user expects: sensor streams (odometry, joint
//! states, scans) are subscribed best effort, keep last 5, as `rclcpp::SensorDataQoS` (which also matches
//! reliable publishers); goals are subscribed and commands published reliable, keep last 10, volatile, the ROS 2
//! default. Topics are named as in ROS 2 (`/cmd_vel` is `rt/cmd_vel` on the wire), in `ros.domain_id`.
//!
//! ROS 2 has no master whose loss to report. What a ROS 2 robot can lose is its peer: the node publishing
//! odometry and joint states ends or drops out of discovery. The bridge counts the writers of those two topics
//! that DDS discovery knows every [`PEER_CHECK`] and reports each change to or from none
//! ([`RobotInput::Publishers`]).
//!
//! With `ros.use_sim_time` the node follows a simulator's `/clock`: it stamps its commands with that time and
//! forwards no odometry before the first clock message, so the robot does not drive on a clock it cannot read.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, anyhow};
use futures::StreamExt;
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile, Subscription,
    qos::{Durability, History, WhenFull},
};

use crate::command::RobotCommand;
use crate::config::{CommandKind, RosConfig};
use crate::robot_link::{GoalInput, NodeEnds, RobotInput, joint_target_fields};
use crate::robot_state::{Odometry, front_joints};
use crate::ros2_msgs::{self as msgs, TypeName};
use crate::scan::{ScanResampler, laser_scan_view};

/// How often the node counts the robot's publishers.
const PEER_CHECK: Duration = Duration::from_millis(250);

/// `rclcpp::SensorDataQoS`: best effort, keep last 5, volatile.
fn sensor_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability_best_effort()
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 5 })
}

/// The ROS 2 default for goals and commands: reliable, keep last 10, volatile.
fn reliable_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::DEFAULT)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// A topic name of the config as ROS 2 parses it (`/odometry/filtered`, or relative to the node's namespace).
fn topic_name(key: &str, value: &str) -> Result<Name, (String, String)> {
    Name::parse(value).map_err(|e| {
        (
            key.to_string(),
            format!("{value:?} is not a ROS 2 topic name ({e:?}): letters, digits and single underscores between slashes"),
        )
    })
}

/// Checks the node and topic names as ROS 2 would (config validation, `ros.version = 2`).
pub fn check_names(r: &RosConfig) -> Result<(), (String, String)> {
    NodeName::new("/", &r.node_name).map_err(|e| {
        (
            "ros.node_name".to_string(),
            format!("{:?} is not a ROS 2 node name ({e:?})", r.node_name),
        )
    })?;
    for (key, value) in [
        ("ros.odom_topic", &r.odom_topic),
        ("ros.joint_states_topic", &r.joint_states_topic),
        ("ros.scan_topic", &r.scan_topic),
        ("ros.cmd_topic", &r.cmd_topic),
        ("ros.goal_pose_topic", &r.goal_pose_topic),
        ("ros.goal_point_topic", &r.goal_point_topic),
    ] {
        if !value.is_empty() {
            topic_name(key, value)?;
        }
    }
    Ok(())
}

/// The clock the node stamps with: the system's, or the last `/clock` of a simulator.
#[derive(Clone)]
enum StampClock {
    System,
    Simulated(Arc<Mutex<Option<msgs::Time>>>),
}

impl StampClock {
    fn now(&self) -> msgs::Time {
        match self {
            StampClock::System => {
                let since_epoch = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .unwrap_or_default();
                msgs::Time::from_seconds(since_epoch.as_secs_f64())
            }
            StampClock::Simulated(last) => last.lock().expect("clock lock").unwrap_or_default(),
        }
    }

    fn started(&self) -> bool {
        match self {
            StampClock::System => true,
            StampClock::Simulated(last) => last.lock().expect("clock lock").is_some(),
        }
    }
}

struct Topics<'a> {
    node: &'a mut Node,
}

impl Topics<'_> {
    fn subscribe<M: ros2_client::Message + TypeName + 'static>(
        &mut self,
        key: &str,
        topic: &str,
        qos: QosProfile,
    ) -> Result<Arc<Subscription<M>>> {
        let name = topic_name(key, topic).map_err(|(_, why)| anyhow!("{key}: {why}"))?;
        let t = self
            .node
            .create_topic(&name, MessageTypeName::new(M::PACKAGE, M::NAME), &qos)
            .with_context(|| format!("cannot create topic {topic} ({key})"))?;
        let s = self
            .node
            .create_subscription::<M>(&t, Some(qos))
            .with_context(|| format!("cannot subscribe to {topic} ({key})"))?;
        Ok(Arc::new(s))
    }

    fn advertise<M: ros2_client::Message + TypeName>(
        &mut self,
        key: &str,
        topic: &str,
    ) -> Result<ros2_client::Publisher<M>> {
        let name = topic_name(key, topic).map_err(|(_, why)| anyhow!("{key}: {why}"))?;
        let qos = reliable_qos();
        let t = self
            .node
            .create_topic(&name, MessageTypeName::new(M::PACKAGE, M::NAME), &qos)
            .with_context(|| format!("cannot create topic {topic} ({key})"))?;
        self.node
            .create_publisher::<M>(&t, Some(qos))
            .with_context(|| format!("cannot advertise {topic} ({key})"))
    }
}

/// Forwards every message of `sub` to the loop as `convert` makes it an input; deserialisation errors are
/// reported with the topic.
fn forward<M: ros2_client::Message + Send + Sync + 'static>(
    sub: Arc<Subscription<M>>,
    topic: String,
    inputs: std::sync::mpsc::Sender<RobotInput>,
    mut convert: impl FnMut(M) -> Option<RobotInput> + Send + 'static,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let stream = sub.async_stream();
        futures::pin_mut!(stream);
        while let Some(message) = stream.next().await {
            let input = match message {
                Ok((m, _info)) => match convert(m) {
                    Some(input) => input,
                    None => continue,
                },
                Err(e) => RobotInput::Error(format!("{topic}: {e:?}")),
            };
            if inputs.send(input).is_err() {
                break;
            }
        }
    })
}

fn odometry_of(m: &msgs::Odometry) -> Odometry {
    let (p, o, t) = (&m.pose.pose.position, &m.pose.pose.orientation, &m.twist.twist);
    Odometry {
        x: p.x,
        y: p.y,
        orientation: [o.x, o.y, o.z, o.w],
        body_vx: t.linear.x,
        body_vy: t.linear.y,
        yaw_rate: t.angular.z,
    }
}

enum CommandPublisher {
    Twist(ros2_client::Publisher<msgs::Twist>),
    Joints(ros2_client::Publisher<msgs::JointState>),
}

impl CommandPublisher {
    fn publish(&self, command: &RobotCommand, config: &RosConfig, clock: &StampClock) -> Result<()> {
        match (self, command) {
            (CommandPublisher::Twist(p), RobotCommand::Twist { v, yaw_rate }) => {
                let mut m = msgs::Twist::default();
                m.linear.x = *v;
                m.angular.z = *yaw_rate;
                p.publish(m).map_err(|e| anyhow!("{e:?}"))
            }
            (CommandPublisher::Joints(p), RobotCommand::Joints(targets)) => {
                let (name, position, velocity) = joint_target_fields(targets, config);
                let m = msgs::JointState {
                    header: msgs::Header {
                        stamp: clock.now(),
                        frame_id: String::new(),
                    },
                    name,
                    position,
                    velocity,
                    effort: Vec::new(),
                };
                p.publish(m).map_err(|e| anyhow!("{e:?}"))
            }
            _ => Err(anyhow!(
                "a command of another kind than ros.command = {:?}",
                config.command
            )),
        }
    }
}

/// The node's DDS entities: everything the bridge subscribes to and publishes, made before it reports ready.
struct Endpoints {
    context: Context,
    node: Node,
    spinner: ros2_client::Spinner,
    odom: Arc<Subscription<msgs::Odometry>>,
    joints: Arc<Subscription<msgs::JointState>>,
    scans: Option<Arc<Subscription<msgs::LaserScan>>>,
    goal_poses: Option<Arc<Subscription<msgs::PoseStamped>>>,
    goal_points: Option<Arc<Subscription<msgs::PointStamped>>>,
    clock_sub: Option<Arc<Subscription<msgs::Clock>>>,
    publisher: CommandPublisher,
}

impl Endpoints {
    /// Joins the domain, creates the node and its topics; each error names the key of what failed.
    fn open(config: &RosConfig, with_scan: bool, clock: &StampClock) -> Result<Self> {
        let domain = config.resolved_domain_id()?;
        let context = Context::with_options(ContextOptions::new().domain_id(domain))
            .with_context(|| format!("cannot join DDS domain {domain} (ros.domain_id)"))?;
        let mut node = context
            .new_node(
                NodeName::new("/", &config.node_name).map_err(|e| anyhow!("ros.node_name: {e:?}"))?,
                NodeOptions::new().enable_rosout(false),
            )
            .context("cannot create the ROS 2 node")?;
        let spinner = node.spinner().context("cannot start the ROS 2 node's spinner")?;
        let mut topics = Topics { node: &mut node };
        let odom = topics.subscribe("ros.odom_topic", &config.odom_topic, sensor_qos())?;
        let joints = topics.subscribe("ros.joint_states_topic", &config.joint_states_topic, sensor_qos())?;
        let scans = if with_scan {
            Some(topics.subscribe("ros.scan_topic", &config.scan_topic, sensor_qos())?)
        } else {
            None
        };
        let goal_poses = match config.goal_pose_topic.as_str() {
            "" => None,
            t => Some(topics.subscribe("ros.goal_pose_topic", t, reliable_qos())?),
        };
        let goal_points = match config.goal_point_topic.as_str() {
            "" => None,
            t => Some(topics.subscribe("ros.goal_point_topic", t, reliable_qos())?),
        };
        let clock_sub = match clock {
            StampClock::System => None,
            StampClock::Simulated(_) => {
                let qos = sensor_qos().history(History::KeepLast { depth: 1 });
                Some(topics.subscribe("ros.use_sim_time", "/clock", qos)?)
            }
        };
        let publisher = match config.command {
            CommandKind::Twist => CommandPublisher::Twist(topics.advertise("ros.cmd_topic", &config.cmd_topic)?),
            CommandKind::JointTargets => {
                CommandPublisher::Joints(topics.advertise("ros.cmd_topic", &config.cmd_topic)?)
            }
        };
        Ok(Self { context, node, spinner, odom, joints, scans, goal_poses, goal_points, clock_sub, publisher })
    }
}

/// The ROS 2 node, until the control loop closes its command channel.
pub(crate) async fn run_node(config: RosConfig, scan: Option<ScanResampler>, mut ends: NodeEnds) {
    let inputs = ends.inputs.clone();
    let clock = if config.use_sim_time {
        StampClock::Simulated(Arc::new(Mutex::new(None)))
    } else {
        StampClock::System
    };
    let endpoints = match Endpoints::open(&config, scan.is_some(), &clock) {
        Ok(e) => {
            let _ = ends.ready.send(Ok(()));
            e
        }
        Err(e) => {
            let _ = ends.ready.send(Err(e));
            return;
        }
    };
    let Endpoints { context, node, spinner, odom, joints, scans, goal_poses, goal_points, clock_sub, publisher } =
        endpoints;
    let mut tasks = vec![tokio::spawn(async move {
        if let Err(e) = spinner.spin().await {
            eprintln!("bridge-proc: the ROS 2 node's spinner ended: {e:?}");
        }
    })];

    if let (Some(sub), StampClock::Simulated(last)) = (clock_sub, &clock) {
        let last = Arc::clone(last);
        let _ = inputs.send(RobotInput::Notice(
            "waiting for a simulator's time on /clock (ros.use_sim_time): no driving before it".to_string(),
        ));
        tasks.push(forward(sub, "/clock".into(), inputs.clone(), move |m: msgs::Clock| {
            let first = last.lock().expect("clock lock").replace(m.clock).is_none();
            first.then(|| RobotInput::Notice(format!("/clock received ({:.3} s)", m.clock.seconds())))
        }));
    }
    let odom_clock = clock.clone();
    tasks.push(forward(odom, config.odom_topic.clone(), inputs.clone(), move |m: msgs::Odometry| {
        odom_clock.started().then(|| RobotInput::Odometry {
            at: Instant::now(),
            stamp: m.header.stamp.seconds(),
            odometry: odometry_of(&m),
        })
    }));
    let (wheel_joints, steering_joints) = (config.wheel_joints.clone(), config.steering_joints.clone());
    tasks.push(forward(
        joints,
        config.joint_states_topic.clone(),
        inputs.clone(),
        move |m: msgs::JointState| {
            Some(RobotInput::Joints {
                at: Instant::now(),
                joints: front_joints(&m.name, &m.position, &m.velocity, &wheel_joints, &steering_joints),
            })
        },
    ));
    if let (Some(sub), Some(resampler)) = (scans, scan) {
        tasks.push(forward(sub, config.scan_topic.clone(), inputs.clone(), move |m: msgs::LaserScan| {
            Some(RobotInput::Scan {
                at: Instant::now(),
                ranges: resampler.resample(&laser_scan_view!(m)),
            })
        }));
    }
    if let Some(sub) = goal_poses {
        let topic = config.goal_pose_topic.clone();
        tasks.push(forward(sub, topic.clone(), inputs.clone(), move |m: msgs::PoseStamped| {
            let (p, o) = (m.pose.position, m.pose.orientation);
            Some(RobotInput::Goal(GoalInput::pose(m.header.frame_id, [p.x, p.y], [o.x, o.y, o.z, o.w], &topic)))
        }));
    }
    if let Some(sub) = goal_points {
        let topic = config.goal_point_topic.clone();
        tasks.push(forward(sub, topic.clone(), inputs.clone(), move |m: msgs::PointStamped| {
            Some(RobotInput::Goal(GoalInput::point(m.header.frame_id, [m.point.x, m.point.y], &topic)))
        }));
    }

    let node_name = NodeName::new("/", &config.node_name).expect("checked when the node was made");
    let dds_name = |topic: &str| match Name::parse(topic) {
        Ok(name) => name.to_dds_name("rt", &node_name, ""),
        Err(_) => topic.to_string(),
    };
    let peers = PeerWatch {
        context: context.clone(),
        dds_topics: [dds_name(&config.odom_topic), dds_name(&config.joint_states_topic)],
        inputs: inputs.clone(),
        topics: format!("{} and {}", config.odom_topic, config.joint_states_topic),
    };
    let peer_task = tokio::spawn(peers.run());
    ends.publish_commands(&config.cmd_topic, async |command, _seq| {
        publisher.publish(command, &config, &clock)
    })
    .await;
    peer_task.abort();
    for t in tasks {
        t.abort();
    }
    drop(publisher);
    drop(node);
    drop(context);
}

/// Counts the robot's writers of odometry and joint states that DDS discovery knows. (ros2-client's matched-
/// publisher counts miss a participant that vanishes without disposing its writers, as a killed process does;
/// discovery drops its writers when its lease expires.)
struct PeerWatch {
    context: Context,
    /// The DDS names of the two topics (`rt/odometry/filtered`).
    dds_topics: [String; 2],
    inputs: std::sync::mpsc::Sender<RobotInput>,
    topics: String,
}

impl PeerWatch {
    async fn run(self) {
        // Reported only after the robot was first seen: a bridge started before its robot waits quietly.
        let mut seen = false;
        let mut ticks = tokio::time::interval(PEER_CHECK);
        loop {
            ticks.tick().await;
            let writers = self.context.domain_participant().discovered_writers();
            let count = |topic: &str| {
                writers
                    .iter()
                    .filter(|w| w.publication_topic_data.topic_name == topic)
                    .count()
            };
            let counts = (count(&self.dds_topics[0]), count(&self.dds_topics[1]));
            let up = counts.0 > 0 && counts.1 > 0;
            let detail = format!("publishers of {}: {} and {}", self.topics, counts.0, counts.1);
            let report = match (seen, up) {
                (false, true) => Some(format!("robot found: {detail}")),
                (true, false) => Some(format!("robot lost: {detail}")),
                _ => None,
            };
            seen = up;
            if let Some(detail) = report
                && self.inputs.send(RobotInput::Publishers { up, detail }).is_err()
            {
                return;
            }
        }
    }
}
