//! The three real processes train together over iceoryx2 for a few hundred lockstep steps, and the policy the
//! learner exports then drives the actor on its own. Small networks keep it to seconds. A second run does the
//! same with an observation layout of another size, named only in the config: no process knows it otherwise.

use std::time::Duration;

use pipeline_tests::{Proc, assert_shm_clean, unique_run, workspace_binary};

const STEPS: u32 = 300;
const RUN_TIMEOUT: Duration = Duration::from_secs(120);
const EXIT: Duration = Duration::from_secs(10);

/// The paper's layout and the rear steering angles: 16 values.
const REAR_ANGLES_LAYOUT: &str = "task.observation=[\"robot_position\", \"goal_position\", \"wheel_speeds\", \
    \"steering_angles\", \"steering_rates\", \"rear_steering_angles\", \"centre_velocity\", \"yaw\", \"yaw_rate\"]";

#[test]
fn sim_actor_and_learner_train_in_lockstep_and_the_export_drives_the_actor() {
    let (run_dir, _) = train_three("three", &[]);
    let policy = run_dir.join("policy.safetensors");
    drive_with_policy_file(&policy);
    std::fs::remove_dir_all(&run_dir).ok();
}

#[test]
fn a_layout_of_another_size_trains_through_the_three_processes_from_the_config_alone() {
    let (run_dir, learner_output) = train_three(
        "layout",
        &[
            REAR_ANGLES_LAYOUT,
            "learner.input_features=egocentric",
            "learner.her.enabled=true",
            "learner.her.relabel=task",
        ],
    );
    assert!(
        learner_output.contains("16 observation values"),
        "the learner names the layout's size:\n{learner_output}"
    );
    let policy = std::fs::read(run_dir.join("policy.safetensors")).unwrap();
    let header_len = u64::from_le_bytes(policy[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&policy[8..8 + header_len]).unwrap();
    let arch: serde_json::Value =
        serde_json::from_str(header["__metadata__"]["arch"].as_str().unwrap()).unwrap();
    // 16 values, two more as egocentric features; the file names the layout's fields.
    assert_eq!(arch["obs_dim"], 18, "{arch}");
    assert_eq!(arch["observation"][5], "rear_steering_angles", "{arch}");
    assert_eq!(header["fc1.weight"]["shape"][0], 18, "{header}");
    let names: Vec<String> =
        serde_json::from_str(header["__metadata__"]["observation"].as_str().unwrap()).unwrap();
    assert_eq!((names.len(), names[10].as_str()), (16, "steering angle RL"));
    let checkpoint = std::fs::read(run_dir.join("checkpoint.safetensors")).unwrap();
    let header_len = u64::from_le_bytes(checkpoint[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value =
        serde_json::from_slice(&checkpoint[8..8 + header_len]).unwrap();
    let len = |name: &str| header[name]["shape"][0].as_u64().unwrap_or_else(|| panic!("{name}: {header}"));
    // The replay buffer's rows (one seq each) hold 16 observation values.
    assert_eq!(len("replay/obs"), 16 * len("replay/seq"));
    assert_eq!(len("replay/next_obs"), 16 * len("replay/seq"));
    std::fs::remove_dir_all(&run_dir).ok();
}

/// Trains `STEPS` lockstep steps through the three processes with `extra` settings for all three; checks that
/// every transition arrived once, that the actor used the learner's weights and that nothing stays in
/// /dev/shm. Returns the run directory and the learner's output.
fn train_three(name: &str, extra: &[&str]) -> (std::path::PathBuf, String) {
    let run = unique_run(name);
    let run_dir = std::env::temp_dir().join(format!("maneuvernet-{}", run.as_str()));
    let sets: Vec<String> = [
        format!("learner.total_steps={STEPS}"),
        "learner.learning_starts=100".into(),
        "learner.batch_size=32".into(),
        "learner.crossq.actor_width=32".into(),
        "learner.crossq.critic_width=256".into(),
    ]
    .into_iter()
    .chain(extra.iter().map(|s| s.to_string()))
    .flat_map(|kv| ["--set".to_string(), kv])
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
    assert_shm_clean(&run);
    (run_dir, learner.output())
}

/// The exported policy alone drives the actor.
fn drive_with_policy_file(policy: &std::path::Path) {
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
    assert_shm_clean(&replay);
}
