//! The robustness table: one controller under setting (i) of the paper's protocol (seen seed, the first
//! success radius, reset before every goal) on the other backend and on perturbed physics, the paper's
//! sim-to-sim and multi-terrain claim.
//!
//! Nothing here evaluates: each condition is one ordinary `sim-proc eval` run (through `scripts/eval.sh`) with
//! `--set` overrides, so the protocol, the records and the metrics stay those of [`shared::evaluation`]. This
//! module owns the list of conditions ([`conditions`]: printed by `sim-proc robustness plan` for the script to
//! loop over) and the assembly of the table from each condition's `eval.json` ([`assemble`], `sim-proc
//! robustness table`), so the plan the script ran and the plan the table reads cannot drift apart.
//!
//! Every perturbation changes the simulated robot only, never the controller's model or the action pipeline:
//! friction through `physics.ground_friction` / `physics.wheel_friction`, mass and wheel radius through the
//! physics-only factors `physics.rapier.chassis_mass_scale` and `physics.rapier.wheel_radius_scale` (the
//! action scaling and the double-Ackermann mapping keep `robot.r`). The kinematic model has no friction, mass
//! or wheel to perturb, so those conditions run on rapier whatever the training backend. The actuation faults
//! (`[actuation]`, [`shared::actuation`]: steering-servo lag, command delay, steering offset, wheel-speed gain)
//! act between the action pipeline and either plant, so they run on the nominal backend.
//!
//! A pose task's setting (i) has a run per heading rung; the table reads the first rung's
//! (`eval.heading_th_values[0]`, the threshold the authors used).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use shared::config::{Backend, Config};
use shared::evaluation::{Setting, format_cells, from_json, write_markdown_and_json};
use shared::metrics::Summary;
use shared::task::GoalKind;

use crate::sim_config::SimConfig;

/// Effective wheel-ground friction coefficients of the sweep: the product `physics.ground_friction *
/// physics.wheel_friction` (PyBullet's and rapier's multiply rule). The nominal robot has 3.0 * 0.5 = 1.5.
pub const FRICTION_SWEEP: [f64; 4] = [0.4, 0.7, 1.0, 1.5];
/// Factors on the chassis' mass and inertia (-30 %, +30 %).
pub const MASS_SCALES: [f64; 2] = [0.7, 1.3];
/// Factors on the physical wheel radius (-5 %, +5 %).
pub const WHEEL_RADIUS_SCALES: [f64; 2] = [0.95, 1.05];
/// Time constants of the steering servos' lag (s), the ends of a 0.05-0.3 s range and one between.
pub const SERVO_LAGS: [f64; 3] = [0.05, 0.1, 0.3];
/// Command delays (control steps).
pub const COMMAND_DELAYS: [u32; 2] = [1, 3];
/// Steering offsets (rad).
pub const STEERING_OFFSETS: [f64; 2] = [-0.02, 0.02];
/// Wheel-speed gains (-10 %, +10 %).
pub const WHEEL_SPEED_GAINS: [f64; 2] = [0.9, 1.1];
/// Standard deviations of the range scan's Gaussian noise (m), for a layout with a scan: a good 2-D LiDAR's
/// 2 cm and a poor one's 5 cm.
pub const SCAN_NOISES: [f64; 2] = [0.02, 0.05];

/// One row of the table: what is changed and on which plant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Condition {
    /// Directory-safe name, e.g. `friction-0.4`; the condition's results live in `<dir>/robustness/<name>/`.
    pub name: String,
    /// The table's label, e.g. `wheel-ground friction 0.4`.
    pub label: String,
    pub backend: Backend,
    /// `--set` overrides of the condition, `physics.backend` first.
    pub overrides: Vec<String>,
}

fn signed_percent(scale: f64) -> String {
    format!("{:+.0} %", 100.0 * (scale - 1.0))
}

