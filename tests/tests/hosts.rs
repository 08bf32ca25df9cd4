//! A run across three hosts: the learner and its gateway on one, a sim, an actor and a gateway on each of two
//! others, every host a network and mount namespace of its own (`support/hosts.rs`: its own addresses, its own
//! shared memory), linked by veth pairs through a bridge, over zenoh. Free-running, with faults while it trains:
//! one sim host's link cut for two seconds and restored, the other's gateway hung, SIGKILLed and restarted, the
//! learner host's gateway SIGKILLed and restarted, and a whole sim host (gateway, actor, sim) SIGKILLed and started
//! again. The run must complete and account for every transition once: each sim's sequence numbers stored by the
//! learner exactly as its processes sent them (the learner stops at a gap or repeat it cannot account for), no
//! torn weights at any actor.
//!
//! Needs root (or CAP_SYS_ADMIN) for the namespaces, and the release binaries, as `scripts/test.sh` builds them.

use std::path::Path;
use std::time::Duration;

use pipeline_tests::{Proc, ScratchDir};
use shared::run_stats::{ActorStats, LearnerStats, SimStats};

#[path = "support/hosts.rs"]
#[allow(dead_code)] // the TLS files are for the robot host's test
mod hosts;
use hosts::{Network, actor_args, read, spawn};

const RUN: &str = "hosts";

fn config_args(network: &Network) -> Vec<String> {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/stress.toml");
    let mut args = vec!["--config".to_string(), config.display().to_string()];
    for set in [
        "pipeline.num_sims=2".to_string(),
        "pipeline.num_envs=2".to_string(),
        "learner.total_steps=16000".to_string(),
        format!("gateway.endpoint=\"tcp/{}:7447\"", network.hosts[0].address),
        // A cut shows within this, and closes the link (what was in flight on it is lost): the faults below last
        // longer.
        "gateway.host_timeout_ms=1000".to_string(),
        "gateway.lease_ms=1000".to_string(),
    ] {
        args.push("--set".into());
        args.push(set);
    }
    args
}

