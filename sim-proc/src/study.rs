//! The study behind tables II and III at a small budget: one training run per reward or baseline, all from the
//! quick preset with the same seeds and the same number of steps, each evaluated with the paper's protocol.
//!
//! Nothing here trains or evaluates. This module owns the list of rows ([`rows`], printed by `sim-proc study
//! plan` for `scripts/study.sh` to loop over) and the assembly of both tables from each row's `eval.json`
//! ([`assemble`], `sim-proc study table`), so the rows the script trained and the rows the table reads cannot
//! drift apart.
//!
//! Per row, under the study directory:
//! - `<row>/`: the training run (`learner-proc train --in-process`, kinematic plant, the row's overrides);
//! - `<row>/eval/`: settings (i)-(iii) on the training plant (kinematic): table III;
//! - `<row>/eval-benchmark/`: the table-II benchmark (seed 10, continual goals, d_th 0.15) on rapier, a
//!   sim-to-sim transfer like the paper's Gazebo test;
//! - `classical/eval-benchmark/`: the classical controller on the same benchmark.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use shared::evaluation::{
    EvaluationReport, Setting, format_cells, from_json, write_markdown_and_json,
};
use shared::metrics::Summary;

/// One trained row of the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyRow {
    /// Directory-safe name, e.g. `hs`.
    pub name: String,
    /// The tables' label.
    pub label: String,
    /// `--set` overrides on top of the quick preset (no whitespace in any).
    pub overrides: Vec<String>,
}

/// A row's recipe, spelled out in full so that it does not depend on what the quick preset picks.
fn recipe(
    name: &str,
    label: &str,
    algo: &str,
    reward: &str,
    her: Option<&str>,
    features: &str,
) -> StudyRow {
    let mut overrides = vec![
        // The paper's training radius (its table IV), whatever the quick preset trains at.
        "task.d_th=0.15".to_string(),
        format!("learner.algo={algo}"),
        format!("reward.name={reward}"),
        format!("learner.her.enabled={}", her.is_some()),
        format!("learner.input_features={features}"),
        // The paper's constant target entropy: the study compares rewards and baselines, not the quick preset's
        // falling target entropy.
        "learner.entropy_decay_from=1.0".to_string(),
    ];
    if let Some(relabel) = her {
        overrides.push(format!("learner.her.relabel={relabel}"));
    }
    StudyRow {
        name: name.into(),
        label: label.into(),
        overrides,
    }
}

/// The rows, ours first. CrossQ rows share egocentric features and HER relabelled with the row's own reward,
/// and change the reward only; the HS rows then take away HER, and the egocentric features (which leaves the
/// paper's recipe at this budget). `her-sparse` is the paper's HER baseline (sparse reward, SB3's relabelling).
/// The two baselines of table II are the paper's: SAC with its defaults on the raw observation, without HER.
/// Everything else (task, network widths, steps, seeds) is the quick preset's.
pub fn rows() -> Vec<StudyRow> {
    let ego = "egocentric";
    vec![
        recipe(
            "hs",
            "HS + CrossQ, HER with HS",
            "crossq",
            "hs",
            Some("task"),
            ego,
        ),
        recipe(
            "hs-no-her",
            "HS + CrossQ, no HER",
            "crossq",
            "hs",
            None,
            ego,
        ),
        recipe(
            "hs-paper",
            "HS + CrossQ, the paper's recipe: raw observation, no HER",
            "crossq",
            "hs",
            None,
            "raw",
        ),
        recipe(
            "es",
            "ES + CrossQ, HER with ES",
            "crossq",
            "es",
            Some("task"),
            ego,
        ),
        recipe(
            "ch",
            "Ch + CrossQ, HER with Ch",
            "crossq",
            "ch",
            Some("task"),
            ego,
        ),
        recipe(
            "euclid",
            "Euclid + CrossQ, HER with Euclid",
            "crossq",
            "euclid",
            Some("task"),
            ego,
        ),
        recipe(
            "cl",
            "Cl + CrossQ, HER with Cl",
            "crossq",
            "cl",
            Some("task"),
            ego,
        ),
        recipe(
            "exp",
            "Exp + CrossQ, HER with Exp",
            "crossq",
            "exp",
            Some("task"),
            ego,
        ),
        recipe(
            "car",
            "Car + CrossQ, HER with Car",
            "crossq",
            "car",
            Some("task"),
            ego,
        ),
        recipe(
            "her-sparse",
            "sparse + HER (SB3 relabelling) + CrossQ",
            "crossq",
            "sparse",
            Some("sparse"),
            ego,
        ),
        recipe(
            "sac-euclid",
            "standard DRL: SAC + Euclid, raw observation, no HER",
            "sac",
            "euclid",
            None,
            "raw",
        ),
        recipe(
            "fastrlap",
            "FastRLap: SAC + FastRLap reward, raw observation, no HER",
            "sac",
            "fastrlap",
            None,
            "raw",
        ),
    ]
}

