//! The actor process over real iceoryx2 services: order and uniqueness of answers, the weights and protocol
//! version checks, and surviving a SIGKILLed simulator. Each test has its own run namespace.

use std::time::Duration;

use pipeline_tests::{Proc, assert_shm_clean, unique_run, workspace_binary};
use protocol::{
    ACTION_LEN, ActionInlet, ActionRecord, BatchHeader, ObservationOutlet, PROTOCOL_VERSION,
    ProtocolConfig, Role, RunName, RunNode, Stream, WeightsHeader, WeightsOutlet,
};
use shared::policy::{PolicyArch, PolicyLayout};
/// The paper's observation, the default every process of these runs uses.
const OBS_DIM: usize = 14;

const ENVS: usize = 3;
const HIDDEN: &str = "32,32";
const STARTUP: Duration = Duration::from_secs(20);
const ANSWER: Duration = Duration::from_secs(5);
const EXIT: Duration = Duration::from_secs(10);

fn spawn_actor(run: &RunName, extra: &[&str]) -> Proc {
    let envs = ENVS.to_string();
    let mut args = vec![
        "serve",
        "--run",
        run.as_str(),
        "--num-envs",
        &envs,
        "--hidden",
        HIDDEN,
        "--seed",
        "1",
    ];
    args.extend_from_slice(extra);
    Proc::spawn(workspace_binary("actor-proc"), &args)
}

fn layout() -> PolicyLayout {
    PolicyLayout::new(PolicyArch {
        obs_dim: OBS_DIM,
        observation: Some(shared::observation::ObservationLayout::paper()),
        features: shared::features::InputFeatures::Raw,
        action_dim: ACTION_LEN,
        hidden: vec![32, 32],
        batch_norm: true,
        bn_eps: 1e-3,
        log_std_min: -20.0,
        log_std_max: 2.0,
    })
    .unwrap()
}

fn params(layout: &PolicyLayout) -> Vec<f32> {
    let mut p: Vec<f32> = (0..layout.len)
        .map(|i| ((i * 31 % 97) as f32 / 97.0 - 0.5) * 0.3)
        .collect();
    for t in &layout.tensors {
        if t.name.ends_with(".var") || t.name.ends_with(".scale") {
            p[t.offset..t.offset + t.len()].fill(1.0);
        }
    }
    p
}

/// The test process in the simulator's place.
struct SimSide {
    observations: ObservationOutlet,
    actions: ActionInlet,
    node: RunNode,
}

impl SimSide {
    fn open(run: &RunName) -> Self {
        let protocol = ProtocolConfig {
            num_envs: ENVS,
            ..ProtocolConfig::default()
        };
        let node = RunNode::open(run, Role::Sim, &protocol).unwrap();
        Self {
            observations: node
                .outlet(Stream::Observations, protocol.observation_batch_words())
                .unwrap(),
            actions: node.inlet(Stream::Actions).unwrap(),
            node,
        }
    }

    fn wait_for_actor(&self, actor: &mut Proc) {
        let attached = self.observations.wait_for_receivers(1, STARTUP);
        assert!(
            attached,
            "no actor attached; it printed:\n{}",
            actor.output()
        );
    }

    fn send(&self, seq: u64, flags: u32) {
        let header = BatchHeader {
            flags,
            ..BatchHeader::new(seq)
        };
        self.observations
            .send_observations(ENVS, header, |i, mut r| {
                r.write(i as u32, 1000 + seq, &[0.05 * i as f32; OBS_DIM]);
            })
            .unwrap();
    }

    fn answer(&self) -> (BatchHeader, Vec<ActionRecord>) {
        let sample = self
            .actions
            .receive_within(ANSWER)
            .unwrap()
            .expect("an answer in time");
        (*sample.user_header(), sample.payload().to_vec())
    }

    fn expect_answer(&self, seq: u64) -> (BatchHeader, Vec<ActionRecord>) {
        let (header, actions) = self.answer();
        assert_eq!(header.seq, seq, "answers come in order");
        assert_eq!(actions.len(), ENVS);
        for (i, a) in actions.iter().enumerate() {
            assert_eq!(
                (a.env_id, a.step),
                (i as u32, 1000 + seq),
                "batch {seq} slot {i}"
            );
            assert!(
                a.action.iter().all(|v| (-1.0..=1.0).contains(v)),
                "{:?}",
                a.action
            );
        }
        (header, actions)
    }
}

