//! End to end through the public API: a hand-written controller drives the kinematic robot to the goals of the
//! training seed, and the evaluation metrics are computed from the episodes it produced.

use shared::config::Config;
use shared::env::{Env, StepOutcome};
use shared::metrics::{EpisodeRecord, spl_term, summarise};
use shared::robot::KinematicPlant;
use shared::observation::ObservationLayout;
use shared::task::EpisodeMode;

/// Drive toward the goal: forward and steer toward it when it is ahead, reverse and counter-steer when it is
/// behind (the obs is in the episode frame; the goal is re-expressed in the robot frame here).
fn controller(layout: &ObservationLayout, obs: &[f32]) -> [f32; 2] {
    let [x, y] = layout.robot_position(obs).map(|v| v as f64);
    let yaw = obs[layout.yaw()] as f64;
    let [gx, gy] = layout.goal_position(obs).map(|v| v as f64);
    let (s, c) = yaw.sin_cos();
    let dx = c * (gx - x) + s * (gy - y);
    let dy = -s * (gx - x) + c * (gy - y);
    let bearing = dy.atan2(dx.abs());
    let speed = (dx.hypot(dy) * 2.0).min(1.0) as f32;
    if dx >= 0.0 {
        [speed, (bearing * 3.0).clamp(-1.0, 1.0) as f32]
    } else {
        [-speed, (-bearing * 3.0).clamp(-1.0, 1.0) as f32]
    }
}

fn run(config: &Config, goals: usize) -> Vec<EpisodeRecord> {
    let radius = config.robot.min_turning_radius();
    let mut env = Env::new(KinematicPlant::new(config.robot), config, config.task.seed).unwrap();
    let mut records = Vec::new();
    for _ in 0..goals {
        let mut obs = env.reset();
        let last: StepOutcome = loop {
            let o = env.step(controller(env.layout(), &obs)).unwrap();
            obs.clone_from(&o.obs);
            if o.terminated || o.truncated {
                break o;
            }
        };
        records.push(EpisodeRecord::from_final_step(&last, radius));
    }
    records
}

#[test]
fn a_simple_controller_produces_consistent_metrics() {
    let config = Config::default();
    let records = run(&config, 30);
    let summary = summarise(&records).unwrap();
    println!("{summary:?}");
    assert_eq!(summary.goals, 30);
    assert!(
        summary.success_rate > 0.5,
        "the controller reaches most goals: {summary:?}"
    );
    for r in &records {
        assert!(r.reeds_shepp_distance >= r.straight_distance - 1e-9);
        assert!(
            spl_term(r.success, r.reeds_shepp_distance, r.path_length)
                >= spl_term(r.success, r.straight_distance, r.path_length)
        );
        if r.success {
            assert!(r.final_distance < config.task.d_th);
            assert!(r.path_length >= r.straight_distance - config.task.d_th);
        } else {
            assert!(r.final_distance >= config.task.d_th);
        }
    }
    assert!(summary.spl_rs >= summary.spl && summary.spl <= summary.success_rate);
}

#[test]
fn continual_mode_runs_goal_after_goal_without_reset() {
    let mut config = Config::default();
    config.task.mode = EpisodeMode::Continual;
    config.task.max_episode_steps = 500;
    let records = run(&config, 10);
    assert_eq!(records.len(), 10);
    assert!(summarise(&records).unwrap().success_rate > 0.3);
}
