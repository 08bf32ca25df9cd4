//! The figures are written, non-empty, and contain what a reader needs: axis titles with units, legends, one
//! path per kept trajectory, one cell per grid point. Files go to cargo's test temp dir so they can be looked at.

use std::path::PathBuf;

use shared::classical::ClassicalController;
use shared::config::Config;
use shared::evaluation::{EvalRun, Setting, evaluate};
use shared::robot::KinematicPlant;
use shared::task::EpisodeMode;
use sim_proc::figures::{
    FIG3_REWARDS, read_reward_grid_csv, read_training_csv, reward_grid, reward_heatmaps_svg,
    training_curves_svg, trajectory_file_stem, trajectories_svg, write_reward_heatmaps, write_training_curves,
    write_trajectory_figures,
};

fn out_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("figures");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn training_log() -> String {
    let mut csv = String::from("episode,env_steps,success_rate_100,mean_return_100,extra\n");
    for k in 1..=60u32 {
        let sr = 1.0 - (-(k as f64) / 15.0).exp();
        csv.push_str(&format!(
            "{},{},{sr},{},x\n",
            10 * k,
            8000 * k,
            -300.0 + 4.0 * k as f64
        ));
    }
    csv
}

#[test]
fn training_curves_have_both_panels_with_units_and_legends() {
    let points = read_training_csv(&training_log()).unwrap();
    assert_eq!(points.len(), 60);
    assert_eq!(points[1].env_steps, 16000.0);
    let svg = training_curves_svg(&points, "Training").unwrap();
    for text in [
        "env steps (thousands)",
        "success rate (%)",
        "mean episode return",
        "success rate over the last 100 episodes",
    ] {
        assert!(svg.contains(text), "missing {text:?}");
    }
    assert!(svg.matches("<polyline").count() >= 2);
    let dir = out_dir();
    let csv = dir.join("train.csv");
    std::fs::write(&csv, training_log()).unwrap();
    write_training_curves(&csv, &dir.join("training.svg")).unwrap();
    assert!(std::fs::metadata(dir.join("training.svg")).unwrap().len() > 1000);
}

#[test]
fn training_log_errors_name_the_column_and_line() {
    let e = read_training_csv("episode,env_steps,mean_return_100\n1,2,3\n").unwrap_err();
    assert!(e.to_string().contains("success_rate_100"), "{e}");
    let e = read_training_csv("env_steps,success_rate_100,mean_return_100\n1,0.5,-2\n2,NaN,-1\n")
        .unwrap_err();
    assert!(
        e.to_string().contains("line 3") && e.to_string().contains("success_rate_100"),
        "{e}"
    );
    assert!(read_training_csv("env_steps,success_rate_100,mean_return_100\n").is_err());
}

#[test]
fn trajectory_figures_draw_every_kept_goal() {
    let mut config = Config::default();
    config.eval.trajectories_per_run = 5;
    let runs: Vec<EvalRun> = [
        (Setting::Seen, EpisodeMode::Reset, 300),
        (Setting::Continual, EpisodeMode::Continual, 500),
    ]
    .into_iter()
    .map(|(setting, mode, max_episode_steps)| EvalRun {
        setting,
        column: "Seen".into(),
        seed: 9527,
        d_th: 0.15,
        mode,
        max_episode_steps,
        steps: u64::MAX,
        max_goals: Some(8),
        heading_th: None,
    })
    .collect();
    let mut controller = ClassicalController::from_config(&config).unwrap();
    let report = evaluate(
        "classical",
        &config,
        &runs,
        || Ok(KinematicPlant::new(config.robot)),
        &mut controller,
    )
    .unwrap();
    let svg = trajectories_svg(&report.runs[0]).unwrap();
    for text in [
        "x (m)",
        "y (m)",
        "goal 0: reached",
        "goal 4: reached",
        "start pose (arrow: heading)",
        "d_th = 0.15 m",
    ] {
        assert!(svg.contains(text), "missing {text:?}");
    }
    assert!(
        !svg.contains("goal 5:"),
        "only the kept trajectories are drawn"
    );
    // Per goal: the path, the success circle, the cross (2 lines) and the arrow (2 lines).
    assert!(
        svg.matches("<polyline").count() >= 5 * 4,
        "{}",
        svg.matches("<polyline").count()
    );
    let written = write_trajectory_figures(&report, &out_dir()).unwrap();
    assert_eq!(written.len(), 2);
    assert!(
        written[1]
            .to_string_lossy()
            .contains("trajectories_continual_9527_d15")
    );
    for path in written {
        assert!(std::fs::metadata(path).unwrap().len() > 2000);
    }
}

