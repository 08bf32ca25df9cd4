//! The whole chain with a real ROS 1 peer: rosmaster on a free loopback port, a rospy stand-in of the RR100
//! (`robot_standin.py`: the project's kinematic model behind the robot's topics), the bridge, and the real
//! `actor-proc --policy FILE` on a unique run namespace.
//!
//! The policy is trained here in-process on the kinematic env (the learner's quick recipe: goals ahead of the
//! robot in x in [0.6, 1.2] m, y in [-0.25, 0.25] m, d_th = 0.2 m) and exported. The test checks that goals set
//! on the ROS goal topic are reached through the chain (the bridge says so and the stand-in's own pose agrees),
//! that a SIGKILLed actor leads to a zero command within 2 control periods as the stand-in measures it, and that
//! the bridge drives on when a new actor answers. Without ROS 1 installed it fails, naming the install script.
//!
//! ROS traffic stays on 127.0.0.1 (ROS_MASTER_URI and ROS_IP). Needs `target/release/actor-proc` built, as
//! `scripts/test.sh` does.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use learner_proc::crossq::{CrossQ, CrossQParams};
use learner_proc::replay::ACTION_DIM;
use learner_proc::train_loop::{GoalSource, LoopSettings, TrainLoop};
use shared::config::Config;
use shared::env::Env;
use shared::robot::{KinematicPlant, RobotParams};
use shared::task::OBS_DIM;

const TRAIN_STEPS: u64 = 12_000;
const D_TH: f64 = 0.2;
/// Goals of the chain test, relative to the robot when set: inside the training box.
const GOALS: [[f64; 2]; 3] = [[0.9, 0.1], [0.7, -0.2], [1.1, 0.0]];
/// How long one goal may take in wall time (300 steps at 40 Hz is 7.5 s).
const GOAL_WAIT: Duration = Duration::from_secs(15);
/// What the ROS transport and the stand-in's Python may add to the bridge's stop on a busy 2-core machine.
const TRANSPORT_ALLOWANCE: Duration = Duration::from_millis(15);
/// safety.state_timeout_ms of the bridge (its default).
const STATE_TIMEOUT_MS: u64 = 100;

fn train_policy(path: &Path) {
    let mut c = Config::default();
    c.task.d_th = D_TH;
    c.task.max_episode_steps = 150;
    c.reward.name = "euclid".into();
    c.learner.learning_starts = 500;
    c.learner.batch_size = 128;
    c.learner.buffer_size = TRAIN_STEPS as usize;
    c.learner.crossq.actor_width = 64;
    c.learner.crossq.critic_width = 256;
    let env = Env::new(KinematicPlant::new(c.robot), &c, c.learner.seed).unwrap();
    let agent = CrossQ::new(CrossQParams::from_config(&c.learner, OBS_DIM, ACTION_DIM)).unwrap();
    let goals = GoalSource::Box {
        x: [0.6, 1.2],
        y: [-0.25, 0.25],
    };
    let mut run = TrainLoop::new(env, agent, LoopSettings::from_config(&c), goals).unwrap();
    let start = Instant::now();
    run.run_until(TRAIN_STEPS).unwrap();
    eprintln!(
        "trained {TRAIN_STEPS} steps in {:.1} s; training window success {:.2}",
        start.elapsed().as_secs_f64(),
        run.summary().success_rate
    );
    learner_proc::export::export_agent(path, run.agent(), &c.robot).unwrap();
}

