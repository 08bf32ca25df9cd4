//! A checkpoint taken mid-run and resumed gives bitwise the same agent as the uninterrupted run, with the real
//! CrossQ agent on the kinematic env; and a checkpoint of another configuration or a damaged file is refused
//! with an error that names what is wrong.

use std::path::PathBuf;

use learner_proc::agent::{Agent, StateVisitor};
use learner_proc::sac::{CrossQ, CrossQParams};
use learner_proc::replay::ACTION_DIM;
use learner_proc::train_loop::{GoalSource, LoopSettings, TrainError, TrainLoop};
use shared::config::Config;
use shared::env::Env;
use shared::robot::KinematicPlant;
/// The paper's observation.
const OBS_DIM: usize = 14;

/// Small nets and short episodes so the test takes well under a second; the BatchRenorm warm-up is shortened so
/// the resume point falls inside the renormalisation phase, whose counters must survive too.
fn config() -> Config {
    let mut c = Config::default();
    c.task.max_episode_steps = 40;
    c.learner.learning_starts = 50;
    c.learner.batch_size = 32;
    c.learner.buffer_size = 2_000;
    c.learner.crossq.actor_width = 32;
    c.learner.crossq.critic_width = 256;
    c.learner.crossq.brn_warmup_steps = 30;
    c
}

fn agent(c: &Config) -> CrossQ {
    CrossQ::new(CrossQParams::from_config(&c.learner, OBS_DIM, ACTION_DIM))
}

fn env(c: &Config) -> Env<KinematicPlant> {
    Env::new(KinematicPlant::new(c.robot), c, c.learner.seed).unwrap()
}

/// Every tensor and counter of an agent, as bits.
#[derive(Default, PartialEq, Debug)]
struct Snapshot(Vec<(String, Vec<u32>)>, Vec<(String, u64)>);

impl StateVisitor for Snapshot {
    fn tensor(&mut self, name: &str, data: &mut [f32]) {
        self.0
            .push((name.to_string(), data.iter().map(|v| v.to_bits()).collect()));
    }
    fn counter(&mut self, name: &str, value: &mut u64) {
        self.1.push((name.to_string(), *value));
    }
}

fn snapshot(agent: &mut dyn Agent) -> Snapshot {
    let mut s = Snapshot::default();
    agent.visit_state(&mut s);
    s
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir()
        .join(format!(
            "maneuvernet-ckpt-test-{}-{name}",
            std::process::id()
        ))
        .join("ck.safetensors")
}

#[test]
fn resumed_crossq_run_is_bitwise_the_uninterrupted_one() {
    resume_is_bitwise("bitwise", &config());
}

/// A buffer of a million slots holding a few hundred transitions: its checkpoint stores those (a few hundred
/// kB besides the networks, not the 146 MB of the capacity), and resuming from it is still the same run.
#[test]
fn an_almost_empty_large_buffer_checkpoints_small_and_resumes_bitwise() {
    let mut c = config();
    c.learner.buffer_size = 1_000_000;
    let (bytes, transitions) = resume_is_bitwise("large", &c);
    let networks = resume_is_bitwise("small", &config()).0 - 142 * transitions;
    assert!(
        bytes <= networks + 142 * transitions + 4096,
        "{bytes} B for {transitions} transitions and {networks} B of networks"
    );
}

/// Runs `c` 3 episodes, checkpoints, runs 4 more; resumes the checkpoint for the same 4 and compares every
/// tensor of the agents. Returns the checkpoint's size and the transitions it holds.
fn resume_is_bitwise(name: &str, c: &Config) -> (u64, u64) {
    let c = c.clone();
    let goals = GoalSource::Env;
    let mut straight = TrainLoop::new(
        env(&c),
        agent(&c),
        LoopSettings::from_config(&c),
        goals.clone(),
    )
    .unwrap();
    straight.run_episodes(3).unwrap();
    let at_save = straight.steps();
    let path = tmp(name);
    straight.save_checkpoint(&path, &c, true).unwrap();
    let bytes = std::fs::metadata(&path).unwrap().len();
    straight.run_episodes(4).unwrap();
    let updates_after_save = straight.agent().n_updates() - (at_save - c.learner.learning_starts);
    assert!(
        updates_after_save >= 100,
        "the comparison covers many updates ({updates_after_save})"
    );

    let mut resumed = TrainLoop::resume(env(&c), agent(&c), &c, goals, &path).unwrap();
    assert_eq!(resumed.steps(), at_save);
    resumed.run_episodes(4).unwrap();
    assert_eq!(resumed.steps(), straight.steps());
    let (a, b) = (
        snapshot(resumed.agent_mut()),
        snapshot(straight.agent_mut()),
    );
    assert!(
        !a.0.is_empty() && a.0.iter().any(|(n, _)| n.contains("adam")),
        "the state includes Adam moments"
    );
    for ((name, x), (_, y)) in a.0.iter().zip(&b.0) {
        assert!(x == y, "tensor `{name}` differs after resume");
    }
    assert_eq!(a, b);
    // A fresh agent differs from the trained one: the comparison is not vacuous.
    assert_ne!(snapshot(&mut agent(&c)).0, b.0);
    std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    (bytes, at_save)
}

#[test]
fn another_configuration_or_a_damaged_file_is_refused_by_name() {
    let c = config();
    let mut run = TrainLoop::new(
        env(&c),
        agent(&c),
        LoopSettings::from_config(&c),
        GoalSource::Env,
    )
    .unwrap();
    run.run_episodes(2).unwrap();
    let path = tmp("refuse");
    run.save_checkpoint(&path, &c, false).unwrap();

    let mut wider = c.clone();
    wider.learner.crossq.critic_width = 512;
    let err = TrainLoop::resume(env(&wider), agent(&wider), &wider, GoalSource::Env, &path)
        .err()
        .unwrap();
    assert!(
        err.to_string().contains("learner.crossq.critic_width"),
        "{err}"
    );

    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 100]).unwrap();
    let err = TrainLoop::resume(env(&c), agent(&c), &c, GoalSource::Env, &path)
        .err()
        .unwrap();
    assert!(
        matches!(err, TrainError::Checkpoint(_)) && err.to_string().contains("not a readable"),
        "{err}"
    );
    std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
}