/// SIGTERM, or SIGINT with `ctrl_c`: either must end the actor with status 0.
fn assert_clean_stop(actor: &mut Proc, ctrl_c: bool) {
    if ctrl_c {
        actor.interrupt();
    } else {
        actor.terminate();
    }
    let status = actor.wait_exit(EXIT);
    assert!(
        status.success(),
        "actor exit {status}; it printed:\n{}",
        actor.output()
    );
}

#[test]
fn the_actor_answers_every_observation_exactly_once_in_order() {
    let run = unique_run("order");
    let mut actor = spawn_actor(&run, &[]);
    {
        let sim = SimSide::open(&run);
        sim.wait_for_actor(&mut actor);
        for seq in 0..100 {
            sim.send(seq, 0);
            sim.expect_answer(seq);
        }
        // Pipelined: as many batches as a receiver may queue, before any answer is read.
        let burst = ProtocolConfig::default().step_buffer as u64;
        for seq in 100..100 + burst {
            sim.send(seq, 0);
        }
        for seq in 100..100 + burst {
            sim.expect_answer(seq);
        }
        std::thread::sleep(Duration::from_millis(200));
        assert!(
            sim.actions.receive().unwrap().is_none(),
            "one answer per batch, no more"
        );
        assert_clean_stop(&mut actor, true);
        let answered = format!("answered {} observation batches", 100 + burst);
        assert!(actor.output().contains(&answered), "{}", actor.output());
    }
    assert_shm_clean(&run);
}

#[test]
fn the_newest_weights_are_used_and_foreign_ones_refused() {
    let run = unique_run("weights");
    let layout = layout();
    let mut actor = spawn_actor(&run, &[]);
    {
        let sim = SimSide::open(&run);
        let weights: WeightsOutlet = sim.node.outlet(Stream::Weights, layout.len).unwrap();
        sim.wait_for_actor(&mut actor);
        sim.send(0, 0);
        let (header, _) = sim.expect_answer(0);
        assert_eq!(
            header.weights_version, 0,
            "random actions before any weights"
        );

        weights
            .send_copy(WeightsHeader::new(layout.hash, 7, 700), &params(&layout))
            .unwrap();
        sim.send(1, BatchHeader::DETERMINISTIC);
        let (header, first) = sim.expect_answer(1);
        assert_eq!(header.weights_version, 7);
        sim.send(2, BatchHeader::DETERMINISTIC);
        let (_, second) = sim.expect_answer(2);
        let actions = |v: &[ActionRecord]| v.iter().map(|a| a.action).collect::<Vec<_>>();
        assert_eq!(
            actions(&first),
            actions(&second),
            "deterministic: tanh(mean) of the same observations"
        );
        sim.send(3, 0);
        let (_, stochastic) = sim.expect_answer(3);
        assert_ne!(
            actions(&first),
            actions(&stochastic),
            "stochastic actions add noise"
        );

        let foreign = layout.hash ^ 0xdead;
        weights
            .send_copy(WeightsHeader::new(foreign, 8, 800), &params(&layout))
            .unwrap();
        let status = actor.wait_exit(EXIT);
        let output = actor.output();
        assert!(
            !status.success(),
            "foreign weights must stop the actor; it printed:\n{output}"
        );
        assert!(
            output.contains("layout hash")
                && output.contains(&format!("{foreign:#018x}"))
                && output.contains(&format!("{:#018x}", layout.hash)),
            "the refusal names both hashes:\n{output}"
        );
    }
    assert_shm_clean(&run);
}

#[test]
fn a_peer_of_another_protocol_version_is_refused_naming_both_versions() {
    let run = unique_run("version");
    let other = PROTOCOL_VERSION + 1;
    {
        let protocol = ProtocolConfig {
            num_envs: ENVS,
            ..ProtocolConfig::default()
        };
        let old_sim = RunNode::open_speaking(&run, Role::Sim, &protocol, other).unwrap();
        let _observations: ObservationOutlet = old_sim
            .outlet(Stream::Observations, protocol.observation_batch_words())
            .unwrap();
        let mut actor = spawn_actor(&run, &[]);
        let status = actor.wait_exit(EXIT);
        let output = actor.output();
        assert!(
            !status.success(),
            "the actor must refuse; it printed:\n{output}"
        );
        assert!(
            output.contains(&format!("protocol version {other}"))
                && output.contains(&format!("protocol version {PROTOCOL_VERSION}")),
            "the refusal names both versions:\n{output}"
        );
    }
    assert_shm_clean(&run);
}

