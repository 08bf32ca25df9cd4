//! The whole chain with a real ROS 2 peer: Eclipse Cyclone DDS, an implementation independent of the bridge's
//! RustDDS, runs the RR100's stand-in (`robot_standin_ros2.py`: the project's kinematic model behind the robot's
//! ROS 2 topics, on a simulator's `/clock`), with the bridge (`ros.version = 2`, `use_sim_time`) and the real
//! `actor-proc --policy FILE`, all in a network namespace the test makes, so DDS discovery stays off the host's
//! network.
//!
//! The steps the ROS 1 test has (`support/chain.rs`): goals reached through the chain, a SIGKILLed actor timed to
//! the zero command and a new one resuming, joint states that stop, the robot's clock jumping. Then what ROS 2
//! has instead of a master: the robot's node SIGKILLed while it drives (the robot stops on stale state, the
//! bridge reports the publishers lost) and a new one found and driven to a goal.
//!
//! Needs root (or CAP_SYS_ADMIN) for the namespace, the `cyclonedds` Python package (scripts/install-deps.sh),
//! and the release binaries of actor-proc and bridge-proc, as `scripts/test.sh` builds them.

use std::time::Duration;

use pipeline_tests::{ScratchDir, assert_shm_clean, unique_run};
use shared::robot::RobotParams;

#[path = "support/ros.rs"]
#[allow(dead_code)]
mod ros;
#[path = "support/chain.rs"]
mod chain;
#[path = "support/ros2.rs"]
#[allow(dead_code)]
mod ros2;
use ros2::{Netns, require_cyclone, spawn_bridge, spawn_standin};

/// The DDS domain of the test (any: the namespace holds nobody else).
const DOMAIN: u16 = 17;
/// The stand-in's simulated clock starts here (s), far from the wall clock the bridge runs on.
const SIM_TIME_START: &str = "1000";

#[test]
fn a_trained_policy_drives_the_ros2_robot_and_every_fault_stops_it() {
    require_cyclone();
    let run = unique_run("bridge2");
    let scratch = ScratchDir::new(&run);
    let dir = scratch.path();
    let ns = Netns::create(run.as_str());
    let policy = dir.join("policy.safetensors");
    chain::train_policy(&policy);

    let params = RobotParams::default();
    let period = Duration::from_secs_f64(params.dt);
    let actor = chain::spawn_actor(&ns.wrap(), run.as_str(), &policy);
    let config = dir.join("bridge.toml");
    std::fs::write(
        &config,
        chain::bridge_config(&format!("[ros]\nversion = 2\ndomain_id = {DOMAIN}\nuse_sim_time = true\n")),
    )
    .unwrap();
    let mut bridge = spawn_bridge(&ns, run.as_str(), &config);
    bridge.wait_for_next("waiting for a simulator's time", Duration::from_secs(5));
    let standin_args = ["--sim-time", SIM_TIME_START].map(String::from);
    let mut standin = spawn_standin(&ns, DOMAIN, &params, &standin_args);
    // In whichever order they come.
    for line in ["/clock received", "robot state received", "robot found"] {
        bridge.wait_for_line(line, Duration::from_secs(20));
    }

    chain::reach_goals(&mut bridge, &mut standin, period);
    // rviz2's "Publish Point" goal.
    standin.say("goal_point 0.8 0.15");
    bridge.wait_for_next("new goal", Duration::from_secs(15));
    let reached = bridge.wait_for_next("goal ", chain::GOAL_WAIT);
    assert!(reached.contains("goal reached"), "point goal: {reached}");

    let (mut actor, _) = chain::kill_actor_and_resume(&mut bridge, &mut standin, actor, period, || {
        chain::spawn_actor(&ns.wrap(), run.as_str(), &policy)
    });
    chain::hung_joint_states(&mut bridge, &mut standin, period);
    chain::non_finite_odometry(&mut bridge, &mut standin, period);
    chain::clock_jumps(&mut bridge, &mut standin);

    // The robot's node dies while it drives: no data, so the robot is stopped at once (no odometry to step on, or
    // stale state, whichever rule fires first), and the lost publishers are reported when DDS discovery drops
    // them (the stand-in's lease is 1 s).
    standin.say("goal 1.1 0.0");
    bridge.wait_for_next("new goal", Duration::from_secs(15));
    std::thread::sleep(Duration::from_millis(500));
    standin.kill();
    let stop = bridge.wait_for_next("STOP", Duration::from_secs(2));
    assert!(stop.contains("stale robot state") || stop.contains("no odometry"), "{stop}");
    let lost = bridge.wait_for_next("robot lost", Duration::from_secs(5));
    eprintln!("{lost}");
    // A new robot node (its odometry restarts at the origin, its clock at the start) is found and driven: the
    // goal set before the loss ends as the pose jumps (the robot is off in the old odometry's frame) and a new one
    // is reached.
    let mut standin = spawn_standin(&ns, DOMAIN, &params, &standin_args);
    let found = bridge.wait_for_next("robot found", Duration::from_secs(20));
    eprintln!("{found}");
    standin.say("goal 0.9 -0.1");
    bridge.wait_for_next("new goal", Duration::from_secs(15));
    let reached = bridge.wait_for_next("goal ", chain::GOAL_WAIT);
    assert!(reached.contains("goal reached"), "with the new robot node: {reached}");

    // Ctrl-C ends both cleanly, the bridge reports its command latency, and the run leaves nothing in shared
    // memory (the killed actor was cleaned up).
    bridge.interrupt();
    bridge.wait_for_next("stopping on a signal", Duration::from_secs(5));
    let latency = bridge.wait_for_next("command latency", Duration::from_secs(5));
    eprintln!("{latency}");
    bridge.wait_exit(Duration::from_secs(5));
    actor.interrupt();
    actor.wait_exit(Duration::from_secs(5));
    assert_shm_clean(&run);
    standin.say("quit");
}
