//! The bridge's range scan with a real ROS 1 peer: the rospy stand-in (`robot_standin.py`) publishes a 720-ray
//! `sensor_msgs/LaserScan` from a laser mounted off the robot's centre, ray cast against a few posts and walls;
//! the bridge resamples it onto a 36-beam `range_scan` layout; and this test answers as the actor, on the run's
//! iceoryx2 services, so it reads the observations exactly as an actor receives them.
//!
//! It checks that the first observation's ranges are those the simulator's own scan (`shared::scene`) reads of
//! the same posts and walls from the robot's centre, that a stand-in that stops publishing scans gets a zero
//! command within `safety.state_timeout_ms` plus 2 control periods of its last scan, and that the robot drives
//! again when scans resume. No policy is trained: a constant action is enough to see commands stop and resume.
//!
//! It runs twice: against ROS 1 (rosmaster and the rospy stand-in; ROS traffic stays on 127.0.0.1 through
//! ROS_MASTER_URI and ROS_IP) and against ROS 2 (the Eclipse Cyclone DDS stand-in `robot_standin_ros2.py` and the
//! bridge in a network namespace of the test's own; the test's actor stays outside it, which iceoryx2's shared
//! memory does not mind). The two run one after the other, since both time the stop. Needs the release binary
//! of bridge-proc built, as `scripts/test.sh` does. About 15 s.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use pipeline_tests::{Proc, ScratchDir, assert_shm_clean, unique_run};
use protocol::{ActionRecord, ActorPorts, BatchHeader, PROTOCOL_VERSION, ProtocolConfig, Role, RunName, RunNode};
use shared::config::Config;
use shared::observation::{ObsField, ObservationLayout};
use shared::robot::{RobotParams, RobotState};
use shared::scene::{Obstacle, Scene};

#[path = "support/ros.rs"]
mod ros;
use ros::{free_port, parse, require_ros, start_master, wall_seconds};
#[path = "support/ros2.rs"]
#[allow(dead_code)]
mod ros2;

/// The two tests time the stop: they run one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());
/// The ROS 2 test's DDS domain (any: its namespace holds nobody else).
const DOMAIN: u16 = 23;

/// The laser's mounting pose in base_link (x, y, yaw), as the stand-in and the bridge are told it.
const SCAN_OFFSET: [f64; 3] = [0.2, 0.05, 0.3];
/// Posts (x, y, radius) and walls (x0, y0, x1, y1) of the odom frame; the robot starts at the origin facing +x,
/// and nothing is behind it within the layout's 4.5 m.
const POSTS: [[f64; 3]; 2] = [[1.5, 1.0, 0.3], [-1.0, -1.2, 0.4]];
const WALLS: [[f64; 4]; 3] = [[3.0, -2.5, 3.0, 2.5], [-4.0, 2.5, 3.0, 2.5], [-4.0, -2.5, 3.0, -2.5]];
const LAYOUT: &str = "observation = [\"robot_position\", \"goal_position\", \"yaw\", \
                      { range_scan = { beams = 36, fov_deg = 360.0, max_range = 4.5 } }]";
/// The test's actor always answers this (slowly ahead).
const ACTION: [f32; 2] = [0.15, 0.0];
const STATE_TIMEOUT_MS: u64 = 100;

/// An observation as the actor received it, with the wall time of its arrival (s).
type Seen = (f64, Vec<f32>);

/// The actor's side of the run in a thread of this test: every observation is recorded and answered with
/// [`ACTION`], as `actor-proc serve` answers (same sequence number, env id and step).
struct TestActor {
    stop: Arc<AtomicBool>,
    seen: Arc<Mutex<Vec<Seen>>>,
    thread: Option<JoinHandle<()>>,
}