/// The rows named in `names` (a comma-separated list; every row when None), in the study's order; an unknown
/// name is an error that lists the known ones.
pub fn select_rows(names: Option<&str>) -> Result<Vec<StudyRow>> {
    let all = rows();
    let Some(names) = names else { return Ok(all) };
    let wanted: Vec<&str> = names.split(',').map(str::trim).filter(|n| !n.is_empty()).collect();
    if wanted.is_empty() {
        bail!("--rows names no row; the rows are {}", row_names(&all));
    }
    if let Some(unknown) = wanted.iter().find(|n| !all.iter().any(|r| r.name == **n)) {
        bail!("--rows: no study row is called '{unknown}'; the rows are {}", row_names(&all));
    }
    Ok(all.into_iter().filter(|r| wanted.contains(&r.name.as_str())).collect())
}

fn row_names(rows: &[StudyRow]) -> String {
    rows.iter().map(|r| r.name.as_str()).collect::<Vec<_>>().join(", ")
}

/// The plan as `sim-proc study plan` prints it: `dir<TAB>override override ...` per row and training seed, `dir`
/// relative to the study directory ([`seed_dir`]); seeds after the first add their `learner.seed`.
pub fn plan_lines(rows: &[StudyRow], seeds: usize) -> String {
    let mut out = String::new();
    // Row by row, so that a study stopped part way has every seed of its first rows.
    for r in rows {
        for k in 1..=seeds {
            let dir = seed_dir(Path::new(""), k).join(&r.name);
            let mut overrides = r.overrides.clone();
            if let Some(seed) = training_seed(k) {
                overrides.push(format!("learner.seed={seed}"));
            }
            let _ = writeln!(out, "{}\t{}", dir.display(), overrides.join(" "));
        }
    }
    out
}

/// The `learner.seed` of the k-th training seed (1-based): the first is the quick preset's own (None: the
/// single-seed study's rows, unchanged), the k-th after it is k.
pub fn training_seed(k: usize) -> Option<u64> {
    (k > 1).then_some(k as u64)
}

/// Where the k-th training seed's rows are: the study directory itself for the first, `seed-<k>/` under it for
/// the others. Each is a complete single-seed study but for the classical controller, which has no training
/// seed and is evaluated once, in the study directory.
pub fn seed_dir(dir: &Path, k: usize) -> PathBuf {
    if k <= 1 { dir.to_path_buf() } else { dir.join(format!("seed-{k}")) }
}

/// Where a row's table-III evaluation and its benchmark evaluation are written.
pub fn table_iii_dir(dir: &Path, row: &str) -> PathBuf {
    dir.join(row).join("eval")
}

pub fn benchmark_dir(dir: &Path, row: &str) -> PathBuf {
    dir.join(row).join("eval-benchmark")
}

/// Table III's cells of one row: per success radius (largest first), the Seen, Unseen 1 and Unseen 2 summaries.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableIiiRow {
    pub label: String,
    /// (d_th, [Seen, Unseen 1, Unseen 2]).
    pub cells: Vec<(f64, [Summary; 3])>,
}

/// Table II's row: the benchmark summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableIiRow {
    pub label: String,
    pub summary: Summary,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyReport {
    /// Env steps per evaluation run (the protocol's 100 000 unless reduced).
    pub eval_steps: u64,
    pub table_iii: Vec<TableIiiRow>,
    pub table_ii: Vec<TableIiRow>,
}

pub const COLUMNS: [&str; 3] = ["Seen", "Unseen 1", "Unseen 2"];

