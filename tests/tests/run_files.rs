//! The files of a run against what goes wrong with them, through the real processes (learner-proc train,
//! actor-proc serve, sim-proc train) on tiny kinematic configs:
//! - a replay buffer or a batch larger than the machine's memory is refused at start, naming the key, the bytes
//!   and the limit, and an allocation that fails all the same (under RLIMIT_AS) is an error naming the key
//!   (case 8);
//! - a learner killed with SIGKILL after a checkpoint of a large, almost empty buffer (a small file) resumes:
//!   `training.csv` is cut back to the checkpoint and has no duplicate episode, the episode in flight is closed
//!   at the seam so none is longer than the time limit, every transition of the resumed part arrives once
//!   (cases 8, 9, 10);
//! - a simulator replaced mid-run leaves no episode across its seam either;
//! - a policy file with damaged bytes, absurd weights or a negative variance is refused by the actor, and a
//!   checkpoint with NaN weights, NaN replay data or damaged bytes by the learner's `--resume` (case 11);
//! - a checkpoint write that fails for want of room (RLIMIT_FSIZE stands in for a full disk: the same failed
//!   `write`, with EFBIG instead of ENOSPC, and no privileges needed) names the file and the OS error, leaves
//!   the previous checkpoint intact and no temporary file, and the run resumes once there is room (case 12).

use std::path::{Path, PathBuf};
use std::time::Duration;

use learner_proc::checkpoint::Checkpoint;
use learner_proc::serve::{self, CHECKPOINT_NAME, POLICY_NAME};
use pipeline_tests::{
    Proc, ScratchDir, TinyRun, assert_shm_clean, number_after, unique_run, workspace_binary,
};
use protocol::RunName;
use shared::config::Config;

/// Not a divisor of the checkpoint interval (1000), so that a checkpoint falls inside an episode.
const MAX_EPISODE_STEPS: u32 = 150;
const RUN_TIMEOUT: Duration = Duration::from_secs(60);
const EXIT: Duration = Duration::from_secs(10);

/// A run directory with its config file, and the processes of its runs.
struct RunFiles {
    _scratch: ScratchDir,
    config_path: PathBuf,
    config: Config,
    dir: PathBuf,
}

impl RunFiles {
    /// A tiny kinematic run of `total` steps with a replay buffer of `buffer_size`, a checkpoint every 1000
    /// steps and a CSV row per episode.
    fn new(tag: &str, total: u64, buffer_size: usize) -> Self {
        Self::with_critics(tag, total, buffer_size, 256)
    }

    /// The same with critics of `critic_width`.
    fn with_critics(tag: &str, total: u64, buffer_size: usize, critic_width: usize) -> Self {
        let scratch = ScratchDir::new(&unique_run(tag));
        let toml = TinyRun {
            buffer_size,
            critic_width,
            max_episode_steps: MAX_EPISODE_STEPS,
            log_every_episode: true,
            ..TinyRun::new(total)
        }
        .toml();
        let config_path = scratch.path().join("test.toml");
        std::fs::write(&config_path, toml).unwrap();
        Self {
            config: Config::load(Some(&config_path), &[]).unwrap(),
            dir: scratch.path().join("run"),
            config_path,
            _scratch: scratch,
        }
    }

    /// `learner-proc train` of namespace `run` in the run directory, with `extra` arguments.
    fn learner_args(&self, run: &RunName, extra: &[&str]) -> Vec<String> {
        let mut args: Vec<String> = [
            "train",
            "--config",
            self.config_path.to_str().unwrap(),
            "--run",
            run.as_str(),
            "--run-dir",
            self.dir.to_str().unwrap(),
            "--progress-interval-s",
            "0.2",
        ]
        .map(String::from)
        .to_vec();
        args.extend(extra.iter().map(|s| s.to_string()));
        args
    }

    fn learner(&self, run: &RunName, extra: &[&str]) -> Proc {
        let args = self.learner_args(run, extra);
        Proc::spawn(
            workspace_binary("learner-proc"),
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
        )
    }

    /// The actor and the simulator of namespace `run`.
    fn peers(&self, run: &RunName) -> (Proc, Proc) {
        let mut actor_args = vec!["serve".to_string(), "--run".into(), run.as_str().into()];
        actor_args.extend(serve::actor_args(&self.config));
        let actor_args: Vec<&str> = actor_args.iter().map(String::as_str).collect();
        let config = self.config_path.to_str().unwrap();
        let sim = ["train", "--config", config, "--run", run.as_str()];
        (
            Proc::spawn(workspace_binary("actor-proc"), &actor_args),
            Proc::spawn(workspace_binary("sim-proc"), &sim),
        )
    }

