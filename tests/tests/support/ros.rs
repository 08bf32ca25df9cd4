//! What the tests with a real ROS 1 peer share: ROS 1 on the machine, a rosmaster on a free loopback port, the
//! environment that keeps ROS traffic on 127.0.0.1, the bridge and the rospy stand-in of the robot
//! (`robot_standin.py`) started on it, and the stand-in's `tag T a b c` lines read back.

use std::ffi::OsStr;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use pipeline_tests::{Proc, workspace_binary};
use shared::robot::RobotParams;

/// Makes the command that runs a program where the test wants it: on this machine ([`here`]), or on a test host
/// of `support/hosts.rs` (`Host::command`).
pub type Launch<'a> = &'a dyn Fn(&OsStr) -> Command;

pub fn here(program: &OsStr) -> Command {
    Command::new(program)
}

/// Fails the test, naming the install script, when ROS 1 is not installed.
pub fn require_ros() {
    if let Err(why) = ros_installed() {
        panic!("ROS 1 is not installed ({why}): run scripts/install-deps.sh (scripts/test.sh runs it)");
    }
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

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub fn wall_seconds() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// Numbers of the stand-in's `tag T a b c` lines.
pub fn parse(line: &str, tag: &str) -> Option<Vec<f64>> {
    let mut parts = line.split_whitespace();
    (parts.next()? == tag).then(|| parts.filter_map(|p| p.parse().ok()).collect())
}

/// `rosmaster --core` on `port`, once it listens.
pub fn start_master(port: u16, home: &Path) -> Proc {
    start_master_on(&here, port, home)
}

/// `rosmaster --core` on `port` where `launch` runs it, once it answers a connection made there.
pub fn start_master_on(launch: Launch, port: u16, home: &Path) -> Proc {
    let mut master_cmd = launch(OsStr::new("rosmaster"));
    master_cmd.args(["--core", "-p", &port.to_string()]);
    ros_env(&mut master_cmd, port, home);
    let master = Proc::spawn_command("rosmaster", master_cmd);
    let up = Instant::now();
    let listens = || {
        let mut probe = launch(OsStr::new("/usr/bin/python3"));
        probe.args(["-c", &format!("import socket; socket.create_connection(('127.0.0.1', {port}), 1)")]);
        probe.stdout(Stdio::null()).stderr(Stdio::null());
        probe.status().is_ok_and(|s| s.success())
    };
    while !listens() {
        assert!(
            up.elapsed() < Duration::from_secs(20),
            "rosmaster did not listen on port {port}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    master
}

pub fn ros_env(command: &mut Command, port: u16, home: &Path) {
    command
        .env("ROS_MASTER_URI", format!("http://127.0.0.1:{port}"))
        .env("ROS_IP", "127.0.0.1")
        .env_remove("ROS_HOSTNAME")
        .env("ROS_HOME", home)
        .env("ROS_LOG_DIR", home.join("log"));
}

/// The bridge on `run` with `config`, once it has reached the ROS master.
fn spawn_bridge(launch: Launch, run: &str, config: &Path, port: u16, home: &Path) -> Proc {
    let mut bridge_cmd = launch(workspace_binary("bridge-proc").as_os_str());
    bridge_cmd.args(["--run", run, "--config"]).arg(config);
    ros_env(&mut bridge_cmd, port, home);
    let mut bridge = Proc::spawn_command("bridge-proc", bridge_cmd);
    bridge.wait_for_next("connected to the ROS master", Duration::from_secs(20));
    bridge
}

/// The robot's geometry and control period on the command line of either stand-in (`standin.py` reads them).
pub fn standin_robot_args(params: &RobotParams) -> [String; 8] {
    [
        "--l".into(),
        params.l.to_string(),
        "--w".into(),
        params.w.to_string(),
        "--r".into(),
        params.r.to_string(),
        "--dt".into(),
        params.dt.to_string(),
    ]
}

/// The rospy stand-in of the robot with `params` and its other arguments `extra`, once it is ready.
fn spawn_standin(launch: Launch, params: &RobotParams, extra: &[String], port: u16, home: &Path) -> Proc {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/robot_standin.py");
    let mut standin_cmd = launch(OsStr::new("/usr/bin/python3"));
    standin_cmd.arg(&script).args(standin_robot_args(params));
    standin_cmd.args(extra);
    ros_env(&mut standin_cmd, port, home);
    // Its state, command, joint and scan lines come at the control rate: a failure shows the others.
    let mut standin = Proc::spawn_command("robot_standin.py", standin_cmd)
        .hide_in_reports(&["state ", "cmd ", "joints ", "scan "]);
    standin.wait_for_next("ready", Duration::from_secs(20));
    standin
}

/// The bridge on `run` with the configuration `config` (TOML, written to `home`), and the stand-in with `params`
/// and `standin_args`, both where `launch` runs them, once the bridge has the robot's state: (bridge, stand-in,
/// the bridge's line saying so).
pub fn spawn_robot(
    launch: Launch,
    run: &str,
    config: &str,
    params: &RobotParams,
    standin_args: &[String],
    port: u16,
    home: &Path,
) -> (Proc, Proc, String) {
    let path = home.join("bridge.toml");
    std::fs::write(&path, config).unwrap();
    let mut bridge = spawn_bridge(launch, run, &path, port, home);
    let standin = spawn_standin(launch, params, standin_args, port, home);
    let received = bridge.wait_for_next("robot state received", Duration::from_secs(20));
    (bridge, standin, received)
}