impl TestActor {
    /// Returns once the actor's services are open, so that the bridge finds them.
    fn start(run: &RunName, observation_len: usize) -> Self {
        let protocol = ProtocolConfig {
            observation_len,
            ..ProtocolConfig::default()
        };
        let stop = Arc::new(AtomicBool::new(false));
        let seen = Arc::new(Mutex::new(Vec::new()));
        let (stop_flag, record) = (stop.clone(), seen.clone());
        let (opened, is_open) = std::sync::mpsc::channel();
        let run = run.clone();
        // iceoryx2's ports stay on the thread that opens them.
        let thread = std::thread::spawn(move || {
            let node = RunNode::open(&run, Role::Actor, &protocol).unwrap();
            let ActorPorts {
                observations,
                mut actions,
                weights,
            } = ActorPorts::open(&node).unwrap();
            opened.send(()).unwrap();
            let mut observation = vec![0f32; observation_len];
            while !stop_flag.load(Ordering::Relaxed) {
                let Some(sample) = observations.receive_within(Duration::from_millis(5)).unwrap() else {
                    continue;
                };
                let header = *sample.user_header();
                let mut answers = Vec::new();
                for r in observations.shape().observations(sample.payload()).iter() {
                    r.read_observation(&mut observation);
                    record.lock().unwrap().push((wall_seconds(), observation.clone()));
                    answers.push(ActionRecord {
                        env_id: r.env_id(),
                        step: r.step(),
                        action: ACTION,
                        ..ActionRecord::default()
                    });
                }
                let answer = BatchHeader {
                    protocol_version: PROTOCOL_VERSION,
                    ..header
                };
                actions.get(&node, header.sim_id).unwrap().send_copy(answer, &answers).unwrap();
            }
            // The ports go before the node.
            drop((observations, actions, weights));
            drop(node);
        });
        is_open.recv().expect("the test's actor opened its services");
        Self {
            stop,
            seen,
            thread: Some(thread),
        }
    }

    fn seen(&self) -> Vec<Seen> {
        self.seen.lock().unwrap().clone()
    }

    fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap();
    }
}

/// The stand-in's arguments for its laser and the world it sees.
fn standin_scan_args() -> Vec<String> {
    let mut args: Vec<String> = ["--scan-rays", "720", "--scan-every", "2", "--scan-offset"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.extend(SCAN_OFFSET.iter().map(|v| v.to_string()));
    for post in POSTS {
        args.push("--scan-circle".into());
        args.extend(post.iter().map(|v| v.to_string()));
    }
    for wall in WALLS {
        args.push("--scan-wall".into());
        args.extend(wall.iter().map(|v| v.to_string()));
    }
    args
}

/// The same world as the simulator's obstacles (walls a millimetre thick: the stand-in's are lines).
fn scene() -> Scene {
    let posts = POSTS.iter().map(|&[x, y, radius]| Obstacle::Circle { at: [x, y], radius });
    let walls = WALLS.iter().map(|&[x0, y0, x1, y1]| Obstacle::Wall {
        from: [x0, y0],
        to: [x1, y1],
        thickness: 0.001,
    });
    Scene {
        obstacles: posts.chain(walls).collect(),
    }
}

#[test]
fn the_bridge_observes_the_robots_laser_and_stops_when_its_scans_stop() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    require_ros();
    let run = unique_run("bridgescan");
    let scratch = ScratchDir::new(&run);
    let dir = scratch.path();
    let port = free_port();
    let _master = start_master(port, dir);
    scan_case(&run, "", |config, standin_args| {
        ros::spawn_robot(&ros::here, run.as_str(), config, &RobotParams::default(), standin_args, port, dir)
    });
}

#[test]
fn the_bridge_observes_a_ros2_robots_laser_and_stops_when_its_scans_stop() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    ros2::require_cyclone();
    let run = unique_run("bridgescan2");
    let scratch = ScratchDir::new(&run);
    let dir = scratch.path();
    let ns = ros2::Netns::create(run.as_str());
    scan_case(&run, &format!("version = 2\ndomain_id = {DOMAIN}\n"), |config, standin_args| {
        ros2::spawn_robot(&ns, DOMAIN, run.as_str(), config, &RobotParams::default(), standin_args, dir)
    });
}

