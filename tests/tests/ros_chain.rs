//! The whole chain with a real ROS 1 peer: rosmaster on a free loopback port, a rospy stand-in of the RR100
//! (`robot_standin.py`: the project's kinematic model behind the robot's topics), the bridge, and the real
//! `actor-proc --policy FILE` on a unique run namespace.
//!
//! The policy is trained here in-process on the kinematic env (`support/chain.rs`) and exported. The test checks
//! that goals set on the ROS goal topic are reached through the chain (the bridge says so and the stand-in's own
//! pose agrees), that a SIGKILLed actor leads to a zero command within 2 control periods as the stand-in measures
//! it, that the bridge drives on when a new actor answers, and the ROS 1 master's loss. Without ROS 1 installed
//! it fails, naming the install script.
//!
//! ROS traffic stays on 127.0.0.1 (ROS_MASTER_URI and ROS_IP). Needs the release binaries of actor-proc and
//! bridge-proc built, as `scripts/test.sh` does.

use std::process::Command;
use std::time::Duration;

use pipeline_tests::{Proc, ScratchDir, assert_shm_clean, unique_run, workspace_binary};
use shared::robot::RobotParams;

#[path = "support/ros.rs"]
mod ros;
use ros::{free_port, here, parse, require_ros, spawn_robot, start_master};
#[path = "support/chain.rs"]
mod chain;
use chain::{STATE_TIMEOUT_MS, last_state};

#[test]
fn a_trained_policy_drives_the_ros_robot_and_a_killed_actor_stops_it() {
    require_ros();
    let run = unique_run("bridge");
    let scratch = ScratchDir::new(&run);
    let dir = scratch.path();
    let policy = dir.join("policy.safetensors");
    chain::train_policy(&policy);

    let params = RobotParams::default();
    let period = Duration::from_secs_f64(params.dt);
    let port = free_port();

    let mut master = start_master(port, dir);
    let actor = chain::spawn_actor(&[], run.as_str(), &policy);
    let config = chain::bridge_config("");
    let (mut bridge, mut standin, _) = spawn_robot(&here, run.as_str(), &config, &params, &[], port, dir);

    chain::reach_goals(&mut bridge, &mut standin, period);
    let (mut actor, _) = chain::kill_actor_and_resume(&mut bridge, &mut standin, actor, period, || {
        chain::spawn_actor(&[], run.as_str(), &policy)
    });
    chain::hung_joint_states(&mut bridge, &mut standin, period);
    chain::non_finite_odometry(&mut bridge, &mut standin, period);
    chain::clock_jumps(&mut bridge, &mut standin);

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
    let (mut bridge, mut standin, _) = spawn_robot(&here, run.as_str(), &config, &params, &[], port, dir);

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