fn ros_installed() -> Result<(), String> {
    let master = Command::new("rosmaster")
        .arg("--help")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    if !matches!(master, Ok(s) if s.success()) {
        return Err("`rosmaster` not found".into());
    }
    let python = Command::new("/usr/bin/python3")
        .args([
            "-c",
            "import rospy, nav_msgs.msg, sensor_msgs.msg, geometry_msgs.msg",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    if !matches!(python, Ok(s) if s.success()) {
        return Err("/usr/bin/python3 cannot import rospy and the message packages".into());
    }
    Ok(())
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn wall_seconds() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

fn actor_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let profile = exe.parent().and_then(|d| d.parent()).unwrap();
    let path = profile.join("actor-proc");
    assert!(
        path.exists(),
        "{} not found: build it first (`cargo build --release -p actor-proc`, as scripts/test.sh does)",
        path.display()
    );
    path
}

/// A child process whose output lines arrive on a channel; killed on drop.
struct Proc {
    name: &'static str,
    child: Child,
    lines: Receiver<String>,
    stdin: Option<ChildStdin>,
    seen: Vec<String>,
}

impl Proc {
    fn spawn(name: &'static str, command: &mut Command, read_stdout: bool) -> Self {
        command.stdin(Stdio::piped()).stderr(Stdio::piped());
        command.stdout(if read_stdout {
            Stdio::piped()
        } else {
            Stdio::null()
        });
        let mut child = command
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        let (tx, rx) = channel();
        let err = child.stderr.take().unwrap();
        let tx_err = tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if tx_err.send(line).is_err() {
                    break;
                }
            }
        });
        if let Some(out) = child.stdout.take() {
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines().map_while(Result::ok) {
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
            lines: rx,
            stdin,
            seen: Vec::new(),
        }
    }

    /// Waits for a line containing `needle`; returns it. Panics with everything seen after `timeout`.
    fn wait_for(&mut self, needle: &str, timeout: Duration) -> String {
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
                Err(_) => panic!(
                    "{}: no line with {needle:?} within {timeout:?}; last lines:\n{}",
                    self.name,
                    self.tail()
                ),
            }
        }
    }

    /// Collects the lines that arrived so far.
    fn drain(&mut self) {
        while let Ok(line) = self.lines.try_recv() {
            self.seen.push(line);
        }
    }

    fn tail(&self) -> String {
        let from = self.seen.len().saturating_sub(30);
        self.seen[from..]
            .iter()
            .filter(|l| !l.starts_with("state ") && !l.starts_with("cmd "))
            .cloned()
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn say(&mut self, line: &str) {
        let stdin = self.stdin.as_mut().expect("stdin piped");
        writeln!(stdin, "{line}").unwrap();
        stdin.flush().unwrap();
    }

    fn signal(&self, signal: &str) {
        let _ = Command::new("kill")
            .args([signal, &self.child.id().to_string()])
            .status();
    }

    /// Waits for the process to exit; panics after `timeout`.
    fn wait_exit(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while self.child.try_wait().unwrap().is_none() {
            assert!(
                Instant::now() < deadline,
                "{} did not exit within {timeout:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Numbers of the stand-in's `tag T a b c` lines.
fn parse(line: &str, tag: &str) -> Option<Vec<f64>> {
    let mut parts = line.split_whitespace();
    (parts.next()? == tag).then(|| parts.filter_map(|p| p.parse().ok()).collect())
}

fn last_state(standin: &Proc) -> Vec<f64> {
    standin
        .seen
        .iter()
        .rev()
        .find_map(|l| parse(l, "state"))
        .expect("the stand-in reported its state")
}

fn ros_env(command: &mut Command, port: u16, home: &Path) {
    command
        .env("ROS_MASTER_URI", format!("http://127.0.0.1:{port}"))
        .env("ROS_IP", "127.0.0.1")
        .env_remove("ROS_HOSTNAME")
        .env("ROS_HOME", home)
        .env("ROS_LOG_DIR", home.join("log"));
}

#[test]
fn a_trained_policy_drives_the_ros_robot_and_a_killed_actor_stops_it() {
    if let Err(why) = ros_installed() {
        panic!(
            "ROS 1 is not installed ({why}): run scripts/install-deps.sh (scripts/test.sh runs it)"
        );
    }
    let actor_exe = actor_binary();
    let dir = std::env::temp_dir().join(format!("bridge-ros-chain-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let policy = dir.join("policy.safetensors");
    train_policy(&policy);

    let params = RobotParams::default();
    let period = Duration::from_secs_f64(params.dt);
    let run = format!("t-bridge-{}", std::process::id());
    let port = free_port();

    let mut master_cmd = Command::new("rosmaster");
    master_cmd.args(["--core", "-p", &port.to_string()]);
    ros_env(&mut master_cmd, port, &dir);
    let _master = Proc::spawn("rosmaster", &mut master_cmd, false);
    let up = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            up.elapsed() < Duration::from_secs(20),
            "rosmaster did not listen on port {port}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    let spawn_actor = || {
        let mut c = Command::new(&actor_exe);
        c.args(["serve", "--run", &run, "--deterministic", "--policy"])
            .arg(&policy);
        let mut p = Proc::spawn("actor-proc", &mut c, false);
        p.wait_for("serving", Duration::from_secs(20));
        p
    };
    let mut actor = spawn_actor();

    let config = dir.join("bridge.toml");
    std::fs::write(
        &config,
        format!(
            "[task]\nd_th = {D_TH}\nmax_episode_steps = 300\n[safety]\nstate_timeout_ms = {STATE_TIMEOUT_MS}\n"
        ),
    )
    .unwrap();
    let mut bridge_cmd = Command::new(env!("CARGO_BIN_EXE_bridge-proc"));
    bridge_cmd.args(["--run", &run, "--config"]).arg(&config);
    ros_env(&mut bridge_cmd, port, &dir);
    let mut bridge = Proc::spawn("bridge-proc", &mut bridge_cmd, false);
    bridge.wait_for("connected to the ROS master", Duration::from_secs(20));

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/robot_standin.py");
    let mut standin_cmd = Command::new("/usr/bin/python3");
    standin_cmd.arg(&script).args([
        "--l",
        &params.l.to_string(),
        "--w",
        &params.w.to_string(),
        "--r",
        &params.r.to_string(),
        "--dt",
        &params.dt.to_string(),
    ]);
    ros_env(&mut standin_cmd, port, &dir);
    let mut standin = Proc::spawn("robot_standin.py", &mut standin_cmd, true);
    standin.wait_for("ready", Duration::from_secs(20));
    bridge.wait_for("robot state received", Duration::from_secs(20));

    // Goals through the whole chain: ROS goal topic -> bridge -> actor -> bridge -> /cmd_vel -> stand-in.
    for goal in GOALS {
        standin.say(&format!("goal {} {}", goal[0], goal[1]));
        let published = standin.wait_for("goal ", Duration::from_secs(15));
        let world = parse(&published, "goal").unwrap();
        bridge.wait_for("new goal", Duration::from_secs(5));
        let reached = bridge.wait_for("goal ", GOAL_WAIT);
        assert!(reached.contains("goal reached"), "goal {goal:?}: {reached}");
        std::thread::sleep(4 * period);
        standin.drain();
        let state = last_state(&standin);
        let d = (state[1] - world[1]).hypot(state[2] - world[2]);
        eprintln!("goal {goal:?}: {reached}; the stand-in's own distance to it {d:.3} m");
        // The robot stops within one step of the success test: one step at top speed is 1.7 cm.
        assert!(
            d < D_TH + 0.02,
            "stand-in at {state:?}, goal {world:?}: d = {d}"
        );
    }

    // SIGKILL the actor while the robot drives, and time the zero command on the stand-in's side.
    standin.say("goal 1.1 -0.15");
    bridge.wait_for("new goal", Duration::from_secs(15));
    std::thread::sleep(Duration::from_millis(600));
    standin.drain();
    let moving = standin
        .seen
        .iter()
        .rev()
        .find_map(|l| parse(l, "cmd"))
        .expect("commands reached the stand-in");
    assert!(
        moving[1].abs() > 0.05,
        "the robot drives before the kill: {moving:?}"
    );
    let killed_at = wall_seconds();
    actor.child.kill().unwrap();
    let stop = bridge.wait_for("STOP", Duration::from_secs(2));
    eprintln!("{stop}");
    std::thread::sleep(Duration::from_millis(200));
    standin.drain();
    let first_zero = standin
        .seen
        .iter()
        .filter_map(|l| parse(l, "cmd"))
        .find(|c| c[0] >= killed_at && c[1] == 0.0 && c[2] == 0.0)
        .expect("a zero command after the kill");
    let latency = Duration::from_secs_f64(first_zero[0] - killed_at);
    eprintln!(
        "SIGKILL -> zero command on the stand-in: {:.1} ms (2 periods = {:.0} ms)",
        latency.as_secs_f64() * 1e3,
        2.0 * period.as_secs_f64() * 1e3
    );
    assert!(
        latency <= 2 * period + TRANSPORT_ALLOWANCE,
        "zero command {latency:?} after the kill"
    );
    let after_stop: Vec<Vec<f64>> = standin
        .seen
        .iter()
        .filter_map(|l| parse(l, "cmd"))
        .filter(|c| c[0] > first_zero[0])
        .collect();
    assert!(
        after_stop.iter().all(|c| c[1] == 0.0 && c[2] == 0.0),
        "only zero commands while the actor is dead"
    );
    if !stop.contains("actor dead") {
        bridge.wait_for("actor dead", Duration::from_secs(2));
    }

    // A new actor answers: the bridge resumes and the goal is reached.
    let mut actor = spawn_actor();
    bridge.wait_for("resuming", Duration::from_secs(5));
    let reached = bridge.wait_for("goal ", GOAL_WAIT);
    assert!(
        reached.contains("goal reached"),
        "after the restart: {reached}"
    );

    // A robot whose joint states stop coming (driver hung) while odometry goes on: zero command once they are older
    // than safety.state_timeout_ms, measured from the last ones the stand-in published; driving resumes with them.
    standin.say("goal 1.0 0.1");
    bridge.wait_for("new goal", Duration::from_secs(15));
    std::thread::sleep(Duration::from_millis(500));
    standin.say("pause 0.5");
    let paused = standin.wait_for("paused", Duration::from_secs(2));
    let paused_at = parse(&paused, "paused").unwrap()[0];
    // On a loaded machine a late odometry message may stop the robot first (no control step); the stale joint
    // states must be reported all the same.
    let stale = bridge.wait_for("stale robot state", Duration::from_secs(2));
    assert!(stale.contains("joint states"), "{stale}");
    bridge.wait_for("resuming", Duration::from_secs(5));
    standin.drain();
    let last_state_at = standin
        .seen
        .iter()
        .filter_map(|l| parse(l, "joints"))
        .map(|s| s[0])
        .filter(|&t| t < paused_at)
        .fold(f64::MIN, f64::max);
    let first_zero = standin
        .seen
        .iter()
        .filter_map(|l| parse(l, "cmd"))
        .find(|c| c[0] >= last_state_at && c[1] == 0.0 && c[2] == 0.0)
        .expect("a zero command after the joint states stopped");
    let age = Duration::from_secs_f64(first_zero[0] - last_state_at);
    let state_timeout = Duration::from_millis(STATE_TIMEOUT_MS);
    eprintln!(
        "last joint states -> zero command on the stand-in: {:.1} ms (state timeout {STATE_TIMEOUT_MS} ms)",
        age.as_secs_f64() * 1e3
    );
    assert!(
        age <= state_timeout + TRANSPORT_ALLOWANCE,
        "zero command {age:?} after the last state"
    );
    let reached = bridge.wait_for("goal ", GOAL_WAIT);
    assert!(
        reached.contains("goal reached"),
        "after the pause: {reached}"
    );

    // Ctrl-C ends both cleanly, and the run leaves nothing in shared memory (the killed actor was cleaned up).
    bridge.signal("-INT");
    bridge.wait_for("stopping on a signal", Duration::from_secs(5));
    bridge.wait_exit(Duration::from_secs(5));
    actor.signal("-INT");
    actor.wait_exit(Duration::from_secs(5));
    let run_name = shared::protocol::RunName::new(&run).unwrap();
    let leftovers = shared::protocol::leftover_shm_files(&run_name);
    assert!(
        leftovers.is_empty(),
        "shared memory left by the run: {leftovers:?}"
    );
    standin.say("quit");
    let _ = std::fs::remove_dir_all(&dir);
}