#[test]
fn reward_heat_maps_from_the_rewards_and_from_a_csv() {
    let config = Config::default();
    let grids: Vec<_> = FIG3_REWARDS
        .iter()
        .map(|n| reward_grid(&config, n, 2.0, 0.2).unwrap())
        .collect();
    assert_eq!(grids[0].xs.len(), 21);
    let svg = reward_heatmaps_svg(&grids, config.task.d_th).unwrap();
    for name in FIG3_REWARDS {
        assert!(
            svg.contains(&format!(">{name}<")) || svg.contains(name),
            "missing panel {name}"
        );
    }
    assert!(svg.contains("dx (m)") && svg.contains("dy (m)"));
    assert!(svg.matches("<rect").count() >= FIG3_REWARDS.len() * 21 * 21);
    // HS prefers lateral accuracy: a goal 1 m ahead costs less than one 1 m to the side.
    let hs = &grids[0];
    let at = |x: f64, y: f64| {
        let i = hs.xs.iter().position(|v| (v - x).abs() < 1e-9).unwrap();
        let j = hs.ys.iter().position(|v| (v - y).abs() < 1e-9).unwrap();
        hs.values[i * hs.ys.len() + j]
    };
    assert!(at(1.0, 0.0) > at(0.0, 1.0));
    // The same grid through the reward-grid CSV format gives the same values.
    let mut csv = String::from("dx,dy,reward\n");
    for (i, x) in hs.xs.iter().enumerate() {
        for (j, y) in hs.ys.iter().enumerate() {
            csv.push_str(&format!("{x},{y},{}\n", hs.values[i * hs.ys.len() + j]));
        }
    }
    let back = read_reward_grid_csv(&csv, "hs").unwrap();
    assert_eq!(&back, hs);
    assert!(
        read_reward_grid_csv("dx,dy,reward\n0,0,1\n0,1,2\n1,0,3\n", "x").is_err(),
        "incomplete grid"
    );
    assert!(read_reward_grid_csv("dx,dy\n", "x").is_err());
    let out = out_dir().join("rewards.svg");
    write_reward_heatmaps(&config, &FIG3_REWARDS, 2.0, 0.05, &out).unwrap();
    assert!(std::fs::metadata(out).unwrap().len() > 10_000);
    assert!(
        reward_grid(&config, "nope", 2.0, 0.1)
            .unwrap_err()
            .to_string()
            .contains("nope")
    );
}

/// The first `goals` goals of setting (i)'s seen seed at d_th 0.15 m, at the heading rung `heading_th`.
fn seen_run(goals: usize, heading_th: Option<f64>) -> EvalRun {
    EvalRun {
        setting: Setting::Seen,
        column: "Seen".into(),
        seed: 9527,
        d_th: 0.15,
        mode: EpisodeMode::Reset,
        max_episode_steps: 300,
        steps: u64::MAX,
        max_goals: Some(goals),
        heading_th,
    }
}

