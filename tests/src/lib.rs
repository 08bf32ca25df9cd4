//! The harness of the multi-process tests (every file under `tests/tests/`): the workspace's real binaries, a
//! unique run namespace and scratch directory per test, child processes whose output lines can be awaited with a
//! timeout and are shown when a test fails, signals, and the check that a run left nothing in /dev/shm. Also
//! [`stress_report`], the report of `scripts/stress.sh` (its `stress-report` binary), and [`tfevents`], the
//! TensorBoard reader of the learner's curves. [`train_script`] starts `scripts/train.sh` as a shell starts a
//! job, so that a test signals its whole process group as a terminal's Ctrl-C and Ctrl-Z do.
//!
//! One harness, so that every multi-process test spawns, waits and cleans up the same way. The binaries of other
//! packages are not visible to these tests through `CARGO_BIN_EXE_*`, so they are found beside the test
//! executable's profile directory (`target/<profile>/<name>`); `scripts/test.sh` builds them first, in the
//! profile the tests run in.

pub mod stress_report;
pub mod tfevents;

use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use protocol::{RunName, leftover_shm_files};

/// A tiny training run on the kinematic backend (actor 16 wide, 100-step episodes unless set), as the tests of
/// whole runs write it into their config file: a few thousand steps train in seconds.
#[derive(Clone, Copy, Debug)]
pub struct TinyRun {
    pub total_steps: u64,
    pub buffer_size: usize,
    pub critic_width: usize,
    pub max_episode_steps: u32,
    pub checkpoint_interval: u64,
    /// A training.csv row per episode (`pipeline.log_interval_episodes = 1`).
    pub log_every_episode: bool,
}

impl TinyRun {
    pub fn new(total_steps: u64) -> Self {
        Self {
            total_steps,
            buffer_size: 10_000,
            critic_width: 256,
            max_episode_steps: 100,
            checkpoint_interval: 1000,
            log_every_episode: false,
        }
    }

    pub fn toml(&self) -> String {
        let mut text = format!(
            "[physics]\nbackend = \"kinematic\"\n\
             [task]\nmax_episode_steps = {}\n\
             [learner]\ntotal_steps = {}\nlearning_starts = 200\nbatch_size = 32\nbuffer_size = {}\n\
             [learner.crossq]\nactor_width = 16\ncritic_width = {}\n\
             [pipeline]\ncheckpoint_interval = {}\n",
            self.max_episode_steps, self.total_steps, self.buffer_size, self.critic_width, self.checkpoint_interval
        );
        if self.log_every_episode {
            text.push_str("log_interval_episodes = 1\n");
        }
        text
    }
}

/// How many of a process's last lines a failure report shows: enough for the cause, not a whole run.
const REPORT_LINES: usize = 200;

/// `target/<profile>/<name>` of this workspace, the profile being the one these tests were built in.
pub fn workspace_binary(name: &str) -> PathBuf {
    let test_exe = std::env::current_exe().expect("the test executable has a path");
    // target/<profile>/deps/<test> -> target/<profile>
    let profile_dir = test_exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>/deps layout");
    let path = profile_dir.join(name);
    assert!(
        path.exists(),
        "{} not found: build the binaries first in this profile (`cargo build --release --workspace --bins`, as \
         scripts/test.sh does)",
        path.display()
    );
    path
}

/// `scripts/train.sh ARGS` of this workspace with the binaries of this test's profile, as the leader of a process
/// group of its own: [`Proc::signal_group`] reaches it and everything it started, as a terminal's Ctrl-C, Ctrl-Z
/// and `fg` (or `timeout`) do. A group, not a session of its own: the kernel drops job-control stops sent to
/// an orphaned group, and a terminal's job is none.
pub fn train_script(args: &[&str]) -> Proc {
    // SIGINT and SIGTERM at their default actions, as in a terminal's foreground job: a test run started in
    // the background of a shell without job control inherits SIGINT ignored.
    train_script_with("--default-signal=INT,TERM", args)
}

/// [`train_script`] started as a non-interactive shell's background job is: with SIGINT ignored.
pub fn train_script_in_background(args: &[&str]) -> Proc {
    train_script_with("--ignore-signal=INT", args)
}

fn train_script_with(signals: &str, args: &[&str]) -> Proc {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace root");
    // The script runs the binaries built before the tests ran (a build from inside a test would wait on the
    // test run's own cargo).
    let learner = workspace_binary("learner-proc");
    let bin_dir = learner.parent().expect("target/<profile>");
    let mut command = Command::new("env");
    command
        .arg(signals)
        .arg(root.join("scripts/train.sh"))
        .args(args)
        .arg("--bin-dir")
        .arg(bin_dir)
        .current_dir(root)
        .process_group(0)
        .stdin(Stdio::null());
    Proc::start("train.sh".into(), command)
}