/// A markdown table's header line and rule: the `lead` columns, then the `per_column` headings once for each of
/// [`COLUMNS`] (each prefixed by the column's name), then the `tail` columns.
pub(crate) fn table_header(lead: &[&str], per_column: &[&str], tail: &[&str]) -> String {
    let mut cells: Vec<String> = lead.iter().map(|s| s.to_string()).collect();
    for c in COLUMNS {
        cells.extend(per_column.iter().map(|p| format!("{c} {p}")));
    }
    cells.extend(tail.iter().map(|s| s.to_string()));
    format!("| {} |\n|{}", cells.join(" | "), "---|".repeat(cells.len()))
}

pub(crate) fn read_report(path: &Path, what: &str) -> Result<EvaluationReport> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "{what}: cannot read {} (scripts/study.sh evaluates every row before assembling)",
            path.display()
        )
    })?;
    from_json(&text).with_context(|| format!("{what}: {}", path.display()))
}

pub(crate) fn table_iii_row(label: &str, report: &EvaluationReport, path: &Path) -> Result<TableIiiRow> {
    let mut radii: Vec<f64> = report
        .runs
        .iter()
        .filter(|r| {
            matches!(
                r.run.setting,
                Setting::Seen | Setting::Unseen | Setting::Precision
            )
        })
        .map(|r| r.run.d_th)
        .collect();
    radii.sort_by(|a, b| b.total_cmp(a));
    radii.dedup();
    let mut cells = Vec::new();
    for d_th in radii {
        let mut three = Vec::new();
        for column in COLUMNS {
            let found = report.runs.iter().find(|r| {
                r.run.column == column
                    && r.run.d_th == d_th
                    && matches!(
                        r.run.setting,
                        Setting::Seen | Setting::Unseen | Setting::Precision
                    )
            });
            match found {
                Some(r) => three.push(r.summary),
                None => bail!(
                    "{label}: {} has no run for column {column} at d_th {d_th} (evaluate settings i,ii,iii)",
                    path.display()
                ),
            }
        }
        cells.push((d_th, [three[0], three[1], three[2]]));
    }
    if cells.is_empty() {
        bail!("{label}: {} holds no run of settings i-iii", path.display());
    }
    Ok(TableIiiRow {
        label: label.into(),
        cells,
    })
}

fn benchmark_summary(
    label: &str,
    report: &EvaluationReport,
    path: &Path,
) -> Result<(Summary, u64)> {
    match report.runs.as_slice() {
        [run] if run.run.setting == Setting::Benchmark => Ok((run.summary, run.run.steps)),
        _ => bail!(
            "{label}: {} is not the one run of the table-II benchmark",
            path.display()
        ),
    }
}

/// Reads every row's evaluations under `dir` into both tables; fails naming the row whose results are missing.
pub fn assemble(dir: &Path, rows: &[StudyRow]) -> Result<StudyReport> {
    let mut report = assemble_rows(dir, rows)?;
    report.table_ii.push(classical_row(dir)?);
    Ok(report)
}

/// The trained rows of one training seed's directory, without the classical controller.
pub fn assemble_rows(dir: &Path, rows: &[StudyRow]) -> Result<StudyReport> {
    let mut table_iii = Vec::new();
    let mut table_ii = Vec::new();
    let mut eval_steps = 0;
    for r in rows {
        let what = format!("row {} ({})", r.name, dir.display());
        let path = table_iii_dir(dir, &r.name).join("eval.json");
        let report = read_report(&path, &what)?;
        table_iii.push(table_iii_row(&r.label, &report, &path)?);
        let path = benchmark_dir(dir, &r.name).join("eval.json");
        let report = read_report(&path, &what)?;
        let (summary, steps) = benchmark_summary(&r.label, &report, &path)?;
        eval_steps = steps;
        table_ii.push(TableIiRow {
            label: r.label.clone(),
            summary,
        });
    }
    Ok(StudyReport {
        eval_steps,
        table_iii,
        table_ii,
    })
}

pub const CLASSICAL_LABEL: &str = "classical controller (Reeds-Shepp + pure pursuit, in place of TEB)";

/// The classical controller's benchmark row, from the study directory.
pub fn classical_row(dir: &Path) -> Result<TableIiRow> {
    let path = benchmark_dir(dir, "classical").join("eval.json");
    let report = read_report(&path, "the classical controller")?;
    let (summary, _) = benchmark_summary("classical", &report, &path)?;
    Ok(TableIiRow {
        label: CLASSICAL_LABEL.into(),
        summary,
    })
}

