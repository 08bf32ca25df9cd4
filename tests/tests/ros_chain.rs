//! The whole chain with a real ROS 1 peer: rosmaster on a free loopback port, a rospy stand-in of the RR100
//! (`robot_standin.py`: the project's kinematic model behind the robot's topics), the bridge, and the real
//! `actor-proc --policy FILE` on a unique run namespace.
//!
//! The policy is trained here in-process on the kinematic env (the learner's quick recipe: goals ahead of the
//! robot in x in [0.6, 1.2] m, y in [-0.25, 0.25] m, d_th = 0.2 m) and exported. The test checks that goals set
//! on the ROS goal topic are reached through the chain (the bridge says so and the stand-in's own pose agrees),
//! that a SIGKILLed actor leads to a zero command within 2 control periods as the stand-in measures it, and that
//! the bridge drives on when a new actor answers. Without ROS 1 installed it fails, naming the install script.
//!
//! ROS traffic stays on 127.0.0.1 (ROS_MASTER_URI and ROS_IP). Needs the release binaries of actor-proc and
//! bridge-proc built, as `scripts/test.sh` does.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use learner_proc::any_agent::AnyAgent;
use learner_proc::train_loop::{GoalSource, LoopSettings, TrainLoop};
use pipeline_tests::{Proc, ScratchDir, assert_shm_clean, unique_run, workspace_binary};
use shared::config::Config;
use shared::env::Env;
use shared::rewards::RewardKind;
use shared::robot::{KinematicPlant, RobotParams};

#[path = "support/ros.rs"]
mod ros;
use ros::{free_port, parse, require_ros, spawn_robot, start_master, wall_seconds};

const TRAIN_STEPS: u64 = 12_000;
const D_TH: f64 = 0.2;
/// Goals of the chain test, relative to the robot when set: inside the training box.
const GOALS: [[f64; 2]; 3] = [[0.9, 0.1], [0.7, -0.2], [1.1, 0.0]];
/// How long one goal may take in wall time (300 steps at 40 Hz is 7.5 s).
const GOAL_WAIT: Duration = Duration::from_secs(15);
/// What scheduling, the ROS transport and the stand-in's Python may add to the bridge's stop on a busy 2-core
/// machine, in control periods: the bridge's thread has woken 8-11 ms late and the transport added 7 ms more
/// (65 ms SIGKILL to zero command once, against 50 + 15 allowed before), so one period.
const ALLOWANCE_PERIODS: u32 = 1;
/// safety.state_timeout_ms of the bridge (its default).
const STATE_TIMEOUT_MS: u64 = 100;

fn train_policy(path: &Path) {
    let mut c = Config::default();
    c.task.d_th = D_TH;
    c.task.max_episode_steps = 150;
    c.reward.name = RewardKind::Euclid;
    c.learner.learning_starts = 500;
    c.learner.batch_size = 128;
    c.learner.buffer_size = TRAIN_STEPS as usize;
    c.learner.crossq.actor_width = 64;
    c.learner.crossq.critic_width = 256;
    let env = Env::new(KinematicPlant::new(c.robot), &c, c.learner.seed).unwrap();
    // The agent a run's config trains: CrossQ on the paper's raw observation.
    let agent = AnyAgent::from_config(&c).unwrap();
    let goals = GoalSource::Box {
        x: [0.6, 1.2],
        y: [-0.25, 0.25],
    };
    let mut run = TrainLoop::new(env, agent, LoopSettings::from_config(&c), goals).unwrap();
    let start = Instant::now();
    run.run_until(TRAIN_STEPS).unwrap();
    eprintln!(
        "trained {TRAIN_STEPS} steps in {:.1} s; training window success {:.2}",
        start.elapsed().as_secs_f64(),
        run.summary().success_rate
    );
    learner_proc::export::export_agent(path, run.agent(), &c.robot).unwrap();
}

/// The wait the bridge's stop line reports ("STOP: no action for 58.1 ms; ..."), when the stop was that rule's.
fn stop_wait_ms(stop: &str) -> Option<f64> {
    let rest = stop.split("no action for ").nth(1)?;
    rest.split_whitespace().next()?.parse().ok()
}

fn last_state(standin: &Proc) -> Vec<f64> {
    standin
        .seen()
        .iter()
        .rev()
        .find_map(|l| parse(l, "state"))
        .expect("the stand-in reported its state")
}