/// The test on either ROS: `ros_keys` are the `[ros]` lines of the ROS version, `spawn` starts the bridge with the
/// config it is given and the stand-in with its arguments, once the bridge has the robot's state.
fn scan_case(run: &RunName, ros_keys: &str, spawn: impl FnOnce(&str, &[String]) -> (Proc, Proc, String)) {
    let layout: ObservationLayout = Config::from_toml_str(&format!("[task]\n{LAYOUT}\n"))
        .unwrap()
        .task
        .observation;
    let geometry = *layout.scan().unwrap();
    let ranges_at = layout.range(ObsField::RangeScan).unwrap();
    let period = Duration::from_secs_f64(RobotParams::default().dt);
    let actor = TestActor::start(run, layout.len());
    let config = format!(
        "[ros]\n{ros_keys}scan_offset = {SCAN_OFFSET:?}\n[task]\n{LAYOUT}\n[safety]\n\
         state_timeout_ms = {STATE_TIMEOUT_MS}\n"
    );
    let (mut bridge, mut standin, received) = spawn(&config, &standin_scan_args());
    assert!(received.contains("scan"), "{received}");

    // A goal behind the robot: driving ahead it is never reached, so the goal lasts the whole test.
    standin.say("goal -1.5 1.5");
    bridge.wait_for_next("new goal", Duration::from_secs(15));
    std::thread::sleep(Duration::from_millis(800));

    // (a) The first observation, taken with the robot still at the origin: its ranges are the simulator's
    // reading of the same world from the robot's centre, although the laser is mounted 0.2 m ahead, turned.
    let first = actor.seen().first().cloned().expect("the actor received observations");
    let observed: Vec<f64> = first.1[ranges_at.clone()].iter().map(|&r| f64::from(r)).collect();
    let mut expected = vec![0.0; geometry.beams];
    scene().scan(&geometry, &RobotState::default(), &mut expected);
    let worst = observed
        .iter()
        .zip(&expected)
        .map(|(o, e)| (o - e).abs())
        .fold(0.0, f64::max);
    eprintln!("first observation's ranges {observed:.3?}\nthe simulator's scan     {expected:.3?}\nworst {worst:.4} m");
    // A beam reads the return nearest to its angle, up to a quarter degree off with 720 rays: on a wall seen
    // obliquely (4.6 m/rad at 40 deg on the side walls) that is up to 2 cm.
    assert!(worst < 0.03, "the bridge's ranges differ from the simulator's by {worst} m");
    let free = expected.iter().filter(|&&e| e == geometry.max_range).count();
    assert!(free >= 5 && free < geometry.beams / 2, "the world has free and blocked beams: {expected:?}");

    // (b) The scans stop while the robot drives: a zero command within the state timeout plus 2 periods of the
    // last scan, only zero commands while they are missing, and driving again once they are back.
    standin.drain();
    let moving = standin.seen().iter().rev().find_map(|l| parse(l, "cmd")).expect("commands reach the stand-in");
    assert!(moving[1] > 0.0, "the robot drives before the scans stop: {moving:?}");
    standin.say("pause_scan 0.6");
    let paused_at = parse(&standin.wait_for_next("scan_paused", Duration::from_secs(2)), "scan_paused").unwrap()[0];
    // On a loaded machine a late odometry message may stop the robot first (no control step); the stale scan
    // must be reported all the same, naming its topic.
    let stop = bridge.wait_for_next("stale robot state: scan on /scan", Duration::from_secs(2));
    eprintln!("{stop}");
    assert!(stop.contains("STOP"), "{stop}");
    bridge.wait_for_next("resuming", Duration::from_secs(5));
    let unpaused = standin.wait_for_next("scan_unpaused", Duration::from_secs(2));
    let resumed_at = parse(&unpaused, "scan_unpaused").unwrap()[0];
    std::thread::sleep(Duration::from_millis(500));
    standin.drain();
    let lines = standin.seen();
    let last_scan = lines
        .iter()
        .filter_map(|l| parse(l, "scan"))
        .map(|s| s[0])
        .filter(|&t| t < paused_at)
        .fold(f64::MIN, f64::max);
    let commands: Vec<Vec<f64>> = lines.iter().filter_map(|l| parse(l, "cmd")).filter(|c| c[0] > last_scan).collect();
    let zero = |c: &Vec<f64>| c[1] == 0.0 && c[2] == 0.0;
    let first_zero = commands.iter().find(|c| zero(c)).expect("a zero command after the scans stopped");
    let age = Duration::from_secs_f64(first_zero[0] - last_scan);
    let allowed = Duration::from_millis(STATE_TIMEOUT_MS) + 2 * period;
    eprintln!(
        "last scan -> zero command on the stand-in: {:.1} ms (allowed {:.0} ms)",
        age.as_secs_f64() * 1e3,
        allowed.as_secs_f64() * 1e3
    );
    assert!(age <= allowed, "zero command {age:?} after the last scan");
    let stopped: Vec<&Vec<f64>> = commands.iter().filter(|c| c[0] > first_zero[0] && c[0] < resumed_at).collect();
    assert!(stopped.iter().all(|c| zero(c)), "only zero commands without scans: {stopped:?}");
    let driving = commands.iter().filter(|c| c[0] > resumed_at && c[1] > 0.0).count();
    assert!(driving > 5, "the robot drives again with scans back ({driving} commands ahead)");

    bridge.interrupt();
    bridge.wait_for_next("stopping on a signal", Duration::from_secs(5));
    bridge.wait_exit(Duration::from_secs(5));
    actor.stop();
    assert_shm_clean(run);
    standin.say("quit");
}