/// The conditions for a controller evaluated with `config`, nominal first. The nominal backend is the
/// config's `physics.backend` (a run's training backend); the second row is the other backend.
pub fn conditions(config: &Config) -> Vec<Condition> {
    let nominal = config.physics.backend;
    let other = match nominal {
        Backend::Rapier => Backend::Kinematic,
        Backend::Kinematic => Backend::Rapier,
    };
    // A pose task's rows read the first heading rung: the other rungs are not run.
    let first_rung_only = match (config.task.goal, config.eval.heading_th_values.first()) {
        (GoalKind::Pose, Some(first)) => {
            vec![format!("eval.heading_th_values=[{first:?}]"), "eval.position_only_rung=false".to_string()]
        }
        _ => vec![],
    };
    let on = |backend: Backend, extra: Vec<String>| {
        let mut overrides = vec![format!("physics.backend={}", backend.name())];
        overrides.extend(first_rung_only.iter().cloned());
        overrides.extend(extra);
        overrides
    };
    let p = &config.physics;
    let nominal_friction = p.ground_friction * p.wheel_friction;
    let mut list = vec![
        Condition {
            name: "nominal".into(),
            label: format!("nominal ({})", nominal.name()),
            backend: nominal,
            overrides: on(nominal, vec![]),
        },
        Condition {
            name: format!("backend-{}", other.name()),
            label: format!("other backend: {}", other.name()),
            backend: other,
            overrides: on(other, vec![]),
        },
    ];
    for mu in FRICTION_SWEEP {
        // The ground keeps its coefficient and the wheel takes the rest of the product, so the wheel-ground
        // contact has exactly `mu` whatever the run's config says about each side.
        let wheel = mu / p.ground_friction;
        let nominal_mark = if (mu - nominal_friction).abs() < 1e-9 {
            " (nominal)"
        } else {
            ""
        };
        list.push(Condition {
            name: format!("friction-{mu:.1}"),
            label: format!("wheel-ground friction {mu:.1}{nominal_mark}"),
            backend: Backend::Rapier,
            overrides: on(
                Backend::Rapier,
                vec![
                    format!("physics.ground_friction={}", p.ground_friction),
                    format!("physics.wheel_friction={wheel}"),
                ],
            ),
        });
    }
    // The physics-only factors: (condition name, config key, factor, label).
    let factors = MASS_SCALES
        .map(|scale| {
            (
                "chassis-mass",
                "physics.rapier.chassis_mass_scale",
                scale,
                format!(
                    "chassis mass {} ({:.0} kg)",
                    signed_percent(scale),
                    p.chassis_mass * scale
                ),
            )
        })
        .into_iter()
        .chain(WHEEL_RADIUS_SCALES.map(|scale| {
            (
                "wheel-radius",
                "physics.rapier.wheel_radius_scale",
                scale,
                format!(
                    "wheel radius {} ({:.4} m, controller keeps {} m)",
                    signed_percent(scale),
                    config.robot.r * scale,
                    config.robot.r
                ),
            )
        }));
    for (name, key, scale, label) in factors {
        list.push(Condition {
            name: format!("{name}-{scale}"),
            label,
            backend: Backend::Rapier,
            overrides: on(Backend::Rapier, vec![format!("{key}={scale}")]),
        });
    }
    // The actuation faults: (condition name, key, value as TOML, label).
    let faults = SERVO_LAGS
        .map(|lag| ("servo-lag", "servo_lag", lag.to_string(), format!("steering-servo lag {lag} s")))
        .into_iter()
        .chain(COMMAND_DELAYS.map(|steps| {
            ("command-delay", "command_delay", steps.to_string(), format!("command delay {steps} steps"))
        }))
        .chain(STEERING_OFFSETS.map(|offset| {
            ("steering-offset", "steering_offset", offset.to_string(), format!("steering offset {offset:+} rad"))
        }))
        .chain(WHEEL_SPEED_GAINS.map(|gain| {
            ("wheel-gain", "wheel_speed_gain", gain.to_string(), format!("wheel-speed gain {}", signed_percent(gain)))
        }));
    for (name, key, value, label) in faults {
        list.push(Condition {
            name: format!("{name}-{value}"),
            label: format!("{label} ({})", nominal.name()),
            backend: nominal,
            overrides: on(nominal, vec![format!("actuation.{key}={value}")]),
        });
    }
    // The scan is sensed the same way by either plant, so its noise runs on the nominal backend.
    if config.task.observation.scan().is_some() {
        for noise in SCAN_NOISES {
            list.push(Condition {
                name: format!("scan-noise-{noise}"),
                label: format!("scan noise {noise} m ({})", nominal.name()),
                backend: nominal,
                overrides: on(nominal, vec![format!("scene.scan_noise={noise}")]),
            });
        }
    }
    list
}