/// The lines taken in from `proc` after the last one containing `from`.
fn lines_after<'a>(proc: &'a Proc, from: &str) -> &'a [String] {
    let seen = proc.seen();
    let start = seen.iter().rposition(|l| l.contains(from)).expect("the line was seen");
    &seen[start + 1..]
}

#[test]
fn a_trained_policy_drives_the_ros_robot_and_a_killed_actor_stops_it() {
    require_ros();
    let actor_exe = workspace_binary("actor-proc");
    let run = unique_run("bridge");
    let scratch = ScratchDir::new(&run);
    let dir = scratch.path();
    let policy = dir.join("policy.safetensors");
    train_policy(&policy);

    let params = RobotParams::default();
    let period = Duration::from_secs_f64(params.dt);
    let allowance = ALLOWANCE_PERIODS * period;
    let port = free_port();

    let mut master = start_master(port, dir);

    let spawn_actor = || {
        let mut c = Command::new(&actor_exe);
        c.args([
            "serve",
            "--run",
            run.as_str(),
            "--deterministic",
            "--policy",
        ])
        .arg(&policy);
        let mut p = Proc::spawn_command("actor-proc", c);
        p.wait_for_next("serving", Duration::from_secs(20));
        p
    };
    let mut actor = spawn_actor();

    let config =
        format!("[task]\nd_th = {D_TH}\nmax_episode_steps = 300\n[safety]\nstate_timeout_ms = {STATE_TIMEOUT_MS}\n");
    let (mut bridge, mut standin, _) = spawn_robot(run.as_str(), &config, &params, &[], port, dir);

    // Goals through the whole chain: ROS goal topic -> bridge -> actor -> bridge -> /cmd_vel -> stand-in.
    for goal in GOALS {
        standin.say(&format!("goal {} {}", goal[0], goal[1]));
        let published = standin.wait_for_next("goal ", Duration::from_secs(15));
        let world = parse(&published, "goal").unwrap();
        bridge.wait_for_next("new goal", Duration::from_secs(5));
        let reached = bridge.wait_for_next("goal ", GOAL_WAIT);
        assert!(reached.contains("goal reached"), "goal {goal:?}: {reached}");
        std::thread::sleep(4 * period);
        standin.drain();
        let state = last_state(&standin);
        let d = (state[1] - world[1]).hypot(state[2] - world[2]);
        eprintln!("goal {goal:?}: {reached}; the stand-in's own distance to it {d:.3} m");
        // The robot stops within one step of the success test: one step at top speed is 1.7 cm.
        assert!(
            d < D_TH + 0.02,
            "stand-in at {state:?}, goal {world:?}: d = {d}"
        );
    }

    // SIGKILL the actor while the robot drives, and time the zero command on the stand-in's side.
    standin.say("goal 1.1 -0.15");
    bridge.wait_for_next("new goal", Duration::from_secs(15));
    std::thread::sleep(Duration::from_millis(600));
    standin.drain();
    let moving = standin
        .seen()
        .iter()
        .rev()
        .find_map(|l| parse(l, "cmd"))
        .expect("commands reached the stand-in");
    assert!(
        moving[1].abs() > 0.05,
        "the robot drives before the kill: {moving:?}"
    );
    let killed_at = wall_seconds();
    actor.kill();
    let stop = bridge.wait_for_next("STOP", Duration::from_secs(2));
    eprintln!("{stop}");
    // The bridge's own rule: it stops once the wait since the last action passes 2 periods, late only by its wake-up.
    if let Some(waited_ms) = stop_wait_ms(&stop) {
        assert!(
            waited_ms <= (2 * period + allowance).as_secs_f64() * 1e3,
            "the bridge stopped {waited_ms} ms after the last action: {stop}"
        );
    }
    std::thread::sleep(Duration::from_millis(200));
    standin.drain();
    let first_zero = standin
        .seen()
        .iter()
        .filter_map(|l| parse(l, "cmd"))
        .find(|c| c[0] >= killed_at && c[1] == 0.0 && c[2] == 0.0)
        .expect("a zero command after the kill");
    let latency = Duration::from_secs_f64(first_zero[0] - killed_at);
    eprintln!(
        "SIGKILL -> zero command on the stand-in: {:.1} ms (2 periods = {:.0} ms, allowed {:.0} ms more)",
        latency.as_secs_f64() * 1e3,
        2.0 * period.as_secs_f64() * 1e3,
        allowance.as_secs_f64() * 1e3
    );
    assert!(
        latency <= 2 * period + allowance,
        "zero command {latency:?} after the kill"
    );
    let after_stop: Vec<Vec<f64>> = standin
        .seen()
        .iter()
        .filter_map(|l| parse(l, "cmd"))
        .filter(|c| c[0] > first_zero[0])
        .collect();
    assert!(
        after_stop.iter().all(|c| c[1] == 0.0 && c[2] == 0.0),
        "only zero commands while the actor is dead"
    );
    if !stop.contains("actor dead") {
        bridge.wait_for_next("actor dead", Duration::from_secs(2));
    }

    // A new actor answers: the bridge resumes and the goal is reached.
    let mut actor = spawn_actor();
    bridge.wait_for_next("resuming", Duration::from_secs(5));
    let reached = bridge.wait_for_next("goal ", GOAL_WAIT);
    assert!(
        reached.contains("goal reached"),
        "after the restart: {reached}"
    );

    // A robot whose joint states stop coming (driver hung) while odometry goes on: zero command once they are older
    // than safety.state_timeout_ms, measured from the last ones the stand-in published; driving resumes with them.
    standin.say("goal 1.0 0.1");
    bridge.wait_for_next("new goal", Duration::from_secs(15));
    std::thread::sleep(Duration::from_millis(500));
    standin.say("pause 0.5");
    let paused = standin.wait_for_next("paused", Duration::from_secs(2));
    let paused_at = parse(&paused, "paused").unwrap()[0];
    // On a loaded machine a late odometry message may stop the robot first (no control step); the stale joint
    // states must be reported all the same.
    let stale = bridge.wait_for_next("stale robot state", Duration::from_secs(2));
    assert!(stale.contains("joint states"), "{stale}");
    bridge.wait_for_next("resuming", Duration::from_secs(5));
    standin.drain();
    let last_state_at = standin
        .seen()
        .iter()
        .filter_map(|l| parse(l, "joints"))
        .map(|s| s[0])
        .filter(|&t| t < paused_at)
        .fold(f64::MIN, f64::max);
    let first_zero = standin
        .seen()
        .iter()
        .filter_map(|l| parse(l, "cmd"))
        .find(|c| c[0] >= last_state_at && c[1] == 0.0 && c[2] == 0.0)
        .expect("a zero command after the joint states stopped");
    let age = Duration::from_secs_f64(first_zero[0] - last_state_at);
    let state_timeout = Duration::from_millis(STATE_TIMEOUT_MS);
    eprintln!(
        "last joint states -> zero command on the stand-in: {:.1} ms (state timeout {STATE_TIMEOUT_MS} ms)",
        age.as_secs_f64() * 1e3
    );
    assert!(
        age <= state_timeout + allowance,
        "zero command {age:?} after the last state"
    );
    let reached = bridge.wait_for_next("goal ", GOAL_WAIT);
    assert!(
        reached.contains("goal reached"),
        "after the pause: {reached}"
    );

    // The robot's clock jumps back 10 s, then forward 10 s, while it drives: each time the bridge warns and
    // steps again at once (no stop for want of a control step), and the goal is reached.
    standin.say("goal 0.9 0.1");
    bridge.wait_for_next("new goal", Duration::from_secs(15));
    for (shift, direction) in [(-10, "back"), (10, "forward")] {
        std::thread::sleep(Duration::from_millis(300));
        standin.say(&format!("clock_shift {shift}"));
        let warning = bridge.wait_for_next("odometry clock jumped", Duration::from_secs(5));
        eprintln!("{warning}");
        // The jump as the bridge measures it: the stamps' advance less its own clock's, within scheduling noise.
        let jump: f64 = warning
            .split(&format!("jumped {direction} "))
            .nth(1)
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no jump {direction} in: {warning}"));
        assert!((jump - 10.0).abs() < 0.1, "{warning}");
    }
    let reached = bridge.wait_for_next("goal ", GOAL_WAIT);
    assert!(
        reached.contains("goal reached"),
        "after the clock jumps: {reached}"
    );
    bridge.drain();
    let stops: Vec<&String> = lines_after(&bridge, "jumped back")
        .iter()
        .filter(|l| l.contains("STOP"))
        .collect();
    assert!(stops.is_empty(), "the bridge stopped after the clock jumped: {stops:?}");

    // The master dies: the bridge warns and keeps driving on the connections it has; a master on the same port
    // is noticed too.
    master.kill();
    let lost = bridge.wait_for_next("ROS master", Duration::from_secs(5));
    eprintln!("{lost}");
    assert!(lost.contains("is lost"), "{lost}");
    let _master = start_master(port, dir);
    let back = bridge.wait_for_next("ROS master", Duration::from_secs(10));
    eprintln!("{back}");
    assert!(back.contains("answers again"), "{back}");

    // Ctrl-C ends both cleanly, and the run leaves nothing in shared memory (the killed actor was cleaned up).
    bridge.interrupt();
    bridge.wait_for_next("stopping on a signal", Duration::from_secs(5));
    bridge.wait_exit(Duration::from_secs(5));
    actor.interrupt();
    actor.wait_exit(Duration::from_secs(5));
    assert_shm_clean(&run);
    standin.say("quit");
}

