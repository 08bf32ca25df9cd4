//! The study over several training seeds: each cell of tables II and III as the mean, standard deviation and
//! worst seed, and which differences between rows the seeds and goals establish.
//!
//! The single-seed tables ([`crate::study`]) show one draw per row; a difference of a few points between two
//! rows may be the seed. This module reads every seed's rows ([`study::seed_dir`]), gives each cell its
//! [`Spread`], and for three headline metrics (SR at 0.15 m and at 0.10 m over settings i-iii, the benchmark's
//! SR) ranks the rows and names, per row, the rows it is established above by the hierarchical bootstrap of
//! [`crate::spread`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use shared::evaluation::write_markdown_and_json;
use shared::metrics::Summary;

use crate::spread::{self, Difference, Outcome, RowOutcomes, Spread};
use crate::study::{self, StudyReport, StudyRow, TableIiRow};

/// Bootstrap replicates per row and metric of the study's tables.
pub const REPLICATES: usize = 2000;

/// SR, AE and SPL of one cell over the seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpreadCell {
    pub success_rate: Spread,
    pub ae_mean: Spread,
    pub spl: Spread,
    pub goals: Spread,
}

impl SpreadCell {
    fn of(summaries: &[Summary]) -> SpreadCell {
        let of = |f: fn(&Summary) -> f64| Spread::of(&summaries.iter().map(f).collect::<Vec<_>>());
        SpreadCell {
            success_rate: of(|s| s.success_rate),
            ae_mean: of(|s| s.ae_mean),
            spl: of(|s| s.spl),
            goals: of(|s| s.goals as f64),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedsTableIiiRow {
    pub name: String,
    pub label: String,
    /// (d_th, [Seen, Unseen 1, Unseen 2]).
    pub cells: Vec<(f64, [SpreadCell; 3])>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedsTableIiRow {
    pub name: String,
    pub label: String,
    pub cell: SpreadCell,
}

/// One row in the ranking of a metric, with the rows it is established above.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ranked {
    pub name: String,
    pub mean: f64,
    /// (row, difference with its 95 % interval) for every row ranked below this one.
    pub against_lower: Vec<(String, Difference)>,
}

impl Ranked {
    fn established_above(&self) -> impl Iterator<Item = &str> {
        self.against_lower.iter().filter(|(_, d)| d.established()).map(|(n, _)| n.as_str())
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricRanking {
    pub metric: String,
    /// Best first.
    pub rows: Vec<Ranked>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedsReport {
    /// The learner seeds, in the order of the seed directories.
    pub learner_seeds: Vec<u64>,
    pub eval_steps: u64,
    pub table_iii: Vec<SeedsTableIiiRow>,
    pub table_ii: Vec<SeedsTableIiRow>,
    pub classical: TableIiRow,
    pub rankings: Vec<MetricRanking>,
    pub replicates: usize,
}

/// The learner seed the first training seed's rows ran with: from the first row's config.toml, else the
/// default config's.
pub fn first_learner_seed(dir: &Path, rows: &[StudyRow]) -> Result<u64> {
    let Some(first) = rows.first().map(|r| r.name.clone()) else {
        bail!("a study needs at least one row");
    };
    let path = dir.join(first).join("config.toml");
    if !path.exists() {
        return Ok(shared::config::Config::default().learner.seed);
    }
    Ok(shared::config::Config::load(Some(&path), &[])
        .with_context(|| format!("reading the learner seed of {}", path.display()))?
        .learner
        .seed)
}

/// Reads `seeds` training seeds' rows under `dir` (and the classical controller once); fails naming the seed
/// directory and row whose results are missing.
pub fn assemble(
    dir: &Path,
    rows: &[StudyRow],
    seeds: usize,
    base_learner_seed: u64,
    replicates: usize,
) -> Result<SeedsReport> {
    if seeds < 2 {
        bail!("a study over seeds needs at least 2 (got {seeds}); `sim-proc study table` reads one");
    }
    let per_seed: Vec<StudyReport> = (1..=seeds)
        .map(|k| study::assemble_rows(&study::seed_dir(dir, k), rows).with_context(|| format!("training seed {k}")))
        .collect::<Result<_>>()?;
    let eval_steps = per_seed[0].eval_steps;
    if let Some((k, other)) = per_seed.iter().enumerate().find(|(_, r)| r.eval_steps != eval_steps) {
        bail!(
            "training seed {} was evaluated with {} env steps per run, seed 1 with {eval_steps}: evaluate every seed \
             with the same --eval-steps",
            k + 1,
            other.eval_steps
        );
    }
    let names: Vec<String> = rows.iter().map(|r| r.name.clone()).collect();
    let mut table_iii = Vec::new();
    let mut table_ii = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let first = &per_seed[0].table_iii[i];
        let mut cells = Vec::new();
        for (c, (d_th, _)) in first.cells.iter().enumerate() {
            let column = |j: usize| -> Result<SpreadCell> {
                let summaries = per_seed
                    .iter()
                    .enumerate()
                    .map(|(k, r)| match r.table_iii[i].cells.get(c) {
                        Some((d, three)) if d == d_th => Ok(three[j]),
                        _ => bail!("row {name}: training seed {} has no run at d_th {d_th}", k + 1),
                    })
                    .collect::<Result<Vec<_>>>()?;
                Ok(SpreadCell::of(&summaries))
            };
            cells.push((*d_th, [column(0)?, column(1)?, column(2)?]));
        }
        table_iii.push(SeedsTableIiiRow {
            name: name.clone(),
            label: first.label.clone(),
            cells,
        });
        let summaries: Vec<Summary> = per_seed.iter().map(|r| r.table_ii[i].summary).collect();
        table_ii.push(SeedsTableIiRow {
            name: name.clone(),
            label: per_seed[0].table_ii[i].label.clone(),
            cell: SpreadCell::of(&summaries),
        });
    }
    let outcomes_iii = |d_th: f64| -> Vec<RowOutcomes> {
        (0..names.len())
            .map(|i| {
                per_seed
                    .iter()
                    .map(|r| {
                        r.table_iii[i]
                            .cells
                            .iter()
                            .filter(|(d, _)| (d - d_th).abs() < 1e-9)
                            .flat_map(|(_, three)| three.iter().map(|s| Outcome::of_rate(s.goals, s.success_rate)))
                            .collect()
                    })
                    .collect()
            })
            .collect()
    };
    let outcomes_benchmark: Vec<RowOutcomes> = (0..names.len())
        .map(|i| {
            per_seed
                .iter()
                .map(|r| {
                    let s = r.table_ii[i].summary;
                    vec![Outcome::of_rate(s.goals, s.success_rate)]
                })
                .collect()
        })
        .collect();
    let mut rankings = Vec::new();
    for (metric, outcomes) in [
        ("SR at d_th 0.15 m, mean of settings i-iii".to_string(), outcomes_iii(0.15)),
        ("SR at d_th 0.10 m, mean of settings i-iii".to_string(), outcomes_iii(0.10)),
        ("SR on the table-II benchmark".to_string(), outcomes_benchmark),
    ] {
        if outcomes.iter().any(|row| row.iter().any(|runs| runs.is_empty())) {
            continue;
        }
        rankings.push(rank(metric, &names, &outcomes, replicates));
    }
    Ok(SeedsReport {
        learner_seeds: (1..=seeds).map(|k| study::training_seed(k).unwrap_or(base_learner_seed)).collect(),
        eval_steps,
        table_iii,
        table_ii,
        classical: study::classical_row(dir)?,
        rankings,
        replicates,
    })
}

fn rank(metric: String, names: &[String], outcomes: &[RowOutcomes], replicates: usize) -> MetricRanking {
    let mut rng = spread::study_rng();
    let replicates: Vec<Vec<f64>> =
        outcomes.iter().map(|o| spread::bootstrap_replicates(o, replicates, &mut rng)).collect();
    let mut order: Vec<usize> = (0..names.len()).collect();
    order.sort_by(|&a, &b| spread::metric(&outcomes[b]).total_cmp(&spread::metric(&outcomes[a])));
    let rows = order
        .iter()
        .enumerate()
        .map(|(place, &a)| Ranked {
            name: names[a].clone(),
            mean: spread::metric(&outcomes[a]),
            against_lower: order[place + 1..]
                .iter()
                .map(|&b| {
                    let d = spread::compare(&outcomes[a], &replicates[a], &outcomes[b], &replicates[b]);
                    (names[b].clone(), d)
                })
                .collect(),
        })
        .collect();
    MetricRanking { metric, rows }
}

/// A success-rate spread as "mean (std; worst)" in percent.
fn sr_cell(s: &Spread) -> String {
    format!("{:.1} ({:.1}; {:.0})", 100.0 * s.mean, 100.0 * s.std, 100.0 * s.min)
}

/// Both tables and the rankings in Markdown.
pub fn markdown(report: &SeedsReport) -> String {
    let mut out = String::new();
    let seeds = report.learner_seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ");
    let _ = writeln!(
        out,
        "# Tables II and III over {} training seeds\n\n\
         Every row trained in-process on the kinematic plant from configs/quick.toml with its overrides \
         (`sim-proc study plan`), once per learner seed ({seeds}); {} env steps per evaluation run; deterministic \
         policies. SR cells: mean over the seeds (standard deviation, n - 1; worst seed), in percent; AE and SPL: \
         mean over the seeds.\n",
        report.learner_seeds.len(),
        report.eval_steps
    );
    let _ = writeln!(out, "## Table III: settings (i)-(iii) on the training plant (kinematic)\n");
    let _ = writeln!(out, "{}", study::table_header(&["training", "d_th (cm)"], &["SR %", "AE m", "SPL"], &[]));
    for row in &report.table_iii {
        for (d_th, three) in &row.cells {
            let _ = write!(out, "| {} | {:.0} |", row.label, 100.0 * d_th);
            for c in three {
                let _ = write!(out, " {} | {:.2} | {:.2} |", sr_cell(&c.success_rate), c.ae_mean.mean, c.spl.mean);
            }
            out.push('\n');
        }
    }
    let _ = writeln!(out, "\n## Table II: the benchmark (seed 10, continual goals, d_th 0.15 m) on rapier\n");
    let _ = writeln!(out, "| method | SR % | AE m | SPL | goals |");
    let _ = writeln!(out, "|---|---|---|---|---|");
    for row in &report.table_ii {
        let c = &row.cell;
        let _ = writeln!(
            out,
            "| {} | {} | {:.2} | {:.2} | {:.0} |",
            row.label,
            sr_cell(&c.success_rate),
            c.ae_mean.mean,
            c.spl.mean,
            c.goals.mean
        );
    }
    let s = &report.classical.summary;
    let _ = writeln!(
        out,
        "| {} (no training seed) | {:.1} | {:.2} | {:.2} | {} |",
        report.classical.label,
        100.0 * s.success_rate,
        s.ae_mean,
        s.spl,
        s.goals
    );
    let _ = writeln!(
        out,
        "\n## Which differences are established\n\n\
         Per metric, the rows from best to worst, and the rows each is established above: the central 95 % of \
         {} hierarchical bootstrap replicates of the difference (training seeds drawn with replacement, then each \
         drawn seed's goals) excludes zero. A row not named under a better one is not established below it.\n",
        report.replicates
    );
    for ranking in &report.rankings {
        let _ = writeln!(out, "### {}\n\n| row | SR % | established above |\n|---|---|---|", ranking.metric);
        for r in &ranking.rows {
            let above: Vec<&str> = r.established_above().collect();
            let above = if above.is_empty() { "none".to_string() } else { above.join(", ") };
            let _ = writeln!(out, "| {} | {:.1} | {above} |", r.name, 100.0 * r.mean);
        }
        out.push('\n');
    }
    out
}

/// Table III and the benchmark of one recipe trained with several seeds, each policy evaluated with the whole
/// protocol (`scripts/eval.sh` with every setting): the quick preset's seeds in the README's status table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProtocolSpread {
    pub evaluations: Vec<PathBuf>,
    /// (d_th, [Seen, Unseen 1, Unseen 2]) of settings (i)-(iii).
    pub cells: Vec<(f64, [SpreadCell; 3])>,
    /// The table-II benchmark, when every evaluation ran it.
    pub benchmark: Option<SpreadCell>,
}

/// Reads each `eval.json` (one per training seed) into the spread of every cell; the evaluations must hold the
/// same runs of settings (i)-(iii).
pub fn protocol_spread(paths: &[PathBuf]) -> Result<ProtocolSpread> {
    if paths.len() < 2 {
        bail!("a spread over seeds needs the evaluations of at least 2 training seeds (got {})", paths.len());
    }
    let mut tables = Vec::new();
    let mut benchmarks = Vec::new();
    for path in paths {
        let report = study::read_report(path, "a training seed's evaluation")?;
        tables.push(study::table_iii_row("", &report, path)?);
        let bench: Vec<Summary> = report
            .runs
            .iter()
            .filter(|r| r.run.setting == shared::evaluation::Setting::Benchmark)
            .map(|r| r.summary)
            .collect();
        benchmarks.push(bench.first().copied());
    }
    let radii: Vec<f64> = tables[0].cells.iter().map(|(d, _)| *d).collect();
    for (path, table) in paths.iter().zip(&tables) {
        let these: Vec<f64> = table.cells.iter().map(|(d, _)| *d).collect();
        if these != radii {
            bail!(
                "{} has settings i-iii at d_th {these:?} m, {} at {radii:?} m: evaluate every seed with the same \
                 protocol",
                path.display(),
                paths[0].display()
            );
        }
    }
    let cells = radii
        .iter()
        .enumerate()
        .map(|(c, d_th)| {
            let column = |j: usize| SpreadCell::of(&tables.iter().map(|t| t.cells[c].1[j]).collect::<Vec<_>>());
            (*d_th, [column(0), column(1), column(2)])
        })
        .collect();
    let benchmark = benchmarks.iter().copied().collect::<Option<Vec<Summary>>>().map(|b| SpreadCell::of(&b));
    Ok(ProtocolSpread {
        evaluations: paths.to_vec(),
        cells,
        benchmark,
    })
}

/// The spread in Markdown: per cell the SR's mean (standard deviation; worst seed) and the mean SPL.
pub fn protocol_markdown(spread: &ProtocolSpread) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Over {} training seeds; SR %: mean (standard deviation, n - 1; worst seed); SPL: mean.\n",
        spread.evaluations.len()
    );
    let tail: &[&str] = if spread.benchmark.is_some() { &["benchmark SR %", "benchmark SPL"] } else { &[] };
    let _ = writeln!(out, "{}", study::table_header(&["d_th (cm)"], &["SR %", "SPL"], tail));
    for (i, (d_th, three)) in spread.cells.iter().enumerate() {
        let _ = write!(out, "| {:.0} |", 100.0 * d_th);
        for c in three {
            let _ = write!(out, " {} | {:.2} |", sr_cell(&c.success_rate), c.spl.mean);
        }
        match (&spread.benchmark, i) {
            (Some(b), 0) => {
                let _ = write!(out, " {} | {:.2} |", sr_cell(&b.success_rate), b.spl.mean);
            }
            (Some(_), _) => out.push_str(" | |"),
            (None, _) => {}
        }
        out.push('\n');
    }
    out
}

/// Writes `study.md` and `study.json` into `dir` and returns their paths.
pub fn write(report: &SeedsReport, dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let text = serde_json::to_string_pretty(report).context("study report as JSON")?;
    Ok(write_markdown_and_json(dir, "study", &markdown(report), &text)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::tests::fake_evaluations;

    #[test]
    fn each_cell_spreads_over_the_seeds_and_far_apart_rows_are_established() {
        let dir = std::env::temp_dir().join(format!("study-seeds-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // Seed k raises every rate by 0.02 (k - 1); rows are 0.01 apart, the last row 0.11 above the first.
        for k in 1..=3 {
            fake_evaluations(&study::seed_dir(&dir, k), 0.02 * (k - 1) as f64, k == 1);
        }
        let report = assemble(&dir, &study::rows(), 3, 9527, 200).unwrap();
        assert_eq!(report.learner_seeds, vec![9527, 2, 3]);
        let hs = &report.table_iii[0];
        assert_eq!(hs.name, "hs");
        let seen = &hs.cells[0].1[0].success_rate;
        assert_eq!(seen.values.len(), 3);
        assert!((seen.mean - 0.52).abs() < 1e-9 && (seen.std - 0.02).abs() < 1e-9 && (seen.min - 0.50).abs() < 1e-9);
        assert_eq!(report.table_ii.len(), study::rows().len());
        assert_eq!(report.classical.summary.success_rate, 0.99);
        assert_eq!(report.rankings.len(), 3);
        let benchmark = &report.rankings[2];
        assert_eq!(benchmark.rows[0].name, "fastrlap", "the last row has the highest fake rate");
        // 1000 goals per run: 11 points apart is established, 1 point is not.
        let top = &benchmark.rows[0];
        assert!(top.established_above().any(|n| n == "hs"), "{top:?}");
        let next = &top.against_lower[0];
        assert!(!next.1.established(), "{next:?}");
        let md = markdown(&report);
        assert!(md.contains("| HS + CrossQ, HER with HS | 15 | 52.0 (2.0; 50) |"), "{md}");
        assert!(md.contains("### SR on the table-II benchmark"), "{md}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_protocols_of_several_seeds_spread_per_cell() {
        let dir = std::env::temp_dir().join(format!("protocol-seeds-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // Row k's table-III evaluation of the fake study is a full protocol's settings i-iii; two of them, 0.01 apart.
        fake_evaluations(&dir, 0.0, false);
        let paths: Vec<PathBuf> =
            ["hs", "hs-no-her"].iter().map(|r| study::table_iii_dir(&dir, r).join("eval.json")).collect();
        let spread = protocol_spread(&paths).unwrap();
        assert_eq!(spread.cells.len(), 2);
        let seen = &spread.cells[0].1[0].success_rate;
        assert!((seen.mean - 0.505).abs() < 1e-9 && (seen.min - 0.50).abs() < 1e-9, "{seen:?}");
        assert!(spread.benchmark.is_none(), "the table-III evaluations ran no benchmark");
        let md = protocol_markdown(&spread);
        assert!(md.contains("| 15 | 50.5 (0.7; 50) | 0.80 |"), "{md}");
        let one = protocol_spread(&paths[..1]).unwrap_err();
        assert!(format!("{one:#}").contains("at least 2"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_seed_is_named_and_one_seed_is_refused() {
        let dir = std::env::temp_dir().join(format!("study-seeds-missing-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        fake_evaluations(&dir, 0.0, true);
        let err = format!("{:#}", assemble(&dir, &study::rows(), 2, 9527, 200).unwrap_err());
        assert!(err.contains("training seed 2") && err.contains("seed-2"), "{err}");
        assert!(format!("{:#}", assemble(&dir, &study::rows(), 1, 9527, 200).unwrap_err()).contains("at least 2"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