/// The plan as `sim-proc robustness plan` prints it for the script: one line per condition,
/// `name<TAB>backend<TAB>override override ...` (overrides hold no whitespace).
pub fn plan_lines(conditions: &[Condition]) -> String {
    let mut out = String::new();
    for c in conditions {
        let _ = writeln!(
            out,
            "{}\t{}\t{}",
            c.name,
            c.backend.name(),
            c.overrides.join(" ")
        );
    }
    out
}

/// One measured row.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub condition: Condition,
    /// The run of setting (i) as the evaluation described it (seed, d_th, limit, steps).
    pub seed: u64,
    pub d_th: f64,
    pub max_episode_steps: u32,
    pub steps: u64,
    pub summary: Summary,
}

/// The whole table, as `robustness.json` holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobustnessReport {
    pub controller: String,
    /// The config's `physics.backend`: the training backend of a run directory.
    pub nominal_backend: Backend,
    /// Effective wheel-ground friction of the config (`physics.ground_friction * physics.wheel_friction`).
    pub nominal_friction: f64,
    /// The config has obstacles besides the walls: the table gives each condition's collision rate.
    #[serde(default)]
    pub obstacles: bool,
    pub rows: Vec<Row>,
}

/// Where the evaluation of one condition writes (its `eval.sh --out`).
pub fn condition_dir(dir: &Path, condition: &Condition) -> PathBuf {
    dir.join("robustness").join(&condition.name)
}

/// Reads every condition's `eval.json` and `eval_config.toml` under `dir` into the table. Fails naming the
/// condition whose results are missing or are not one run of setting (i) on the planned backend.
pub fn assemble(config: &Config, dir: &Path) -> Result<RobustnessReport> {
    let mut rows = Vec::new();
    let mut controller = None;
    for condition in conditions(config) {
        let cdir = condition_dir(dir, &condition);
        let json_path = cdir.join("eval.json");
        let text = std::fs::read_to_string(&json_path).with_context(|| {
            format!(
                "condition {}: cannot read {} (run scripts/robustness.sh, which evaluates every condition \
                 before assembling)",
                condition.name,
                json_path.display()
            )
        })?;
        let report = from_json(&text)
            .with_context(|| format!("condition {}: {}", condition.name, json_path.display()))?;
        let config_path = cdir.join("eval_config.toml");
        let used = SimConfig::load(Some(&config_path), &[]).with_context(|| {
            format!(
                "condition {}: the evaluation's config {}",
                condition.name,
                config_path.display()
            )
        })?;
        if used.backend != condition.backend {
            bail!(
                "condition {}: evaluated on {} ({}), planned on {}; rerun scripts/robustness.sh",
                condition.name,
                used.backend.name(),
                config_path.display(),
                condition.backend.name()
            );
        }
        let first_rung = config.eval.heading_th_values.first().copied();
        let pose = report.runs.iter().any(|r| r.run.heading_th.is_some());
        let runs: Vec<_> = report
            .runs
            .iter()
            .filter(|r| !pose || r.run.heading_th == first_rung)
            .collect();
        let [run] = runs.as_slice() else {
            bail!(
                "condition {}: {} holds {} runs, expected the one run of setting (i) (at the first heading rung \
                 for a pose task)",
                condition.name,
                json_path.display(),
                runs.len()
            );
        };
        if run.run.setting != Setting::Seen {
            bail!(
                "condition {}: {} is a run of {}, expected setting (i)",
                condition.name,
                json_path.display(),
                run.run.setting.label()
            );
        }
        controller.get_or_insert_with(|| report.controller.clone());
        rows.push(Row {
            seed: run.run.seed,
            d_th: run.run.d_th,
            max_episode_steps: run.run.max_episode_steps,
            steps: run.run.steps,
            summary: run.summary,
            condition,
        });
    }
    Ok(RobustnessReport {
        controller: controller.unwrap_or_default(),
        nominal_backend: config.physics.backend,
        nominal_friction: config.physics.ground_friction * config.physics.wheel_friction,
        obstacles: config.scene.has_obstacles(),
        rows,
    })
}

