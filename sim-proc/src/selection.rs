//! Choosing the exported policy among a run's last snapshots and their average by a validation evaluation, as
//! SB3's `EvalCallback` keeps its best model.
//!
//! Why: a deterministic pose policy swings by 15-30 points of SR between snapshots 25 000 steps apart while the
//! training window stays level (`docs/RESULTS.md`), so the last snapshot is a draw; the element-wise mean of the
//! last ones (stochastic weight averaging, [`shared::policy_file::average`]) swings less and reached more goals
//! than any of them. The candidates are compared on setting (i) with the goals of `eval.validation_seed`, a seed
//! that none of the protocol's settings uses, at the run's own success test (`task.d_th` and, for poses,
//! `task.heading_th`): choosing never looks at the goals the chosen policy is then evaluated on.
//!
//! A candidate is named by the snapshots it is made of: `policy-<steps>` is one snapshot
//! (`<run>/policies/policy-<steps>.safetensors`), `average-<steps>-<steps>-...` the mean of several, which
//! [`write_average`] writes beside them (`sim-proc selection average`). Nothing here evaluates:
//! `scripts/select.sh` runs one `scripts/eval.sh` per candidate into `<run>/selection/<name>/` with the overrides
//! of [`overrides`] (`sim-proc selection plan`), then [`assemble`] reads their `eval.json` files and [`write`]
//! copies the best candidate and the run's config into `<run>/selected/` (`sim-proc selection table`), a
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

/// The name of the candidate made of `snapshots` (env steps, ascending): `policy-<steps>` for one,
/// `average-<steps>-<steps>-...` for their mean.
pub fn candidate_name(snapshots: &[u64]) -> String {
    match snapshots {
        [one] => format!("policy-{one}"),
        many => {
            let steps: Vec<String> = many.iter().map(u64::to_string).collect();
            format!("average-{}", steps.join("-"))
        }
    }
}

/// The snapshots a candidate's name stands for; `None` for a name of neither form.
pub fn parse_candidate(name: &str) -> Option<Vec<u64>> {
    let parse = |list: &str| list.split('-').map(|s| s.parse::<u64>().ok()).collect::<Option<Vec<u64>>>();
    if let Some(one) = name.strip_prefix("policy-") {
        return one.parse().ok().map(|s| vec![s]);
    }
    name.strip_prefix("average-").and_then(parse).filter(|s| s.len() >= 2)
}

/// Where a candidate's validation evaluation writes: `<run>/selection/<name>/`.
pub fn candidate_dir(run: &Path, name: &str) -> PathBuf {
    run.join("selection").join(name)
}

/// A candidate's policy file: `<run>/policies/<name>.safetensors` (the learner's snapshot, or an average).
pub fn candidate_file(run: &Path, name: &str) -> PathBuf {
    run.join("policies").join(format!("{name}.safetensors"))
}

