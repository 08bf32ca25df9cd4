//! One run per run directory and per run namespace, and one config per run, through the real processes and the
//! real `scripts/train.sh`, with tiny networks on the kinematic backend:
//! - a simulator or an actor started with another config than the learner's is refused, naming both hashes (the
//!   simulator by itself or by the learner, whichever sees the other first; the actor by the learner), and an
//!   actor of another config joining a run ends it with a checkpoint from which it resumes;
//! - five resumes through train.sh each train the run's own config.toml: the simulator's logged hash is the
//!   learner's and the file's every time, and every transition arrives exactly once;
//! - a new run over a run's directory, and a resume whose network differs from the checkpoint's, are refused
//!   without changing a byte of the directory;
//! - while a learner runs, a second learner in its namespace, a second learner in its directory and train.sh on
//!   its directory are refused naming it, and the first run then completes unharmed;
//! - a SIGKILLed learner leaves neither lock behind: its run resumes in the same directory and namespace.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use pipeline_tests::{
    Proc, ScratchDir, TinyRun, assert_shm_clean, number_after, unique_run, workspace_binary,
};
use protocol::RunName;
use shared::config::Config;

const RUN_TIMEOUT: Duration = Duration::from_secs(60);
const EXIT: Duration = Duration::from_secs(10);

fn spawn(binary: &str, args: &[&str]) -> Proc {
    Proc::spawn(workspace_binary(binary), args)
}

/// A run namespace, a scratch directory, and a config file in it.
struct Setup {
    run: RunName,
    scratch: ScratchDir,
    config: PathBuf,
}

impl Setup {
    fn new(tag: &str, total_steps: u64) -> Self {
        let run = unique_run(tag);
        let scratch = ScratchDir::new(&run);
        let config = scratch.path().join("test.toml");
        std::fs::write(
            &config,
            TinyRun { checkpoint_interval: 500, ..TinyRun::new(total_steps) }.toml(),
        )
        .unwrap();
        Self {
            run,
            scratch,
            config,
        }
    }

    fn dir(&self, name: &str) -> PathBuf {
        self.scratch.path().join(name)
    }

    fn config(&self) -> &str {
        self.config.to_str().unwrap()
    }

    fn hash(&self, sets: &[&str]) -> String {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::load(Some(&self.config), &sets).unwrap().hash()
    }

    /// `learner-proc train` of this config in `run` and `dir`, with `extra` arguments.
    fn learner(&self, run: &RunName, dir: &Path, extra: &[&str]) -> Proc {
        let mut args = vec![
            "train",
            "--config",
            self.config(),
            "--run",
            run.as_str(),
            "--run-dir",
            dir.to_str().unwrap(),
            "--progress-interval-s",
            "1000",
        ];
        args.extend_from_slice(extra);
        spawn("learner-proc", &args)
    }

    /// Resumes the run of `dir` in this namespace with a new actor and simulator, to `total` env steps:
    /// asserts that the rest of the run arrived exactly once and that nothing stays in /dev/shm. Returns the
    /// env steps of the checkpoint it resumed from.
    fn resume_to_the_end(&self, dir: &Path, total: u64) -> u64 {
        let mut resumed = self.learner(&self.run, dir, &["--resume", dir.to_str().unwrap()]);
        let from = number_after(
            &resumed.wait_for_line("resumed from", EXIT),
            "safetensors: ",
        );
        let mut actor = self.actor(&[]);
        let mut sim = self.sim(&[]);
        resumed.assert_success(RUN_TIMEOUT);
        let once = last_line_with(&resumed.output(), "exactly once");
        println!("resumed from {from} env steps: {once}");
        assert!(
            once.contains(&format!(
                "received {} transitions exactly once (seq {from}..{total})",
                total - from
            )),
            "{once}"
        );
        sim.assert_success(EXIT);
        actor.terminate();
        actor.assert_success(EXIT);
        assert_shm_clean(&self.run);
        from
    }

    /// The learner, the actor and the simulator of a new run in `dir`, once its first checkpoint is written.
    fn start_until_a_checkpoint(&self, dir: &Path) -> (Proc, Proc, Proc) {
        let learner = self.learner(&self.run, dir, &[]);
        let actor = self.actor(&[]);
        let sim = self.sim(&[]);
        let checkpoint = dir.join("checkpoint.safetensors");
        wait_until("a first checkpoint", RUN_TIMEOUT, || checkpoint.exists());
        (learner, actor, sim)
    }

