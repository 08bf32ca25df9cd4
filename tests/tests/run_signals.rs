//! A run of `scripts/train.sh` survives its user's signals, with real processes and real signals on a tiny
//! kinematic run of a few thousand steps:
//! - Ctrl-C (SIGINT to the script's whole process group), pressed twice, during the updates: the learner writes
//!   its checkpoint and policy, learner.log keeps its lines, every process is gone, /dev/shm is clean, and the
//!   script exits 130 with one line saying how to resume; a resume stopped by `timeout`'s SIGTERM to the group in
//!   its first milliseconds exits 143 and keeps the checkpoint; the next resume completes, and every transition of
//!   the run arrived once across the resumes;
//! - a signal to one process (SIGTERM to the learner) stops the run the same way (143); SIGKILL of the sim makes
//!   the script exit 1 at once naming it, with /dev/shm clean;
//! - job control: SIGSTOP and SIGCONT of the actor, the sim and the learner in turn, and Ctrl-Z / `fg` (SIGTSTP,
//!   SIGCONT to the group), pause the run, which then completes with exit 0 and every transition once;
//! - a learner that fails in its first milliseconds (a resume of a corrupt checkpoint, a config it refuses at
//!   start) makes the script exit 1 within seconds, its error on the console; so does a run directory that
//!   cannot be created.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pipeline_tests::{
    Proc, ScratchDir, TinyRun, assert_shm_clean, group_members, number_after, process_state, train_script,
    train_script_in_background, unique_run,
};
use protocol::RunName;

const TOTAL: u64 = 3000;
/// The total_steps of a run that a test stops: far more than the test lets it make.
const ENDLESS: u64 = 1_000_000;
/// A whole run takes a few seconds; this bounds a busy machine.
const RUN_TIMEOUT: Duration = Duration::from_secs(60);
/// A stopped or failed run ends within this.
const STOP_TIMEOUT: Duration = Duration::from_secs(20);

/// A scratch directory with the tiny config; runs go to `<scratch>/run`.
struct Setup {
    scratch: ScratchDir,
    config: PathBuf,
}

impl Setup {
    fn new(tag: &str) -> Self {
        let scratch = ScratchDir::new(&unique_run(tag));
        let config = scratch.path().join("tiny.toml");
        std::fs::write(&config, TinyRun::new(TOTAL).toml()).unwrap();
        Self { scratch, config }
    }

    fn run_dir(&self) -> PathBuf {
        self.scratch.path().join("run")
    }

    fn start(&self, extra: &[&str]) -> Proc {
        let dir = self.run_dir();
        let mut args = vec![
            "--config",
            self.config.to_str().unwrap(),
            "--run-dir",
            dir.to_str().unwrap(),
            "--check-steps",
            "0",
        ];
        args.extend_from_slice(extra);
        train_script(&args)
    }

    /// A new run once it trains (its first progress line, after a few seconds), and its namespace. It could
    /// not end by itself before the test stops it.
    fn training(&self) -> (Proc, RunName) {
        let mut script = self.start(&["--set", &format!("learner.total_steps={ENDLESS}")]);
        let run = run_name(&mut script);
        script.wait_for_line("progress: env_steps", RUN_TIMEOUT);
        (script, run)
    }

    fn resume(&self, extra: &[&str]) -> Proc {
        let dir = self.run_dir();
        let mut args = vec!["--resume", dir.to_str().unwrap(), "--check-steps", "0"];
        args.extend_from_slice(extra);
        train_script(&args)
    }

    /// The lines of learner.log.
    fn learner_log(&self) -> Vec<String> {
        std::fs::read_to_string(self.run_dir().join("learner.log"))
            .unwrap_or_default()
            .lines()
            .map(str::to_string)
            .collect()
    }
}

/// Waits until the script's processes are there (its `run NAME, run dir ...` line); the run's namespace.
fn run_name(script: &mut Proc) -> RunName {
    let line = script.wait_for_line("train.sh: run ", Duration::from_secs(60));
    let name = line["train.sh: run ".len()..].split(',').next().unwrap();
    RunName::new(name).unwrap()
}

