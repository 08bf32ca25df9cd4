//! The bridge's control loop: robot state in, observation to the actor, action back, command to the robot, with
//! the safety rules applied to every step and enforced between steps by a watchdog.
//!
//! The bridge takes sim-proc's place on the run's observation and action services: it publishes one observation
//! per control step (flagged deterministic: a real robot runs the test-time policy tanh(mean)) and waits for the
//! answer with the same sequence number. Steps are paced by the robot's odometry stamps ([`ControlClock`]). The
//! action goes through `shared::robot::ActionPipeline` (clip, scale, rate limit) exactly as in the simulator.
//! When the observation has a range scan, the last usable laser scan, resampled by [`crate::scan`], fills it.
//! Between inputs the loop sleeps on the input channel until the next safety deadline, so a stale state or a
//! missing action stops the robot on time even when nothing arrives. When the actor misses its deadline the
//! bridge runs iceoryx2's dead-node detection: a dead actor is reported, cleaned up, and the next actor that
//! answers resumes the driving.

use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use protocol::{ActionInlet, BatchHeader, ObservationOutlet, Role, RunName, RunNode, StepPorts};
use shared::observation::Readings;
use shared::robot::{ActionPipeline, RobotState};
use shared::shield::{self, Shield};
use shared::task::{SuccessTest, outside_workspace};

use crate::command::RobotCommand;
use crate::config::BridgeConfig;
use crate::pacing::{ControlClock, Pace};
use crate::robot_state::{Episode, FrontJoints, Goal, Odometry, robot_state};
use crate::robot_link::{GoalInput, RobotInput, RobotLink};
use crate::safety::{Fault, Limits, Safety, Transition, Verdict};
use crate::scan::{ScanError, ScanResampler};

/// The longest the loop sleeps without looking at signals.
const IDLE_WAKE: Duration = Duration::from_millis(100);

/// Lines on stderr, prefixed with the run: for the operator and the tests.
pub struct Log {
    run: String,
}

impl Log {
    pub fn new(run: &RunName) -> Self {
        Self {
            run: run.as_str().to_string(),
        }
    }

    pub fn say(&self, message: &str) {
        eprintln!("bridge-proc [{}]: {message}", self.run);
    }
}

/// The iceoryx2 side: the two streams the simulator would use, and the run's node. Fields drop in order: the
/// ports before the node, as `RunNode` requires.
struct ActorSide {
    observations: ObservationOutlet,
    actions: ActionInlet,
    node: RunNode,
}

/// The loop's state.
struct Bridge {
    config: BridgeConfig,
    log: Log,
    origin: Instant,
    pipeline: ActionPipeline,
    /// `[shield]`: slows a command whose motion would bring the footprint to a return of the last scan.
    shield: Option<Shield>,
    safety: Safety,
    clock: ControlClock,
    odometry: Option<Odometry>,
    joints: Option<FrontJoints>,
    /// The last usable scan's ranges on the layout's beams; empty until one came (or without a range scan).
    ranges: Vec<f64>,
    /// Whether the observation has a range scan, so a scan is part of the robot's state.
    needs_scan: bool,
    /// Why scans are being ignored, logged when it starts or changes, not for every scan.
    scan_failing: Option<String>,
    episode: Option<Episode>,
    /// A goal from the command line, relative to the robot, started once the robot's state is known.
    pending_goal: Option<Goal>,
    seq: u64,
    steps: u64,
    /// Steering angles last commanded, held by a per-joint stop.
    last_steer: [f64; 4],
    /// A send failure is logged once until sends work again.
    send_failing: bool,
    /// Whether the first complete robot state was reported.
    state_seen: bool,
}