    fn actor(&self, sets: &[&str]) -> Proc {
        self.peer("actor-proc", "serve", sets)
    }

    fn sim(&self, sets: &[&str]) -> Proc {
        self.peer("sim-proc", "train", sets)
    }

    /// `binary command` in this run with this config and `sets` on top.
    fn peer(&self, binary: &str, command: &str, sets: &[&str]) -> Proc {
        let mut args = vec![
            command,
            "--run",
            self.run.as_str(),
            "--config",
            self.config(),
        ];
        args.extend(sets.iter().flat_map(|s| ["--set", s]));
        spawn(binary, &args)
    }
}

/// `scripts/train.sh ARGS --check-steps 0` with this build's binaries: its exit status and everything it printed.
fn train_sh(args: &[&str]) -> (bool, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/train.sh");
    let bin_dir = workspace_binary("learner-proc")
        .parent()
        .unwrap()
        .to_path_buf();
    let out = Command::new("bash")
        .arg(&script)
        .args(args)
        .args(["--check-steps", "0", "--bin-dir"])
        .arg(&bin_dir)
        .stdin(std::process::Stdio::null())
        .output()
        .expect("run scripts/train.sh");
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// Every file under `dir` (relative name, bytes): what "nothing changed" is checked against.
fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, files: &mut BTreeMap<String, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, files);
            } else {
                let name = path.strip_prefix(root).unwrap().display().to_string();
                files.insert(name, std::fs::read(&path).unwrap());
            }
        }
    }
    let mut files = BTreeMap::new();
    walk(dir, dir, &mut files);
    files
}

fn assert_unchanged(dir: &Path, before: &BTreeMap<String, Vec<u8>>, what: &str) {
    let after = snapshot(dir);
    let names = |m: &BTreeMap<String, Vec<u8>>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(
        names(&after),
        names(before),
        "{what}: the files of the run directory changed"
    );
    for (name, bytes) in before {
        assert!(after[name] == *bytes, "{what}: {name} changed");
    }
}

/// The last line of a log containing `needle`.
fn last_line_with(text: &str, needle: &str) -> String {
    text.lines()
        .rev()
        .find(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("no line with {needle:?} in:\n{text}"))
        .to_string()
}

/// The 16 hex digits after "config hash " in `line`.
fn hash_in(line: &str) -> String {
    let at = line
        .find("config hash ")
        .unwrap_or_else(|| panic!("no config hash in {line:?}"));
    line[at + "config hash ".len()..].chars().take(16).collect()
}

