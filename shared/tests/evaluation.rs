//! The evaluation runner and its reports: the JSON holds every goal, and recomputing the aggregates from those
//! goals gives exactly the numbers of the Markdown table; a learned policy runs through the same runner.

use shared::config::Config;
use shared::error::Error;
use shared::evaluation::{
    Controller, DeterministicPolicy, EvalRun, Setting, evaluate, format_cells, from_json, markdown,
    protocol, write_report,
};
use shared::metrics::{EpisodeRecord, summarise};
use shared::policy::{Policy, PolicyArch, PolicyLayout};
use shared::robot::KinematicPlant;

/// Heads for the goal, forward only, steering toward it: reaches goals ahead, misses goals beside it, so the
/// aggregates are neither all ones nor all zeros.
struct HeadForGoal;

impl Controller for HeadForGoal {
    fn reset(&mut self, _obs: &[f32]) {}

    // The paper's layout: robot (0, 1), goal (2, 3), yaw 12.
    fn act(&mut self, obs: &[f32]) -> Result<[f32; 2], Error> {
        let (dx, dy) = (obs[2] - obs[0], obs[3] - obs[1]);
        let bearing = dy.atan2(dx) - obs[12];
        let bearing = bearing.sin().atan2(bearing.cos());
        Ok([1.0, (3.0 * bearing).clamp(-1.0, 1.0)])
    }
}

/// The protocol with few steps per run, so the whole of it runs in milliseconds.
fn short_protocol(config: &Config) -> Vec<EvalRun> {
    protocol(config)
        .into_iter()
        .map(|mut r| {
            r.steps = 3_000;
            r
        })
        .collect()
}

#[test]
fn json_records_recompute_exactly_the_table_numbers() {
    let mut config = Config::default();
    config.eval.trajectories_per_run = 2;
    let runs = short_protocol(&config);
    let report = evaluate(
        "head-for-goal",
        &config,
        &runs,
        || Ok(KinematicPlant::new(config.robot)),
        &mut HeadForGoal,
    )
    .unwrap();
    let dir = std::env::temp_dir().join(format!("maneuvernet-eval-test-{}", std::process::id()));
    let (md_path, json_path) = write_report(&report, &dir, "eval").unwrap();
    let md = std::fs::read_to_string(&md_path).unwrap();
    let back = from_json(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
    // serde_json's default float parsing may differ from the written value in the last bit, so the JSON is
    // compared through what it is used for: the recomputed aggregates and the table's printed numbers.
    assert_eq!(back.runs.len(), runs.len());
    assert_eq!(back.runs.len(), report.runs.len());

    let mut rates = Vec::new();
    for run in &back.runs {
        let records: Vec<EpisodeRecord> = run.records.iter().map(|r| r.metrics).collect();
        let recomputed = summarise(&records).unwrap();
        let stored = run.summary;
        for (a, b) in [
            (recomputed.success_rate, stored.success_rate),
            (recomputed.ae_mean, stored.ae_mean),
            (recomputed.ae_std, stored.ae_std),
            (recomputed.spl, stored.spl),
            (recomputed.spl_rs, stored.spl_rs),
        ] {
            assert!(
                (a - b).abs() < 1e-12,
                "{:?}: {recomputed:?} vs {stored:?}",
                run.run
            );
        }
        assert_eq!(recomputed.goals, stored.goals);
        // The "every run" line of this run carries exactly the recomputed cells.
        let cells = format_cells(&recomputed).join(" | ");
        let line = format!(
            "| {} | {} | {} | {:.0} |",
            run.run.setting.label(),
            run.run.seed,
            run.run.column,
            100.0 * run.run.d_th
        );
        let row = md
            .lines()
            .find(|l| l.starts_with(&line))
            .unwrap_or_else(|| panic!("no row {line}\n{md}"));
        assert!(
            row.ends_with(&format!("| {} | {cells} |", recomputed.goals)),
            "{row} vs {cells}"
        );
        rates.push(recomputed.success_rate);
        // Records are consistent with the run they belong to and with their trajectories.
        assert!(
            run.records
                .iter()
                .all(|r| r.seed == run.run.seed && r.setting == run.run.setting)
        );
        assert!(
            run.records
                .iter()
                .all(|r| r.metrics.steps <= run.run.max_episode_steps)
        );
        assert_eq!(run.trajectories.len(), 2.min(run.records.len()));
        for t in &run.trajectories {
            let r = &run.records[t.index];
            assert_eq!(t.poses.len(), r.metrics.steps as usize + 1);
            let end = t.poses.last().unwrap();
            let d = (end[0] - t.goal[0]).hypot(end[1] - t.goal[1]);
            assert!(
                (d - r.metrics.final_distance).abs() < 1e-5,
                "{d} vs {}",
                r.metrics.final_distance
            );
        }
    }
    assert!(
        rates.iter().any(|r| *r > 0.0) && rates.iter().any(|r| *r < 1.0),
        "a discriminating controller: {rates:?}"
    );
    // Table III: the Seen column of the 15 cm row is the seen run's cells.
    let seen = back
        .runs
        .iter()
        .find(|r| r.run.setting == Setting::Seen)
        .unwrap();
    let row15 = md.lines().find(|l| l.starts_with("| 15 |")).unwrap();
    assert!(
        row15.starts_with(&format!(
            "| 15 | {} |",
            format_cells(&seen.summary).join(" | ")
        )),
        "{row15}"
    );
    assert!(md.lines().any(|l| l.starts_with("| 10 |")));
    assert_eq!(
        md,
        markdown(&back),
        "the table printed from the JSON is the written table"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_deterministic_policy_drives_the_runner() {
    let layout = PolicyLayout::new(PolicyArch {
        obs_dim: 14,
        observation: Some(shared::observation::ObservationLayout::paper()),
        features: shared::features::InputFeatures::Raw,
        action_dim: 2,
        hidden: vec![8, 8],
        batch_norm: false,
        bn_eps: 1e-3,
        log_std_min: -20.0,
        log_std_max: 2.0,
    })
    .unwrap();
    // Small deterministic weights; the head's bias drives forward and left whatever the hidden units do.
    let mut params: Vec<f32> = (0..layout.len)
        .map(|i| 0.01 * ((i % 7) as f32 - 3.0))
        .collect();
    let bias = layout.slice_mut(&mut params, "head.bias");
    bias[0] = 3.0;
    bias[1] = 0.5;
    let mut policy = DeterministicPolicy::new(Policy::new(layout.clone(), 1), params).unwrap();
    let config = Config::default();
    let mut run = short_protocol(&config).remove(0);
    run.steps = 600;
    let report = evaluate(
        "policy",
        &config,
        &[run],
        || Ok(KinematicPlant::new(config.robot)),
        &mut policy,
    )
    .unwrap();
    let s = report.runs[0].summary;
    assert!(s.goals >= 2, "{s:?}");
    let driven: f64 = report.runs[0]
        .records
        .iter()
        .map(|r| r.metrics.path_length)
        .sum();
    assert!(
        driven > 1.0,
        "the policy's forward bias moves the robot: {driven}"
    );
    assert!(DeterministicPolicy::new(Policy::new(layout, 1), vec![0.0; 3]).is_err());
}