/// Runs the bridge until SIGINT / SIGTERM. `goal`: a goal relative to the robot from the command line.
pub fn run(config: BridgeConfig, run: RunName, goal: Option<Goal>) -> Result<()> {
    let log = Log::new(&run);
    // Before any thread starts, and inherited: the ROS client's and DDS's threads carry the commands too.
    let priority = config.safety.realtime_priority;
    protocol::process::request_realtime_priority_inherited(priority)
        .map_err(|e| anyhow::anyhow!("safety.realtime_priority = {priority}: {e}"))?;
    // A stalled actor must never block the loop: a send that cannot be delivered within one period fails.
    let mut protocol = config.protocol.clone();
    protocol.send_timeout_ms = (config.robot.dt * 1e3).ceil().max(1.0) as u64;
    protocol.observation_len = config.task.observation.len();
    let node = RunNode::open(&run, Role::Bridge, &protocol)?;
    let StepPorts {
        observations,
        actions,
    } = StepPorts::open(&node)?;
    let actor = ActorSide {
        observations,
        actions,
        node,
    };
    if protocol.num_envs != 1 {
        bail!(
            "protocol.num_envs = {}: the bridge drives one robot, set it to 1",
            protocol.num_envs
        );
    }
    let resampler = config
        .task
        .observation
        .scan()
        .map(|geometry| ScanResampler::new(*geometry, config.ros.scan_offset.into()));
    let mut safety = Safety::new(Limits {
        action_timeout: config.action_timeout(),
        state_timeout: config.state_timeout(),
    });
    let scans = match &resampler {
        Some(r) => {
            safety.watch_scan(&format!("scan on {}", config.ros.scan_topic));
            let g = r.geometry();
            format!(
                ", scans {} (laser at {:?} in {}, onto {} beams over {} deg)",
                config.ros.scan_topic, config.ros.scan_offset, config.ros.base_frame, g.beams, g.fov_deg
            )
        }
        None => String::new(),
    };
    let needs_scan = resampler.is_some();
    let (ros, inputs) = RobotLink::start(&config.ros, resampler)?;
    log.say(&format!(
        "connected to {}; odometry {}, joint states {}{scans}, commands {} ({:?}); goals on {:?} / {:?}; {}",
        config.ros.describe_graph(),
        config.ros.odom_topic,
        config.ros.joint_states_topic,
        config.ros.cmd_topic,
        config.ros.command,
        config.ros.goal_pose_topic,
        config.ros.goal_point_topic,
        protocol::process::describe(priority),
    ));
    let mut bridge = Bridge {
        pipeline: ActionPipeline::new(config.robot),
        shield: Shield::of_config(&config.run_config()),
        safety,
        clock: ControlClock::new(config.robot.dt),
        config,
        log,
        origin: Instant::now(),
        odometry: None,
        joints: None,
        ranges: Vec::new(),
        needs_scan,
        scan_failing: None,
        episode: None,
        pending_goal: goal,
        seq: 0,
        steps: 0,
        last_steer: [0.0; 4],
        send_failing: false,
        state_seen: false,
    };
    let result = bridge.serve(&actor, &ros, &inputs);
    // Whatever ended the loop, the robot is left standing.
    let _ = ros.send(bridge.stop_command());
    let latency = ros.latency();
    if latency.steps > 0 {
        bridge.log.say(&latency.to_string());
    }
    std::thread::sleep(Duration::from_millis(50));
    drop(ros);
    result
}

/// Whether a dead actor's node is removed at once or by the next check (after the stop has gone out).
#[derive(Clone, Copy, PartialEq, Eq)]
enum Cleanup {
    Now,
    Later,
}

impl Bridge {
    fn now(&self) -> Duration {
        self.origin.elapsed()
    }

    fn since_origin(&self, at: Instant) -> Duration {
        at.saturating_duration_since(self.origin)
    }

    fn stop_command(&self) -> RobotCommand {
        RobotCommand::stop(self.config.ros.command, self.last_steer)
    }