/// Writes the mean of the run's `snapshots` as `<run>/policies/average-....safetensors` and returns its
/// candidate name. Refuses fewer than two snapshots, a missing or damaged one, and snapshots of different
/// networks.
pub fn write_average(run: &Path, snapshots: &[u64]) -> Result<String> {
    if snapshots.len() < 2 {
        bail!("an average needs at least two snapshots, got {snapshots:?}");
    }
    let mut sorted = snapshots.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let policies = sorted
        .iter()
        .map(|&steps| {
            let path = candidate_file(run, &candidate_name(&[steps]));
            shared::policy_file::load_policy(&path).with_context(|| format!("snapshot {steps}: {}", path.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    let mean = shared::policy_file::average(&policies)?;
    let name = candidate_name(&sorted);
    let path = candidate_file(run, &name);
    shared::policy_file::write_policy(&path, &mean)
        .with_context(|| format!("cannot write the average {}", path.display()))?;
    Ok(name)
}

/// One candidate's validation result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// `policy-<steps>` or `average-<steps>-...` ([`candidate_name`]).
    pub name: String,
    /// The snapshots it is made of (env steps, ascending).
    pub snapshots: Vec<u64>,
    pub goals: usize,
    pub success_rate: f64,
    pub spl_rs: f64,
}

impl Candidate {
    /// The env steps of its latest snapshot.
    pub fn steps(&self) -> u64 {
        self.snapshots.last().copied().unwrap_or(0)
    }
}

/// The comparison, as `selection.json` holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    pub validation_seed: u64,
    pub d_th: f64,
    pub heading_th: Option<f64>,
    pub candidates: Vec<Candidate>,
    /// The name of the chosen candidate.
    pub chosen: String,
}

/// The best candidate: the highest SR; of equal ones the later (the longer trained), and of those the average
/// of more snapshots.
pub fn choose(candidates: &[Candidate]) -> Option<&Candidate> {
    candidates.iter().max_by(|a, b| {
        a.success_rate
            .total_cmp(&b.success_rate)
            .then(a.steps().cmp(&b.steps()))
            .then(a.snapshots.len().cmp(&b.snapshots.len()))
    })
}

/// Reads every `<run>/selection/<candidate>/eval.json`. Fails naming a directory whose results are missing or
/// are not the validation run that [`overrides`] asks for.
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
        let Some(snapshots) = parse_candidate(&name) else {
            continue;
        };
        let path = candidate_dir(run, &name).join("eval.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("candidate {name}: cannot read {}", path.display()))?;
        let report = from_json(&text).with_context(|| format!("candidate {name}: {}", path.display()))?;
        let Some(found) = report.runs.iter().find(|r| r.run.heading_th == heading_th) else {
            bail!(
                "candidate {name}: {} has no run at heading threshold {heading_th:?}; rerun scripts/select.sh",
                path.display()
            );
        };
        let r = &found.run;
        if r.setting != Setting::Seen
            || r.seed != config.eval.validation_seed
            || (r.d_th - config.task.d_th).abs() > 1e-9
        {
            bail!(
                "candidate {name}: {} is {} on seed {} at d_th {} m, expected setting (i) on the validation seed \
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
            name,
            snapshots,
            goals: found.summary.goals,
            success_rate: found.summary.success_rate,
            spl_rs: found.summary.spl_rs,
        });
    }
    candidates.sort_by_key(|c| (c.snapshots.len(), c.steps()));
    let Some(chosen) = choose(&candidates).map(|c| c.name.clone()) else {
        bail!("no candidate evaluations in {}", dir.display());
    };
    Ok(Selection {
        validation_seed: config.eval.validation_seed,
        d_th: config.task.d_th,
        heading_th,
        candidates,
        chosen,
    })
}

/// The Markdown table: one row per candidate, the chosen one marked.
pub fn markdown(selection: &Selection) -> String {
    let mut out = String::new();
    let heading = selection
        .heading_th
        .map_or(String::new(), |h| format!(" and {h:.2} rad"));
    let _ = writeln!(
        out,
        "# Snapshot selection\n\nSetting (i) on the validation seed {} at {:.2} m{heading}: not a seed of the \
         protocol.\n\n| candidate (snapshots, env steps) | goals | SR % | SPL_RS | |\n|---|---|---|---|---|",
        selection.validation_seed, selection.d_th
    );
    for c in &selection.candidates {
        let mark = if c.name == selection.chosen { "chosen" } else { "" };
        let steps: Vec<String> = c.snapshots.iter().map(u64::to_string).collect();
        let label = match steps.as_slice() {
            [one] => one.clone(),
            many => format!("mean of {}", many.join(", ")),
        };
        let _ = writeln!(
            out,
            "| {label} | {} | {:.0} | {:.2} | {mark} |",
            c.goals,
            100.0 * c.success_rate,
            c.spl_rs
        );
    }
    out
}

/// Writes `<run>/selection.md` and `.json`, and `<run>/selected/` with the chosen candidate as its
/// `policy.safetensors` and the run's `config.toml`. Returns the `selected` directory.
pub fn write(selection: &Selection, run: &Path) -> Result<PathBuf> {
    let text = serde_json::to_string_pretty(selection).context("selection as JSON")?;
    write_markdown_and_json(run, "selection", &markdown(selection), &text)?;
    let selected = run.join("selected");
    std::fs::create_dir_all(&selected)
        .with_context(|| format!("cannot create {}", selected.display()))?;
    for (from, to) in [
        (candidate_file(run, &selection.chosen), "policy.safetensors"),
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

    fn candidate(snapshots: &[u64], sr: f64) -> Candidate {
        Candidate {
            name: candidate_name(snapshots),
            snapshots: snapshots.to_vec(),
            goals: 50,
            success_rate: sr,
            spl_rs: 0.7,
        }
    }

    #[test]
    fn the_best_validation_sr_is_chosen_and_a_tie_goes_to_the_later_snapshot_then_the_average() {
        let list = [candidate(&[250], 0.9), candidate(&[275], 0.96), candidate(&[300], 0.71)];
        assert_eq!(choose(&list).unwrap().name, "policy-275");
        let tie = [candidate(&[250], 0.96), candidate(&[275], 0.96), candidate(&[300], 0.5)];
        assert_eq!(choose(&tie).unwrap().name, "policy-275");
        let with_mean = [candidate(&[275], 0.96), candidate(&[300], 0.96), candidate(&[275, 300], 0.96)];
        assert_eq!(choose(&with_mean).unwrap().name, "average-275-300");
        assert!(choose(&[]).is_none());
    }

    #[test]
    fn the_average_of_a_runs_snapshots_is_written_beside_them() {
        use shared::policy::{PolicyArch, PolicyLayout};
        let run = std::env::temp_dir().join(format!("selection-average-{}", std::process::id()));
        let layout = PolicyLayout::new(PolicyArch {
            obs_dim: 14,
            observation: Some(shared::observation::ObservationLayout::paper()),
            features: shared::features::InputFeatures::Raw,
            action_dim: 2,
            hidden: vec![4, 4],
            batch_norm: false,
            bn_eps: 1e-3,
            log_std_min: -20.0,
            log_std_max: 2.0,
        })
        .unwrap();
        let robot = shared::robot::RobotParams::default();
        for (steps, value) in [(100_u64, 1.0f32), (200, 2.0), (300, 6.0)] {
            let params = vec![value; layout.len];
            let path = candidate_file(&run, &candidate_name(&[steps]));
            shared::policy_file::export_policy(&path, &layout, &params, &robot).unwrap();
        }
        let name = write_average(&run, &[300, 100, 200]).unwrap();
        assert_eq!(name, "average-100-200-300");
        let mean = shared::policy_file::load_policy(&candidate_file(&run, &name)).unwrap();
        assert!(mean.params.iter().all(|v| *v == 3.0), "{:?}", &mean.params[..4]);
        let err = write_average(&run, &[100, 400]).unwrap_err();
        assert!(format!("{err:#}").contains("snapshot 400"), "{err:#}");
        assert!(write_average(&run, &[100]).is_err());
        std::fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn candidate_names_round_trip() {
        for snapshots in [vec![25_000], vec![250_000, 275_000, 300_000]] {
            assert_eq!(parse_candidate(&candidate_name(&snapshots)), Some(snapshots));
        }
        for name in ["policy-", "policy-x", "average-5", "average-5-", "selected", "average-1-x"] {
            assert_eq!(parse_candidate(name), None, "{name}");
        }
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
        for (name, sr) in [("policy-250", 0.9), ("policy-275", 0.96), ("policy-300", 0.71), ("average-250-275-300", 0.93)] {
            std::fs::write(candidate_file(&run, name), format!("policy {name}")).unwrap();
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
                        collision_rate: 0.0,
                        shielded_share: 0.0,
                    },
                    records: vec![],
                    trajectories: vec![],
                })
                .collect();
            let dir = candidate_dir(&run, name);
            std::fs::create_dir_all(&dir).unwrap();
            let report = EvaluationReport { controller: "test".into(), runs, obstacles: false, shield: false };
            std::fs::write(dir.join("eval.json"), to_json(&report)).unwrap();
        }
        let selection = assemble(&config, &run).unwrap();
        assert_eq!(selection.chosen, "policy-275");
        assert_eq!(selection.candidates.len(), 4);
        let selected = write(&selection, &run).unwrap();
        assert_eq!(std::fs::read_to_string(selected.join("policy.safetensors")).unwrap(), "policy policy-275");
        let md = std::fs::read_to_string(run.join("selection.md")).unwrap();
        assert!(md.contains("| 275 | 40 | 96 | 0.00 | chosen |"), "{md}");
        assert!(md.contains("| mean of 250, 275, 300 | 40 | 93 | 0.00 |  |"), "{md}");
        // A snapshot evaluated on a protocol seed is refused.
        let wrong = Config { eval: shared::config::EvalConfig { validation_seed: 77, ..config.eval.clone() }, ..config.clone() };
        let err = assemble(&wrong, &run).unwrap_err();
        assert!(format!("{err:#}").contains("validation seed 77"), "{err:#}");
        std::fs::remove_dir_all(&run).unwrap();
    }
}
