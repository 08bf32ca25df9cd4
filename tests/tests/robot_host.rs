//! A robot host in a run across hosts: the learner and its gateway on one host, a sim with its actor and gateway
//! on another, and on a third the robot's computer: its gateway, an actor on the learner's newest weights and the
//! bridge to a real ROS 1 peer (rosmaster and the rospy stand-in of the robot, on that host's loopback). Every
//! host is a network and mount namespace of its own (`support/hosts.rs`). While the learner trains on the sim's
//! transitions, the robot drives to a goal with each new policy as it arrives: watching a policy improve on the
//! robot. The links are TLS, mutual (every host shows a certificate of the run's authority). Checks: the run
//! completes, the robot's actor took many weights versions over zenoh and no torn one, the robot did not move
//! before the first weights and was commanded to move after, the robot host's gateway ends with the learner's
//! `Stop`, and the bridge's last command is a stop.
//!
//! Needs root (or CAP_SYS_ADMIN) for the namespaces, ROS 1 (`scripts/install-deps.sh`) and the release binaries,
//! as `scripts/test.sh` provides them.

use std::ffi::OsStr;
use std::path::Path;
use std::time::Duration;

use pipeline_tests::ScratchDir;
use shared::robot::RobotParams;
use shared::run_stats::{ActorStats, LearnerStats};

#[path = "support/hosts.rs"]
#[allow(dead_code)]
mod hosts;
use hosts::{Network, gateway, read, spawn};
#[path = "support/ros.rs"]
#[allow(dead_code)]
mod ros;

const RUN: &str = "robot-host";

/// The run's config: over TLS, mutual (every host shows a certificate of the run's authority), as a robot's link
/// over a field network would be.
fn config_args(network: &Network, dir: &Path) -> Vec<String> {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/stress.toml");
    let mut args = vec!["--config".to_string(), config.display().to_string()];
    let learner = &network.hosts[0].address;
    let [ca, certificate, key] = hosts::tls_files(dir, learner);
    for set in [
        "pipeline.num_sims=1".to_string(),
        "pipeline.num_envs=2".to_string(),
        "learner.total_steps=8000".to_string(),
        format!("gateway.endpoint=\"tls/{learner}:7447\""),
        format!("gateway.tls_root_ca={:?}", ca.display().to_string()),
        format!("gateway.tls_certificate={:?}", certificate.display().to_string()),
        format!("gateway.tls_private_key={:?}", key.display().to_string()),
        "gateway.tls_mutual=true".to_string(),
    ] {
        args.push("--set".into());
        args.push(set);
    }
    args
}

/// The run's actor arguments with `--num-envs` set to `envs`.
fn actor_args(config: &[String], envs: usize) -> Vec<String> {
    let mut args = hosts::actor_args(config);
    let at = args.iter().position(|a| a == "--num-envs").expect("--num-envs in the actor's arguments");
    args[at + 1] = envs.to_string();
    args
}

