//! The three real processes train together over iceoryx2 for a few hundred lockstep steps, and the policy the
//! learner exports then drives the actor on its own. Small networks keep it to seconds.

use std::time::Duration;

use pipeline_tests::{Proc, unique_run, workspace_binary};
use shared::protocol::leftover_shm_files;

const STEPS: u32 = 300;
const RUN_TIMEOUT: Duration = Duration::from_secs(120);
const EXIT: Duration = Duration::from_secs(10);

#[test]
fn sim_actor_and_learner_train_in_lockstep_and_the_export_drives_the_actor() {
    let run = unique_run("three");
    let run_dir = std::env::temp_dir().join(format!("maneuvernet-{}", run.as_str()));
    let sets: Vec<String> = [
        format!("learner.total_steps={STEPS}"),
        "learner.learning_starts=100".into(),
        "learner.batch_size=32".into(),
        "learner.crossq.actor_width=32".into(),
        "learner.crossq.critic_width=256".into(),
    ]
    .iter()
    .flat_map(|kv| ["--set".to_string(), kv.clone()])
    .collect();
    let with_sets = |head: &[&str]| -> Vec<String> {
        head.iter()
            .map(|s| s.to_string())
            .chain(sets.iter().cloned())
            .collect()
    };
    let spawn = |binary: &str, args: &[String]| {
        Proc::spawn(
            workspace_binary(binary),
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
        )
    };

    let mut actor = spawn("actor-proc", &with_sets(&["serve", "--run", run.as_str()]));
    let dir = run_dir.to_str().unwrap();
    let mut learner = spawn(
        "learner-proc",
        &with_sets(&["train", "--run", run.as_str(), "--run-dir", dir]),
    );
    let mut sim = spawn("sim-proc", &with_sets(&["train", "--run", run.as_str()]));

    let learner_status = learner.wait_exit(RUN_TIMEOUT);
    assert!(
        learner_status.success(),
        "learner: {learner_status}\n{}",
        learner.output()
    );
    let sim_status = sim.wait_exit(EXIT);
    assert!(sim_status.success(), "sim: {sim_status}\n{}", sim.output());
    assert!(
        learner
            .output()
            .contains(&format!("received {STEPS} transitions exactly once")),
        "every transition reaches the learner once:\n{}",
        learner.output()
    );
    actor.terminate();
    assert!(actor.wait_exit(EXIT).success(), "{}", actor.output());
    let output = actor.output();
    assert!(
        output.contains(&format!("answered {STEPS} observation batches")),
        "{output}"
    );
    assert!(
        output.contains("acting with weights version"),
        "the actor used the learner's weights:\n{output}"
    );
    assert_eq!(
        leftover_shm_files(&run),
        Vec::<String>::new(),
        "shared memory left behind"
    );

    // The exported policy alone drives the actor.
    let policy = run_dir.join("policy.safetensors");
    assert!(policy.exists(), "the learner exported {}", policy.display());
    let replay = unique_run("three-replay");
    let mut file_actor = Proc::spawn(
        workspace_binary("actor-proc"),
        &[
            "serve",
            "--run",
            replay.as_str(),
            "--policy",
            policy.to_str().unwrap(),
            "--deterministic",
        ],
    );
    let sim_double = std::path::PathBuf::from(env!("CARGO_BIN_EXE_sim-double"));
    let mut driver = Proc::spawn(sim_double, &["--run", replay.as_str(), "--batches", "20"]);
    assert!(
        driver.wait_exit(EXIT * 2).success(),
        "{}\n{}",
        driver.output(),
        file_actor.output()
    );
    file_actor.terminate();
    assert!(
        file_actor.wait_exit(EXIT).success(),
        "{}",
        file_actor.output()
    );
    assert!(
        file_actor.output().contains("weights from the policy file"),
        "{}",
        file_actor.output()
    );
    assert_eq!(
        leftover_shm_files(&replay),
        Vec::<String>::new(),
        "shared memory left behind"
    );
    std::fs::remove_dir_all(&run_dir).ok();
}
