//! The training pipeline through the three real processes (sim-proc train, actor-proc serve, learner-proc train)
//! in an isolated run namespace, with tiny networks on the kinematic backend:
//! - a lockstep run delivers every transition exactly once, the weight versions rise, the actor acts with the
//!   version lockstep requires, all three exit 0 and nothing of the run stays in /dev/shm;
//! - lockstep through the processes ends with the same agent, bit for bit, as the serial in-process loop
//!   (`train_loop`) with the same seeds;
//! - a SIGKILLed simulator is reported by the learner and the actor, which keep their state, and a restarted
//!   simulator finishes the run;
//! - free-running, every update owed is made and the simulator's weights are never staler than the
//!   replay-ratio limit allows;
//! - the learner's TensorBoard curves read back with TensorBoard's own reader (`pip install tensorboard`).
//!
//! The binaries are taken from the test executable's profile directory (`scripts/test.sh` builds them first).

use std::path::PathBuf;
use std::time::Duration;

use learner_proc::checkpoint::{self, Checkpoint};
use learner_proc::serve::{self, AnyAgent, CHECKPOINT_NAME};
use learner_proc::train_loop::{GoalSource, LoopSettings, TrainLoop};
use pipeline_tests::{
    Proc, ScratchDir, assert_shm_clean, number_after, tfevents, unique_run, workspace_binary,
};
use protocol::RunName;
use shared::config::Config;
use shared::env::Env;

#[path = "support/actor_mirror.rs"]
mod actor_mirror;
use actor_mirror::ActorMirror;
use shared::robot::KinematicPlant;

const RUN_TIMEOUT: Duration = Duration::from_secs(150);

fn spawn(name: &str, args: &[String]) -> Proc {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    Proc::spawn(workspace_binary(name), &args)
}

struct Run {
    name: RunName,
    _scratch: ScratchDir,
    dir: PathBuf,
    config_path: PathBuf,
    config: Config,
}

impl Run {
    fn new(tag: &str, toml: &str) -> Self {
        let name = unique_run(tag);
        let scratch = ScratchDir::new(&name);
        let config_path = scratch.path().join("test.toml");
        std::fs::write(&config_path, toml).unwrap();
        let config = Config::load(Some(&config_path), &[]).unwrap();
        Self {
            dir: scratch.path().join("run"),
            name,
            _scratch: scratch,
            config_path,
            config,
        }
    }

    fn common(&self) -> Vec<String> {
        vec![
            "--config".into(),
            self.config_path.display().to_string(),
            "--run".into(),
            self.name.as_str().into(),
        ]
    }

    fn learner(&self) -> Proc {
        let mut args = vec!["train".to_string()];
        args.extend(self.common());
        args.extend([
            "--run-dir".into(),
            self.dir.display().to_string(),
            "--progress-interval-s".into(),
            "0.2".into(),
        ]);
        spawn("learner-proc", &args)
    }

    fn sim(&self) -> Proc {
        let mut args = vec!["train".to_string()];
        args.extend(self.common());
        spawn("sim-proc", &args)
    }

    /// The three processes of a run that must end on its own: learner, then sim, then the actor on SIGTERM.
    fn run_to_the_end(&self) -> (Proc, Proc, Proc) {
        let mut learner = self.learner();
        let mut actor = self.actor();
        let mut sim = self.sim();
        learner.assert_success(RUN_TIMEOUT);
        sim.assert_success(Duration::from_secs(10));
        actor.terminate();
        actor.assert_success(Duration::from_secs(10));
        (learner, actor, sim)
    }

    fn actor(&self) -> Proc {
        let mut args = vec![
            "serve".to_string(),
            "--run".into(),
            self.name.as_str().into(),
        ];
        args.extend(serve::actor_args(&self.config));
        spawn("actor-proc", &args)
    }

    fn assert_no_shm_left(&self) {
        assert_shm_clean(&self.name);
    }
}

