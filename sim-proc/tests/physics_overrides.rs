//! The physics-only factors of the robustness table (`physics.rapier.wheel_radius_scale`,
//! `physics.rapier.chassis_mass_scale`) change the simulated RR100, in real rapier
//! physics, while the controller's side (the action pipeline with `robot.r`) stays nominal; bad factors are
//! errors naming their key.

use shared::robot::{ActionPipeline, Plant, RobotParams};
use sim_proc::rapier_plant::RapierPlant;
use sim_proc::sim_config::SimConfig;

fn plant(overrides: &[&str]) -> RapierPlant {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let sim = SimConfig::load(None, &overrides).unwrap();
    assert_eq!(
        sim.config.robot,
        RobotParams::default(),
        "{overrides:?} must leave the controller's robot model nominal"
    );
    RapierPlant::new(sim.config.robot, sim.physics_params()).unwrap()
}

/// Full forward for `steps` actions from reset through the nominal action pipeline; returns the distance
/// driven and the mean forward speed over the last 40 steps.
fn full_forward(plant: &mut RapierPlant, steps: usize) -> (f64, f64) {
    let mut pipeline = ActionPipeline::new(RobotParams::default());
    plant.reset();
    let mut tail = Vec::new();
    for k in 0..steps {
        let cmd = pipeline.apply([1.0, 0.0]).unwrap();
        let targets = shared::robot::double_ackermann(pipeline.params(), &cmd);
        plant.step(&cmd, &targets);
        if k + 40 >= steps {
            tail.push(plant.state().vx);
        }
    }
    let s = plant.state();
    (s.x.hypot(s.y), tail.iter().sum::<f64>() / tail.len() as f64)
}

#[test]
fn a_larger_physical_wheel_drives_farther_under_the_same_actions() {
    let (nominal, v_nominal) = full_forward(&mut plant(&[]), 160);
    for scale in [0.95, 1.05] {
        let mut p = plant(&[&format!("physics.rapier.wheel_radius_scale={scale}")]);
        // The robot stands on the physical wheels: its chassis rises or sinks with them.
        assert!(
            (p.chassis_height() - 0.21 * scale).abs() < 0.004,
            "scale {scale}: chassis at {} m",
            p.chassis_height()
        );
        let (distance, v) = full_forward(&mut p, 160);
        eprintln!(
            "scale {scale}: {distance:.4} m against {nominal:.4} m, top speed {v:.4} against {v_nominal:.4}"
        );
        let ratio = distance / nominal;
        assert!(
            (ratio - scale).abs() < 0.015,
            "scale {scale}: distance ratio {ratio}"
        );
        assert!(
            (v / v_nominal - scale).abs() < 0.015,
            "scale {scale}: speed {v}"
        );
    }
}

#[test]
fn a_heavier_or_lighter_chassis_still_reaches_top_speed() {
    for scale in [0.7, 1.3] {
        let mut p = plant(&[&format!("physics.rapier.chassis_mass_scale={scale}")]);
        assert!((p.params().chassis_mass - 120.0 * scale).abs() < 1e-9);
        let (_, v) = full_forward(&mut p, 160);
        eprintln!("mass scale {scale}: top speed {v:.4} m/s");
        assert!((v - 0.66).abs() < 0.03, "mass scale {scale}: top speed {v}");
        assert!(p.chassis_up_z() > 0.99, "mass scale {scale}: tilted");
    }
}

#[test]
fn bad_factors_are_errors_naming_the_key() {
    for (set, key) in [
        (
            "physics.rapier.wheel_radius_scale=5",
            "physics.rapier.wheel_radius_scale",
        ),
        (
            "physics.rapier.wheel_radius_scale=0",
            "physics.rapier.wheel_radius_scale",
        ),
        (
            "physics.rapier.chassis_mass_scale=-1",
            "physics.rapier.chassis_mass_scale",
        ),
        (
            "physics.rapier.chassis_mass_scale=nan",
            "physics.rapier.chassis_mass_scale",
        ),
    ] {
        let err = SimConfig::load(None, &[set.to_string()])
            .unwrap_err()
            .to_string();
        assert!(err.contains(key) && err.contains("in ["), "{set}: {err}");
    }
    // A hand-built world is checked too.
    let mut params = SimConfig::default().physics_params();
    params.tuning.wheel_radius_scale = 3.0;
    let err = RapierPlant::new(RobotParams::default(), params)
        .err()
        .expect("a factor of 3 is refused");
    assert_eq!(err.key, "physics.rapier.wheel_radius_scale");
    assert!(err.to_string().contains("1 is neutral"), "{err}");
}