#[test]
fn a_run_across_three_hosts_survives_cuts_and_gateway_restarts() {
    let network = Network::create("t", &["sims-1", "sims-2"]);
    let scratch = ScratchDir::new(&pipeline_tests::unique_run("hosts"));
    let dir = scratch.path();
    let config = config_args(&network);
    let actor_args = actor_args(&config);
    let [learner_host, sims_1, sims_2] = [&network.hosts[0], &network.hosts[1], &network.hosts[2]];
    let mut on_sim_hosts = Vec::new();

    let mut learner_gateway = hosts::gateway(learner_host, "learner", RUN, &config);
    learner_gateway.wait_for_line("listening on", Duration::from_secs(20));
    let mut learner_args = vec!["train".to_string(), "--run".into(), RUN.into(), "--run-dir".into()];
    learner_args.push(dir.join("run").display().to_string());
    learner_args.extend(["--progress-interval-s".into(), "1".into()]);
    learner_args.extend_from_slice(&config);
    let mut learner = spawn(learner_host, "learner", "learner-proc", &learner_args);

    // Sim host `i`'s gateway, actor and sim (its `life`-th start); their stats files are named by both.
    let start_sim_host = |i: usize, life: usize| {
        let host = &network.hosts[i + 1];
        let gateway = hosts::gateway(host, "sims", RUN, &config);
        let mut actor = vec!["serve".to_string(), "--run".into(), RUN.into(), "--stats".into()];
        actor.push(dir.join(format!("actor-{i}-{life}.json")).display().to_string());
        actor.extend_from_slice(&actor_args);
        let actor = spawn(host, "actor", "actor-proc", &actor);
        let mut sim = vec!["train".to_string(), "--run".into(), RUN.into(), "--sim-id".into(), i.to_string()];
        sim.extend(["--stats".into(), dir.join(format!("sim-{i}-{life}.json")).display().to_string()]);
        sim.extend_from_slice(&config);
        let sim = spawn(host, "sim", "sim-proc", &sim);
        (gateway, actor, sim)
    };
    for i in 0..2 {
        on_sim_hosts.push(start_sim_host(i, 1));
    }
    learner.wait_for_line("starting", Duration::from_secs(30));
    let progress = |learner: &mut Proc| learner.wait_for_next("progress", Duration::from_secs(30));
    progress(&mut learner);

    // A cut of two seconds: what was in flight is lost and sent again.
    sims_1.cut(true, &network);
    std::thread::sleep(Duration::from_secs(2));
    sims_1.cut(false, &network);
    on_sim_hosts[0].0.wait_for_line("lost", Duration::from_secs(10));
    progress(&mut learner);

    // A sim host's gateway hung (SIGSTOP), then killed: whatever it held is gone (the sim does not keep what it
    // sent), and the learner accounts for any of it that never arrived as lost (`serve::feeds`' unit test has
    // such a gap; here the sim mostly waits at its budget, so little or nothing is in flight).
    on_sim_hosts[1].0.send("-STOP");
    std::thread::sleep(Duration::from_millis(300));
    on_sim_hosts[1].0.kill();
    std::thread::sleep(Duration::from_millis(500));
    on_sim_hosts[1].0 = hosts::gateway(sims_2, "sims", RUN, &config);
    progress(&mut learner);

    // The learner host's gateway killed: its successor does not know what was forwarded.
    learner_gateway.kill();
    std::thread::sleep(Duration::from_millis(500));
    learner_gateway = hosts::gateway(learner_host, "learner", RUN, &config);
    for host in ["sims-1", "sims-2"] {
        learner_gateway.wait_for_line(&format!("host \"{host}\" joined"), Duration::from_secs(20));
    }
    progress(&mut learner);

    // A whole sim host lost (every process SIGKILLed) and back: the learner reports it lost, keeps its state,
    // and the new sim process continues where the learner says (what the dead one had in flight is lost).
    let (mut gateway_2, mut actor_2, mut sim_2) = on_sim_hosts.pop().expect("two sim hosts");
    for proc in [&mut sim_2, &mut actor_2, &mut gateway_2] {
        proc.kill();
    }
    learner_gateway.wait_for_line("host \"sims-2\" lost", Duration::from_secs(10));
    on_sim_hosts.push(start_sim_host(1, 2));

    let status = {
        let mut peers: Vec<&mut Proc> = vec![&mut learner_gateway];
        for (gateway, _, sim) in on_sim_hosts.iter_mut() {
            peers.extend([gateway, sim]);
        }
        learner.wait_exit_reporting(Duration::from_secs(120), &mut peers)
    };
    let learner_output = learner.output();
    assert!(status.success(), "the learner failed:\n{learner_output}");
    for (gateway, actor, sim) in &mut on_sim_hosts {
        assert!(sim.wait_exit(Duration::from_secs(20)).success(), "{}", sim.output());
        // An actor serves until it is told to stop, as scripts/train.sh and scripts/host.sh tell it.
        actor.terminate();
        assert!(actor.wait_exit(Duration::from_secs(20)).success(), "{}", actor.output());
        assert!(gateway.wait_exit(Duration::from_secs(20)).success(), "{}", gateway.output());
    }
    assert!(learner_gateway.wait_exit(Duration::from_secs(20)).success(), "{}", learner_gateway.output());

    let stats: LearnerStats = read(&dir.join("run/learner_stats.json"));
    assert!(stats.clean_exit && stats.env_steps >= 16_000, "{stats:?}");
    for (i, lives) in [(0, 1), (1, 2)] {
        let sent: Vec<SimStats> = (1..=lives).map(|l| read(&dir.join(format!("sim-{i}-{l}.json")))).collect();
        let (first, last) = (&sent[0], &sent[lives - 1]);
        let stored = &stats.sims[i];
        assert!(last.clean_exit, "sim {i}: {last:?}");
        // The learner's sequence numbers run without a gap or repeat from the first sim process's first to the
        // last one's end (it stops at anything else), and each process's share is in its receipt.
        assert_eq!(
            (stored.first_seq, stored.next_seq),
            (first.first_seq, last.next_seq),
            "sim {i}: the learner stored other sequence numbers than the sims sent:\n{learner_output}"
        );
        assert_eq!(stored.incarnations.len(), lives, "sim {i}: {stored:?}");
        let once: u64 = stored.incarnations.iter().map(|r| r.stored).sum();
        let lost: u64 = stored.incarnations.iter().map(|r| r.lost).sum();
        assert_eq!(once + lost, last.next_seq - first.first_seq, "sim {i}: stored more or less than once: {stored:?}");
        // Only a dead gateway loses what it held: the cut alone is repaired by the resends.
        if i == 0 {
            assert_eq!(lost, 0, "sim 0 lost transitions in a cut: {stored:?}");
        }
        for life in 1..=lives {
            let actor: ActorStats = read(&dir.join(format!("actor-{i}-{life}.json")));
            assert!(actor.weights_taken > 0 && actor.weights_torn == 0, "actor {i}: {actor:?}");
        }
    }
    // What the faults cost, for the log of the test run.
    let mut procs: Vec<&mut Proc> = vec![&mut learner_gateway, &mut learner];
    procs.extend(on_sim_hosts.iter_mut().map(|(gateway, _, _)| gateway));
    for proc in procs {
        let output = proc.output();
        for line in output.lines().filter(|l| ["forwarded", "lost", "resent"].iter().any(|w| l.contains(w))) {
            eprintln!("{}: {line}", proc.name);
        }
    }
    eprintln!("learner: {:?}", stats.sims);
    let sim_1_gateway = on_sim_hosts[0].0.output();
    assert!(sim_1_gateway.contains("learner host \"learner\" lost"), "{sim_1_gateway}");
    drop(network);
}
