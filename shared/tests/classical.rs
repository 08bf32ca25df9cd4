//! The classical controller on the kinematic robot: it must reach nearly every goal of the seen seed at the
//! tight success radius, and its paths must be close to the Reeds-Shepp optimum.

use shared::classical::ClassicalController;
use shared::config::Config;
use shared::evaluation::{EvalRun, Setting, evaluate, protocol, run_one, write_report};
use shared::robot::KinematicPlant;
use shared::task::EpisodeMode;

/// Goals of the reduced run (the full protocol runs 100 000 steps per setting: see `full_protocol`).
const REDUCED_GOALS: usize = 200;

fn seen_at(d_th: f64, config: &Config) -> EvalRun {
    EvalRun {
        setting: Setting::Precision,
        column: "Seen".into(),
        seed: config.eval.seen_seeds[0],
        d_th,
        mode: EpisodeMode::Reset,
        max_episode_steps: config.eval.max_episode_steps,
        steps: u64::MAX,
        max_goals: Some(REDUCED_GOALS),
        heading_th: None,
    }
}

#[test]
fn reaches_goal_poses_on_the_kinematic_robot() {
    let mut config = Config::default();
    config.task.goal = shared::task::GoalKind::Pose;
    config.task.observation = shared::observation::ObservationLayout::pose();
    let mut controller = ClassicalController::from_config(&config).unwrap();
    let run = EvalRun {
        heading_th: Some(0.2),
        max_goals: Some(100),
        max_episode_steps: config.eval.pose_max_episode_steps,
        ..seen_at(0.10, &config)
    };
    let result = run_one(KinematicPlant::new(config.robot), &config, &run, &mut controller).unwrap();
    let s = result.summary;
    let failures: Vec<_> = result
        .records
        .iter()
        .filter(|r| !r.metrics.success)
        .map(|r| (r.index, r.metrics.final_distance, r.metrics.final_heading_error, r.metrics.steps))
        .collect();
    eprintln!("{s:?}\nreplans {:?}\nfailures {failures:?}", controller.replans());
    assert_eq!(s.goals, 100);
    assert!(s.success_rate >= 0.95, "SR {}", s.success_rate);
    assert!(s.heading_error_mean.unwrap() < 0.2, "{s:?}");
    assert!(s.spl_rs > 0.7, "SPL_RS against the pose paths {}", s.spl_rs);
}

#[test]
fn reaches_99_percent_of_seen_goals_at_10_cm_on_the_kinematic_robot() {
    let config = Config::default();
    let mut controller = ClassicalController::from_config(&config).unwrap();
    let run = seen_at(0.10, &config);
    let result = run_one(
        KinematicPlant::new(config.robot),
        &config,
        &run,
        &mut controller,
    )
    .unwrap();
    let s = result.summary;
    let failures: Vec<_> = result
        .records
        .iter()
        .filter(|r| !r.metrics.success)
        .map(|r| {
            (
                r.index,
                r.metrics.goal,
                r.metrics.final_distance,
                r.metrics.steps,
            )
        })
        .collect();
    eprintln!(
        "{s:?}\nreplans {:?}\nfailures {failures:?}",
        controller.replans()
    );
    assert_eq!(s.goals, REDUCED_GOALS);
    assert!(
        s.success_rate >= 0.99,
        "SR {} over {} goals: {failures:?}",
        s.success_rate,
        s.goals
    );
    assert!(s.ae_mean < 0.10);
    // The tracker drives close to the kinematic optimum: SPL_RS well above what a wandering controller gets.
    assert!(s.spl_rs > 0.8, "SPL_RS {}", s.spl_rs);
    assert!(s.spl <= s.spl_rs + 1e-12);
}

#[test]
fn continual_goals_are_reached_from_a_moving_start() {
    let config = Config::default();
    let mut controller = ClassicalController::from_config(&config).unwrap();
    let run = EvalRun {
        setting: Setting::Benchmark,
        column: "seed 10".into(),
        seed: config.eval.benchmark_seed,
        d_th: 0.15,
        mode: EpisodeMode::Continual,
        max_episode_steps: config.eval.continual_max_episode_steps,
        steps: u64::MAX,
        max_goals: Some(50),
        heading_th: None,
    };
    let result = run_one(
        KinematicPlant::new(config.robot),
        &config,
        &run,
        &mut controller,
    )
    .unwrap();
    let moved = result
        .records
        .iter()
        .filter(|r| r.start_pose[0].abs() + r.start_pose[1].abs() > 0.1)
        .count();
    assert!(
        moved > 40,
        "continual goals start where the last one ended: {moved}"
    );
    assert!(result.summary.success_rate >= 0.98, "{:?}", result.summary);
}

/// The full protocol, 100 000 steps per setting (about a minute in release mode): run with
/// `cargo test --release -p shared --test classical -- --ignored --nocapture`; writes
/// `target/evaluation/classical_kinematic.{md,json}`.
#[test]
#[ignore]
fn full_protocol() {
    let config = Config::default();
    let mut controller = ClassicalController::from_config(&config).unwrap();
    let runs = protocol(&config);
    let report = evaluate(
        "classical (kinematic plant)",
        &config,
        &runs,
        || Ok(KinematicPlant::new(config.robot)),
        &mut controller,
    )
    .unwrap();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/evaluation");
    let (md, _) = write_report(&report, &dir, "classical_kinematic").unwrap();
    println!("{}", std::fs::read_to_string(md).unwrap());
    println!("replans {:?}", controller.replans());
}
