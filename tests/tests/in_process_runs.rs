//! `learner-proc train --in-process`, the reward study's trainer: a run stopped by a signal writes its
//! checkpoint and no policy (the study takes a policy for a finished row) and exits 130; its resume ends where a
//! straight run of the same config ends, with the same weights, bit for bit, and the same training log, its
//! training clock going on from where it stopped.

use std::path::Path;
use std::time::Duration;

use pipeline_tests::{Proc, ScratchDir, TinyRun, unique_run, workspace_binary};

const RUN_TIMEOUT: Duration = Duration::from_secs(120);

fn train(config: &Path, dir: &Path, resume: bool) -> Proc {
    let dir = dir.to_str().unwrap();
    let flag = if resume { "--resume" } else { "--run-dir" };
    let args = ["train", "--in-process", "--config", config.to_str().unwrap(), "--progress-interval-s", "0.1", flag, dir];
    let mut command = std::process::Command::new(workspace_binary("learner-proc"));
    // One thread, as the study trains its rows.
    command.args(args).env("RAYON_NUM_THREADS", "1");
    Proc::spawn_command("learner-proc", command)
}

#[test]
fn a_stopped_in_process_run_resumes_to_the_policy_of_a_straight_run() {
    let scratch = ScratchDir::new(&unique_run("inproc"));
    let config = scratch.path().join("tiny.toml");
    let tiny = TinyRun { checkpoint_interval: 1000, ..TinyRun::new(4000) };
    std::fs::write(&config, tiny.toml()).unwrap();

    let straight = scratch.path().join("straight");
    let mut run = train(&config, &straight, false);
    assert!(run.wait_exit(RUN_TIMEOUT).success(), "{}", run.output());

    let stopped = scratch.path().join("stopped");
    let mut run = train(&config, &stopped, false);
    run.wait_for_line("progress: env_steps", RUN_TIMEOUT);
    run.interrupt();
    let status = run.wait_exit(RUN_TIMEOUT);
    let output = run.output();
    assert_eq!(status.code(), Some(130), "{output}");
    assert!(output.contains("stopped by SIGINT at"), "{output}");
    assert!(stopped.join("checkpoint.safetensors").exists(), "{output}");
    assert!(!stopped.join("policy.safetensors").exists(), "no policy before the end: {output}");

    let ck = learner_proc::checkpoint::Checkpoint::read(&stopped.join("checkpoint.safetensors")).unwrap();
    let clock_at_stop = f64::from_bits(ck.get_u64("loop/training_seconds").unwrap());
    let csv_rows_before_resume = std::fs::read_to_string(stopped.join("training.csv")).unwrap().lines().count() - 1;

    let mut run = train(&config, &stopped, true);
    assert!(run.wait_exit(RUN_TIMEOUT).success(), "{}", run.output());
    let resumed = run.output();
    assert!(resumed.contains("resumed from"), "{resumed}");

    let policy = |dir: &Path| shared::policy_file::load_policy(&dir.join("policy.safetensors")).unwrap().params;
    let (a, b) = (policy(&straight), policy(&stopped));
    assert!(a.len() == b.len() && a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
        "the resumed run's weights differ from the straight run's");
    let csv = |dir: &Path| std::fs::read_to_string(dir.join("training.csv")).unwrap();
    let columns = |text: String| -> Vec<String> {
        // The wall time (the last column) differs; everything else is the run's.
        text.lines().map(|l| l.rsplit_once(',').map_or(l, |(head, _)| head).to_string()).collect()
    };
    assert_eq!(columns(csv(&straight)), columns(csv(&stopped)));
    // The training clock goes on across the resume instead of starting again at zero: the checkpoint holds it,
    // at least as far as the log had gone, and the rows after the resume start from it.
    let walls: Vec<f64> =
        csv(&stopped).lines().skip(1).map(|l| l.rsplit_once(',').unwrap().1.parse().unwrap()).collect();
    let (before, after) = walls.split_at(csv_rows_before_resume);
    assert!(clock_at_stop > 0.0 && before.iter().all(|&w| w <= clock_at_stop), "{clock_at_stop} vs {before:?}");
    assert!(after.iter().all(|&w| w >= clock_at_stop), "the wall column went back at the resume: {walls:?}");
    // The resumed process's last line gives the run's training time too (the part before the stop included),
    // not its own alone: at least the wall time of the log's last row.
    let last = resumed.lines().find(|l| l.starts_with("in-process loop:")).expect("the last line");
    let seconds: f64 = last.split(" updates in ").nth(1).and_then(|t| t.split(' ').next()).unwrap().parse().unwrap();
    assert!(seconds >= walls[walls.len() - 1], "{last}: the log's last row is at {} s", walls[walls.len() - 1]);
}
