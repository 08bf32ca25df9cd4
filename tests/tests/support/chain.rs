//! The steps of the chain tests with a real ROS peer that do not depend on the ROS version: a policy trained for
//! them, goals driven to through the whole chain, a SIGKILLed actor timed to the robot's zero command and a new
//! one resuming, joint states that stop coming, and the robot's clock jumping. `ros_chain.rs` runs them against
//! ROS 1 (rospy), `ros2_chain.rs` against ROS 2 (Eclipse Cyclone DDS); the stand-ins speak one protocol
//! (`standin.py`).

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use learner_proc::any_agent::AnyAgent;
use learner_proc::train_loop::{GoalSource, LoopSettings, TrainLoop};
use pipeline_tests::Proc;
use shared::config::Config;
use shared::env::Env;
use shared::rewards::RewardKind;
use shared::robot::KinematicPlant;

use super::ros::{parse, wall_seconds};

pub const TRAIN_STEPS: u64 = 12_000;
pub const D_TH: f64 = 0.2;
/// Goals of the chain test, relative to the robot when set: inside the training box.
pub const GOALS: [[f64; 2]; 3] = [[0.9, 0.1], [0.7, -0.2], [1.1, 0.0]];
/// How long one goal may take in wall time (300 steps at 40 Hz is 7.5 s).
pub const GOAL_WAIT: Duration = Duration::from_secs(15);
/// What scheduling, the ROS transport and the stand-in's Python may add to the bridge's stop for stale or
/// non-finite state on a busy 2-core machine, in control periods (measured: 2-7 ms past the state timeout).
pub const ALLOWANCE_PERIODS: u32 = 1;
/// What the ROS transport and the stand-in's Python add to a dead actor's stop, which the bridge itself sends
/// about 1.5 periods after the kill at worst (it looks for a dead actor half a period into an unanswered step):
/// measured 37-44 ms in all from the kill on a loaded 2-core machine, against the 2 periods asked for.
pub const KILL_TRANSPORT_ALLOWANCE: Duration = Duration::from_millis(10);
/// safety.state_timeout_ms of the bridge (its default).
pub const STATE_TIMEOUT_MS: u64 = 100;

/// The bridge's config for the chain tests, after `ros`'s own lines.
pub fn bridge_config(ros: &str) -> String {
    format!(
        "{ros}[task]\nd_th = {D_TH}\nmax_episode_steps = 300\n[safety]\nstate_timeout_ms = {STATE_TIMEOUT_MS}\n"
    )
}

/// Trains the chain tests' policy in-process on the kinematic env (the learner's quick recipe: goals ahead of the
/// robot in x in [0.6, 1.2] m, y in [-0.25, 0.25] m, d_th = 0.2 m) and exports it to `path`.
pub fn train_policy(path: &Path) {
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

pub fn last_state(standin: &Proc) -> Vec<f64> {
    standin
        .seen()
        .iter()
        .rev()
        .find_map(|l| parse(l, "state"))
        .expect("the stand-in reported its state")
}

/// The lines taken in from `proc` after the last one containing `from`.
pub fn lines_after<'a>(proc: &'a Proc, from: &str) -> &'a [String] {
    let seen = proc.seen();
    let start = seen.iter().rposition(|l| l.contains(from)).expect("the line was seen");
    &seen[start + 1..]
}

/// `actor-proc serve` of `run` with `policy`, through `wrap` (a network namespace, say), once it serves.
pub fn spawn_actor(wrap: &[String], run: &str, policy: &Path) -> Proc {
    let actor_exe = pipeline_tests::workspace_binary("actor-proc");
    let mut c = match wrap.split_first() {
        Some((program, args)) => {
            let mut c = Command::new(program);
            c.args(args).arg(&actor_exe);
            c
        }
        None => Command::new(&actor_exe),
    };
    c.args(["serve", "--run", run, "--deterministic", "--policy"]).arg(policy);
    let mut p = Proc::spawn_command("actor-proc", c);
    p.wait_for_next("serving", Duration::from_secs(20));
    p
}

/// Goals through the whole chain: ROS goal topic -> bridge -> actor -> bridge -> cmd_vel -> stand-in, each
/// reached as the bridge says and as the stand-in's own pose agrees.
pub fn reach_goals(bridge: &mut Proc, standin: &mut Proc, period: Duration) {
    for goal in GOALS {
        standin.say(&format!("goal {} {}", goal[0], goal[1]));
        let published = standin.wait_for_next("goal ", Duration::from_secs(15));
        let world = parse(&published, "goal").unwrap();
        bridge.wait_for_next("new goal", Duration::from_secs(5));
        let reached = bridge.wait_for_next("goal ", GOAL_WAIT);
        assert!(reached.contains("goal reached"), "goal {goal:?}: {reached}");
        std::thread::sleep(4 * period);
        standin.drain();
        let state = last_state(standin);
        let d = (state[1] - world[1]).hypot(state[2] - world[2]);
        eprintln!("goal {goal:?}: {reached}; the stand-in's own distance to it {d:.3} m");
        // The robot stops within one step of the success test: one step at top speed is 1.7 cm.
        assert!(
            d < D_TH + 0.02,
            "stand-in at {state:?}, goal {world:?}: d = {d}"
        );
    }
}

