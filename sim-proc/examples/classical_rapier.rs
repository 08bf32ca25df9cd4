//! The classical controller (Reeds-Shepp path, pure pursuit) through the paper's evaluation protocol on either
//! backend, with the reports and the trajectory figures written to a directory:
//!
//! `cargo run --release -p sim-proc --example classical_rapier -- --backend rapier --steps 100000 --out DIR`

use std::path::PathBuf;

use anyhow::Result;
use clap::Parser;
use shared::classical::ClassicalController;
use shared::config::Backend;
use shared::evaluation::{evaluate, protocol, write_report};
use sim_proc::backend::AnyPlant;
use sim_proc::figures::write_trajectory_figures;
use sim_proc::sim_config::SimConfig;

#[derive(Parser)]
struct Args {
    #[arg(long, value_enum, default_value = "rapier")]
    backend: Backend,
    /// Env steps per setting (the paper: 100 000; default from eval.steps_per_setting).
    #[arg(long)]
    steps: Option<u64>,
    /// Run only the settings whose label contains this text, e.g. "seen" or "precision".
    #[arg(long)]
    only: Option<String>,
    /// Where the Markdown, JSON and SVG files go.
    #[arg(long)]
    out: PathBuf,
    /// Config overrides, section.key=value.
    #[arg(long = "set")]
    overrides: Vec<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let sim = SimConfig::load(None, &args.overrides)?;
    let config = &sim.config;
    let mut runs = protocol(config);
    if let Some(steps) = args.steps {
        runs.iter_mut().for_each(|r| r.steps = steps);
    }
    if let Some(only) = &args.only {
        runs.retain(|r| r.setting.label().contains(only.as_str()));
    }
    let mut controller = ClassicalController::from_config(config)?;
    let started = std::time::Instant::now();
    let report = evaluate(
        &format!("classical ({} plant)", args.backend.name()),
        config,
        &runs,
        || {
            AnyPlant::new(args.backend, &sim).map_err(|e| shared::Error::Invalid {
                what: "physics".into(),
                message: e.to_string(),
            })
        },
        &mut controller,
    )?;
    let elapsed = started.elapsed().as_secs_f64();
    let stem = format!("classical_{}", args.backend.name());
    let (md, json) = write_report(&report, &args.out, &stem)?;
    let figures = write_trajectory_figures(&report, &args.out)?;
    print!("{}", std::fs::read_to_string(&md)?);
    let steps: u64 = report
        .runs
        .iter()
        .map(|r| {
            r.records
                .iter()
                .map(|g| g.metrics.steps as u64)
                .sum::<u64>()
        })
        .sum();
    println!(
        "\n{steps} counted steps in {elapsed:.1} s ({:.0} steps/s); replans {:?}\nwrote {}, {} and {} figures",
        steps as f64 / elapsed,
        controller.replans(),
        md.display(),
        json.display(),
        figures.len()
    );
    Ok(())
}