    fn serve(
        &mut self,
        actor: &ActorSide,
        ros: &RobotLink,
        inputs: &Receiver<RobotInput>,
    ) -> Result<()> {
        loop {
            if protocol::signals::stop_requested().is_some() {
                self.log
                    .say("stopping on a signal; robot commanded to zero speed");
                return Ok(());
            }
            let now = self.now();
            let timeout = self
                .safety
                .next_deadline()
                .map(|d| d.saturating_sub(now))
                .unwrap_or(IDLE_WAKE)
                .min(IDLE_WAKE);
            match inputs.recv_timeout(timeout) {
                Ok(input) => self.handle(input, actor, ros)?,
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => bail!("the ROS node stopped"),
            }
            self.enforce(ros)?;
        }
    }

    fn handle(&mut self, input: RobotInput, actor: &ActorSide, ros: &RobotLink) -> Result<()> {
        match input {
            RobotInput::Odometry {
                at,
                stamp,
                odometry,
            } => {
                let arrival = self.since_origin(at);
                self.safety.on_odometry(arrival);
                self.odometry = Some(odometry);
                self.start_pending_goal();
                let pace = self.clock.pace(stamp, arrival.as_secs_f64());
                if let Pace::StepAfterJump { jump } = pace {
                    self.log.say(&format!(
                        "warning: the odometry clock jumped {} {:.3} s (stamp {stamp:.3} s); control steps \
                         restarted from this message",
                        if jump < 0.0 { "back" } else { "forward" },
                        jump.abs()
                    ));
                }
                if self.episode.is_some() && pace.is_step() {
                    self.step(actor, ros, at)?;
                }
            }
            RobotInput::Joints { at, joints } => match joints {
                Ok(j) => {
                    self.safety.on_joint_states(self.since_origin(at));
                    self.joints = Some(j);
                    self.start_pending_goal();
                }
                // Not fresh state: the staleness rule stops the robot if this persists.
                Err(e) => self.log.say(&format!("joint states ignored: {e}")),
            },
            RobotInput::Scan { at, ranges } => self.on_scan(at, ranges)?,
            RobotInput::Goal(goal) => self.set_goal(&goal),
            RobotInput::Master { up: false, detail } => self.log.say(&format!(
                "warning: {detail}; the robot's topics keep flowing between the nodes already connected, but no \
                 node can connect to the bridge until the master is back"
            )),
            RobotInput::Master { up: true, detail } => self.log.say(&format!(
                "{detail}; the bridge registered with the master that was lost: restart the bridge for nodes \
                 started since then to find its topics"
            )),
            RobotInput::Publishers { up: false, detail } => self.log.say(&format!(
                "warning: {detail}; the robot stops when its data is older than safety.state_timeout_ms, and \
                 drives on when it is back"
            )),
            RobotInput::Publishers { up: true, detail } => self.log.say(&detail),
            RobotInput::Notice(message) => self.log.say(&message),
            RobotInput::Error(e) => self.log.say(&format!("ROS: {e}")),
        }
        Ok(())
    }

    /// A usable scan becomes the observation's; a faulty one is no scan (logged when the fault starts or changes;
    /// the staleness rule stops the robot if no usable one follows). A laser that cannot cover the layout's beams
    /// ends the bridge: the policy's observation does not fit this robot.
    fn on_scan(&mut self, at: Instant, ranges: Result<Vec<f64>, ScanError>) -> Result<()> {
        let topic = &self.config.ros.scan_topic;
        match ranges {
            Ok(ranges) => {
                self.safety.on_scan(self.since_origin(at));
                self.ranges = ranges;
                if self.scan_failing.take().is_some() {
                    self.log.say(&format!("scans on {topic} are usable again"));
                }
                self.start_pending_goal();
            }
            Err(e @ ScanError::Uncovered { .. }) => bail!(
                "the laser on {topic} (ros.scan_topic) cannot give the observation's range_scan: {e}; drive it \
                 with a policy whose range_scan the laser covers (task.observation), or correct ros.scan_offset"
            ),
            Err(e) => {
                let why = e.to_string();
                if self.scan_failing.as_deref() != Some(why.as_str()) {
                    self.log.say(&format!(
                        "scan on {topic} ignored: {why}; the robot stops if no usable scan comes within \
                         safety.state_timeout_ms"
                    ));
                    self.scan_failing = Some(why);
                }
            }
        }
        Ok(())
    }