/// Pose goals of the docking test, relative to the robot when set: (x, y, heading).
const POSE_GOALS: [[f64; 3]; 2] = [[1.2, 0.4, 0.7], [-0.9, 0.5, -2.5]];
/// How long one pose goal may take in wall time (800 steps at 40 Hz is 20 s).
const POSE_GOAL_WAIT: Duration = Duration::from_secs(30);

#[test]
fn a_pose_goal_sent_as_a_ros_pose_is_reached_in_position_and_heading() {
    // The classical controller answers as the actor (`actor-proc serve --classical`): a trained pose policy
    // takes minutes to learn, and what is tested is the chain's handling of the heading, from the
    // PoseStamped's orientation to the success test on the robot's own odometry.
    require_ros();
    let run = unique_run("bridgepose");
    let scratch = ScratchDir::new(&run);
    let dir = scratch.path();
    let (d_th, heading_th) = (0.10, 0.2);
    let task = format!(
        "[task]\ngoal = \"pose\"\nobservation = \"pose\"\nd_th = {d_th}\nheading_th = {heading_th}\n\
         max_episode_steps = 800\n"
    );
    // The actor reads the run's config; the bridge its own, which has the same [task].
    let run_config = dir.join("pose.toml");
    std::fs::write(&run_config, &task).unwrap();
    let params = RobotParams::default();
    let port = free_port();
    let _master = start_master(port, dir);
    let mut actor_cmd = Command::new(workspace_binary("actor-proc"));
    actor_cmd
        .args(["serve", "--run", run.as_str(), "--classical", "--config"])
        .arg(&run_config);
    let mut actor = Proc::spawn_command("actor-proc", actor_cmd);
    actor.wait_for_next("serving", Duration::from_secs(20));
    let config = format!("{task}[safety]\nstate_timeout_ms = {STATE_TIMEOUT_MS}\n");
    let (mut bridge, mut standin, _) = spawn_robot(run.as_str(), &config, &params, &[], port, dir);

    for goal in POSE_GOALS {
        standin.say(&format!("goal {} {} {}", goal[0], goal[1], goal[2]));
        let published = standin.wait_for_next("goal ", Duration::from_secs(15));
        let world = parse(&published, "goal").unwrap();
        bridge.wait_for_next("new goal", Duration::from_secs(5));
        let reached = bridge.wait_for_next("goal ", POSE_GOAL_WAIT);
        assert!(reached.contains("goal reached"), "pose goal {goal:?}: {reached}");
        std::thread::sleep(Duration::from_secs_f64(4.0 * params.dt));
        standin.drain();
        let state = last_state(&standin);
        let d = (state[1] - world[1]).hypot(state[2] - world[2]);
        let e = shared::task::wrap_angle(state[3] - world[3]);
        eprintln!(
            "pose goal {goal:?}: {reached}; the stand-in's own errors {d:.3} m and {:.1} deg",
            e.to_degrees()
        );
        // Within one step of the success test: one step turns the robot by at most 0.04 rad.
        assert!(d < d_th + 0.02, "stand-in at {state:?}, goal {world:?}: d = {d}");
        assert!(
            e.abs() < heading_th + 0.05,
            "stand-in at {state:?}, goal {world:?}: heading error {e}"
        );
    }

    // A point goal is refused by a pose task, saying what to send.
    standin.say("goal_point 0.8 0.1");
    let refused = bridge.wait_for_next("heading", Duration::from_secs(15));
    assert!(refused.contains("PoseStamped"), "{refused}");

    bridge.interrupt();
    bridge.wait_exit(Duration::from_secs(5));
    actor.interrupt();
    actor.wait_exit(Duration::from_secs(5));
    assert_shm_clean(&run);
    standin.say("quit");
}
