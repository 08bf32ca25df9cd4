//! The robot side of the bridge, whichever ROS it speaks: what the robot reports ([`RobotInput`]), the handle
//! the control loop sends commands through ([`RobotLink`]), and the parts both transports share.
//!
//! Both ROS clients are async (roslibrust for ROS 1, ros2-client with RustDDS for ROS 2); the control loop is
//! not (iceoryx2 ports stay on one thread). So the node runs on a small tokio runtime of its own thread, inputs
//! reach the loop over a std channel (stamped on arrival, so the loop measures their age), and commands go the
//! other way over an unbounded tokio channel that the node's publishing task drains at once. The transport is
//! chosen by `ros.version`; the loop, its safety rules, pacing and observations do not know which one runs.

use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};

use crate::command::RobotCommand;
use crate::config::RosConfig;
use crate::robot_state::{Odometry, yaw_of_quaternion};
use crate::scan::ScanResampler;

/// Where a goal is expressed.
#[derive(Clone, Debug, PartialEq)]
pub struct GoalInput {
    pub frame_id: String,
    pub x: f64,
    pub y: f64,
    /// The heading of a `PoseStamped` (the yaw of its orientation); none for a `PointStamped`.
    pub heading: Option<f64>,
    /// The topic it came on, for the log.
    pub topic: String,
}

impl GoalInput {
    /// A `PoseStamped` goal: its position and the yaw of its orientation quaternion (x, y, z, w).
    pub fn pose(frame_id: String, position: [f64; 2], orientation: [f64; 4], topic: &str) -> Self {
        Self {
            frame_id,
            x: position[0],
            y: position[1],
            heading: Some(yaw_of_quaternion(orientation)),
            topic: topic.to_string(),
        }
    }

    /// A `PointStamped` goal.
    pub fn point(frame_id: String, position: [f64; 2], topic: &str) -> Self {
        Self {
            frame_id,
            x: position[0],
            y: position[1],
            heading: None,
            topic: topic.to_string(),
        }
    }
}

/// What the robot side reports, with the bridge's monotonic time of arrival.
#[derive(Clone, Debug)]
pub enum RobotInput {
    /// Odometry and its stamp on the robot's clock (s).
    Odometry {
        at: Instant,
        stamp: f64,
        odometry: Odometry,
    },
    /// Front joint values, or why the message did not have them.
    Joints {
        at: Instant,
        joints: Result<crate::robot_state::FrontJoints, crate::robot_state::JointStateError>,
    },
    /// A laser scan resampled onto the layout's beams, or why it gave none.
    Scan {
        at: Instant,
        ranges: Result<Vec<f64>, crate::scan::ScanError>,
    },
    Goal(GoalInput),
    /// ROS 1: the master stopped answering (`up` false) or answers again (`up` true). Topics between connected
    /// nodes survive its loss, so the loop warns and goes on.
    Master { up: bool, detail: String },
    /// ROS 2: the robot's publishers of odometry and joint states left the graph (`up` false: its node ended,
    /// or DDS discovery lost it) or are back. Their data stops with them, so the staleness rule stops the robot.
    Publishers { up: bool, detail: String },
    /// Something the operator should know that is not a fault (waiting for a simulator's clock, say).
    Notice(String),
    /// The ROS side failed (deserialisation errors, a publish refused...): reported, the loop decides.
    Error(String),
}

/// A command on its way to the robot, with the arrival of the odometry whose control step made it (for the
/// latency figure; none for a stop the watchdog sent between steps).
pub(crate) struct Outgoing {
    pub command: RobotCommand,
    pub odometry_at: Option<Instant>,
}

/// The ends of the channels a transport's node works with.
pub(crate) struct NodeEnds {
    pub inputs: mpsc::Sender<RobotInput>,
    pub commands: tokio::sync::mpsc::UnboundedReceiver<Outgoing>,
    /// Told once, when the node has subscribed and advertised (or why it could not).
    pub ready: mpsc::Sender<Result<()>>,
    pub latency: Arc<Mutex<Latency>>,
}

impl NodeEnds {
    /// Publishes every command the loop sends until it closes the channel, recording each step's latency once
    /// `publish` has handed the message to the transport. Publish failures are reported, not fatal: the
    /// staleness and watchdog rules decide about the robot.
    pub async fn publish_commands(
        &mut self,
        topic: &str,
        mut publish: impl AsyncFnMut(&RobotCommand, u32) -> Result<()>,
    ) {
        let mut seq = 0u32;
        while let Some(out) = self.commands.recv().await {
            seq = seq.wrapping_add(1);
            match publish(&out.command, seq).await {
                Ok(()) => {
                    if let Some(at) = out.odometry_at {
                        self.latency.lock().expect("latency lock").record(at.elapsed());
                    }
                }
                Err(e) => {
                    let _ = self
                        .inputs
                        .send(RobotInput::Error(format!("{topic}: cannot publish: {e}")));
                }
            }
        }
    }
}

