//! Helpers for the multi-process tests of the pipeline: finding the workspace's binaries, a unique run per test,
//! and child processes whose stderr lines can be awaited; and [`stress_report`], the report of
//! `scripts/stress.sh` (its `stress-report` binary).
//!
//! The binaries of other packages are not visible to these tests through `CARGO_BIN_EXE_*`, so they are found
//! beside the test executable's profile directory (`target/<profile>/<name>`); `scripts/test.sh` builds them
//! first, in the profile the tests run in.

pub mod stress_report;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use shared::protocol::RunName;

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

/// A run name no other test (or test process) uses.
pub fn unique_run(tag: &str) -> RunName {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    RunName::new(&format!("t-{tag}-{}-{n}", std::process::id())).expect("valid run name")
}

/// A child process whose stderr (and optionally stdout) lines are collected as they come.
pub struct Proc {
    pub name: String,
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl Proc {
    /// Spawns `program args`, capturing stdout and stderr.
    pub fn spawn(program: PathBuf, args: &[&str]) -> Self {
        let name = program
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut child = Command::new(&program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot spawn {}: {e}", program.display()));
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
        Self {
            name,
            child,
            lines,
            seen: Vec::new(),
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits until a line containing `needle` appears; panics with everything seen after `timeout`.
    pub fn wait_for_line(&mut self, needle: &str, timeout: Duration) -> String {
        if let Some(line) = self.seen.iter().find(|l| l.contains(needle)) {
            return line.clone();
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if line.contains(needle) {
                        return line;
                    }
                }
                Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => {
                    let output = self.output();
                    panic!(
                        "{} printed no line with {needle:?} within {timeout:?}; it printed:\n{output}",
                        self.name
                    )
                }
            }
        }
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
        while let Ok(line) = self.lines.try_recv() {
            self.seen.push(line);
        }
        self.seen.join("\n")
    }

    /// SIGTERM, the clean stop.
    pub fn terminate(&self) {
        signal(self.pid(), "-TERM");
    }

    /// SIGINT, as Ctrl-C sends it.
    pub fn interrupt(&self) {
        signal(self.pid(), "-INT");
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
                let _ = self.child.kill();
                let output = self.output();
                panic!(
                    "{} did not exit within {timeout:?}; it printed:\n{output}",
                    self.name
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        // A failing test must not leave a process behind.
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn signal(pid: u32, which: &str) {
    let status = Command::new("kill")
        .args([which, &pid.to_string()])
        .status()
        .expect("run kill");
    assert!(status.success(), "kill {which} {pid} failed");
}