/// After the script's end: nothing of its process group is left (the follower of the log ends within a poll),
/// and nothing of the run in /dev/shm.
fn assert_all_gone(script: &Proc, run: &RunName) {
    let deadline = Instant::now() + Duration::from_secs(3);
    while !group_members(script.pid()).is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(
        group_members(script.pid()),
        vec![],
        "processes of the run left"
    );
    assert_shm_clean(run);
}

/// The pid of the member of the script's group named `name`.
fn member(script: &Proc, name: &str) -> u32 {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some((pid, _)) = group_members(script.pid())
            .into_iter()
            .find(|(_, n)| n == name)
        {
            return pid;
        }
        assert!(Instant::now() < deadline, "no {name} in the run");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until `pid` is stopped (state T): a process in a disk write stops when the write is done.
fn assert_stops(pid: u32, name: &str) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while process_state(pid) != Some('T') {
        assert!(Instant::now() < deadline, "{name} did not stop: state {:?}", process_state(pid));
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn kill(pid: u32, which: &str) {
    let ok = std::process::Command::new("kill")
        .args([which, &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {which} {pid}");
}

/// The script's exit code, with its output when the test fails.
fn exit_code(script: &mut Proc, timeout: Duration) -> i32 {
    let status = script.wait_exit(timeout);
    status
        .code()
        .unwrap_or_else(|| panic!("train.sh ended by {status}:\n{}", script.output()))
}

/// The script's `stopped by` line: exactly one, naming the resume command for `dir`.
fn assert_one_resume_line(script: &mut Proc, dir: &Path) -> String {
    let output = script.output();
    let lines: Vec<&str> = output
        .lines()
        .filter(|l| l.starts_with("train.sh: stopped"))
        .collect();
    assert_eq!(lines.len(), 1, "one line on the stop:\n{output}");
    assert!(
        lines[0].contains(&format!("scripts/train.sh --resume {}", dir.display())),
        "{output}"
    );
    assert!(!output.contains("train.sh: done"), "{output}");
    lines[0].to_string()
}

/// A stopped script: exit `code`, one stop line starting with `starts` (and naming the resume), nothing left.
fn assert_stopped(script: &mut Proc, run: &RunName, dir: &Path, code: i32, starts: &str) {
    assert_eq!(exit_code(script, STOP_TIMEOUT), code, "{}", script.output());
    let line = assert_one_resume_line(script, dir);
    assert!(line.starts_with(starts), "{line}");
    assert_all_gone(script, run);
}

/// The learner's summary line of its latest run in `log`, which must start with `how`.
fn summary<'a>(log: &'a [String], how: &str) -> &'a str {
    let line = log
        .iter()
        .rev()
        .find(|l| l.contains("transitions exactly once"))
        .unwrap_or_else(|| panic!("no learner summary in learner.log:\n{}", log.join("\n")));
    assert!(line.starts_with(&format!("learner-proc: {how}")), "{line}");
    line
}

#[test]
fn ctrl_c_and_timeout_stop_the_run_with_its_files_and_the_resumes_complete_it_exactly_once() {
    let setup = Setup::new("sigint");
    let dir = setup.run_dir();

    // Ctrl-C during the updates, and again while the learner stops (an impatient user).
    let (mut first, run) = setup.training();
    first.signal_group("-INT");
    std::thread::sleep(Duration::from_millis(100));
    first.signal_group("-INT");
    assert_stopped(&mut first, &run, &dir, 130, "train.sh: stopped by SIGINT at ");
    let log = setup.learner_log();
    assert!(
        log.iter().any(|l| l.starts_with("progress: env_steps")),
        "learner.log keeps its lines:\n{}",
        log.join("\n")
    );
    let stopped = summary(&log, "stopped by SIGINT");
    let n = number_after(stopped, "received");
    assert!(n > 0, "{stopped}");
    assert!(stopped.contains(&format!("exactly once (seq 0..{n})")), "{stopped}");
    assert!(log.iter().any(|l| l.contains(&format!("checkpoint and policy written to {} ({n} env steps", dir.display()))));
    assert!(dir.join("checkpoint.safetensors").exists() && dir.join("policy.safetensors").exists());

    // `timeout`'s SIGTERM to the group in the resume's first milliseconds: whatever had started stops cleanly,
    // and the checkpoint stays where the learner had it.
    let mut second = setup.resume(&[]);
    let run = run_name(&mut second);
    std::thread::sleep(Duration::from_millis(20));
    second.signal_group("-TERM");
    assert_stopped(&mut second, &run, &dir, 143, "train.sh: stopped by SIGTERM");

    // The resume that completes (a few more steps: the one key a resume may change): every transition after
    // the checkpoint, once.
    let end = n + TOTAL / 2;
    let mut third = setup.resume(&["--set", &format!("learner.total_steps={end}")]);
    let run = run_name(&mut third);
    assert_eq!(exit_code(&mut third, RUN_TIMEOUT), 0, "{}", third.output());
    assert!(third.output().contains("train.sh: done"), "{}", third.output());
    assert_all_gone(&third, &run);
    let log = setup.learner_log();
    let resumed = log
        .iter()
        .rev()
        .find(|l| l.contains("resumed from"))
        .expect("the last run resumed");
    let from = number_after(resumed, "checkpoint.safetensors:");
    assert!(from >= n && from < end, "the checkpoint of the first run or later: {resumed}");
    let done = summary(&log, "run complete");
    assert!(
        done.contains(&format!(
            "received {} transitions exactly once (seq {from}..{end})",
            end - from
        )),
        "{done}"
    );
}

#[test]
fn a_background_run_started_with_sigint_ignored_still_stops_on_sigint_to_the_script() {
    let setup = Setup::new("bgint");
    let dir = setup.run_dir();
    let config = setup.config.to_str().unwrap().to_string();
    let steps = format!("learner.total_steps={ENDLESS}");
    let mut script = train_script_in_background(&[
        "--config", &config, "--run-dir", dir.to_str().unwrap(), "--check-steps", "0", "--set", &steps,
    ]);
    let run = run_name(&mut script);
    script.wait_for_line("progress: env_steps", RUN_TIMEOUT);
    // `kill -INT PID` of the script alone, as one stops a `scripts/train.sh &` or a nohup run.
    script.interrupt();
    assert_stopped(&mut script, &run, &dir, 130, "train.sh: stopped by SIGINT at ");
    assert!(dir.join("checkpoint.safetensors").exists());
}

#[test]
fn a_signal_to_one_process_stops_the_run_and_a_killed_one_fails_it_at_once() {
    let setup = Setup::new("one");
    let dir = setup.run_dir();

    let (mut script, run) = setup.training();
    kill(member(&script, "learner-proc"), "-TERM");
    assert_stopped(&mut script, &run, &dir, 143, "train.sh: stopped by SIGTERM to learner-proc");
    summary(&setup.learner_log(), "stopped by SIGTERM");

    // SIGKILL of the sim: exit 1 at once, naming it; the others clean up after it.
    let mut script = setup.resume(&[]);
    let run = run_name(&mut script);
    script.wait_for_line("attached: starting", RUN_TIMEOUT);
    kill(member(&script, "sim-proc"), "-KILL");
    assert_eq!(exit_code(&mut script, STOP_TIMEOUT), 1, "{}", script.output());
    let output = script.output();
    assert!(
        output.contains("train.sh: sim-proc was ended by SIGKILL (status 137)"),
        "{output}"
    );
    assert_all_gone(&script, &run);
}

#[test]
fn sigstop_and_sigcont_of_each_process_and_ctrl_z_then_fg_only_pause_the_run() {
    // Longer than the others: it must still run when the script is stopped.
    const LONGER: u64 = 2 * TOTAL;
    let setup = Setup::new("jobctl");
    let mut script = setup.start(&["--set", &format!("learner.total_steps={LONGER}")]);
    let run = run_name(&mut script);
    script.wait_for_line("attached: starting", RUN_TIMEOUT);

    // Each process stopped and continued in turn, the actor first (it used to exit on the continue).
    for name in ["actor-proc", "sim-proc", "learner-proc"] {
        let pid = member(&script, name);
        kill(pid, "-STOP");
        assert_stops(pid, name);
        std::thread::sleep(Duration::from_millis(300));
        kill(pid, "-CONT");
        std::thread::sleep(Duration::from_millis(200));
    }

    // Ctrl-Z: everything stops (the script too) and stays stopped; `fg`: everything goes on.
    script.signal_group("-TSTP");
    std::thread::sleep(Duration::from_millis(300));
    let members = group_members(script.pid());
    for (pid, name) in &members {
        if ["learner-proc", "actor-proc", "sim-proc"].contains(&name.as_str()) {
            assert_stops(*pid, name);
        }
    }
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        group_members(script.pid()).len(),
        members.len(),
        "nothing ended while stopped"
    );
    script.signal_group("-CONT");

    assert_eq!(exit_code(&mut script, RUN_TIMEOUT), 0, "{}", script.output());
    assert!(script.output().contains("train.sh: done"), "{}", script.output());
    assert_all_gone(&script, &run);
    let log = setup.learner_log();
    let done = summary(&log, "run complete");
    assert!(
        done.contains(&format!("received {LONGER} transitions exactly once (seq 0..{LONGER})")),
        "{done}"
    );
}

/// The script of a run whose learner fails: exit 1, the learner's `Error:` line naming `what` on the console,
/// nothing left; its output.
fn assert_learner_error_shown(mut script: Proc, what: &str) -> String {
    let run = run_name(&mut script);
    assert_eq!(exit_code(&mut script, STOP_TIMEOUT), 1, "{}", script.output());
    let output = script.output();
    assert!(
        output.contains("train.sh: learner-proc exited with status 1; the end of its log"),
        "{output}"
    );
    assert!(
        output
            .lines()
            .any(|l| l.trim_start().starts_with("Error:") && l.contains(what)),
        "the learner's error on the console:\n{output}"
    );
    assert_all_gone(&script, &run);
    output
}

#[test]
fn an_early_failure_ends_the_script_within_seconds_with_the_error_on_the_console() {
    let setup = Setup::new("early");
    let dir = setup.run_dir();

    // A resume of a checkpoint whose header is unreadable: refused before anything starts, the reason shown.
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(&setup.config, dir.join("config.toml")).unwrap();
    std::fs::write(dir.join("checkpoint.safetensors"), b"not a checkpoint at all").unwrap();
    let mut script = setup.resume(&[]);
    assert_eq!(exit_code(&mut script, STOP_TIMEOUT), 1, "{}", script.output());
    let output = script.output();
    assert!(
        output.contains("train.sh: nothing was started")
            && output.contains("checkpoint.safetensors is not a readable safetensors file"),
        "{output}"
    );
    std::fs::remove_dir_all(&dir).unwrap();

    // A checkpoint whose header reads but whose tensors are cut off: the learner fails in its first
    // milliseconds, after the sim and the actor started; they, which would wait for it, are stopped.
    let mut complete = setup.start(&[]);
    assert_eq!(exit_code(&mut complete, RUN_TIMEOUT), 0, "{}", complete.output());
    let checkpoint = dir.join("checkpoint.safetensors");
    let bytes = std::fs::read(&checkpoint).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    std::fs::write(&checkpoint, &bytes[..8 + header_len + 16]).unwrap();
    let started = Instant::now();
    let output = assert_learner_error_shown(setup.resume(&[]), "checkpoint");
    assert!(started.elapsed() < Duration::from_secs(15), "{output}");

    // A config no training run takes: its error text, before anything starts.
    let mut script = setup.start(&["--set", "pipeline.timing=real-time"]);
    assert_eq!(exit_code(&mut script, STOP_TIMEOUT), 1, "{}", script.output());
    let output = script.output();
    assert!(
        output.contains("pipeline.timing = real-time is paced by the robot bridge")
            && output.contains("train.sh: nothing was started"),
        "{output}"
    );

    // A run directory that cannot be created: the reason, not silence.
    let blocker = setup.scratch.path().join("a-file");
    std::fs::write(&blocker, b"").unwrap();
    let mut script = train_script(&[
        "--config",
        setup.config.to_str().unwrap(),
        "--run-dir",
        blocker.join("run").to_str().unwrap(),
        "--check-steps",
        "0",
    ]);
    assert_eq!(exit_code(&mut script, STOP_TIMEOUT), 1, "{}", script.output());
    let output = script.output();
    assert!(
        output.contains("cannot create the run directory") && output.contains("Not a directory"),
        "{output}"
    );
}