/// The learner's summary, once it says every transition of `0..total` arrived once and `updates` were made.
fn assert_every_transition_once(learner: &mut Proc, total: u64, updates: u64) -> String {
    let done = learner.wait_for("the run summary", Duration::ZERO, |l| {
        l.contains("run complete")
    });
    assert!(
        done.contains(&format!(
            "received {total} transitions exactly once (seq 0..{total}), 0 skipped"
        )),
        "{done}"
    );
    assert_eq!(
        number_after(&done, "skipped from a restarted simulator,"),
        updates
    );
    done
}

fn tiny_config(total_steps: u64, learning_starts: u64) -> String {
    format!(
        "[physics]\nbackend = \"kinematic\"\n\
         [task]\nmax_episode_steps = 100\n\
         [learner]\ntotal_steps = {total_steps}\nlearning_starts = {learning_starts}\nbatch_size = 32\nbuffer_size = 10000\n\
         [learner.crossq]\nactor_width = 16\ncritic_width = 256\n\
         [pipeline]\ncheckpoint_interval = 1000\n"
    )
}

#[test]
fn a_lockstep_run_delivers_every_transition_once_with_the_required_weights() {
    let (total, starts) = (3000u64, 200u64);
    let run = Run::new("once", &tiny_config(total, starts));
    let (mut learner, mut actor, mut sim) = run.run_to_the_end();

    let updates = total - starts;
    let done = assert_every_transition_once(&mut learner, total, updates);
    // Weights go out only when the actor changed: after every policy-delay-th update (the default delay, 3),
    // and once when learning starts (version 1, before any update). Version `n + 1` follows update `n`.
    let delay = 3u64;
    let last_actor_step = |n: u64| n / delay * delay;
    assert_eq!(
        number_after(&done, "last weights version"),
        last_actor_step(updates) + 1
    );
    let sent = sim.wait_for("the sim summary", Duration::ZERO, |l| {
        l.contains("stopped on")
    });
    assert!(
        sent.contains(&format!(
            "sent {total} transitions (seq 0..{total}) in {total} pool steps"
        )),
        "{sent}"
    );
    // Step t acts with the actor after the updates owed at t - 1: random before learning_starts, then version
    // 1, then the version after the last actor step among them. The last step follows updates - 1 updates.
    assert!(
        sent.contains(&format!(
            "weights versions 0..{}",
            last_actor_step(updates - 1) + 1
        )),
        "{sent}"
    );
    assert_eq!(number_after(&sent, "lockstep version checks passed"), total);

    let versions: Vec<u64> = actor
        .output()
        .lines()
        .filter(|l| l.contains("acting with weights version"))
        .map(|l| number_after(l, "acting with weights version"))
        .collect();
    assert_eq!(versions.first(), Some(&1));
    assert!(
        versions.windows(2).all(|w| w[1] > w[0]),
        "weight versions must rise: {versions:?}"
    );
    assert!(
        versions.iter().all(|v| (v - 1) % delay == 0),
        "weights published after a critic-only update: {versions:?}"
    );
    assert_eq!(
        versions.len() as u64,
        last_actor_step(updates) / delay + 1,
        "one publication per actor step: {versions:?}"
    );

    for file in [
        "config.toml",
        "training.csv",
        CHECKPOINT_NAME,
        "policy.safetensors",
    ] {
        assert!(run.dir.join(file).exists(), "{file} missing in the run dir");
    }
    // A policy snapshot at every checkpoint (interval 1000) and at the end.
    let snapshots: Vec<String> = std::fs::read_dir(run.dir.join("policies"))
        .expect("no policies/ in the run dir")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(snapshots.len() >= 3, "{snapshots:?}");
    assert!(
        snapshots.contains(&format!("policy-{total}.safetensors")),
        "{snapshots:?}"
    );
    let csv = std::fs::read_to_string(run.dir.join("training.csv")).unwrap();
    assert!(csv.starts_with(
        "episode,env_steps,success_rate_100,mean_return_100,mean_length_100,mean_final_distance_100,updates,wall_s"
    ));
    assert!(csv.lines().count() >= 3, "{csv}");
    // TensorBoard's curves against env steps, up to the run's end (a point at every progress line). The actor
    // updates once every policy_delay (3) updates and its figures join a point only when it updated since the
    // one before: when the last progress line came within 3 steps of the end, the closing point has none.
    let read = tfevents::read_back(&run.dir);
    for tag in tfevents::TAGS {
        let points = tfevents::points(&read, tag);
        assert!(
            points.windows(2).all(|w| w[0].0 < w[1].0),
            "{tag}: {points:?}"
        );
        let last = points.last().map(|p| p.0);
        if tag.starts_with("train/actor_loss") || tag.starts_with("train/entropy") {
            assert!(last.is_some_and(|step| step + 3 > total && step <= total), "{tag}: {points:?}");
        } else {
            assert_eq!(last, Some(total), "{tag}: {points:?}");
        }
    }
    run.assert_no_shm_left();
}

