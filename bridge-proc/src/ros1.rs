//! ROS 1 for the bridge: a node of roslibrust's native client (no ROS installation needed) that turns the
//! robot's odometry, joint states, laser scans (when the observation has a range scan) and goals into
//! [`RobotInput`]s for the control loop, publishes its [`RobotCommand`]s, and watches the master.

use std::sync::mpsc;
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use roslibrust::ros1::NodeHandle;

use crate::command::RobotCommand;
use crate::config::{CommandKind, RosConfig};
use crate::robot_link::{GoalInput, NodeEnds, RobotInput, joint_target_fields};
use crate::robot_state::{Odometry, front_joints};
use crate::scan::{ScanResampler, laser_scan_view};

/// The generated ROS message types (from the definitions in `ros_msgs/`).
#[allow(
    clippy::all,
    dead_code,
    unused_imports,
    non_snake_case,
    non_camel_case_types
)]
pub mod msgs {
    include!(concat!(env!("OUT_DIR"), "/ros_msgs.rs"));
}

fn stamp_seconds(stamp: &roslibrust::codegen::integral_types::Time) -> f64 {
    stamp.secs as f64 + stamp.nsecs as f64 * 1e-9
}

fn now_stamp() -> roslibrust::codegen::integral_types::Time {
    roslibrust::codegen::integral_types::Time::try_from(std::time::SystemTime::now())
        .unwrap_or_default()
}

