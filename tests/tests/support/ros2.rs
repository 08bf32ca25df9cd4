//! What the tests with a real ROS 2 peer need: Eclipse Cyclone DDS for Python on the machine, a network
//! namespace of the test's own (only its loopback up) so that DDS discovery never reaches the host's network, and
//! the bridge and the Cyclone DDS stand-in of the robot (`robot_standin_ros2.py`) started in it.

use std::ffi::OsStr;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use pipeline_tests::{Proc, workspace_binary};
use shared::robot::RobotParams;

use super::ros::standin_robot_args;

/// Fails the test, naming the install script, when the `cyclonedds` Python package is missing.
pub fn require_cyclone() {
    let found = Command::new("python3")
        .args(["-c", "import cyclonedds.domain"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    if !matches!(found, Ok(s) if s.success()) {
        panic!(
            "python3 cannot import cyclonedds (Eclipse Cyclone DDS, the ROS 2 peer of this test): run \
             scripts/install-deps.sh (scripts/test.sh runs it)"
        );
    }
}

/// A network namespace made for one test, deleted when dropped: programs run in it see only its loopback.
pub struct Netns {
    name: String,
}

impl Netns {
    /// Creates the namespace `name` and brings its loopback up; fails naming what is missing (root or
    /// CAP_SYS_ADMIN, iproute2).
    pub fn create(name: &str) -> Self {
        let ip = |args: &[&str]| {
            let out = Command::new("ip").args(args).output().unwrap_or_else(|e| {
                panic!("cannot run `ip` (iproute2) to make the test's network namespace: {e}")
            });
            assert!(
                out.status.success(),
                "`ip {}` failed ({}): the ROS 2 test makes a network namespace, which needs root or \
                 CAP_SYS_ADMIN",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr).trim()
            );
        };
        ip(&["netns", "add", name]);
        let ns = Self { name: name.to_string() };
        ip(&["-n", name, "link", "set", "lo", "up"]);
        ns
    }

    /// The command prefix that runs a program in the namespace.
    pub fn wrap(&self) -> Vec<String> {
        ["ip", "netns", "exec", &self.name].map(String::from).to_vec()
    }

    /// `program` to be run in the namespace.
    pub fn command(&self, program: impl AsRef<OsStr>) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.name]).arg(program);
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "delete", &self.name]).status();
    }
}

/// The bridge on `run` with the config file `config`, in `ns`, once it has joined the DDS domain.
pub fn spawn_bridge(ns: &Netns, run: &str, config: &Path) -> Proc {
    let mut c = ns.command(workspace_binary("bridge-proc"));
    c.args(["--run", run, "--config"]).arg(config);
    let mut bridge = Proc::spawn_command("bridge-proc", c);
    bridge.wait_for_next("connected to ROS 2", Duration::from_secs(20));
    bridge
}

/// The Cyclone DDS stand-in of the robot with `params` and its other arguments `extra`, in `ns` on DDS domain
/// `domain`, once it is ready. Its participant's lease is 1 s, so a SIGKILLed stand-in leaves the graph within
/// about a second (Cyclone's default is 10 s).
pub fn spawn_standin(ns: &Netns, domain: u16, params: &RobotParams, extra: &[String]) -> Proc {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/robot_standin_ros2.py");
    let mut c = ns.command("python3");
    c.arg(&script).args(standin_robot_args(params));
    c.args(extra);
    c.env("ROS_DOMAIN_ID", domain.to_string()).env(
        "CYCLONEDDS_URI",
        "<CycloneDDS><Domain><Discovery><LeaseDuration>1s</LeaseDuration></Discovery></Domain></CycloneDDS>",
    );
    let mut standin = Proc::spawn_command("robot_standin_ros2.py", c)
        .hide_in_reports(&["state ", "cmd ", "joints ", "scan "]);
    standin.wait_for_next("ready", Duration::from_secs(20));
    standin
}

/// The bridge on `run` with the configuration `config` (TOML, written to `dir`) and the stand-in with `params`
/// and `standin_args`, both in `ns` on DDS domain `domain` (which `config` must name), once the bridge has the
/// robot's state: (bridge, stand-in, the bridge's line saying so).
pub fn spawn_robot(
    ns: &Netns,
    domain: u16,
    run: &str,
    config: &str,
    params: &RobotParams,
    standin_args: &[String],
    dir: &Path,
) -> (Proc, Proc, String) {
    let path = dir.join("bridge.toml");
    std::fs::write(&path, config).unwrap();
    let mut bridge = spawn_bridge(ns, run, &path);
    let standin = spawn_standin(ns, domain, params, standin_args);
    let received = bridge.wait_for_line("robot state received", Duration::from_secs(20));
    (bridge, standin, received)
}