    /// A run in namespace `run` to its end: learner (with `extra`), sim, then the actor on SIGTERM.
    fn run_to_the_end(&self, run: &RunName, extra: &[&str]) -> Proc {
        let mut learner = self.learner(run, extra);
        let (mut actor, mut sim) = self.peers(run);
        let status = learner.wait_exit_reporting(RUN_TIMEOUT, &mut [&mut actor, &mut sim]);
        assert!(status.success(), "learner: {status}\n{}", learner.output());
        sim.assert_success(EXIT);
        stop(&mut actor);
        assert_shm_clean(run);
        learner
    }

    fn checkpoint(&self) -> PathBuf {
        self.dir.join(CHECKPOINT_NAME)
    }

    /// The run goes on to `total` steps: its config file says so, so that the resumed learner and its peers
    /// read one config (they refuse each other otherwise).
    fn extend_to(&mut self, total: u64) {
        let text = std::fs::read_to_string(&self.config_path).unwrap();
        let before = format!("total_steps = {}\n", self.config.learner.total_steps);
        assert!(text.contains(&before), "{text}");
        let text = text.replace(&before, &format!("total_steps = {total}\n"));
        std::fs::write(&self.config_path, text).unwrap();
        self.config = Config::load(Some(&self.config_path), &[]).unwrap();
    }
}

fn stop(process: &mut Proc) {
    process.terminate();
    process.assert_success(EXIT);
}

/// The learner's summary line: every transition of `from..to` received once.
fn assert_received_once(learner: &mut Proc, from: u64, to: u64) {
    let done = learner.wait_for("the run summary", Duration::ZERO, |l| {
        l.contains("run complete")
    });
    assert!(
        done.contains(&format!(
            "received {} transitions exactly once (seq {from}..{to})",
            to - from
        )),
        "{done}"
    );
}

/// A stored u64 / u8 tensor of a checkpoint, whole.
fn u64s(ck: &Checkpoint, name: &str) -> Vec<u64> {
    let mut v = vec![0u64; ck.len_of(name).unwrap()];
    ck.get_u64_into(name, &mut v).unwrap();
    v
}

fn u32s(ck: &Checkpoint, name: &str) -> Vec<u32> {
    let mut v = vec![0u32; ck.len_of(name).unwrap()];
    ck.get_u32_into(name, &mut v).unwrap();
    v
}

fn u8s(ck: &Checkpoint, name: &str) -> Vec<u8> {
    let mut v = vec![0u8; ck.len_of(name).unwrap()];
    ck.get_u8_into(name, &mut v).unwrap();
    v
}

/// The rows of `training.csv` as numbers (episode, env_steps, ..., updates, wall_s).
fn csv_rows(dir: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(dir.join("training.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or_else(|_| panic!("row {l:?}")))
                .collect()
        })
        .collect()
}

#[test]
fn a_replay_buffer_or_a_batch_larger_than_the_machine_is_refused_naming_the_key() {
    let files = RunFiles::new("mem", 1000, 10_000);
    let run = unique_run("mem");
    for (sets, key, what) in [
        (
            ["learner.buffer_size=400000000", "learner.batch_size=32"],
            "config key `learner.buffer_size` = 400000000",
            "58.40 GB (58400000000 B) for the replay buffer",
        ),
        (
            [
                "learner.buffer_size=100000000",
                "learner.batch_size=100000000",
            ],
            "config key `learner.batch_size` = 100000000",
            "for batches of learner.batch_size = 100000000",
        ),
    ] {
        let mut learner = files.learner(&run, &["--set", sets[0], "--set", sets[1]]);
        let status = learner.wait_exit(EXIT);
        let output = learner.output();
        assert_eq!(status.code(), Some(1), "{output}");
        assert!(output.contains(key), "{output}");
        println!(
            "{}",
            output.lines().find(|l| l.starts_with("Error:")).unwrap()
        );
        assert!(
            output.contains(what)
                && output.contains("is available (")
                && output.contains("; lower"),
            "{output}"
        );
        assert!(!files.checkpoint().exists(), "nothing was run");
    }
    // A limit the plan does not see (the address space, RLIMIT_AS, below the 1.46 GB of a 10 M-slot buffer): the
    // allocation itself fails, and that is an error naming the key too, not an abort.
    let args = files.learner_args(&run, &["--set", "learner.buffer_size=10000000"]);
    let mut learner = Proc::spawn(
        PathBuf::from("bash"),
        &["-c", &limited("ulimit -v 1000000", &args)],
    );
    let status = learner.wait_exit(EXIT);
    let output = learner.output();
    assert_eq!(status.code(), Some(1), "{output}");
    let error = output.lines().find(|l| l.starts_with("Error:")).unwrap();
    assert!(
        error.contains("config key `learner.buffer_size` = 10000000: cannot allocate the replay buffer's 1460000000 B"),
        "{error}"
    );
    println!("{error}");
    assert_shm_clean(&run);
}