/// The ROS 1 node, until the control loop closes its command channel.
pub(crate) async fn run_node(config: RosConfig, scan: Option<ScanResampler>, mut ends: NodeEnds) {
    let inputs = ends.inputs.clone();
    let master = config.resolved_master_uri();
    let setup = async {
        let nh = NodeHandle::new(&master, &config.node_name)
            .await
            .with_context(|| {
                format!(
                    "cannot register node {:?} with the ROS master at {master}",
                    config.node_name
                )
            })?;
        let odom = nh
            .subscribe::<msgs::nav_msgs::Odometry>(&config.odom_topic, 10)
            .await
            .with_context(|| {
                format!("cannot subscribe to {} (ros.odom_topic)", config.odom_topic)
            })?;
        let joints = nh
            .subscribe::<msgs::sensor_msgs::JointState>(&config.joint_states_topic, 10)
            .await
            .with_context(|| {
                format!(
                    "cannot subscribe to {} (ros.joint_states_topic)",
                    config.joint_states_topic
                )
            })?;
        let scans = match scan {
            None => None,
            Some(resampler) => Some((
                nh.subscribe::<msgs::sensor_msgs::LaserScan>(&config.scan_topic, 4)
                    .await
                    .with_context(|| {
                        format!("cannot subscribe to {} (ros.scan_topic)", config.scan_topic)
                    })?,
                resampler,
            )),
        };
        let goal_poses = if config.goal_pose_topic.is_empty() {
            None
        } else {
            Some(
                nh.subscribe::<msgs::geometry_msgs::PoseStamped>(&config.goal_pose_topic, 4)
                    .await
                    .with_context(|| {
                        format!(
                            "cannot subscribe to {} (ros.goal_pose_topic)",
                            config.goal_pose_topic
                        )
                    })?,
            )
        };
        let goal_points = if config.goal_point_topic.is_empty() {
            None
        } else {
            Some(
                nh.subscribe::<msgs::geometry_msgs::PointStamped>(&config.goal_point_topic, 4)
                    .await
                    .with_context(|| {
                        format!(
                            "cannot subscribe to {} (ros.goal_point_topic)",
                            config.goal_point_topic
                        )
                    })?,
            )
        };
        let publisher = match config.command {
            CommandKind::Twist => CommandPublisher::Twist(
                nh.advertise::<msgs::geometry_msgs::Twist>(&config.cmd_topic, 10, false)
                    .await
                    .with_context(|| {
                        format!("cannot advertise {} (ros.cmd_topic)", config.cmd_topic)
                    })?,
            ),
            CommandKind::JointTargets => CommandPublisher::Joints(
                nh.advertise::<msgs::sensor_msgs::JointState>(&config.cmd_topic, 10, false)
                    .await
                    .with_context(|| {
                        format!("cannot advertise {} (ros.cmd_topic)", config.cmd_topic)
                    })?,
            ),
        };
        anyhow::Ok((nh, odom, joints, scans, goal_poses, goal_points, publisher))
    };
    let (nh, mut odom, mut joints, scans, goal_poses, goal_points, publisher) = match setup.await {
        Ok(parts) => {
            let _ = ends.ready.send(Ok(()));
            parts
        }
        Err(e) => {
            let _ = ends.ready.send(Err(e));
            return;
        }
    };

    let master_task = tokio::spawn(watch_master(
        master.clone(),
        config.node_name.clone(),
        inputs.clone(),
    ));
    let odom_inputs = inputs.clone();
    let odom_topic = config.odom_topic.clone();
    let odom_task = tokio::spawn(async move {
        while let Some(message) = odom.next().await {
            let input = match message {
                Ok(m) => RobotInput::Odometry {
                    at: Instant::now(),
                    stamp: stamp_seconds(&m.header.stamp),
                    odometry: Odometry {
                        x: m.pose.pose.position.x,
                        y: m.pose.pose.position.y,
                        orientation: [
                            m.pose.pose.orientation.x,
                            m.pose.pose.orientation.y,
                            m.pose.pose.orientation.z,
                            m.pose.pose.orientation.w,
                        ],
                        body_vx: m.twist.twist.linear.x,
                        body_vy: m.twist.twist.linear.y,
                        yaw_rate: m.twist.twist.angular.z,
                    },
                },
                Err(e) => RobotInput::Error(format!("{odom_topic}: {e}")),
            };
            if odom_inputs.send(input).is_err() {
                break;
            }
        }
    });
    let joint_inputs = inputs.clone();
    let joints_topic = config.joint_states_topic.clone();
    let (wheel_joints, steering_joints) =
        (config.wheel_joints.clone(), config.steering_joints.clone());
    let joints_task = tokio::spawn(async move {
        while let Some(message) = joints.next().await {
            let input = match message {
                Ok(m) => RobotInput::Joints {
                    at: Instant::now(),
                    joints: front_joints(
                        &m.name,
                        &m.position,
                        &m.velocity,
                        &wheel_joints,
                        &steering_joints,
                    ),
                },
                Err(e) => RobotInput::Error(format!("{joints_topic}: {e}")),
            };
            if joint_inputs.send(input).is_err() {
                break;
            }
        }
    });
    let scan_task = scans.map(|(mut sub, resampler)| {
        let scan_inputs = inputs.clone();
        let topic = config.scan_topic.clone();
        tokio::spawn(async move {
            while let Some(message) = sub.next().await {
                let input = match message {
                    Ok(m) => RobotInput::Scan {
                        at: Instant::now(),
                        ranges: resampler.resample(&laser_scan_view!(m)),
                    },
                    Err(e) => RobotInput::Error(format!("{topic}: {e}")),
                };
                if scan_inputs.send(input).is_err() {
                    break;
                }
            }
        })
    });
    let mut goal_tasks = Vec::new();
    if let Some(mut sub) = goal_poses {
        let goal_inputs = inputs.clone();
        let topic = config.goal_pose_topic.clone();
        goal_tasks.push(tokio::spawn(async move {
            while let Some(message) = sub.next().await {
                let input = match message {
                    Ok(m) => {
                        let o = &m.pose.orientation;
                        let position = [m.pose.position.x, m.pose.position.y];
                        RobotInput::Goal(GoalInput::pose(m.header.frame_id, position, [o.x, o.y, o.z, o.w], &topic))
                    }
                    Err(e) => RobotInput::Error(format!("{topic}: {e}")),
                };
                if goal_inputs.send(input).is_err() {
                    break;
                }
            }
        }));
    }
    if let Some(mut sub) = goal_points {
        let goal_inputs = inputs.clone();
        let topic = config.goal_point_topic.clone();
        goal_tasks.push(tokio::spawn(async move {
            while let Some(message) = sub.next().await {
                let input = match message {
                    Ok(m) => RobotInput::Goal(GoalInput::point(m.header.frame_id, [m.point.x, m.point.y], &topic)),
                    Err(e) => RobotInput::Error(format!("{topic}: {e}")),
                };
                if goal_inputs.send(input).is_err() {
                    break;
                }
            }
        }));
    }

    ends.publish_commands(&config.cmd_topic, async |command, seq| {
        publisher.publish(command, &config, seq).await
    })
    .await;
    master_task.abort();
    odom_task.abort();
    joints_task.abort();
    for t in goal_tasks.into_iter().chain(scan_task) {
        t.abort();
    }
    drop(publisher);
    drop(nh);
}