/// The running node. Dropping it ends the node.
pub struct RobotLink {
    commands: tokio::sync::mpsc::UnboundedSender<Outgoing>,
    latency: Arc<Mutex<Latency>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl RobotLink {
    /// Starts the node of `config.version`: connects (ROS 1: registers with the master; ROS 2: joins the DDS
    /// domain), subscribes and advertises; fails naming what could not be done. With `scan`, the laser's scans
    /// are subscribed and resampled by it.
    pub fn start(config: &RosConfig, scan: Option<ScanResampler>) -> Result<(Self, mpsc::Receiver<RobotInput>)> {
        let (input_tx, input_rx) = mpsc::channel();
        let (command_tx, command_rx) = tokio::sync::mpsc::unbounded_channel();
        let (ready_tx, ready_rx) = mpsc::channel::<Result<()>>();
        let latency = Arc::new(Mutex::new(Latency::default()));
        let ends = NodeEnds {
            inputs: input_tx,
            commands: command_rx,
            ready: ready_tx.clone(),
            latency: Arc::clone(&latency),
        };
        let config = config.clone();
        let thread = std::thread::Builder::new()
            .name("ros".into())
            .spawn(move || {
                let runtime = match tokio::runtime::Builder::new_multi_thread()
                    .worker_threads(1)
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        let _ = ready_tx.send(Err(anyhow!("cannot start the ROS runtime: {e}")));
                        return;
                    }
                };
                match config.version {
                    1 => runtime.block_on(crate::ros1::run_node(config, scan, ends)),
                    _ => runtime.block_on(crate::ros2::run_node(config, scan, ends)),
                }
            })
            .context("cannot spawn the ROS thread")?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok((
                Self {
                    commands: command_tx,
                    latency,
                    thread: Some(thread),
                },
                input_rx,
            )),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(anyhow!("the ROS thread ended during start-up")),
        }
    }

    /// Queues a command for publication (never blocks).
    pub fn send(&self, command: RobotCommand) -> Result<()> {
        self.queue(Outgoing {
            command,
            odometry_at: None,
        })
    }

    /// Queues the command of the control step that the odometry which arrived `odometry_at` started.
    pub fn send_step(&self, command: RobotCommand, odometry_at: Instant) -> Result<()> {
        self.queue(Outgoing {
            command,
            odometry_at: Some(odometry_at),
        })
    }

    fn queue(&self, out: Outgoing) -> Result<()> {
        self.commands
            .send(out)
            .map_err(|_| anyhow!("the ROS node has stopped; command not sent"))
    }

    /// The latencies recorded so far, from a control step's odometry arriving to its command published.
    pub fn latency(&self) -> LatencySummary {
        self.latency.lock().expect("latency lock").summary()
    }
}

impl Drop for RobotLink {
    fn drop(&mut self) {
        // Closing the command channel ends the node's task; the thread then drops the runtime.
        let (closed, _) = tokio::sync::mpsc::unbounded_channel();
        drop(std::mem::replace(&mut self.commands, closed));
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The most latencies kept: the last hour at 40 Hz, a few MB.
const LATENCY_CAPACITY: usize = 144_000;

/// Command latencies of control steps, in the order they were published (the oldest dropped past capacity).
#[derive(Debug, Default)]
pub(crate) struct Latency {
    seconds: std::collections::VecDeque<f64>,
}

impl Latency {
    fn record(&mut self, latency: Duration) {
        if self.seconds.len() == LATENCY_CAPACITY {
            self.seconds.pop_front();
        }
        self.seconds.push_back(latency.as_secs_f64());
    }

    fn summary(&self) -> LatencySummary {
        let mut sorted: Vec<f64> = self.seconds.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let at = |q: f64| {
            let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len().max(1)) - 1;
            sorted.get(i).copied().unwrap_or(f64::NAN)
        };
        LatencySummary {
            steps: sorted.len(),
            p50: at(0.50),
            p99: at(0.99),
            max: sorted.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// Quantiles (nearest rank) of the command latency, in seconds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LatencySummary {
    pub steps: usize,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl std::fmt::Display for LatencySummary {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "command latency (odometry arrival to command published) over {} steps: p50 {:.3} ms, p99 {:.3} ms, \
             max {:.3} ms",
            self.steps,
            self.p50 * 1e3,
            self.p99 * 1e3,
            self.max * 1e3
        )
    }
}

/// The eight names, positions and velocities of a joint-targets command: steering joints take positions, wheels
/// velocities, and NaN marks "not commanded" per field (the convention of ROS's JointState commands).
pub(crate) fn joint_target_fields(
    targets: &shared::robot::WheelTargets,
    config: &RosConfig,
) -> (Vec<String>, Vec<f64>, Vec<f64>) {
    let names = config.command_joints.to_vec();
    let position = targets.steer.iter().copied().chain([f64::NAN; 4]).collect();
    let velocity = [f64::NAN; 4].into_iter().chain(targets.speed.iter().copied()).collect();
    (names, position, velocity)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_quantiles_are_nearest_rank() {
        let mut l = Latency::default();
        assert_eq!(l.summary().steps, 0);
        for ms in 1..=100 {
            l.record(Duration::from_millis(ms));
        }
        let s = l.summary();
        assert_eq!(s.steps, 100);
        assert!((s.p50 - 0.050).abs() < 1e-12 && (s.p99 - 0.099).abs() < 1e-12 && (s.max - 0.1).abs() < 1e-12);
    }

    #[test]
    fn joint_targets_command_steering_by_position_and_wheels_by_speed() {
        let t = shared::robot::WheelTargets {
            speed: [1.0, 2.0, 3.0, 4.0],
            steer: [0.1, 0.2, -0.1, -0.2],
        };
        let (names, position, velocity) = joint_target_fields(&t, &RosConfig::default());
        assert_eq!(names.len(), 8);
        assert_eq!(&position[..4], &t.steer);
        assert!(position[4..].iter().all(|p| p.is_nan()));
        assert!(velocity[..4].iter().all(|v| v.is_nan()));
        assert_eq!(&velocity[4..], &t.speed);
    }
}