fn wait_until(what: &str, timeout: Duration, done: impl Fn() -> bool) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(Instant::now() < deadline, "{what} within {timeout:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_simulator_of_another_config_is_refused_naming_both_hashes() {
    let setup = Setup::new("cfgsim", 400);
    let (ours, theirs) = (setup.hash(&[]), setup.hash(&["task.d_th=0.12"]));
    let mut learner = setup.learner(&setup.run, &setup.dir("run"), &[]);
    learner.wait_for_line("config hash", EXIT);
    let mut sim = setup.sim(&["task.d_th=0.12"]);
    // Whichever of the two sees the other first refuses; the run never starts.
    let deadline = Instant::now() + RUN_TIMEOUT;
    let refused = loop {
        learner.drain();
        sim.drain();
        let lines = learner.seen().iter().chain(sim.seen());
        if let Some(line) = lines.into_iter().find(|l| l.contains("runs config")) {
            break line.clone();
        }
        assert!(
            Instant::now() < deadline,
            "no refusal:\n{}\n{}",
            learner.output(),
            sim.output()
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    println!("refused: {refused}");
    assert!(
        refused.contains(&ours) && refused.contains(&theirs),
        "both hashes: {refused}"
    );
    assert!(
        refused.contains(&format!("runs config {ours}"))
            || refused.contains(&format!(
                "runs config {theirs}, this process runs config {ours}"
            )),
        "{refused}"
    );
    end_refused_run(&setup.run, &mut learner, &mut sim, None);
}

/// Ends a run refused before it started: a refusing learner or sim has failed, the other one stops on SIGINT,
/// the actor on SIGTERM; the sim took no step and the run left nothing in /dev/shm.
fn end_refused_run(run: &RunName, learner: &mut Proc, sim: &mut Proc, actor: Option<&mut Proc>) {
    for process in [&mut *learner, &mut *sim] {
        if process.output().contains("runs config") {
            assert!(
                !process.wait_exit(EXIT).success(),
                "{}: a refusal is a failure",
                process.name
            );
        } else {
            process.interrupt();
            process.wait_exit(EXIT);
        }
    }
    assert!(
        !sim.output().contains("joining at pool step"),
        "{}",
        sim.output()
    );
    assert!(
        !learner.output().contains("attached: starting"),
        "{}",
        learner.output()
    );
    if let Some(actor) = actor {
        actor.terminate();
        assert!(actor.wait_exit(EXIT).success(), "{}", actor.output());
    }
    assert_shm_clean(run);
}

#[test]
fn a_run_under_another_service_root_completes_with_every_process_on_it() {
    // Each process must take the root from the config (the learner and the sim) or from the learner's actor
    // arguments (an actor started as scripts/host.sh starts one): one on the default root would never meet the
    // others, and the learner would not start.
    let setup = Setup::new("root", 400);
    let root = "pipeline.service_root=\"mnvroot\"";
    let actor_args: Vec<String> = {
        let args = ["train", "--config", setup.config(), "--set", root, "--print-actor-args"];
        let out = Command::new(workspace_binary("learner-proc")).args(args).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap().split_whitespace().map(String::from).collect()
    };
    assert!(actor_args.windows(2).any(|w| w == ["--service-root", "mnvroot"]), "{actor_args:?}");
    let mut learner = setup.learner(&setup.run, &setup.dir("run"), &["--set", root]);
    let mut args = vec!["serve".to_string(), "--run".into(), setup.run.as_str().into()];
    args.extend(actor_args);
    let mut actor = spawn("actor-proc", &args.iter().map(String::as_str).collect::<Vec<_>>());
    let mut sim = setup.sim(&[root]);
    learner.assert_success(RUN_TIMEOUT);
    sim.assert_success(EXIT);
    actor.terminate();
    actor.assert_success(EXIT);
}

#[test]
fn an_actor_of_another_config_is_refused_by_the_learner_naming_both_hashes() {
    let setup = Setup::new("cfgactor", 400);
    let (ours, theirs) = (setup.hash(&[]), setup.hash(&["learner.seed=7"]));
    let mut learner = setup.learner(&setup.run, &setup.dir("run"), &[]);
    let mut sim = setup.sim(&[]);
    let mut actor = setup.actor(&["learner.seed=7"]);
    assert!(
        actor
            .wait_for_line("serving", EXIT)
            .contains(&format!("config hash {theirs}"))
    );
    let status = learner.wait_exit(RUN_TIMEOUT);
    let refused = last_line_with(&learner.output(), "runs config");
    println!("refused: {refused}");
    assert!(!status.success());
    assert!(
        refused.contains(&format!("actor (node actor-{}-{theirs}", actor.pid()))
            && refused.contains(&format!(
                "runs config {theirs}, this process runs config {ours}"
            ))
            && refused.contains("--config RUN_DIR/config.toml"),
        "{refused}"
    );
    end_refused_run(&setup.run, &mut learner, &mut sim, Some(&mut actor));
}

#[test]
fn five_resumes_through_train_sh_each_train_the_run_config() {
    let setup = Setup::new("resumes", 400);
    let dir = setup.dir("run");
    let dir_s = dir.to_str().unwrap();
    let (ok, out) = train_sh(&["--config", setup.config(), "--run-dir", dir_s]);
    assert!(ok, "{out}");
    let mut done = 400u64;
    for session in 0..6 {
        if session > 0 {
            let total = done + 200;
            let (ok, out) = train_sh(&[
                "--resume",
                dir_s,
                "--set",
                &format!("learner.total_steps={total}"),
            ]);
            assert!(ok, "resume {session}: {out}");
            let learner_log = std::fs::read_to_string(dir.join("learner.log")).unwrap();
            let once = last_line_with(&learner_log, "exactly once");
            assert!(
                once.contains(&format!(
                    "received 200 transitions exactly once (seq {done}..{total})"
                )),
                "{once}"
            );
            done = total;
        }
        let file_hash = Config::load(Some(&dir.join("config.toml")), &[])
            .unwrap()
            .hash();
        let learner_log = std::fs::read_to_string(dir.join("learner.log")).unwrap();
        let sim_log = std::fs::read_to_string(dir.join("sim.log")).unwrap();
        let actor_log = std::fs::read_to_string(dir.join("actor.log")).unwrap();
        let learner_hash = hash_in(&last_line_with(&learner_log, "config hash"));
        let sim_hash = hash_in(&last_line_with(&sim_log, "config hash"));
        let actor_hash = hash_in(&last_line_with(&actor_log, "config hash"));
        println!(
            "session {session}: config.toml {file_hash}, learner {learner_hash}, sim {sim_hash}, actor {actor_hash}"
        );
        assert_eq!(
            (&learner_hash, &sim_hash, &actor_hash),
            (&file_hash, &file_hash, &file_hash)
        );
        // The physics and episode length of the run's file, not the defaults.
        assert!(
            last_line_with(&sim_log, "joining at pool step").contains("envs on kinematic"),
            "{sim_log}"
        );
    }
    // Six sessions, six starts of each process, each with the hash of the config.toml it was given.
    let sim_log = std::fs::read_to_string(dir.join("sim.log")).unwrap();
    assert_eq!(sim_log.matches("config hash").count(), 6, "{sim_log}");
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(names.is_empty(), "temporary files left: {names:?}");
}

#[test]
fn a_refused_resume_and_a_new_run_over_a_run_change_nothing() {
    let setup = Setup::new("refused", 400);
    let dir = setup.dir("run");
    let dir_s = dir.to_str().unwrap();
    let (ok, out) = train_sh(&["--config", setup.config(), "--run-dir", dir_s]);
    assert!(ok, "{out}");
    let before = snapshot(&dir);
    assert!(before.contains_key("checkpoint.safetensors") && before.contains_key("training.csv"));

    let (ok, out) = train_sh(&["--config", setup.config(), "--run-dir", dir_s]);
    let refusal = last_line_with(&out, "already holds a run");
    println!("new run: {refusal}");
    assert!(
        !ok && refusal.contains("checkpoint.safetensors") && refusal.contains("--resume"),
        "{out}"
    );
    assert_unchanged(&dir, &before, "a new run over a run");

    let (ok, out) = train_sh(&["--resume", dir_s, "--set", "learner.crossq.actor_width=32"]);
    let refusal = last_line_with(&out, "refused");
    println!("resume: {refusal}");
    assert!(
        !ok && out.contains("learner.crossq.actor_width") && refusal.contains("nothing in"),
        "{out}"
    );
    assert_unchanged(&dir, &before, "train.sh's refused resume");

    // The learner itself refuses the same way, started without train.sh.
    let run = unique_run("refused-direct");
    let mut learner = setup.learner(
        &run,
        &dir,
        &["--resume", dir_s, "--set", "learner.crossq.actor_width=32"],
    );
    assert!(!learner.wait_exit(EXIT).success());
    assert!(
        learner.output().contains("learner.crossq.actor_width"),
        "{}",
        learner.output()
    );
    assert_unchanged(&dir, &before, "learner-proc's refused resume");
    assert_shm_clean(&run);

    // A config.toml that is not the one prepared for the run (its hash differs from the one prepare printed).
    let mut learner = setup.learner(
        &run,
        &dir,
        &["--resume", dir_s, "--config-hash", "0123456789abcdef"],
    );
    assert!(!learner.wait_exit(EXIT).success());
    let refusal = last_line_with(&learner.output(), "not 0123456789abcdef");
    println!("another hash: {refusal}");
    assert!(refusal.contains(&setup.hash(&[])), "{refusal}");
    assert_unchanged(&dir, &before, "a run of another config hash");
    assert_shm_clean(&run);
}

#[test]
fn a_second_learner_and_a_second_run_are_refused_while_the_first_completes() {
    let total = 600u64;
    let setup = Setup::new("holder", total);
    let dir = setup.dir("run");
    let mut first = setup.learner(&setup.run, &dir, &[]);
    first.wait_for_line("config hash", EXIT);
    let holder = first.pid();
    let before = snapshot(&dir);
    let lock = String::from_utf8_lossy(&before["run.lock"]).into_owned();
    assert!(
        lock.contains(&format!("pid={holder}\n"))
            && lock.contains("host=")
            && lock.contains(&format!("run={}\n", setup.run.as_str())),
        "{lock}"
    );

    // Another learner in the namespace, with a directory of its own.
    let other_dir = setup.dir("other");
    let mut second = setup.learner(&setup.run, &other_dir, &[]);
    assert!(!second.wait_exit(EXIT).success());
    let refusal = last_line_with(&second.output(), "already has a learner");
    println!("second learner: {refusal}");
    assert!(
        refusal.contains(&format!("learner-{holder}"))
            && refusal.contains(&format!("kill -INT {holder}"))
    );
    assert!(!other_dir.exists(), "a refused learner creates nothing");

    // Another run in the directory, in a namespace of its own: by learner-proc, then by train.sh.
    let other_run = unique_run("holder-other");
    let mut third = setup.learner(&other_run, &dir, &[]);
    assert!(!third.wait_exit(EXIT).success());
    let refusal = last_line_with(&third.output(), "is in use");
    println!("second run: {refusal}");
    assert!(
        refusal.contains(&format!("process {holder} on host"))
            && refusal.contains(setup.run.as_str())
    );
    assert_shm_clean(&other_run);
    let (ok, out) = train_sh(&[
        "--config",
        setup.config(),
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    let refusal = last_line_with(&out, "is in use");
    println!("train.sh: {refusal}");
    assert!(
        !ok && refusal.contains(&format!("process {holder} on host")),
        "{out}"
    );
    assert_unchanged(&dir, &before, "the refused runs");

    // The first run was not harmed.
    let mut actor = setup.actor(&[]);
    let mut sim = setup.sim(&[]);
    first.assert_success(RUN_TIMEOUT);
    let once = last_line_with(&first.output(), "exactly once");
    println!("first run: {once}");
    assert!(
        once.contains(&format!(
            "received {total} transitions exactly once (seq 0..{total}), 0 skipped"
        )),
        "{once}"
    );
    sim.assert_success(EXIT);
    actor.terminate();
    actor.assert_success(EXIT);
    assert_shm_clean(&setup.run);
}

#[test]
fn a_sigkilled_learner_leaves_no_lock_behind_and_its_run_resumes() {
    let total = 1500u64;
    let setup = Setup::new("killed", total);
    let dir = setup.dir("run");
    let (mut learner, mut actor, mut sim) = setup.start_until_a_checkpoint(&dir);
    let killed = learner.pid();
    learner.kill();
    // The lock file stays and names the killed holder; the kernel released its lock.
    let lock = std::fs::read_to_string(dir.join("run.lock")).unwrap();
    assert!(lock.contains(&format!("pid={killed}\n")), "{lock}");
    sim.interrupt();
    sim.wait_exit(EXIT);
    actor.terminate();
    actor.wait_exit(EXIT);

    // The same directory and namespace, where the killed learner's node may still be registered.
    let from = setup.resume_to_the_end(&dir, total);
    assert!(
        from > 0 && from < total,
        "killed at a checkpoint of {from} env steps"
    );
}

#[test]
fn an_actor_of_another_config_joining_a_run_ends_it_with_a_checkpoint_that_resumes() {
    let total = 1500u64;
    let setup = Setup::new("midrun", total);
    let dir = setup.dir("run");
    let dir_s = dir.to_str().unwrap();
    let (mut learner, mut actor, mut sim) = setup.start_until_a_checkpoint(&dir);
    let mut rogue = setup.actor(&["learner.seed=7"]);
    assert!(
        !learner
            .wait_exit_reporting(RUN_TIMEOUT, &mut [&mut sim, &mut actor, &mut rogue])
            .success()
    );
    let refused = last_line_with(&learner.output(), "runs config");
    assert!(
        refused.contains(&format!("node actor-{}-", rogue.pid())),
        "{refused}"
    );
    let written = last_line_with(&learner.output(), "checkpoint and policy written");
    let saved = number_after(&written, &format!("{dir_s} ("));
    println!("refused mid-run: {refused}\n{written}");
    sim.interrupt();
    sim.wait_exit(EXIT);
    for a in [&mut actor, &mut rogue] {
        a.terminate();
        a.wait_exit(EXIT);
    }

    let from = setup.resume_to_the_end(&dir, total);
    assert_eq!(from, saved, "the run resumes where the refusal stopped it");
}