#[test]
fn a_killed_simulator_is_detected_cleaned_up_and_replaced() {
    let run = unique_run("kill");
    let envs = ENVS.to_string();
    let sim_args = |batches: &'static str| -> Vec<String> {
        [
            "--run",
            run.as_str(),
            "--num-envs",
            &envs,
            "--batches",
            batches,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let mut actor = spawn_actor(&run, &["--peer-timeout-ms", "200"]);
    let sim_double = || std::path::PathBuf::from(env!("CARGO_BIN_EXE_sim-double"));

    let args = sim_args("0");
    let mut first = Proc::spawn(
        sim_double(),
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    first.wait_for_line("answered 20", STARTUP);
    first.kill();
    actor.wait_for_line("dead peer detected", Duration::from_secs(5));
    actor.wait_for_line("simulator gone", Duration::from_secs(5));

    let args = sim_args("30");
    let mut second = Proc::spawn(
        sim_double(),
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    let status = second.wait_exit(STARTUP);
    assert!(
        status.success(),
        "the second simulator got wrong answers:\n{}",
        second.output()
    );
    assert!(
        second.output().contains("done: answered 30"),
        "{}",
        second.output()
    );

    assert_clean_stop(&mut actor, false);
    assert_shm_clean(&run);
}

/// Writes `params` as the learner exports a policy (tensors by layout name, arch and layout hash in metadata),
/// encoding the safetensors format by hand: u64 header length, JSON header, little-endian data.
/// Writes the policy file the learner would export (the format of `shared::policy_file`).
fn write_policy_file(path: &std::path::Path, layout: &PolicyLayout, params: &[f32]) {
    shared::policy_file::export_policy(
        path,
        layout,
        params,
        &shared::robot::RobotParams::default(),
    )
    .unwrap();
}

#[test]
fn a_policy_file_drives_the_actor_deterministically() {
    let run = unique_run("file");
    let layout = layout();
    let params = params(&layout);
    let path = std::env::temp_dir().join(format!("{}.safetensors", run.as_str()));
    write_policy_file(&path, &layout, &params);
    // The file's arch wins over the command line's default network.
    let mut actor = Proc::spawn(
        workspace_binary("actor-proc"),
        &[
            "serve",
            "--run",
            run.as_str(),
            "--num-envs",
            "3",
            "--policy",
            path.to_str().unwrap(),
            "--deterministic",
        ],
    );
    {
        let sim = SimSide::open(&run);
        sim.wait_for_actor(&mut actor);
        sim.send(0, 0);
        let (header, actions) = sim.expect_answer(0);
        assert_eq!(header.weights_version, 0, "no learner weights in file mode");
        let mut policy = shared::policy::Policy::new(layout.clone(), ENVS);
        let obs: Vec<f32> = (0..ENVS).flat_map(|i| [0.05 * i as f32; OBS_DIM]).collect();
        let mut expected = vec![0.0; ENVS * ACTION_LEN];
        policy
            .act(&params, &obs, ENVS, None, &mut expected)
            .unwrap();
        let got: Vec<f32> = actions.iter().flat_map(|a| a.action).collect();
        assert_eq!(got, expected, "tanh(mean) of the file's policy");
        assert_clean_stop(&mut actor, false);
    }
    std::fs::remove_file(&path).ok();
    assert_shm_clean(&run);
}

#[test]
fn a_running_actor_refuses_a_newer_simulator_and_keeps_serving() {
    let run = unique_run("newer");
    let mut actor = spawn_actor(&run, &[]);
    actor.wait_for_line("serving", STARTUP);
    let sim_double = std::path::PathBuf::from(env!("CARGO_BIN_EXE_sim-double"));
    let newer = (PROTOCOL_VERSION + 1).to_string();
    let envs = ENVS.to_string();
    let common = [
        "--run",
        run.as_str(),
        "--num-envs",
        envs.as_str(),
        "--batches",
        "5",
    ];
    let mut args = common.to_vec();
    args.extend(["--speak-protocol-version", newer.as_str()]);
    let mut refused = Proc::spawn(sim_double.clone(), &args);
    let status = refused.wait_exit(EXIT);
    let output = refused.output();
    assert!(
        !status.success(),
        "the newer simulator must be refused:\n{output}"
    );
    assert!(
        output.contains(&format!("protocol version {newer}"))
            && output.contains(&format!("protocol version {PROTOCOL_VERSION}")),
        "the refusal names both versions:\n{output}"
    );
    let mut good = Proc::spawn(sim_double, &common);
    assert!(good.wait_exit(STARTUP).success(), "{}", good.output());
    assert_clean_stop(&mut actor, false);
    assert_shm_clean(&run);
}

/// CPU time (user + system) of a process, in clock ticks, from /proc.
fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap()
}

#[test]
fn an_idle_actor_sleeps_instead_of_spinning() {
    let run = unique_run("idle");
    let mut actor = spawn_actor(&run, &["--peer-timeout-ms", "100"]);
    actor.wait_for_line("serving", STARTUP);
    let before = cpu_ticks(actor.pid());
    std::thread::sleep(Duration::from_secs(1));
    let used = cpu_ticks(actor.pid()) - before;
    // A spinning loop would use about 100 ticks (one core for 1 s); waking on 10 deadlines costs almost nothing.
    assert!(used <= 10, "the idle actor used {used} ticks of CPU in 1 s");
    assert_clean_stop(&mut actor, false);
    assert_shm_clean(&run);
}

#[test]
fn a_restarted_actor_gets_the_pending_batch_and_the_simulator_goes_on() {
    let run = unique_run("restart");
    let envs = ENVS.to_string();
    let sim_double = std::path::PathBuf::from(env!("CARGO_BIN_EXE_sim-double"));
    let mut first = spawn_actor(&run, &[]);
    let args = [
        "--run",
        run.as_str(),
        "--num-envs",
        envs.as_str(),
        "--batches",
        "60",
        "--interval-ms",
        "5",
    ];
    let mut sim = Proc::spawn(sim_double, &args);
    sim.wait_for_line("answered 20", STARTUP);
    first.kill();
    let mut second = spawn_actor(&run, &[]);
    let status = sim.wait_exit(STARTUP);
    let output = sim.output();
    assert!(
        status.success(),
        "the simulator got wrong or no answers:\n{output}\nactor:\n{}",
        second.output()
    );
    assert!(output.contains("done: answered 60"), "{output}");
    // The first actor died between batches or holding one; either way the next batch reached only the dead one.
    assert!(
        output.contains("resent batch"),
        "the pending batch went to the new actor:\n{output}"
    );
    second.wait_for_line("simulator attached", EXIT);
    assert_clean_stop(&mut second, false);
    assert_shm_clean(&run);
}

/// The round-trip benchmark of the README runs end to end: its weights pass the actor's integrity checks, in
/// process and over iceoryx2, and it measures on the machine as it is and beside a busy process it starts and
/// stops.
#[test]
fn the_round_trip_benchmark_runs() {
    let out = std::process::Command::new(workspace_binary("actor-proc"))
        .args([
            "bench-roundtrip",
            "--iterations",
            "200",
            "--warmup",
            "20",
            "--busy-processes",
            "0,1",
        ])
        .output()
        .expect("actor-proc runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "bench-roundtrip failed: {stderr}\n{stdout}"
    );
    assert!(
        stdout.contains("inference alone") && stdout.contains("round trip obs -> action"),
        "{stdout}"
    );
    assert_eq!(stdout.matches("n=200 ").count(), 3, "{stdout}");
    assert!(stdout.contains("1 busy process(es)"), "{stdout}");
    let spinning = std::process::Command::new("pgrep")
        .args(["-f", "actor-proc busy-loop"])
        .output()
        .expect("pgrep runs");
    assert!(
        spinning.stdout.is_empty(),
        "busy loops left running: {}",
        String::from_utf8_lossy(&spinning.stdout)
    );
}