/// The processes whose process group is `group` (their pids and names, from /proc).
pub fn group_members(group: u32) -> Vec<(u32, String)> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut members = Vec::new();
    for entry in entries.filter_map(|e| e.ok()) {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else {
            continue;
        };
        // pid (comm) state ppid pgrp ...: the name may hold spaces, the fields after it do not.
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let fields: Vec<&str> = stat[close + 1..].split_whitespace().collect();
        if fields.get(2).and_then(|g| g.parse::<u32>().ok()) == Some(group) {
            members.push((pid, stat[open + 1..close].to_string()));
        }
    }
    members
}

/// The state letter of process `pid` in /proc (`T` when stopped), None once it is gone.
pub fn process_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat[stat.rfind(')')? + 1..].trim_start().chars().next()
}

/// A run name no other test (or test process) uses.
pub fn unique_run(tag: &str) -> RunName {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    RunName::new(&format!("t-{tag}-{}-{n}", std::process::id())).expect("valid run name")
}

/// Panics naming the files of `run` left in /dev/shm: every process of a run must clean up after itself.
pub fn assert_shm_clean(run: &RunName) {
    assert_eq!(
        leftover_shm_files(run),
        Vec::<String>::new(),
        "shared memory left behind"
    );
}

/// An empty directory of the system's temporary directory for one run, removed with everything in it on drop
/// (also when the test fails), so that runs of the suite do not accumulate.
pub struct ScratchDir {
    path: PathBuf,
}