#[test]
fn a_pose_run_draws_the_goal_heading() {
    let mut config = Config::default();
    config.task.goal = shared::task::GoalKind::Pose;
    config.task.observation = shared::observation::ObservationLayout::pose();
    config.eval.trajectories_per_run = 3;
    let run = seen_run(3, Some(0.2));
    let mut controller = ClassicalController::from_config(&config).unwrap();
    let report = evaluate(
        "classical",
        &config,
        &[run],
        || Ok(KinematicPlant::new(config.robot)),
        &mut controller,
    )
    .unwrap();
    let svg = trajectories_svg(&report.runs[0]).unwrap();
    for text in ["arrow: goal heading", "heading 0.20 rad"] {
        assert!(svg.contains(text), "missing {text:?}");
    }
    // Per goal: the path, the circle, the cross (2), the start arrow (2) and the goal arrow (2).
    assert!(svg.matches("<polyline").count() >= 3 * 6, "{}", svg.matches("<polyline").count());
    assert_eq!(trajectory_file_stem(&report.runs[0]), "trajectories_seen_9527_d15_h11deg");
}

#[test]
fn a_run_among_obstacles_draws_them_the_robots_outline_and_its_scan() {
    let mut config = Config::default();
    config.scene.kind = shared::scene::SceneKind::SingleObstacle;
    use shared::observation::{ObsField, ObservationLayout};
    let mut fields = ObservationLayout::paper().fields().to_vec();
    fields.push(ObsField::RangeScan);
    let twelve_beams = shared::scene::ScanGeometry { beams: 12, ..Default::default() };
    config.task.observation = ObservationLayout::with_scan(fields, Some(twelve_beams)).unwrap();
    config.eval.trajectories_per_run = 2;
    let run = seen_run(2, None);
    // The classical controller reads the paper's fields of the layout and ignores the scan.
    let mut controller =
        ClassicalController::new(config.robot, config.classical.clone(), &config.task.observation).unwrap();
    let report =
        evaluate("classical", &config, &[run], || Ok(KinematicPlant::new(config.robot)), &mut controller).unwrap();
    let kept = &report.runs[0].trajectories;
    assert!(kept.iter().all(|t| t.obstacles.len() == 1 && t.final_outline.len() == 5 && t.final_scan.len() == 12));
    let svg = trajectories_svg(&report.runs[0]).unwrap();
    // Per goal: its post, and the 5 outlines and 12 beams as lines beside the path's.
    assert!(svg.matches("<polygon").count() >= 2, "{}", svg.matches("<polygon").count());
    assert!(svg.matches("<polyline").count() >= 2 * (5 + 12 + 6), "{}", svg.matches("<polyline").count());
    std::fs::write(out_dir().join("trajectories_single_obstacle.svg"), svg).unwrap();
}

/// The classical controller on the rapier3d robot, a reduced setting (i) at the tight radius: 40 goals of the
/// seen seed at d_th = 0.10 m (the full protocol is the `classical_rapier` example). It also checks the physics
/// plant through the evaluation runner, and leaves a trajectory figure to look at.
#[test]
fn classical_controller_on_rapier_reaches_the_seen_goals_at_10_cm() {
    let sim = sim_proc::sim_config::SimConfig::default();
    let config = &sim.config;
    let run = EvalRun {
        setting: Setting::Precision,
        column: "Seen".into(),
        seed: 9527,
        d_th: 0.10,
        mode: EpisodeMode::Reset,
        max_episode_steps: config.eval.max_episode_steps,
        steps: u64::MAX,
        max_goals: Some(40),
        heading_th: None,
    };
    let mut controller = ClassicalController::from_config(config).unwrap();
    let report = evaluate(
        "classical (rapier)",
        config,
        &[run],
        || {
            sim_proc::backend::AnyPlant::new(shared::config::Backend::Rapier, &sim).map_err(|e| {
                shared::Error::Invalid {
                    what: "physics".into(),
                    message: e.to_string(),
                }
            })
        },
        &mut controller,
    )
    .unwrap();
    let s = report.runs[0].summary;
    assert_eq!(s.goals, 40);
    assert!(s.success_rate >= 0.95, "{s:?}");
    assert!(s.spl_rs > 0.8, "{s:?}");
    let written = write_trajectory_figures(&report, &out_dir().join("rapier")).unwrap();
    assert_eq!(written.len(), 1);
}