/// A bash command line that applies `limits` and then runs the learner with `args`.
fn limited(limits: &str, args: &[String]) -> String {
    format!(
        "{limits} && exec {} {}",
        workspace_binary("learner-proc").display(),
        args.iter()
            .map(|a| format!("'{a}'"))
            .collect::<Vec<_>>()
            .join(" ")
    )
}

#[test]
fn a_learner_killed_after_a_checkpoint_resumes_with_its_csv_cut_back_and_no_episode_across_the_seam()
 {
    let total = 3000u64;
    // 10 million slots: 1.46 GB of replay buffer, of which a checkpoint stores the filled part.
    let files = RunFiles::new("resume", total, 10_000_000);
    let first = unique_run("resume-1");
    let mut learner = files.learner(&first, &[]);
    let (mut actor, mut sim) = files.peers(&first);
    learner.wait_for("progress past the first checkpoint", RUN_TIMEOUT, |l| {
        l.starts_with("progress:") && number_after(l, "env_steps") >= 1300
    });
    learner.kill();
    // The sim reports the dead learner, or that the actor cleaned it up first.
    sim.wait_for("the dead learner reported", Duration::from_secs(20), |l| {
        l.contains("dead peer")
    });
    stop(&mut sim);
    stop(&mut actor);
    assert_shm_clean(&first);

    let size = std::fs::metadata(files.checkpoint()).unwrap().len();
    assert!(
        size < 10_000_000,
        "checkpoint of {size} B for at most {total} transitions"
    );
    let ck = Checkpoint::read(&files.checkpoint()).unwrap();
    let (ck_steps, ck_episodes) = {
        let counters = u64s(&ck, "learner/counters");
        (counters[0], counters[2])
    };
    let rows_after = csv_rows(&files.dir)
        .iter()
        .filter(|r| r[0] as u64 > ck_episodes)
        .count();
    println!(
        "killed after the checkpoint at {ck_steps} env steps, episode {ck_episodes}: checkpoint of {size} B for a \
         buffer of 10 000 000 slots, {rows_after} CSV row(s) after it"
    );
    assert!(
        rows_after > 0,
        "the killed run wrote rows after its checkpoint at episode {ck_episodes}"
    );

    let second = unique_run("resume-2");
    let dir = files.dir.to_str().unwrap();
    let mut resumed = files.run_to_the_end(&second, &["--resume", dir]);
    resumed.wait_for_line(
        &format!("cut back to episode {ck_episodes}, the checkpoint's: {rows_after} row(s)"),
        EXIT,
    );
    assert_received_once(&mut resumed, ck_steps, total);
    println!("{}", resumed.wait_for_line("run complete", Duration::ZERO));

    // One row per episode, each episode once, in order, and the run's counters never going back.
    let rows = csv_rows(&files.dir);
    for pair in rows.windows(2) {
        assert_eq!(pair[1][0], pair[0][0] + 1.0, "episode numbers: {pair:?}");
        assert!(
            pair[1][1] >= pair[0][1] && pair[1][6] >= pair[0][6],
            "env steps and updates: {pair:?}"
        );
    }
    // The episode in flight at the resumed checkpoint closed there (its last transition, seq ck_steps - 1).
    assert_episodes_end_at_the_seam(&files.checkpoint(), ck_steps - 1);
}