    /// The robot's state, once all that the observation needs has come: odometry, joint states, and a scan when
    /// the observation has one.
    fn robot(&self) -> Option<RobotState> {
        if self.needs_scan && self.ranges.is_empty() {
            return None;
        }
        Some(robot_state(self.odometry.as_ref()?, self.joints.as_ref()?))
    }

    /// What [`Bridge::robot`] waits for, for the log.
    fn state_parts(&self) -> &'static str {
        if self.needs_scan {
            "odometry, joint states and a scan"
        } else {
            "odometry and joint states"
        }
    }

    fn start_pending_goal(&mut self) {
        if !self.state_seen && self.robot().is_some() {
            self.state_seen = true;
            self.log
                .say(&format!("robot state received ({})", self.state_parts()));
        }
        if let (Some(goal), Some(robot)) = (self.pending_goal, self.robot()) {
            self.pending_goal = None;
            if let Some(goal) = self.goal_for_task(goal, "the command line") {
                self.begin(Episode::relative(&robot, goal), "the command line");
            }
        }
    }

    /// The goal as the task needs it ([`Goal::for_task`]); `None`, and a log line, when refused.
    fn goal_for_task(&self, goal: Goal, source: &str) -> Option<Goal> {
        goal.for_task(self.config.task.goal)
            .map_err(|why| self.log.say(&format!("{why}; ignored (from {source})")))
            .ok()
    }

    fn set_goal(&mut self, goal: &GoalInput) {
        let Some(robot) = self.robot() else {
            self.log.say(&format!(
                "goal ({}, {}) on {} ignored: no robot state yet ({} needed)",
                goal.x,
                goal.y,
                goal.topic,
                self.state_parts()
            ));
            return;
        };
        let given = Goal {
            position: [goal.x, goal.y],
            heading: goal.heading,
        };
        if !given.is_finite() {
            self.log.say(&format!(
                "goal ({}, {}, heading {:?}) on {} ignored: not finite",
                goal.x, goal.y, goal.heading, goal.topic
            ));
            return;
        }
        let Some(given) = self.goal_for_task(given, &goal.topic) else {
            return;
        };
        let ros = &self.config.ros;
        let episode = if goal.frame_id.is_empty() || goal.frame_id == ros.base_frame {
            Episode::relative(&robot, given)
        } else if goal.frame_id == ros.odom_frame {
            Episode::world(&robot, given)
        } else {
            self.log.say(&format!(
                "goal on {} ignored: frame {:?} is neither ros.base_frame {:?} nor ros.odom_frame {:?}",
                goal.topic, goal.frame_id, ros.base_frame, ros.odom_frame
            ));
            return;
        };
        self.begin(episode, &goal.topic.clone());
    }

    fn begin(&mut self, episode: Episode, source: &str) {
        let half = self.config.task.goal_half_size;
        if episode.goal[0].abs() > half || episode.goal[1].abs() > half {
            self.log.say(&format!(
                "goal ({:.3}, {:.3}) m from {source} refused: outside the trained goal square of half size \
                 task.goal_half_size = {half} m",
                episode.goal[0], episode.goal[1]
            ));
            return;
        }
        let heading = match episode.goal_heading {
            Some(h) => format!(", heading {h:.3} rad"),
            None => String::new(),
        };
        self.log.say(&format!(
            "new goal from {source}: ({:.3}, {:.3}) m{heading} in the robot's frame",
            episode.goal[0], episode.goal[1]
        ));
        self.episode = Some(episode);
        self.clock.restart();
        self.safety.arm(self.now());
    }

    /// Ends the current goal and stands the robot still.
    fn finish(&mut self, ros: &RobotLink, message: String) -> Result<()> {
        self.log.say(&message);
        self.episode = None;
        self.safety.disarm();
        self.pipeline.reset();
        ros.send(self.stop_command())
    }

    /// One control step, started by the odometry that arrived `odometry_at`.
    fn step(&mut self, actor: &ActorSide, ros: &RobotLink, odometry_at: Instant) -> Result<()> {
        let (Some(robot), Some(episode)) = (self.robot(), self.episode) else {
            return Ok(());
        };
        let task = &self.config.task;
        let error = episode.error(&robot);
        let distance = error.distance;
        let local = episode.local_state(&robot);
        let steps = episode.steps;
        let speed = local.vx.hypot(local.vy);
        let at_goal = distance.is_finite() && SuccessTest::of(task).reached(&error, speed);
        let held = if at_goal { episode.held + 1 } else { 0 };
        if held >= task.hold_steps {
            let heading = match episode.goal_heading {
                Some(_) => format!(", heading error {:.3} rad < {} rad", error.heading.abs(), task.heading_th),
                None => String::new(),
            };
            return self.finish(
                ros,
                format!(
                    "goal reached: d = {distance:.3} m < d_th = {} m{heading} after {steps} steps; robot stopped",
                    task.d_th
                ),
            );
        }
        if steps >= task.max_episode_steps {
            return self.finish(
                ros,
                format!(
                    "goal not reached within task.max_episode_steps = {} steps (d = {distance:.3} m); robot stopped",
                    task.max_episode_steps
                ),
            );
        }
        if outside_workspace([local.x, local.y], task.workspace_half_size) {
            return self.finish(
                ros,
                format!(
                    "robot left the workspace (half size task.workspace_half_size = {} m) at ({:.2}, {:.2}); \
                     goal abandoned, robot stopped",
                    task.workspace_half_size, local.x, local.y
                ),
            );
        }
        if let Some(active) = self.episode.as_mut() {
            active.steps += 1;
            active.held = held;
        }
        let readings = Readings {
            previous_command: self.pipeline.previous(),
            ranges: &self.ranges,
        };
        let observation = match episode.observation(&task.observation, &robot, &readings) {
            Ok(o) => {
                self.safety.on_good_observation();
                o
            }
            Err(e) => {
                self.safety.on_bad_observation(e.to_string());
                return self.command_for_verdict(ros);
            }
        };
        self.seq += 1;
        self.steps += 1;
        let mut header = BatchHeader::new(self.seq);
        header.flags |= BatchHeader::DETERMINISTIC;
        let step = self.steps;
        self.safety.on_observation_sent(self.now());
        let sent = actor
            .observations
            .send_observations(1, header, |_, mut record| {
                record.write(0, step, &observation)
            });
        match sent {
            Ok(_) => self.send_failing = false,
            Err(e) => {
                if !self.send_failing {
                    self.log.say(&format!("observation not delivered: {e}"));
                }
                self.send_failing = true;
            }
        }
        let action = self.await_action(actor)?;
        match action {
            Some(a) => {
                if let Err(fault) = self.safety.on_action(self.now(), a) {
                    self.log.say(&format!("action refused: {fault}"));
                } else if matches!(self.safety.verdict(self.now()), Verdict::Drive) {
                    // A stop that just ended is reported before the first command after it.
                    self.enforce(ros)?;
                    let (cmd, _) =
                        shield::command(&mut self.pipeline, self.shield.as_mut(), a, &self.ranges, robot.steer)?;
                    let command =
                        RobotCommand::of(self.config.ros.command, &cmd, &self.config.robot);
                    if let RobotCommand::Joints(t) = &command {
                        self.last_steer = t.steer;
                    }
                    return ros.send_step(command, odometry_at);
                }
            }
            None => {
                // The stop goes out first; dead-node detection and cleanup take milliseconds.
                self.enforce(ros)?;
                self.check_actor(actor, Cleanup::Now);
            }
        }
        self.command_for_verdict(ros)
    }

    /// While stopped, every step repeats the zero command, so the robot's controller never falls back on an
    /// older one.
    fn command_for_verdict(&mut self, ros: &RobotLink) -> Result<()> {
        self.enforce(ros)?;
        if self.safety.armed() && matches!(self.safety.verdict(self.now()), Verdict::Stop(_)) {
            ros.send(self.stop_command())?;
        }
        Ok(())
    }

    /// The answer to observation `self.seq`, waiting at most until the action deadline (while driving) or half a
    /// period (while stopped: a returning actor is noticed without holding up the loop). An answer half a period
    /// late sends the bridge looking for a dead actor at once: a killed one then stops the robot within about 1.5
    /// periods of its death, well inside the action timeout that a live but slow actor still gets in full.
    fn await_action(&mut self, actor: &ActorSide) -> Result<Option<[f32; 2]>> {
        let now = self.now();
        let wait = match self.safety.verdict(now) {
            Verdict::Drive => self
                .safety
                .next_deadline()
                .map(|d| d.saturating_sub(now))
                .unwrap_or_default(),
            Verdict::Stop(_) => self.config.period() / 2,
        };
        let start = Instant::now();
        let deadline = start + wait;
        let mut look_for_death = Some(start + self.config.period() / 2).filter(|at| *at < deadline);
        loop {
            let until = look_for_death.map_or(deadline, |at| at.min(deadline));
            let left = until.saturating_duration_since(Instant::now());
            let Some(sample) = actor
                .actions
                .receive_within(left)
                .context("receiving actions")?
            else {
                // Found dead, the step stops the robot first and cleans up after (the cleanup takes milliseconds).
                if look_for_death.take().is_some() && !self.check_actor(actor, Cleanup::Later) {
                    continue;
                }
                return Ok(None);
            };
            let header = *sample.user_header();
            // Answers to earlier observations (a slow actor catching up) are dropped.
            if header.seq == self.seq
                && let Some(record) = sample.payload().first()
            {
                return Ok(Some(record.action));
            }
        }
    }

    /// The actor is late: is it dead (true: reported to the safety rules)? iceoryx2 keeps a killed process's node
    /// until someone cleans it up; the bridge does (`Cleanup::Now`), which also frees the observation queue the
    /// dead actor held.
    fn check_actor(&mut self, actor: &ActorSide, cleanup: Cleanup) -> bool {
        let events = actor.actions.take_events().unwrap_or_default();
        let dead: Vec<String> = actor
            .node
            .dead_peers()
            .into_iter()
            .filter(|n| n.starts_with(Role::Actor.as_str()))
            .collect();
        if !dead.is_empty() {
            if cleanup == Cleanup::Now {
                actor.node.cleanup_dead_peers();
            }
            self.safety.on_actor_dead(format!("node(s) {dead:?} dead (iceoryx2 dead-node detection)"));
            true
        } else if events.peers_died > 0 {
            self.safety
                .on_actor_dead("another process cleaned up a dead actor node".to_string());
            true
        } else {
            false
        }
    }

    /// Applies the verdict: a new stop commands zero speed at once and says why; a resume says so.
    fn enforce(&mut self, ros: &RobotLink) -> Result<()> {
        let now = self.now();
        let (_, transition) = self.safety.update(now);
        match transition {
            Some(Transition::Stopped(fault)) => {
                self.pipeline.reset();
                ros.send(self.stop_command())?;
                self.log.say(&format!(
                    "STOP: {fault}; zero speed commanded{}",
                    hint(&fault, self.state_parts())
                ));
            }
            Some(Transition::Resumed) => self.log.say("resuming: actions are on time again"),
            None => {}
        }
        Ok(())
    }
}

/// What ends a stop, for its log line; `state`: what the robot's state is made of.
fn hint(fault: &Fault, state: &str) -> String {
    match fault {
        Fault::NoAction { .. } | Fault::ActorDead { .. } => "; waiting for an actor to answer".to_string(),
        Fault::StaleState { .. } | Fault::NoControlStep { .. } => format!("; waiting for fresh {state}"),
        _ => String::new(),
    }
}