/// The agent's whole state (weights, statistics, Adam moments, counters, RNG) by tensor name, as bits.
fn agent_state(
    config: &Config,
    agent: &mut dyn learner_proc::agent::Agent,
) -> Vec<(String, Vec<u64>)> {
    let mut ck = Checkpoint::new(config).unwrap();
    checkpoint::save_agent(&mut ck, agent);
    let names: Vec<String> = ck.tensor_names().map(String::from).collect();
    names
        .into_iter()
        .map(|name| {
            let n = ck.len_of(&name).unwrap();
            let mut f = vec![0.0f32; n];
            let bits = if ck.get_f32_into(&name, &mut f).is_ok() {
                f.iter().map(|v| u64::from(v.to_bits())).collect()
            } else {
                let mut u = vec![0u64; n];
                ck.get_u64_into(&name, &mut u).unwrap();
                u
            };
            (name, bits)
        })
        .collect()
}

#[test]
fn lockstep_through_the_processes_is_the_in_process_loop() {
    lockstep_equals_the_loop("same", "input_features = \"raw\"\n");
}

/// The actor process applies the policy file's input features exactly as the learner's networks see them, and
/// the sim asks for the mean action in the same episodes as the loop takes it (`learner.deterministic_episodes`).
#[test]
fn lockstep_with_egocentric_features_and_mean_action_episodes_is_the_in_process_loop() {
    let share = 0.3;
    // Of the first episodes (of 100 steps at most), some are acted with the mean and some sampled.
    let picked: Vec<bool> = (0..4).map(|e| shared::config::deterministic_episode(9527, share, 0, e)).collect();
    assert!(picked.contains(&true) && picked.contains(&false), "{picked:?}");
    // From step 100 of 400 on: the first episode is sampled whatever its draw.
    let keys = format!(
        "input_features = \"egocentric\"\ndeterministic_episodes = {share}\ndeterministic_episodes_from = 0.25\n"
    );
    lockstep_equals_the_loop("ego", &keys);
}

fn lockstep_equals_the_loop(tag: &str, learner_keys: &str) {
    // No random phase: actor-proc draws its random actions from its own stream, the loop from another.
    let total = 400u64;
    let toml = tiny_config(total, 0).replace("[learner]\n", &format!("[learner]\n{learner_keys}"));
    let run = Run::new(tag, &toml);
    run.run_to_the_end();

    let c = &run.config;
    let pipeline = Checkpoint::read(&run.dir.join(CHECKPOINT_NAME)).unwrap();
    let mut restored = AnyAgent::from_config(c).unwrap();
    checkpoint::restore_agent(&pipeline, &mut restored).unwrap();
    let from_pipeline = agent_state(c, &mut restored);

    let fresh = agent_state(c, &mut AnyAgent::from_config(c).unwrap());
    let env = Env::new(KinematicPlant::new(c.robot), c, c.task.seed).unwrap();
    let agent = ActorMirror::new(AnyAgent::from_config(c).unwrap(), c.learner.seed);
    let mut serial =
        TrainLoop::new(env, agent, LoopSettings::from_config(c), GoalSource::Env).unwrap();
    serial.run_until(total).unwrap();
    assert_eq!(learner_proc::agent::Agent::n_updates(serial.agent()), total);
    let from_loop = agent_state(c, serial.agent_mut());
    assert_ne!(from_loop, fresh, "training moved the weights");
    let mut serial_ck = Checkpoint::new(c).unwrap();
    checkpoint::save_replay(&mut serial_ck, serial.replay());
    for field in ["obs", "actions", "rewards", "next_obs"] {
        let name = format!("replay/{field}");
        let n = pipeline.len_of(&name).unwrap();
        let (mut a, mut b) = (vec![0.0f32; n], vec![0.0f32; n]);
        pipeline.get_f32_into(&name, &mut a).unwrap();
        serial_ck.get_f32_into(&name, &mut b).unwrap();
        let first = a
            .iter()
            .zip(&b)
            .position(|(x, y)| x.to_bits() != y.to_bits());
        assert!(
            first.is_none(),
            "the replay buffers differ first in {field} at value {first:?}: pipeline {:?}, loop {:?}",
            first.map(|i| a[i]),
            first.map(|i| b[i])
        );
    }
    let differing: Vec<&str> = from_pipeline
        .iter()
        .zip(&from_loop)
        .filter(|(a, b)| a != b)
        .map(|(a, _)| a.0.as_str())
        .collect();
    assert_eq!(from_pipeline.len(), from_loop.len());
    assert!(differing.is_empty(), "tensors that differ: {differing:?}");
    assert!(
        from_pipeline == from_loop,
        "the pipeline's agent after {total} updates differs from the serial loop's"
    );
    run.assert_no_shm_left();
}