#[test]
fn a_robot_host_drives_with_the_newest_weights_of_a_learner_on_another_host() {
    ros::require_ros();
    let network = Network::create("r", &["sims-1", "robot"]);
    let scratch = ScratchDir::new(&pipeline_tests::unique_run("robothost"));
    let dir = scratch.path();
    let config = config_args(&network, dir);
    let [learner_host, sim_host, robot] = [&network.hosts[0], &network.hosts[1], &network.hosts[2]];

    let mut learner_gateway = gateway(learner_host, "learner", RUN, &config);
    learner_gateway.wait_for_line("listening on", Duration::from_secs(20));
    let mut learner_args = vec!["train".to_string(), "--run".into(), RUN.into(), "--run-dir".into()];
    learner_args.push(dir.join("run").display().to_string());
    learner_args.extend_from_slice(&config);
    let mut learner = spawn(learner_host, "learner", "learner-proc", &learner_args);

    // The robot's computer first: its actor waits for the learner's first weights.
    let mut robot_gateway = gateway(robot, "sims", RUN, &config);
    let mut actor_args_robot = vec!["serve".to_string(), "--run".into(), RUN.into(), "--deterministic".into()];
    actor_args_robot.extend(["--stats".into(), dir.join("actor-robot.json").display().to_string()]);
    actor_args_robot.extend(actor_args(&config, 1));
    let mut robot_actor = spawn(robot, "actor", "actor-proc", &actor_args_robot);
    let port = ros::free_port();
    let on_robot = |program: &OsStr| robot.command(program);
    let mut master = ros::start_master_on(&on_robot, port, dir);
    let bridge_config = "[task]\nd_th = 0.2\nmax_episode_steps = 100000\n[safety]\nstate_timeout_ms = 100\n";
    let (mut bridge, mut standin, _) =
        ros::spawn_robot(&on_robot, RUN, bridge_config, &RobotParams::default(), &[], port, dir);
    standin.say("goal_point 1.5 0.8");
    // Without the sim the learner cannot start: until then the robot's actor has no weights, and a deterministic
    // actor does not answer with the random actions an untrained one explores with.
    std::thread::sleep(Duration::from_secs(2));
    let sims_started = ros::wall_seconds();

    let mut sim_gateway = gateway(sim_host, "sims", RUN, &config);
    let mut actor = vec!["serve".to_string(), "--run".into(), RUN.into()];
    actor.extend(actor_args(&config, 2));
    let mut sim_actor = spawn(sim_host, "actor", "actor-proc", &actor);
    let mut sim = vec!["train".to_string(), "--run".into(), RUN.into(), "--sim-id".into(), "0".into()];
    sim.extend_from_slice(&config);
    let mut sim = spawn(sim_host, "sim", "sim-proc", &sim);

    let status = learner.wait_exit_reporting(
        Duration::from_secs(120),
        &mut [&mut learner_gateway, &mut sim_gateway, &mut robot_gateway, &mut bridge],
    );
    assert!(status.success(), "the learner failed:\n{}", learner.output());
    assert!(sim.wait_exit(Duration::from_secs(20)).success(), "{}", sim.output());
    // The robot host's gateway ends with the learner's Stop, as a sim host's does.
    assert!(robot_gateway.wait_exit(Duration::from_secs(20)).success(), "{}", robot_gateway.output());
    assert!(sim_gateway.wait_exit(Duration::from_secs(20)).success(), "{}", sim_gateway.output());
    assert!(learner_gateway.wait_exit(Duration::from_secs(20)).success(), "{}", learner_gateway.output());

    // Ctrl-C stops the robot: the bridge's last command is zero speed (scripts/host.sh robot stops it first).
    bridge.interrupt();
    bridge.wait_for_next("stopping on a signal", Duration::from_secs(5));
    assert!(bridge.wait_exit(Duration::from_secs(5)).success(), "{}", bridge.output());
    std::thread::sleep(Duration::from_millis(300));
    standin.drain();
    let commands: Vec<Vec<f64>> = standin.seen().iter().filter_map(|l| ros::parse(l, "cmd")).collect();
    let before: Vec<&Vec<f64>> = commands.iter().filter(|c| c[0] < sims_started).collect();
    assert!(
        before.iter().all(|c| c[1] == 0.0 && c[2] == 0.0),
        "the robot was commanded to move before the learner had published any weights: {before:?}"
    );
    let moving = commands.iter().filter(|c| c.len() == 3 && c[1].abs() > 0.01).count();
    assert!(moving > 10, "the robot was hardly commanded to move: {moving} of {} commands", commands.len());
    let last = commands.last().expect("commands at the stand-in");
    assert!(last[1] == 0.0 && last[2] == 0.0, "the bridge's last command was not a stop: {last:?}");
    for proc in [&mut robot_actor, &mut sim_actor] {
        proc.terminate();
        assert!(proc.wait_exit(Duration::from_secs(20)).success(), "{}", proc.output());
    }
    standin.say("quit");
    master.kill();

    let stats: LearnerStats = read(&dir.join("run/learner_stats.json"));
    assert!(stats.clean_exit && stats.env_steps >= 8_000, "{stats:?}");
    let actor: ActorStats = read(&dir.join("actor-robot.json"));
    // Each version taken is a policy the learner published on its host, carried by both gateways.
    assert!(
        actor.weights_taken >= 10 && actor.weights_torn == 0 && actor.batches_answered > 0,
        "the robot's actor: {actor:?} (the learner published {} versions)",
        stats.weights_version
    );
    eprintln!(
        "robot's actor: {} weights versions taken of the learner's {}, {} observations answered; {moving} of {} \
         commands moving, {} before the learner could start (all zero)",
        actor.weights_taken,
        stats.weights_version,
        actor.batches_answered,
        commands.len(),
        before.len()
    );
    drop(network);
}