/// The first zero command the stand-in received at or after `since` (wall time, s): its line's numbers.
fn first_zero_command(standin: &Proc, since: f64) -> Option<Vec<f64>> {
    standin
        .seen()
        .iter()
        .filter_map(|l| parse(l, "cmd"))
        .find(|c| c[0] >= since && c[1] == 0.0 && c[2] == 0.0)
}

/// SIGKILLs the actor while the robot drives: the bridge finds it dead half a period into the first unanswered
/// step (not at the 2-period action timeout) and the stand-in sees a zero command within 2 periods of the kill
/// (plus the transport's allowance), then only zero commands; a new actor (from `respawn`) resumes the drive to
/// the goal.
/// Returns the new actor and the kill-to-zero time.
pub fn kill_actor_and_resume(
    bridge: &mut Proc,
    standin: &mut Proc,
    mut actor: Proc,
    period: Duration,
    respawn: impl FnOnce() -> Proc,
) -> (Proc, Duration) {
    let allowance = KILL_TRANSPORT_ALLOWANCE;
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
    assert!(
        stop.contains("actor dead"),
        "a killed actor is found dead before the action timeout: {stop}"
    );
    std::thread::sleep(Duration::from_millis(200));
    standin.drain();
    let first_zero = first_zero_command(standin, killed_at).expect("a zero command after the kill");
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
    let actor = respawn();
    bridge.wait_for_next("resuming", Duration::from_secs(5));
    let reached = bridge.wait_for_next("goal ", GOAL_WAIT);
    assert!(
        reached.contains("goal reached"),
        "after the restart: {reached}"
    );
    (actor, latency)
}

/// A robot whose joint states stop coming (driver hung) while odometry goes on: zero command once they are older
/// than safety.state_timeout_ms, measured from the last ones the stand-in published; driving resumes with them.
/// Returns the last-joint-states-to-zero time.
pub fn hung_joint_states(bridge: &mut Proc, standin: &mut Proc, period: Duration) -> Duration {
    let allowance = ALLOWANCE_PERIODS * period;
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
    let first_zero =
        first_zero_command(standin, last_state_at).expect("a zero command after the joint states stopped");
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
    age
}

/// The robot's odometry turns NaN (a diverged filter) for 0.3 s while it drives: the bridge stops it, naming the
/// non-finite value, within one control step of the first NaN message (plus the allowance), commands only zero
/// while it lasts, and drives to the goal once the odometry is finite again. Returns the first-NaN-to-zero time.
pub fn non_finite_odometry(bridge: &mut Proc, standin: &mut Proc, period: Duration) -> Duration {
    let allowance = ALLOWANCE_PERIODS * period;
    standin.say("goal 1.0 -0.1");
    bridge.wait_for_next("new goal", Duration::from_secs(15));
    std::thread::sleep(Duration::from_millis(500));
    standin.say("nan_odometry 0.3");
    let started = parse(&standin.wait_for_next("nan_started", Duration::from_secs(2)), "nan_started").unwrap()[0];
    let stop = bridge.wait_for_next("STOP", Duration::from_secs(2));
    eprintln!("{stop}");
    assert!(stop.contains("non-finite observation"), "{stop}");
    let ended = parse(&standin.wait_for_next("nan_ended", Duration::from_secs(2)), "nan_ended").unwrap()[0];
    bridge.wait_for_next("resuming", Duration::from_secs(5));
    standin.drain();
    let first_zero = first_zero_command(standin, started).expect("a zero command after the NaN odometry");
    let delay = Duration::from_secs_f64(first_zero[0] - started);
    eprintln!("first NaN odometry -> zero command on the stand-in: {:.1} ms", delay.as_secs_f64() * 1e3);
    assert!(delay <= period + allowance, "zero command {delay:?} after the first NaN odometry");
    let during: Vec<Vec<f64>> = standin
        .seen()
        .iter()
        .filter_map(|l| parse(l, "cmd"))
        .filter(|c| c[0] > first_zero[0] && c[0] < ended)
        .collect();
    assert!(during.iter().all(|c| c[1] == 0.0 && c[2] == 0.0), "only zero commands on NaN odometry: {during:?}");
    let reached = bridge.wait_for_next("goal ", GOAL_WAIT);
    assert!(reached.contains("goal reached"), "after the NaN odometry: {reached}");
    delay
}

/// The robot's clock jumps back 10 s, then forward 10 s, while it drives: each time the bridge warns and steps
/// again at once (no stop for want of a control step), and the goal is reached.
pub fn clock_jumps(bridge: &mut Proc, standin: &mut Proc) {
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
    let stops: Vec<&String> = lines_after(bridge, "jumped back")
        .iter()
        .filter(|l| l.contains("STOP"))
        .collect();
    assert!(stops.is_empty(), "the bridge stopped after the clock jumped: {stops:?}");
}