/// Both tables in Markdown.
pub fn markdown(report: &StudyReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# Tables II and III at the study's budget\n\n\
         Every row trained in-process on the kinematic plant from configs/quick.toml with its overrides \
         (`sim-proc study plan`); {} env steps per evaluation run; deterministic policies.\n",
        report.eval_steps
    );
    let _ = writeln!(
        out,
        "## Table III: settings (i)-(iii) on the training plant (kinematic)\n"
    );
    let _ = writeln!(out, "{}", table_header(&["training", "d_th (cm)"], &["SR %", "AE (std) m", "SPL"], &[]));
    for row in &report.table_iii {
        for (d_th, three) in &row.cells {
            let _ = write!(out, "| {} | {:.0} |", row.label, 100.0 * d_th);
            for s in three {
                let [sr, ae, spl, _] = format_cells(s);
                let _ = write!(out, " {sr} | {ae} | {spl} |");
            }
            out.push('\n');
        }
    }
    let _ = writeln!(
        out,
        "\n## Table II: the benchmark (seed 10, continual goals, d_th 0.15 m) on rapier\n"
    );
    let _ = writeln!(out, "| method | SR % | AE (std) m | SPL | SPL_RS | goals |");
    let _ = writeln!(out, "|---|---|---|---|---|---|");
    for row in &report.table_ii {
        let [sr, ae, spl, spl_rs] = format_cells(&row.summary);
        let _ = writeln!(
            out,
            "| {} | {sr} | {ae} | {spl} | {spl_rs} | {} |",
            row.label, row.summary.goals
        );
    }
    out
}

