//! The Python reader of policy files (`python/maneuvernet_policy.py`) against the Rust forward pass: policies of
//! both algorithms, both input-feature modes and several widths, built by the learner's agents and written by the
//! project's exporter, run by `shared::policy::Policy` (what the actor process runs) on a few thousand
//! observations spanning the observation's ranges and beyond (the paper's layout, and one of another size); the
//! Python module must give the same actions within 1e-6 (`python/tests/compare_policy.py` prints each stage's difference and bitwise count).

use std::path::{Path, PathBuf};
use std::process::Command;

use learner_proc::agent::Agent;
use learner_proc::any_agent::AnyAgent;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::config::Config;
use shared::policy::{Policy, PolicyLayout, fill_standard_normal};
use shared::robot::RobotParams;
use shared::observation::ObservationLayout;

const ROWS: usize = 3000;
const TOL: f64 = 1e-6;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("python-policy-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `python3 python/tests/compare_policy.py ARGS`; fails the test, saying what to install, without numpy.
fn compare_script(args: &[&Path]) -> std::process::Output {
    let probe = Command::new("python3")
        .args(["-c", "import numpy"])
        .output()
        .unwrap_or_else(|e| panic!("python3 is needed to test python/maneuvernet_policy.py: {e}"));
    assert!(
        probe.status.success(),
        "numpy is missing, needed to test python/maneuvernet_policy.py: pip install numpy\n{}",
        String::from_utf8_lossy(&probe.stderr)
    );
    Command::new("python3")
        .arg(repo_root().join("python/tests/compare_policy.py"))
        .args(args)
        .output()
        .expect("run python3")
}

fn write_f32(path: &Path, values: &[f32]) {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

/// Makes every tensor matter: a fresh actor's normalisation is the identity and its log_std near 0, so the
/// running statistics, the affine parameters and the head's bias are moved as a little training would.
fn perturb(layout: &PolicyLayout, params: &mut [f32], rng: &mut ChaCha8Rng) {
    for t in &layout.tensors {
        let mut n = vec![0f32; t.len()];
        fill_standard_normal(rng, &mut n);
        let values = layout.slice_mut(params, &t.name);
        let part = t.name.rsplit('.').next().unwrap();
        for (v, n) in values.iter_mut().zip(n) {
            *v = match (t.name.starts_with("bn"), part) {
                (true, "mean") => *v + 0.5 * n,
                (true, "var") => *v * (0.7 * n).exp(),
                (true, "scale") => *v * (0.3 * n).exp(),
                (true, "bias") => *v + 0.3 * n,
                (false, "bias") if t.name == "head.bias" => *v + n,
                _ => *v,
            };
        }
    }
}

/// Observations of `layout` over the ranges the robot meets (positions in the 8 x 8 m workspace, any yaw, the
/// joints' speeds and angles), one row in ten five times wider, and the edge cases: all zeros, the goal on the
/// robot, yaw at +-pi.
fn observations(layout: &ObservationLayout, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let half: Vec<f32> = layout
        .value_names()
        .iter()
        .map(|name| match *name {
            n if n.starts_with("steering angle") => 0.6,
            n if n.starts_with("steering rate") || n == "yaw rate" => 2.0,
            "centre vx" | "centre vy" => 1.0,
            "yaw" => std::f32::consts::PI,
            _ => 4.0,
        })
        .collect();
    let len = layout.len();
    let mut obs = Vec::with_capacity(ROWS * len);
    for r in 0..ROWS {
        let wide = if r % 10 == 9 { 5.0 } else { 1.0 };
        for &h in &half {
            obs.push(rng.random_range(-h * wide..=h * wide));
        }
    }
    obs[..len].fill(0.0);
    let (robot, goal) = (layout.achieved_goal(), layout.desired_goal());
    let row = &mut obs[len..2 * len];
    (row[goal.start], row[goal.start + 1]) = (row[robot.start], row[robot.start + 1]);
    obs[2 * len + layout.yaw()] = std::f32::consts::PI;
    obs[3 * len + layout.yaw()] = -std::f32::consts::PI;
    obs
}

/// Writes the policy of `toml`'s learner and what Rust computes from the file into a fresh directory.
fn case(name: &str, toml: &str, seed: u64) -> PathBuf {
    let config = Config::from_toml_str(toml).unwrap();
    let agent = AnyAgent::from_config(&config).unwrap();
    let layout = agent.policy_layout().clone();
    let mut params = vec![0f32; layout.len];
    agent.write_actor_params(&mut params);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    perturb(&layout, &mut params, &mut rng);

    let dir = temp_dir(name);
    let path = dir.join("policy.safetensors");
    shared::policy_file::export_policy(&path, &layout, &params, &RobotParams::default()).unwrap();
    // The reference is what the actor process runs: the file as its loader reads it.
    let file = shared::policy_file::load_policy(&path).unwrap();
    assert_eq!(file.layout, layout);
    let (layout, params) = (file.layout, file.params);

    let obs = observations(&config.task.observation, &mut rng);
    let k = layout.arch.action_dim;
    let mut noise = vec![0f32; ROWS * k];
    fill_standard_normal(&mut rng, &mut noise);
    for n in noise.iter_mut().step_by(7) {
        *n *= 4.0;
    }
    let mut features = vec![0f32; ROWS * layout.arch.obs_dim];
    layout
        .arch
        .features
        .rows(&config.task.observation, &obs, &mut features);
    let mut policy = Policy::new(layout, ROWS);
    let head = policy.forward(&params, &obs, ROWS).unwrap().to_vec();
    let mut det = vec![0f32; ROWS * k];
    let mut sto = vec![0f32; ROWS * k];
    policy.act(&params, &obs, ROWS, None, &mut det).unwrap();
    policy
        .act(&params, &obs, ROWS, Some(&noise), &mut sto)
        .unwrap();
    for (file, values) in [
        ("obs.f32", &obs),
        ("noise.f32", &noise),
        ("features.f32", &features),
        ("head.f32", &head),
        ("det.f32", &det),
        ("sto.f32", &sto),
    ] {
        write_f32(&dir.join(file), values);
    }
    dir
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path)
        .unwrap()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn max_abs_diff(stdout: &str) -> f64 {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("max_abs_diff="))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no max_abs_diff line in:\n{stdout}"))
}

#[test]
fn python_policy_gives_the_rust_actions() {
    let cases = [
        (
            "crossq-raw-256",
            "[learner]\nalgo = \"crossq\"\ninput_features = \"raw\"\n\
             [learner.crossq]\nactor_width = 256\nactor_layers = 2\ncritic_width = 256\n",
        ),
        (
            "crossq-egocentric-64x3",
            "[learner]\nalgo = \"crossq\"\ninput_features = \"egocentric\"\n\
             log_std_min = -4.0\nlog_std_max = 0.5\n\
             [learner.crossq]\nactor_width = 64\nactor_layers = 3\ncritic_width = 256\nbrn_eps = 0.01\n",
        ),
        (
            "crossq-egocentric-rear-angles",
            "[task]\nobservation = [\"robot_position\", \"goal_position\", \"wheel_speeds\", \
             \"steering_angles\", \"steering_rates\", \"rear_steering_angles\", \"centre_velocity\", \"yaw\", \
             \"yaw_rate\"]\n\
             [learner]\nalgo = \"crossq\"\ninput_features = \"egocentric\"\n\
             [learner.crossq]\nactor_width = 32\nactor_layers = 2\ncritic_width = 256\n",
        ),
        (
            "sac-egocentric-32",
            "[learner]\nalgo = \"sac\"\ninput_features = \"egocentric\"\n\
             log_std_min = -1.0\nlog_std_max = 0.3\n\
             [learner.sac]\nactor_width = 32\nactor_layers = 2\ncritic_width = 256\n",
        ),
        (
            "sac-raw-48x1",
            "[learner]\nalgo = \"sac\"\ninput_features = \"raw\"\n\
             [learner.sac]\nactor_width = 48\nactor_layers = 1\ncritic_width = 256\n",
        ),
    ];
    let dirs: Vec<PathBuf> = cases
        .iter()
        .enumerate()
        .map(|(i, (name, toml))| case(name, toml, 100 + i as u64))
        .collect();

    let out = compare_script(&dirs.iter().map(PathBuf::as_path).collect::<Vec<_>>());
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    assert!(
        out.status.success(),
        "python/maneuvernet_policy.py disagrees with the Rust forward pass:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let worst = max_abs_diff(&stdout);
    println!("max |python - rust| over all actions: {worst:e}");
    assert!(worst <= TOL, "max |diff| {worst} > {TOL}");

    // The command line prints the same action for one observation.
    let row = 5;
    let obs = read_f32(&dirs[2].join("obs.f32"));
    let det = read_f32(&dirs[2].join("det.f32"));
    // Case 2 has the 16-value layout: the command line takes its values.
    let width = obs.len() / ROWS;
    assert_eq!(width, 16);
    let out = Command::new("python3")
        .arg(repo_root().join("python/maneuvernet_policy.py"))
        .arg(dirs[2].join("policy.safetensors"))
        .args(
            obs[row * width..(row + 1) * width]
                .iter()
                .map(f32::to_string),
        )
        .output()
        .expect("run python3");
    let printed = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{printed}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let action: Vec<f32> = printed
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(action.len(), 2, "{printed}");
    for (a, d) in action.iter().zip(&det[row * 2..row * 2 + 2]) {
        assert!(
            f64::from((a - d).abs()) <= TOL,
            "command line {action:?} vs Rust {:?}",
            &det[row * 2..row * 2 + 2]
        );
    }

    // The comparison can fail: one Rust action moved by 1e-5 is caught.
    let tampered = &dirs[1];
    let det_path = tampered.join("det.f32");
    let mut det = std::fs::read(&det_path).unwrap();
    let v = f32::from_le_bytes(det[68..72].try_into().unwrap()) + 1e-5;
    det[68..72].copy_from_slice(&v.to_le_bytes());
    std::fs::write(&det_path, det).unwrap();
    let out = compare_script(&[tampered]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        !out.status.success() && max_abs_diff(&stdout) > TOL,
        "a tampered action went unnoticed:\n{stdout}"
    );

    // Broken files and observations are refused by name.
    let out = compare_script(&[Path::new("--refusals"), &dirs[1].join("policy.safetensors")]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );

    for dir in dirs {
        std::fs::remove_dir_all(dir).unwrap();
    }
}