/// The Markdown table: one row per condition, nominal first.
pub fn markdown(report: &RobustnessReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Robustness of {}\n", report.controller);
    if let Some(first) = report.rows.first() {
        let _ = writeln!(
            out,
            "Setting (i): seed {}, d_th {} m, {}-step limit, {} env steps per condition. Nominal backend \
             (the config's `physics.backend`, a run's training backend): {}; nominal wheel-ground friction \
             {}.\n",
            first.seed,
            first.d_th,
            first.max_episode_steps,
            first.steps,
            report.nominal_backend.name(),
            report.nominal_friction
        );
    }
    let (collision_header, collision_rule) =
        if report.obstacles { (" collisions % |", "---|") } else { ("", "") };
    let _ = writeln!(out, "| condition | backend | SR % | AE (std) m | SPL | SPL_RS | goals |{collision_header}");
    let _ = writeln!(out, "|---|---|---|---|---|---|---|{collision_rule}");
    for row in &report.rows {
        let [sr, ae, spl, spl_rs] = format_cells(&row.summary);
        let collisions =
            if report.obstacles { format!(" {:.1} |", 100.0 * row.summary.collision_rate) } else { String::new() };
        let _ = writeln!(
            out,
            "| {} | {} | {sr} | {ae} | {spl} | {spl_rs} | {} |{collisions}",
            row.condition.label,
            row.condition.backend.name(),
            row.summary.goals
        );
    }
    out
}