/// How often the bridge asks the ROS master whether it is there (also how long it waits for the answer).
const MASTER_CHECK: std::time::Duration = std::time::Duration::from_millis(500);

/// Asks the master for its URI every [`MASTER_CHECK`] and reports each change between answering and not.
async fn watch_master(master: String, node_name: String, inputs: mpsc::Sender<RobotInput>) {
    // The caller URI is only a label for getUri; this client registers nothing.
    let client = match roslibrust::ros1::MasterClient::new(
        master.clone(),
        "http://127.0.0.1:0",
        format!("/{}", node_name.trim_start_matches('/')),
    )
    .await
    {
        Ok(c) => c,
        Err(e) => {
            let _ = inputs.send(RobotInput::Error(format!(
                "cannot watch the ROS master at {master}: {e}"
            )));
            return;
        }
    };
    let mut up = true;
    let mut ticks = tokio::time::interval(MASTER_CHECK);
    loop {
        ticks.tick().await;
        let answer = tokio::time::timeout(MASTER_CHECK, client.get_uri()).await;
        let (now_up, detail) = match answer {
            Ok(Ok(_)) => (true, format!("the ROS master at {master} answers again")),
            Ok(Err(e)) => (false, format!("the ROS master at {master} is lost: {e}")),
            Err(_) => (
                false,
                format!(
                    "the ROS master at {master} is lost: no answer within {} ms",
                    MASTER_CHECK.as_millis()
                ),
            ),
        };
        if now_up != up {
            up = now_up;
            if inputs.send(RobotInput::Master { up, detail }).is_err() {
                return;
            }
        }
    }
}

enum CommandPublisher {
    Twist(roslibrust::ros1::Publisher<msgs::geometry_msgs::Twist>),
    Joints(roslibrust::ros1::Publisher<msgs::sensor_msgs::JointState>),
}

impl CommandPublisher {
    async fn publish(&self, command: &RobotCommand, config: &RosConfig, seq: u32) -> Result<()> {
        match (self, command) {
            (CommandPublisher::Twist(p), RobotCommand::Twist { v, yaw_rate }) => {
                let mut m = msgs::geometry_msgs::Twist::default();
                m.linear.x = *v;
                m.angular.z = *yaw_rate;
                p.publish(&m).await?;
            }
            (CommandPublisher::Joints(p), RobotCommand::Joints(targets)) => {
                let mut m = msgs::sensor_msgs::JointState::default();
                m.header.seq = seq;
                m.header.stamp = now_stamp();
                (m.name, m.position, m.velocity) = joint_target_fields(targets, config);
                p.publish(&m).await?;
            }
            _ => {
                return Err(anyhow!(
                    "a command of another kind than ros.command = {:?}",
                    config.command
                ));
            }
        }
        Ok(())
    }
}
