//! Choosing the exported policy among a run's snapshots by a validation evaluation, as SB3's `EvalCallback`
//! keeps its best model.
//!
//! Why: a deterministic pose policy swings by 15-30 points of SR between snapshots 25 000 steps apart while the
//! training window stays level (`docs/RESULTS.md`), so the last snapshot is a draw. The snapshots are compared
//! on setting (i) with the goals of `eval.validation_seed`, a seed that none of the protocol's settings uses, at
//! the run's own success test (`task.d_th` and, for poses, `task.heading_th`): choosing never looks at the goals
//! the chosen policy is then evaluated on.
//!
//! Nothing here evaluates: `scripts/select.sh` runs one `scripts/eval.sh` per snapshot with the overrides of
//! [`overrides`] (`sim-proc selection plan`), then [`assemble`] reads their `eval.json` files and [`write`]
//! copies the best snapshot and the run's config into `<run>/selected/` (`sim-proc selection table`), a
//! directory that `scripts/eval.sh` takes as a run.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use shared::config::Config;
use shared::evaluation::{Setting, from_json, write_markdown_and_json};
use shared::task::GoalKind;

/// The `--set` overrides of a snapshot's validation evaluation: setting (i) on the validation seed, at the
/// run's own success radius and heading threshold. Refuses a validation seed that the protocol evaluates on.
pub fn overrides(config: &Config) -> Result<Vec<String>> {
    let seed = config.eval.validation_seed;
    if config.eval.protocol_seeds().any(|s| s == seed) {
        bail!(
            "eval.validation_seed = {seed} is one of the protocol's seeds: choosing a snapshot on the goals it is \
             then evaluated on would flatter it; pick a seed outside eval.seen_seeds, unseen_seeds, \
             table_unseen_seeds and benchmark_seed"
        );
    }
    let mut sets = vec![
        format!("eval.seen_seeds=[{}]", config.eval.validation_seed),
        format!("eval.d_th_values=[{}]", config.task.d_th),
    ];
    if config.task.goal == GoalKind::Pose {
        sets.push(format!("eval.heading_th_values=[{}]", config.task.heading_th));
    }
    Ok(sets)
}

/// Where a snapshot's validation evaluation writes: `<run>/selection/policy-<steps>/`.
pub fn snapshot_dir(run: &Path, steps: u64) -> PathBuf {
    run.join("selection").join(format!("policy-{steps}"))
}

/// The snapshot a learner exported after `steps` env steps.
pub fn snapshot_file(run: &Path, steps: u64) -> PathBuf {
    run.join("policies").join(format!("policy-{steps}.safetensors"))
}

/// One snapshot's validation result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub steps: u64,
    pub goals: usize,
    pub success_rate: f64,
    pub spl_rs: f64,
}

/// The comparison, as `selection.json` holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    pub validation_seed: u64,
    pub d_th: f64,
    pub heading_th: Option<f64>,
    pub candidates: Vec<Candidate>,
    /// Env steps of the chosen snapshot.
    pub chosen: u64,
}

/// The best candidate: the highest SR, and of equal ones the later snapshot (the longer trained).
pub fn choose(candidates: &[Candidate]) -> Option<&Candidate> {
    candidates.iter().max_by(|a, b| {
        a.success_rate
            .total_cmp(&b.success_rate)
            .then(a.steps.cmp(&b.steps))
    })
}

