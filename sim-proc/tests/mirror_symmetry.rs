//! The RR100 is left-right symmetric and so is its double-Ackermann mapping, so the actions (omega, phi) and
//! (omega, -phi) must drive mirrored paths: x equal, y and yaw negated. This holds on both backends, for
//! sustained turns of several magnitudes forwards and in reverse, and for random action sequences.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::robot::{ActionPipeline, KinematicPlant, Plant, RobotParams, double_ackermann};
use sim_proc::physics_params::RapierParams;
use sim_proc::rapier_plant::RapierPlant;

const STEPS: usize = 300;
const POSITION_TOLERANCE: f64 = 0.005;
const YAW_TOLERANCE: f64 = 0.005;

/// The (x, y, yaw) of the centre after every action, from reset.
fn path<P: Plant>(plant: &mut P, actions: &[[f32; 2]]) -> Vec<[f64; 3]> {
    let mut pipeline = ActionPipeline::new(RobotParams::default());
    plant.reset();
    actions
        .iter()
        .map(|&action| {
            let cmd = pipeline.apply(action).unwrap();
            let targets = double_ackermann(pipeline.params(), &cmd);
            plant.step(&cmd, &targets);
            let s = plant.state();
            [s.x, s.y, s.yaw]
        })
        .collect()
}

/// The largest position and yaw gaps between a path and the mirror (y and yaw negated) of another, with the
/// step where the position gap was largest.
fn mirror_gap(left: &[[f64; 3]], right: &[[f64; 3]]) -> (f64, f64, usize) {
    let mut worst = (0.0f64, 0.0f64, 0usize);
    for (k, (a, b)) in left.iter().zip(right).enumerate() {
        let position = (a[0] - b[0]).hypot(a[1] + b[1]);
        let yaw = shared::task::wrap_angle(a[2] + b[2]).abs();
        if position > worst.0 {
            worst.0 = position;
            worst.2 = k;
        }
        worst.1 = worst.1.max(yaw);
    }
    worst
}

fn mirrored(actions: &[[f32; 2]]) -> Vec<[f32; 2]> {
    actions.iter().map(|&[omega, phi]| [omega, -phi]).collect()
}

/// Constant turns of three magnitudes, forwards and in reverse, at two speeds, and random sequences.
fn sequences() -> Vec<(String, Vec<[f32; 2]>)> {
    let mut out = Vec::new();
    for omega in [1.0f32, 0.3, -1.0, -0.3] {
        for phi in [1.0f32, 0.5, 0.2] {
            out.push((format!("hold ({omega}, {phi})"), vec![[omega, phi]; STEPS]));
        }
    }
    for seed in 0..3u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let actions = (0..STEPS)
            .map(|_| [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)])
            .collect();
        out.push((format!("random, seed {seed}"), actions));
    }
    out
}

fn assert_mirror_symmetric<P: Plant>(plant: &mut P) {
    let mut failures = Vec::new();
    for (name, actions) in sequences() {
        let left = path(plant, &actions);
        let right = path(plant, &mirrored(&actions));
        let (position, yaw, at) = mirror_gap(&left, &right);
        eprintln!("{name}: largest mirror gap {position:.2e} m (step {at}), {yaw:.2e} rad");
        if position > POSITION_TOLERANCE || yaw > YAW_TOLERANCE {
            failures.push(format!(
                "{name}: {position:.4} m at step {at}, {yaw:.4} rad (left end {:.3?}, right end {:.3?})",
                left[STEPS - 1],
                right[STEPS - 1]
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "mirrored actions must give mirrored paths within {POSITION_TOLERANCE} m and {YAW_TOLERANCE} rad:\n{}",
        failures.join("\n")
    );
}

#[test]
fn rapier_backend_drives_mirrored_paths_for_mirrored_actions() {
    let mut plant = RapierPlant::new(RobotParams::default(), RapierParams::default()).unwrap();
    assert_mirror_symmetric(&mut plant);
}

#[test]
fn kinematic_backend_drives_mirrored_paths_for_mirrored_actions() {
    let mut plant = KinematicPlant::new(RobotParams::default());
    assert_mirror_symmetric(&mut plant);
}