/// The final checkpoint's buffer has no episode longer than the time limit, and the transition of sequence
/// number `last_before` (the last one before a seam) ends its episode.
fn assert_episodes_end_at_the_seam(checkpoint: &Path, last_before: u64) {
    let end = Checkpoint::read(checkpoint).unwrap();
    let lengths = u32s(&end, "replay/ep_length");
    assert!(
        lengths.iter().all(|&l| l <= MAX_EPISODE_STEPS),
        "{:?}",
        lengths.iter().max()
    );
    let seam = u64s(&end, "replay/seq")
        .iter()
        .position(|&s| s == last_before)
        .unwrap();
    let ends = u8s(&end, "replay/truncated")[seam] | u8s(&end, "replay/terminated")[seam];
    assert_eq!(ends, 1, "the episode under way at the seam ends there");
}

/// A simulator replaced mid-run starts new episodes: the predecessor's episodes under way end at its last
/// transition in the learner's buffer too.
#[test]
fn a_replaced_simulator_leaves_no_episode_across_its_seam() {
    let total = 3000u64;
    let files = RunFiles::new("sim-seam", total, 10_000);
    let run = unique_run("sim-seam");
    let mut learner = files.learner(&run, &[]);
    let (mut actor, mut sim) = files.peers(&run);
    learner.wait_for("progress past 800 steps", RUN_TIMEOUT, |l| {
        l.starts_with("progress:") && number_after(l, "env_steps") >= 800
    });
    sim.kill();
    let (_, mut successor) = files.peers(&run);
    let joined = successor.wait_for("the join", Duration::from_secs(20), |l| {
        l.contains("joining at pool step")
    });
    let at = number_after(&joined, "joining at pool step");
    let status = learner.wait_exit_reporting(RUN_TIMEOUT, &mut [&mut actor, &mut successor]);
    assert!(status.success(), "learner: {status}\n{}", learner.output());
    successor.assert_success(EXIT);
    stop(&mut actor);
    let done = learner.wait_for("the run summary", Duration::ZERO, |l| {
        l.contains("run complete")
    });
    assert!(done.contains(&format!("(seq 0..{total})")), "{done}");
    assert_episodes_end_at_the_seam(&files.checkpoint(), at - 1);
    assert_shm_clean(&run);
}

#[test]
fn damaged_policy_files_and_checkpoints_are_refused_naming_the_tensor() {
    let files = RunFiles::new("integrity", 400, 10_000);
    files.run_to_the_end(&unique_run("integrity"), &[]);
    let policy = std::fs::read(files.dir.join(POLICY_NAME)).unwrap();

    // Policy files: the actor that eval.sh starts refuses them at load.
    let header_len = 8 + u64::from_le_bytes(policy[..8].try_into().unwrap()) as usize;
    let mut overwritten = policy.clone();
    overwritten[header_len + 100..header_len + 132].fill(0x42);
    let layout = shared::policy_file::load_policy(&files.dir.join(POLICY_NAME)).unwrap();
    let huge = vec![3.4e38f32; layout.params.len()];
    let mut negative = layout.params.clone();
    let var = layout
        .layout
        .tensor("bn1.var")
        .expect("a CrossQ actor normalises");
    negative[var.offset + 3] = -1.0;
    let write = |name: &str, params: &[f32]| {
        let path = files.dir.join(name);
        shared::policy_file::export_policy(&path, &layout.layout, params, &files.config.robot)
            .unwrap();
        std::fs::read(path).unwrap()
    };
    for (name, bytes, expected) in [
        ("overwritten", overwritten, "does not match its checksum"),
        (
            "huge",
            write("huge.safetensors", &huge),
            "above 1e6 in magnitude",
        ),
        (
            "negative",
            write("negative.safetensors", &negative),
            "tensor `bn1.var` holds -1.0 at index 3: not a positive running variance",
        ),
    ] {
        let path = files.dir.join(format!("{name}.safetensors"));
        std::fs::write(&path, bytes).unwrap();
        let run = unique_run("integrity-actor");
        let mut actor = Proc::spawn(
            workspace_binary("actor-proc"),
            &[
                "serve",
                "--run",
                run.as_str(),
                "--policy",
                path.to_str().unwrap(),
                "--deterministic",
            ],
        );
        let status = actor.wait_exit(EXIT);
        let output = actor.output();
        assert!(
            !status.success() && output.contains(expected),
            "{name}: {status}\n{output}"
        );
        println!(
            "{name}: {}",
            output.lines().find(|l| l.contains(expected)).unwrap()
        );
        assert!(
            output.contains(path.to_str().unwrap()),
            "the error names the file: {output}"
        );
        assert_shm_clean(&run);
    }

    // Checkpoints: a NaN weight and a NaN reward with valid checksums, and 32 damaged bytes, refused on --resume.
    let good = Checkpoint::read(&files.checkpoint()).unwrap();
    let with_nan = |name: &str| {
        let mut ck = good.clone();
        let mut values = vec![0.0f32; ck.len_of(name).unwrap()];
        ck.get_f32_into(name, &mut values).unwrap();
        let middle = values.len() / 2;
        values[middle] = f32::NAN;
        ck.put_f32(name, &values);
        ck.to_bytes().unwrap()
    };
    let weight = good
        .tensor_names()
        .find(|n| n.starts_with("agent/") && n.contains("weight"))
        .unwrap()
        .to_string();
    let mut damaged = std::fs::read(files.checkpoint()).unwrap();
    let n = damaged.len();
    damaged[n - 64..n - 32].fill(0x42);
    for (bytes, expected) in [
        (
            with_nan(&weight),
            format!("checkpoint tensor `{weight}` holds NaN"),
        ),
        (
            with_nan("replay/rewards"),
            "checkpoint tensor `replay/rewards` holds NaN".to_string(),
        ),
        (damaged, "does not match its checksum".to_string()),
    ] {
        std::fs::write(files.checkpoint(), bytes).unwrap();
        let run = unique_run("integrity-resume");
        let mut learner = files.learner(&run, &["--resume", files.dir.to_str().unwrap()]);
        let status = learner.wait_exit(EXIT);
        let output = learner.output();
        assert!(
            status.code() == Some(1) && output.contains(&expected),
            "{status}\n{output}"
        );
        println!(
            "{}",
            output.lines().find(|l| l.contains(&expected)).unwrap()
        );
        assert_shm_clean(&run);
    }
}