/// Reads every `<run>/selection/policy-<steps>/eval.json`. Fails naming a directory whose results are missing
/// or are not the validation run that [`overrides`] asks for.
pub fn assemble(config: &Config, run: &Path) -> Result<Selection> {
    let dir = run.join("selection");
    let entries = std::fs::read_dir(&dir).with_context(|| {
        format!(
            "cannot read {} (scripts/select.sh evaluates the snapshots there first)",
            dir.display()
        )
    })?;
    let pose = config.task.goal == GoalKind::Pose;
    let heading_th = pose.then_some(config.task.heading_th);
    let mut candidates = Vec::new();
    for entry in entries {
        let name = entry?.file_name().to_string_lossy().into_owned();
        let Some(steps) = name.strip_prefix("policy-").and_then(|s| s.parse::<u64>().ok()) else {
            continue;
        };
        let path = snapshot_dir(run, steps).join("eval.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("snapshot {steps}: cannot read {}", path.display()))?;
        let report = from_json(&text).with_context(|| format!("snapshot {steps}: {}", path.display()))?;
        let Some(found) = report.runs.iter().find(|r| r.run.heading_th == heading_th) else {
            bail!(
                "snapshot {steps}: {} has no run at heading threshold {heading_th:?}; rerun scripts/select.sh",
                path.display()
            );
        };
        let r = &found.run;
        if r.setting != Setting::Seen
            || r.seed != config.eval.validation_seed
            || (r.d_th - config.task.d_th).abs() > 1e-9
        {
            bail!(
                "snapshot {steps}: {} is {} on seed {} at d_th {} m, expected setting (i) on the validation seed \
                 {} at task.d_th {} m; rerun scripts/select.sh",
                path.display(),
                r.setting.label(),
                r.seed,
                r.d_th,
                config.eval.validation_seed,
                config.task.d_th
            );
        }
        candidates.push(Candidate {
            steps,
            goals: found.summary.goals,
            success_rate: found.summary.success_rate,
            spl_rs: found.summary.spl_rs,
        });
    }
    candidates.sort_by_key(|c| c.steps);
    let Some(chosen) = choose(&candidates).map(|c| c.steps) else {
        bail!("no snapshot evaluations in {}", dir.display());
    };
    Ok(Selection {
        validation_seed: config.eval.validation_seed,
        d_th: config.task.d_th,
        heading_th,
        candidates,
        chosen,
    })
}

/// The Markdown table: one row per snapshot, the chosen one marked.
pub fn markdown(selection: &Selection) -> String {
    let mut out = String::new();
    let heading = selection
        .heading_th
        .map_or(String::new(), |h| format!(" and {h:.2} rad"));
    let _ = writeln!(
        out,
        "# Snapshot selection\n\nSetting (i) on the validation seed {} at {:.2} m{heading}: not a seed of the \
         protocol.\n\n| snapshot (env steps) | goals | SR % | SPL_RS | |\n|---|---|---|---|---|",
        selection.validation_seed, selection.d_th
    );
    for c in &selection.candidates {
        let mark = if c.steps == selection.chosen { "chosen" } else { "" };
        let _ = writeln!(
            out,
            "| {} | {} | {:.0} | {:.2} | {mark} |",
            c.steps,
            c.goals,
            100.0 * c.success_rate,
            c.spl_rs
        );
    }
    out
}

/// Writes `<run>/selection.md` and `.json`, and `<run>/selected/` with the chosen snapshot as its
/// `policy.safetensors` and the run's `config.toml`. Returns the `selected` directory.
pub fn write(selection: &Selection, run: &Path) -> Result<PathBuf> {
    let text = serde_json::to_string_pretty(selection).context("selection as JSON")?;
    write_markdown_and_json(run, "selection", &markdown(selection), &text)?;
    let selected = run.join("selected");
    std::fs::create_dir_all(&selected)
        .with_context(|| format!("cannot create {}", selected.display()))?;
    for (from, to) in [
        (snapshot_file(run, selection.chosen), "policy.safetensors"),
        (run.join("config.toml"), "config.toml"),
    ] {
        let bytes = std::fs::read(&from).with_context(|| format!("cannot read {}", from.display()))?;
        shared::atomic_file::write(&selected.join(to), &bytes)
            .with_context(|| format!("cannot write {}", selected.join(to).display()))?;
    }
    Ok(selected)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(steps: u64, sr: f64) -> Candidate {
        Candidate {
            steps,
            goals: 50,
            success_rate: sr,
            spl_rs: 0.7,
        }
    }

    #[test]
    fn the_best_validation_sr_is_chosen_and_a_tie_goes_to_the_later_snapshot() {
        let list = [candidate(250, 0.9), candidate(275, 0.96), candidate(300, 0.71)];
        assert_eq!(choose(&list).unwrap().steps, 275);
        let tie = [candidate(250, 0.96), candidate(275, 0.96), candidate(300, 0.5)];
        assert_eq!(choose(&tie).unwrap().steps, 275);
        assert!(choose(&[]).is_none());
    }

    #[test]
    fn the_validation_run_is_setting_i_on_the_validation_seed_at_the_runs_own_test() {
        let mut config = Config::default();
        config.task.goal = GoalKind::Pose;
        config.task.d_th = 0.1;
        let sets = overrides(&config).unwrap();
        assert_eq!(
            sets,
            ["eval.seen_seeds=[2718]", "eval.d_th_values=[0.1]", "eval.heading_th_values=[0.2]"]
        );
        let resolved = Config::load(None, &sets).unwrap();
        assert_eq!(resolved.eval.seen_seeds, [2718]);
        assert!(!config.eval.protocol_seeds().any(|s| s == 2718));
        config.task.goal = GoalKind::Position;
        assert_eq!(overrides(&config).unwrap().len(), 2);
        config.eval.validation_seed = 52;
        let err = overrides(&config).unwrap_err().to_string();
        assert!(err.contains("eval.validation_seed = 52") && err.contains("protocol"), "{err}");
    }

    #[test]
    fn the_best_snapshot_on_validation_goals_is_copied_into_selected() {
        use shared::evaluation::{EvaluationReport, RunResult, protocol, to_json};
        use shared::metrics::Summary;
        let mut config = Config::default();
        config.task.goal = GoalKind::Pose;
        config.task.observation = shared::observation::ObservationLayout::pose();
        config.task.d_th = 0.1;
        let run = std::env::temp_dir().join(format!("selection-{}", std::process::id()));
        std::fs::create_dir_all(run.join("policies")).unwrap();
        std::fs::write(run.join("config.toml"), "# the run's config\n").unwrap();
        let validation = Config::load(None, &[overrides(&config).unwrap(), vec![
            "task.goal=\"pose\"".into(),
            "task.observation=\"pose\"".into(),
        ]].concat())
        .unwrap();
        let seen: Vec<_> = protocol(&validation).into_iter().filter(|r| r.setting == Setting::Seen).collect();
        assert_eq!(seen.len(), 2, "the run's heading threshold and position only");
        for (steps, sr) in [(250_u64, 0.9), (275, 0.96), (300, 0.71)] {
            std::fs::write(snapshot_file(&run, steps), format!("policy {steps}")).unwrap();
            // Position only gets SR 1.0 everywhere: the choice must read the heading threshold's run.
            let runs = seen
                .iter()
                .zip([sr, 1.0])
                .map(|(r, sr)| RunResult {
                    run: r.clone(),
                    summary: Summary {
                        goals: 40,
                        success_rate: sr,
                        ae_mean: 0.1,
                        ae_std: 0.0,
                        spl: 0.5,
                        spl_rs: 0.0,
                        heading_error_mean: Some(0.1),
                        stopped_share: None,
                    },
                    records: vec![],
                    trajectories: vec![],
                })
                .collect();
            let dir = snapshot_dir(&run, steps);
            std::fs::create_dir_all(&dir).unwrap();
            let report = EvaluationReport { controller: "test".into(), runs };
            std::fs::write(dir.join("eval.json"), to_json(&report)).unwrap();
        }
        let selection = assemble(&config, &run).unwrap();
        assert_eq!(selection.chosen, 275);
        assert_eq!(selection.candidates.len(), 3);
        let selected = write(&selection, &run).unwrap();
        assert_eq!(std::fs::read_to_string(selected.join("policy.safetensors")).unwrap(), "policy 275");
        assert!(std::fs::read_to_string(run.join("selection.md")).unwrap().contains("| 275 | 40 | 96 | 0.00 | chosen |"));
        // A snapshot evaluated on a protocol seed is refused.
        let wrong = Config { eval: shared::config::EvalConfig { validation_seed: 77, ..config.eval.clone() }, ..config.clone() };
        let err = assemble(&wrong, &run).unwrap_err();
        assert!(format!("{err:#}").contains("validation seed 77"), "{err:#}");
        std::fs::remove_dir_all(&run).unwrap();
    }
}