/// Writes `robustness.md` and `robustness.json` into `dir` and returns their paths.
pub fn write(report: &RobustnessReport, dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let text = serde_json::to_string_pretty(report).context("robustness report as JSON")?;
    Ok(write_markdown_and_json(
        dir,
        "robustness",
        &markdown(report),
        &text,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_condition_resolves_and_only_the_physics_changes() {
        let base = Config::default();
        let list = conditions(&base);
        assert_eq!(list.len(), 19);
        assert_eq!(list[0].name, "nominal");
        assert_eq!(list[1].backend, Backend::Kinematic);
        for c in &list {
            let sim = SimConfig::load(None, &c.overrides).unwrap();
            assert_eq!(sim.backend, c.backend, "{}", c.name);
            // The controller's and the action pipeline's model stay nominal.
            assert_eq!(sim.config.robot, base.robot, "{}", c.name);
            assert!(!c.name.contains(char::is_whitespace));
        }
        let friction: Vec<f64> = list
            .iter()
            .filter(|c| c.name.starts_with("friction-"))
            .map(|c| {
                let p = SimConfig::load(None, &c.overrides)
                    .unwrap()
                    .physics_params();
                p.ground_friction * p.wheel_friction
            })
            .collect();
        for (got, want) in friction.iter().zip(FRICTION_SWEEP) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        assert!(list.iter().any(|c| c.label.ends_with("1.5 (nominal)")));
        let heavy = list.iter().find(|c| c.name == "chassis-mass-1.3").unwrap();
        let p = SimConfig::load(None, &heavy.overrides)
            .unwrap()
            .physics_params();
        assert!((p.chassis_mass - 156.0).abs() < 1e-9);
        assert!((p.chassis_inertia[2] - 8.18 * 1.3).abs() < 1e-9);
    }

    #[test]
    fn a_kinematic_run_is_nominal_on_kinematic_and_perturbed_on_rapier() {
        let config = Config::from_toml_str("[physics]\nbackend = \"kinematic\"\n").unwrap();
        let list = conditions(&config);
        assert_eq!(list[0].backend, Backend::Kinematic);
        assert_eq!(list[1].backend, Backend::Rapier);
        // The physics faults need rapier; the actuation faults run on the nominal backend.
        for c in &list[2..] {
            let actuation = c.overrides.iter().any(|o| o.starts_with("actuation."));
            let want = if actuation { Backend::Kinematic } else { Backend::Rapier };
            assert_eq!(c.backend, want, "{}", c.name);
        }
        assert_eq!(list.iter().filter(|c| c.overrides.iter().any(|o| o.starts_with("actuation."))).count(), 9);
        let lines = plan_lines(&list);
        assert_eq!(lines.lines().count(), list.len());
        assert!(
            lines.starts_with("nominal\tkinematic\tphysics.backend=kinematic\n"),
            "{lines}"
        );
    }

    #[test]
    fn a_layout_with_a_scan_adds_the_scan_noise_rows_and_an_obstacle_table_its_collisions() {
        let without = conditions(&Config::default());
        assert!(!without.iter().any(|c| c.name.starts_with("scan-noise")));
        let text = "[task]\nobservation = [\"robot_position\", \"goal_position\", \"yaw\", \
                    { range_scan = { beams = 8, fov_deg = 360.0, max_range = 4.0 } }]\n\
                    [scene]\nkind = \"single_obstacle\"\n";
        let config = Config::from_toml_str(text).unwrap();
        let list = conditions(&config);
        let noisy: Vec<_> = list.iter().filter(|c| c.name.starts_with("scan-noise")).collect();
        assert_eq!(noisy.len(), SCAN_NOISES.len());
        for (c, noise) in noisy.iter().zip(SCAN_NOISES) {
            let sim = SimConfig::from_toml_str(text, &c.overrides).unwrap();
            assert_eq!(sim.config.scene.scan_noise, noise, "{}", c.name);
            assert_eq!(c.backend, config.physics.backend);
        }
        let summary = Summary {
            goals: 10,
            success_rate: 0.5,
            ae_mean: 0.1,
            ae_std: 0.0,
            spl: 0.5,
            spl_rs: 0.5,
            heading_error_mean: None,
            stopped_share: None,
            collision_rate: 0.3,
            shielded_share: 0.0,
        };
        let row = Row { condition: list[0].clone(), seed: 1, d_th: 0.1, max_episode_steps: 300, steps: 10, summary };
        let report = RobustnessReport {
            controller: "c".into(),
            nominal_backend: Backend::Rapier,
            nominal_friction: 1.5,
            obstacles: true,
            rows: vec![row],
        };
        let md = markdown(&report);
        assert!(md.contains("collisions % |") && md.contains(" 30.0 |"), "{md}");
        assert!(!markdown(&RobustnessReport { obstacles: false, ..report }).contains("collisions"));
    }

    #[test]
    fn missing_results_name_the_condition() {
        let dir = std::env::temp_dir().join(format!("robustness-missing-{}", std::process::id()));
        let err = assemble(&Config::default(), &dir).unwrap_err();
        assert!(format!("{err:#}").contains("condition nominal"), "{err:#}");
    }

    #[test]
    fn a_pose_condition_runs_setting_i_once_at_the_first_heading_rung() {
        let mut config = Config::default();
        config.task.goal = GoalKind::Pose;
        config.task.observation = shared::observation::ObservationLayout::pose();
        for condition in conditions(&config) {
            let mut c = config.clone();
            c.apply_overrides(&condition.overrides).unwrap();
            let runs: Vec<_> = shared::evaluation::protocol(&c)
                .into_iter()
                .filter(|r| r.setting == Setting::Seen)
                .collect();
            assert_eq!(runs.len(), 1, "{}: {runs:?}", condition.name);
            assert_eq!(runs[0].heading_th, Some(0.2), "{}", condition.name);
        }
    }

    #[test]
    fn a_pose_table_reads_each_condition_at_the_first_heading_rung() {
        use shared::evaluation::{EvaluationReport, RunResult, protocol, to_json};
        let mut config = Config::default();
        config.task.goal = shared::task::GoalKind::Pose;
        config.task.observation = shared::observation::ObservationLayout::pose();
        let dir = std::env::temp_dir().join(format!("robustness-pose-{}", std::process::id()));
        let summary = |sr: f64| Summary {
            goals: 10,
            success_rate: sr,
            ae_mean: 0.1,
            ae_std: 0.0,
            spl: 0.5,
            spl_rs: 0.6,
            heading_error_mean: Some(0.1),
            stopped_share: None,
            collision_rate: 0.0,
            shielded_share: 0.0,
        };
        let seen: Vec<_> = protocol(&config).into_iter().filter(|r| r.setting == Setting::Seen).collect();
        assert_eq!(seen.len(), 3, "a run per heading rung");
        for condition in conditions(&config) {
            let cdir = condition_dir(&dir, &condition);
            std::fs::create_dir_all(&cdir).unwrap();
            let sim = SimConfig::load(None, &condition.overrides).unwrap();
            std::fs::write(cdir.join("eval_config.toml"), sim.to_toml()).unwrap();
            // The rungs 0.2 rad, 5 degrees and position only get SR 0.7, 0.5 and 0.9.
            let runs = seen
                .iter()
                .zip([0.7, 0.5, 0.9])
                .map(|(run, sr)| RunResult {
                    run: run.clone(),
                    summary: summary(sr),
                    records: vec![],
                    trajectories: vec![],
                })
                .collect();
            let report = EvaluationReport { controller: "test".into(), runs, obstacles: false, shield: false };
            std::fs::write(cdir.join("eval.json"), to_json(&report)).unwrap();
        }
        let table = assemble(&config, &dir).unwrap();
        assert_eq!(table.rows.len(), conditions(&config).len());
        assert!(table.rows.iter().all(|r| r.summary.success_rate == 0.7), "the 0.2 rad rung of every condition");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