/// Writes `study.md` and `study.json` into `dir` and returns their paths.
pub fn write(report: &StudyReport, dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let text = serde_json::to_string_pretty(report).context("study report as JSON")?;
    Ok(write_markdown_and_json(
        dir,
        "study",
        &markdown(report),
        &text,
    )?)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use shared::config::Config;

    #[test]
    fn every_row_resolves_on_the_quick_preset() {
        let quick = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/quick.toml");
        let base = Config::load(Some(Path::new(quick)), &[]).unwrap();
        let list = rows();
        assert_eq!(list[0].name, "hs");
        for r in &list {
            let c = Config::load(Some(Path::new(quick)), &r.overrides)
                .unwrap_or_else(|e| panic!("row {}: {e:#}", r.name));
            // Every row trains the same task, at the paper's training radius, for the same steps with the same
            // seeds.
            let paper_task = shared::task::TaskConfig {
                d_th: 0.15,
                ..base.task.clone()
            };
            assert_eq!(c.task, paper_task, "{}", r.name);
            assert_eq!(
                c.learner.total_steps, base.learner.total_steps,
                "{}",
                r.name
            );
            assert_eq!(c.learner.seed, base.learner.seed, "{}", r.name);
            assert!(!r.name.contains(char::is_whitespace));
            assert!(r.overrides.iter().all(|o| !o.contains(char::is_whitespace)));
        }
        let lines = plan_lines(&list, 1);
        assert_eq!(lines.lines().count(), list.len());
        assert!(
            lines.contains(
                "es\ttask.d_th=0.15 learner.algo=crossq reward.name=es learner.her.enabled=true"
            ),
            "{lines}"
        );
    }

    #[test]
    fn rows_can_be_chosen_by_name_in_the_studys_order_and_an_unknown_name_is_refused_with_the_known_ones() {
        let chosen = select_rows(Some("her-sparse, hs")).unwrap();
        let names: Vec<&str> = chosen.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["hs", "her-sparse"]);
        assert_eq!(select_rows(None).unwrap().len(), rows().len());
        let err = select_rows(Some("hs,hsx")).unwrap_err().to_string();
        assert!(err.contains("'hsx'") && err.contains("her-sparse"), "{err}");
        assert!(select_rows(Some(",")).is_err());
    }

    #[test]
    fn seeds_after_the_first_train_in_their_own_directory_with_their_own_learner_seed() {
        let list = rows();
        let lines = plan_lines(&list, 3);
        assert_eq!(lines.lines().count(), 3 * list.len());
        let first: Vec<&str> = lines.lines().filter(|l| !l.starts_with("seed-")).collect();
        assert_eq!(first.join("\n") + "\n", plan_lines(&list, 1), "the first seed is the single-seed study");
        assert!(lines.lines().nth(1).unwrap().starts_with("seed-2/hs\t"), "row by row");
        let es2 = lines.lines().find(|l| l.starts_with("seed-2/es\t")).expect("seed 2 of row es");
        assert!(es2.ends_with(" learner.seed=2"), "{es2}");
        assert!(lines.lines().any(|l| l.starts_with("seed-3/fastrlap\t") && l.ends_with("learner.seed=3")));
        let quick = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/quick.toml");
        let overrides: Vec<String> = es2.split('\t').nth(1).unwrap().split(' ').map(String::from).collect();
        let c = Config::load(Some(Path::new(quick)), &overrides).unwrap();
        assert_eq!(c.learner.seed, 2);
        assert_eq!(seed_dir(Path::new("runs/study"), 1), Path::new("runs/study"));
        assert_eq!(seed_dir(Path::new("runs/study"), 2), Path::new("runs/study/seed-2"));
    }

    /// Writes `eval.json` files as `scripts/eval.sh` would, with a success rate that names the row and the run
    /// (raised by `shift`), and the classical controller's when `classical`.
    pub(crate) fn fake_evaluations(dir: &Path, shift: f64, classical: bool) {
        use shared::evaluation::{RunResult, protocol, to_json};
        let runs = protocol(&Config::default());
        let write = |out: PathBuf, settings: &[Setting], sr: f64| {
            let report = EvaluationReport {
                controller: "test".into(),
                runs: runs
                    .iter()
                    .filter(|r| settings.contains(&r.setting))
                    .enumerate()
                    .map(|(i, r)| RunResult {
                        run: r.clone(),
                        summary: Summary {
                            goals: 1000,
                            success_rate: sr + 0.01 * i as f64,
                            ae_mean: 0.1,
                            ae_std: 0.01,
                            spl: 0.8,
                            spl_rs: 0.9,
                            heading_error_mean: None,
                            stopped_share: None,
                            collision_rate: 0.0,
                            shielded_share: 0.0,
                        },
                        records: vec![],
                        trajectories: vec![],
                    })
                    .collect(),
                obstacles: false,
                shield: false,
            };
            std::fs::create_dir_all(&out).unwrap();
            std::fs::write(out.join("eval.json"), to_json(&report)).unwrap();
        };
        for (k, r) in rows().iter().enumerate() {
            let sr = 0.5 + 0.01 * k as f64 + shift;
            write(
                table_iii_dir(dir, &r.name),
                &[Setting::Seen, Setting::Unseen, Setting::Precision],
                sr,
            );
            write(benchmark_dir(dir, &r.name), &[Setting::Benchmark], sr);
        }
        if classical {
            write(benchmark_dir(dir, "classical"), &[Setting::Benchmark], 0.99);
        }
    }

    #[test]
    fn the_tables_hold_each_rows_runs_in_the_papers_columns() {
        let dir = std::env::temp_dir().join(format!("study-tables-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        fake_evaluations(&dir, 0.0, true);
        let report = assemble(&dir, &rows()).unwrap();
        assert_eq!(report.table_iii.len(), rows().len());
        assert_eq!(report.table_ii.len(), rows().len() + 1);
        let first = &report.table_iii[0];
        // Settings i and ii at 0.15 m: runs 0 (seed 9527), 1 and 2 (the two unseen seeds) of the protocol.
        assert_eq!(first.cells[0].0, 0.15);
        let sr: Vec<f64> = first.cells[0].1.iter().map(|s| s.success_rate).collect();
        assert!(
            (sr[0] - 0.50).abs() < 1e-12
                && (sr[1] - 0.51).abs() < 1e-12
                && (sr[2] - 0.52).abs() < 1e-12
        );
        // Setting iii at 0.10 m fills the same three columns from its own runs, not seed 10's.
        assert_eq!(first.cells[1].0, 0.10);
        assert!(first.cells[1].1.iter().all(|s| s.success_rate > 0.52));
        assert_eq!(report.table_ii.last().unwrap().summary.success_rate, 0.99);
        let md = markdown(&report);
        assert!(
            md.contains("| HS + CrossQ, HER with HS | 15 | 50 |"),
            "{md}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_results_name_the_row() {
        let dir = std::env::temp_dir().join(format!("study-missing-{}", std::process::id()));
        let err = assemble(&dir, &rows()).unwrap_err();
        assert!(format!("{err:#}").contains("row hs ("), "{err:#}");
    }
}