#[test]
fn a_checkpoint_that_cannot_be_written_keeps_the_previous_one_and_leaves_no_temporary_file() {
    // Critics of 512 make a checkpoint of about 7 MB, well above the largest shared-memory file of the run
    // (about 2 MB), so that the file size limit below fails the checkpoint and nothing of the transport.
    let mut files = RunFiles::with_critics("full", 1000, 10_000, 512);
    files.run_to_the_end(&unique_run("full-1"), &[]);
    let before = std::fs::read(files.checkpoint()).unwrap();

    // 1000 more transitions add 142 kB to the next checkpoint: a file size limit of the first one's size plus
    // 60 kB lets everything else of the run be written, not that checkpoint.
    let limit_kb = (before.len() + 60_000) / 1024;
    assert!(
        limit_kb > 4096,
        "a {limit_kb} kB limit would fail the transport's files too"
    );
    files.extend_to(3000);
    let run = unique_run("full-2");
    let dir = files.dir.to_str().unwrap();
    let args = files.learner_args(
        &run,
        &["--resume", dir],
    );
    let script = limited(&format!("ulimit -f {limit_kb} && trap '' XFSZ"), &args);
    let mut learner = Proc::spawn(PathBuf::from("bash"), &["-c", &script]);
    let (mut actor, mut sim) = files.peers(&run);
    let status = learner.wait_exit_reporting(RUN_TIMEOUT, &mut [&mut actor, &mut sim]);
    let output = learner.output();
    assert_eq!(status.code(), Some(1), "{output}");
    let checkpoint = files.checkpoint().display().to_string();
    let error = output
        .lines()
        .find(|l| l.starts_with("Error:"))
        .unwrap_or_else(|| panic!("no error line:\n{output}"));
    assert!(
        error.contains(&checkpoint) && error.contains("File too large"),
        "{error}"
    );
    println!("{error}");
    assert_eq!(
        std::fs::read(files.checkpoint()).unwrap(),
        before,
        "the previous checkpoint is intact"
    );
    let debris: Vec<String> = std::fs::read_dir(&files.dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp"))
        .collect();
    assert!(debris.is_empty(), "temporary files left: {debris:?}");
    stop(&mut sim);
    stop(&mut actor);
    assert_shm_clean(&run);

    // With room again, the run resumes from that checkpoint and completes.
    let mut resumed = files.run_to_the_end(
        &unique_run("full-3"),
        &["--resume", dir],
    );
    assert_received_once(&mut resumed, 1000, 3000);
}