#[test]
fn a_killed_simulator_is_reported_and_a_restarted_one_finishes_the_run() {
    let total = 3000u64;
    let run = Run::new("kill", &tiny_config(total, 100));
    let mut learner = run.learner();
    let mut actor = run.actor();
    let mut sim = run.sim();
    learner.wait_for("progress past 600 steps", RUN_TIMEOUT, |l| {
        l.starts_with("progress:") && number_after(l, "env_steps") >= 600
    });
    sim.kill();

    let report = learner.wait_for("a dead-simulator report", Duration::from_secs(20), |l| {
        l.contains("simulator gone")
            || l.contains("dead simulator")
            || l.contains("dead peer detected")
    });
    assert!(
        report.contains("state kept") || report.contains("continue at pool step"),
        "{report}"
    );
    actor.wait_for("a dead-simulator report", Duration::from_secs(20), |l| {
        l.contains("dead") || l.contains("simulator gone") || l.contains("detached")
    });

    let mut successor = run.sim();
    let joined = successor.wait_for("the join", Duration::from_secs(20), |l| {
        l.contains("joining at pool step")
    });
    let at = number_after(&joined, "joining at pool step");
    assert!(at >= 600 && at < total, "{joined}");
    learner.assert_success(RUN_TIMEOUT);
    successor.assert_success(Duration::from_secs(10));
    actor.terminate();
    actor.assert_success(Duration::from_secs(10));
    let done = learner.wait_for("the run summary", Duration::ZERO, |l| {
        l.contains("run complete")
    });
    assert!(done.contains(&format!("(seq 0..{total})")), "{done}");
    assert_eq!(
        number_after(&done, "skipped from a restarted simulator,"),
        total - 100
    );
    run.assert_no_shm_left();
}

#[test]
fn free_running_makes_every_update_owed_with_bounded_staleness() {
    let (total, starts, lead) = (3000u64, 100u64, 200u64);
    let toml = tiny_config(total, starts)
        + &format!("timing = \"free-running\"\nmax_lead_steps = {lead}\n");
    let run = Run::new("free", &toml);
    let (mut learner, _actor, mut sim) = run.run_to_the_end();
    let updates = total - starts;
    assert_every_transition_once(&mut learner, total, updates);
    let sent = sim.wait_for("the sim summary", Duration::ZERO, |l| {
        l.contains("stopped on")
    });
    let versions = &sent[sent
        .find("weights versions")
        .expect("versions in the summary")..];
    let newest_used = number_after(versions, "..");
    // The sim is at most `lead` steps ahead of the trained ones, and weights go out every policy_delay updates.
    let policy_delay = u64::from(run.config.learner.crossq.policy_delay);
    assert!(
        newest_used > 1 && newest_used + lead + policy_delay >= updates,
        "last step used weights version {newest_used}, {updates} updates in the run: {sent}"
    );
    run.assert_no_shm_left();
}