impl ScratchDir {
    pub fn new(run: &RunName) -> Self {
        let path = std::env::temp_dir().join(format!("maneuvernet-{}", run.as_str()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path)
            .unwrap_or_else(|e| panic!("cannot create {}: {e}", path.display()));
        Self { path }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// The number after `key` in `line` (`key` followed by spaces or `=`): the figures of the processes' summaries.
pub fn number_after(line: &str, key: &str) -> u64 {
    let at = line
        .find(key)
        .unwrap_or_else(|| panic!("no {key:?} in {line:?}"));
    line[at + key.len()..]
        .trim_start_matches([' ', '='])
        .chars()
        .take_while(|c| c.is_ascii_digit())
        .collect::<String>()
        .parse()
        .unwrap_or_else(|_| panic!("no number after {key:?} in {line:?}"))
}

/// A child process whose stdout and stderr lines are collected as they come; killed on drop.
pub struct Proc {
    pub name: String,
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
    seen: Vec<String>,
    /// Line prefixes left out of failure reports (a process's high-rate telemetry).
    hidden: &'static [&'static str],
}

impl Proc {
    /// Spawns `program args` with no input.
    pub fn spawn(program: PathBuf, args: &[&str]) -> Self {
        let name = program
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut command = Command::new(&program);
        command.args(args).stdin(Stdio::null());
        Self::start(name, command)
    }

    /// Spawns a prepared command (its environment set, for example) with its stdin open for [`Proc::say`].
    pub fn spawn_command(name: &str, mut command: Command) -> Self {
        command.stdin(Stdio::piped());
        Self::start(name.to_string(), command)
    }

    fn start(name: String, mut command: Command) -> Self {
        let mut child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot spawn {name}: {e}"));
        let (tx, lines) = channel();
        for stream in [
            Box::new(child.stdout.take().expect("piped")) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().expect("piped")),
        ] {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
        }
        let stdin = child.stdin.take();
        Self {
            name,
            child,
            stdin,
            lines,
            seen: Vec::new(),
            hidden: &[],
        }
    }

    /// Leaves lines starting with any of `prefixes` out of failure reports.
    pub fn hide_in_reports(mut self, prefixes: &'static [&'static str]) -> Self {
        self.hidden = prefixes;
        self
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits until a line containing `needle` appears (or appeared); panics with the output after `timeout`.
    pub fn wait_for_line(&mut self, needle: &str, timeout: Duration) -> String {
        self.wait_for(&format!("{needle:?}"), timeout, |l| l.contains(needle))
    }

    /// The first line, already seen or coming, for which `accept` holds; panics naming `what` after `timeout`.
    pub fn wait_for(
        &mut self,
        what: &str,
        timeout: Duration,
        accept: impl Fn(&str) -> bool,
    ) -> String {
        if let Some(line) = self.seen.iter().find(|l| accept(l)) {
            return line.clone();
        }
        self.wait_for_coming(what, timeout, accept)
    }

    /// The next line not seen yet that contains `needle`: for a process that repeats a message as it goes.
    pub fn wait_for_next(&mut self, needle: &str, timeout: Duration) -> String {
        self.wait_for_coming(&format!("{needle:?}"), timeout, |l| l.contains(needle))
    }

    fn wait_for_coming(
        &mut self,
        what: &str,
        timeout: Duration,
        accept: impl Fn(&str) -> bool,
    ) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if accept(&line) {
                        return line;
                    }
                }
                Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => {
                    let report = self.report();
                    panic!(
                        "{} printed no line with {what} within {timeout:?}; it printed:\n{report}",
                        self.name
                    )
                }
            }
        }
    }

    /// Takes in the lines that arrived so far.
    pub fn drain(&mut self) {
        while let Ok(line) = self.lines.try_recv() {
            self.seen.push(line);
        }
    }

    /// The lines taken in so far (by waiting, [`Proc::drain`] or [`Proc::output`]).
    pub fn seen(&self) -> &[String] {
        &self.seen
    }

    /// After the exit: every line up to the end of both pipes (the reader threads may lag on a busy machine).
    fn drain_until_closed(&mut self) {
        const CLOSE_TIMEOUT: Duration = Duration::from_secs(5);
        while let Ok(line) = self.lines.recv_timeout(CLOSE_TIMEOUT) {
            self.seen.push(line);
        }
    }

    /// Everything printed so far.
    pub fn output(&mut self) -> String {
        self.drain();
        self.seen.join("\n")
    }

    /// The last lines printed, without the hidden ones: what a failure shows.
    fn report(&mut self) -> String {
        self.drain();
        let shown: Vec<&str> = self
            .seen
            .iter()
            .filter(|l| !self.hidden.iter().any(|p| l.starts_with(p)))
            .map(String::as_str)
            .collect();
        shown[shown.len().saturating_sub(REPORT_LINES)..].join("\n")
    }

    /// Writes one line to the process's stdin (of a [`Proc::spawn_command`]).
    pub fn say(&mut self, line: &str) {
        let stdin = self.stdin.as_mut().expect("stdin piped");
        writeln!(stdin, "{line}").expect("write to the process's stdin");
        stdin.flush().expect("flush the process's stdin");
    }

    /// SIGTERM, the clean stop.
    pub fn terminate(&self) {
        signal(self.pid(), "-TERM");
    }

    /// SIGINT, as Ctrl-C sends it.
    pub fn interrupt(&self) {
        signal(self.pid(), "-INT");
    }

    /// Any signal by name (`-STOP`, `-CONT`, ...) to this process alone.
    pub fn send(&self, which: &str) {
        signal(self.pid(), which);
    }

    /// A signal by name to the process group this process leads (one of [`train_script`]).
    pub fn signal_group(&self, which: &str) {
        let status = Command::new("kill")
            .args([which, "--", &format!("-{}", self.pid())])
            .status()
            .expect("run kill");
        assert!(status.success(), "kill {which} -{} failed", self.pid());
    }

    /// SIGKILL: the process gets no chance to clean up.
    pub fn kill(&mut self) {
        self.child.kill().expect("SIGKILL");
        self.child.wait().expect("reap");
        self.drain_until_closed();
    }

    /// Waits for the exit; panics after `timeout` (and kills the process).
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                self.drain_until_closed();
                return status;
            }
            if Instant::now() > deadline {
                self.kill_group();
                let _ = self.child.kill();
                let report = self.report();
                panic!(
                    "{} did not exit within {timeout:?}; it printed:\n{report}",
                    self.name
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// [`Proc::wait_exit`], and when it times out the output of `peers` too, before its panic: why a process did
    /// not end is often in another's log.
    pub fn wait_exit_reporting(&mut self, timeout: Duration, peers: &mut [&mut Proc]) -> ExitStatus {
        let waited =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.wait_exit(timeout)));
        waited.unwrap_or_else(|panic| {
            for peer in peers {
                let output = peer.output();
                eprintln!("{} printed:\n{output}", peer.name);
            }
            std::panic::resume_unwind(panic)
        })
    }

    /// Waits for the exit and panics unless it is a success, with the output either way.
    pub fn assert_success(&mut self, timeout: Duration) {
        let status = self.wait_exit(timeout);
        let report = self.report();
        assert!(
            status.success(),
            "{} exited with {status}; it printed:\n{report}",
            self.name
        );
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        // A failing test must not leave a process behind.
        if let Ok(None) = self.child.try_wait() {
            self.kill_group();
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

impl Proc {
    /// SIGKILL to the process group the process leads, if it leads one (a script's: [`train_script`]), so that
    /// a test that gives up on a script leaves none of its processes running; nothing when it leads none.
    fn kill_group(&self) {
        let _ = Command::new("kill")
            .args(["-KILL", "--", &format!("-{}", self.pid())])
            .stderr(Stdio::null())
            .status();
    }
}

fn signal(pid: u32, which: &str) {
    let status = Command::new("kill")
        .args([which, &pid.to_string()])
        .status()
        .expect("run kill");
    assert!(status.success(), "kill {which} {pid} failed");
}
