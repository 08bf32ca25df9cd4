//! `sim-proc eval`: the paper's evaluation protocol ([`shared::evaluation::protocol`]) against a
//! controller in another process. The simulator steps one env per run of the protocol, publishes each
//! observation on the run's observation service and steps with the action that comes back
//! ([`RemoteController`]); the runner, the records and the reports are those of [`shared::evaluation`], so an
//! evaluation through the processes and one in process cannot disagree on what is counted.
//!
//! Writes into `--out`: `eval.md` (table III's layout and one line per run), `eval.json` (aggregates, one record
//! per goal, the first trajectories), `eval_config.toml` (the resolved config), and under `figures/` one
//! trajectory figure per run plus the training curves when `--training-csv` is given. Progress lines go to
//! stderr: the run under way, goals finished, SR so far, steps and speed; with `--progress bar` (or `auto` on a
//! terminal) a bar on the terminal shows the same and the ETA of the whole evaluation ([`shared::console`]).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use protocol::{ProtocolConfig, Role, RunName, RunNode, StepPorts};
use shared::config::Backend;
use shared::console::{self, EvalStatus, ProgressMode};
use shared::evaluation::{
    EvalRun, Progress, Setting, evaluate_with_progress, protocol, select, write_report,
};
use sim_proc::backend::AnyPlant;
use sim_proc::figures::{write_training_curves, write_trajectory_figures};
use sim_proc::remote_controller::{Deadlines, RemoteController};
use sim_proc::sim_config::SimConfig;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The run's namespace (services `maneuver/<run>/...`), shared with the controller process.
    #[arg(long)]
    pub run: String,
    /// Plant to evaluate on; default: `physics.backend` of the config.
    #[arg(long, value_enum)]
    pub backend: Option<Backend>,
    /// Settings to run, comma separated: i, ii, iii, iv, benchmark (default: all, in the paper's order).
    #[arg(long, value_delimiter = ',')]
    pub settings: Vec<String>,
    /// Directory of eval.md, eval.json, eval_config.toml and figures/.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// What is evaluated, as the report names it (e.g. "classical" or the policy file).
    #[arg(long, default_value = "controller")]
    pub controller: String,
    /// A run's training log; its curves are drawn into figures/training_curves.svg.
    #[arg(long, value_name = "FILE")]
    pub training_csv: Option<PathBuf>,
    /// Seconds to wait for a controller to attach before the first step.
    #[arg(long, default_value_t = 30.0)]
    pub connect_timeout: f64,
    /// Seconds to wait for one answer of an attached controller.
    #[arg(long, default_value_t = 10.0)]
    pub answer_timeout: f64,
    /// How progress is shown: `lines` (the progress lines on stderr), `bar` (also a bar redrawn on the
    /// terminal; scripts/eval.sh passes it when its stderr is one) or `auto` (a bar instead of the lines when
    /// stderr is a terminal). See `shared::console`.
    #[arg(long, value_enum, default_value_t = ProgressMode::Lines)]
    pub progress: ProgressMode,
}

/// Seconds between two progress lines within a run.
const PROGRESS_EVERY: Duration = Duration::from_secs(5);

fn seconds(flag: &str, value: f64) -> Result<Duration> {
    if !(value.is_finite() && value > 0.0) {
        bail!("{flag} {value}: must be a positive number of seconds");
    }
    Ok(Duration::from_secs_f64(value))
}

/// The protocol's runs for the settings asked for.
fn runs_of(sim: &SimConfig, settings: &[String]) -> Result<Vec<EvalRun>> {
    let all = protocol(&sim.config);
    if settings.is_empty() {
        return Ok(all);
    }
    let chosen = settings
        .iter()
        .map(|s| Setting::parse(s).context("--settings"))
        .collect::<Result<Vec<_>>>()?;
    Ok(select(all, &chosen))
}

pub fn run(sim: &SimConfig, args: &EvalArgs) -> Result<()> {
    console::init(args.progress, protocol::process::terminal_width);
    let run = RunName::new(&args.run)?;
    let backend = args.backend.unwrap_or(sim.backend);
    let runs = runs_of(sim, &args.settings)?;
    let deadlines = Deadlines {
        connect: seconds("--connect-timeout", args.connect_timeout)?,
        answer: seconds("--answer-timeout", args.answer_timeout)?,
    };
    let say = |m: &str| console::message(&format!("sim-proc [{}]: {m}", run.as_str()));
    // One env: the protocol's runs are sequential and each goal's record is the runner's.
    let protocol_config = ProtocolConfig {
        num_envs: 1,
        config_hash: None,
        ..ProtocolConfig::of_run(&sim.config)
    };
    let node = RunNode::open(&run, Role::Sim, &protocol_config)?;
    let ports = StepPorts::open(&node)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .context("cannot create the WaitSet")?;
    let _actions_guard = waitset.attach_notification(&ports.actions)?;

    say(&format!(
        "evaluating {:?} on {}: {} runs of {} steps; waiting up to {:.0} s for a controller",
        args.controller,
        backend.name(),
        runs.len(),
        sim.config.eval.steps_per_setting,
        deadlines.connect.as_secs_f64()
    ));
    let mut controller = RemoteController::connect(&node, &ports, &waitset, deadlines)?;
    say("controller attached");

    let started = Instant::now();
    let mut last_line = Instant::now();
    let mut run_started = Instant::now();
    let mut current_run = usize::MAX;
    // The newest line of the run under way, printed when the run ends if the clock did not print it.
    let mut pending: Option<String> = None;
    // For the bar: env steps of the runs before the one under way, of all runs, and their rate.
    let total_steps: u64 = runs.iter().map(|r| r.steps).sum();
    let mut steps_before = 0u64;
    let mut bar_rate = console::Rate::new();
    let mut on_goal = |p: &Progress| {
        if p.run_index != current_run {
            // The last line of a finished run, also on the terminal of a bar.
            if let Some(line) = pending.take() {
                console::message(&line);
            }
            current_run = p.run_index;
            run_started = Instant::now();
            steps_before = runs[..p.run_index.min(runs.len())]
                .iter()
                .map(|r| r.steps)
                .sum();
        }
        let rate = p.steps_done as f64 / run_started.elapsed().as_secs_f64().max(1e-9);
        let line = format!(
            "progress: run {}/{} {} seed {} d_th {:.2}{}: goals {} SR {:.1} % steps {}/{} ({:.0} steps/s)",
            p.run_index + 1,
            p.runs,
            p.run.setting.label(),
            p.run.seed,
            p.run.d_th,
            match p.run.heading_th {
                Some(h) => format!(" heading {h:.2}"),
                None => String::new(),
            },
            p.records.len(),
            100.0 * p.success_rate(),
            p.steps_done,
            p.run.steps,
            rate
        );
        if last_line.elapsed() >= PROGRESS_EVERY {
            last_line = Instant::now();
            console::line(&line);
            pending = None;
        } else {
            pending = Some(line);
        }
        if console::bar_due() {
            let steps = steps_before + p.steps_done;
            let status = EvalStatus {
                setting: p.run.setting.label(),
                seed: p.run.seed,
                run: p.run_index,
                runs: p.runs,
                goals: p.records.len(),
                max_goals: p.run.max_goals,
                success_rate: p.success_rate(),
                steps,
                total: total_steps,
                steps_per_s: bar_rate.update(steps),
            };
            console::bar(
                Some(steps as f64 / total_steps.max(1) as f64),
                &console::eval_text(&status),
            );
        }
    };
    let report = evaluate_with_progress(
        &args.controller,
        &sim.config,
        &runs,
        || {
            AnyPlant::new(backend, sim).map_err(|e| shared::Error::Invalid {
                what: format!("{} plant", backend.name()),
                message: e.to_string(),
            })
        },
        &mut controller,
        &mut on_goal,
    );
    // The bar gives way to the last line of the last run and the summary.
    console::clear();
    if let Some(line) = pending.take() {
        console::message(&line);
    }
    let report = match report {
        Ok(report) => report,
        Err(e) if controller.interrupted() => {
            say(&format!("stopped: {e}"));
            bail!("evaluation interrupted by a signal; no report written");
        }
        Err(e) => return Err(e).context("evaluation failed"),
    };
    let elapsed = started.elapsed().as_secs_f64();
    let steps = controller.steps();
    say(&format!(
        "{steps} steps in {elapsed:.1} s ({:.0} steps/s, mean round trip {} us)",
        steps as f64 / elapsed.max(1e-9),
        controller.mean_round_trip().as_micros()
    ));

    let (md, json) = write_report(&report, &args.out, "eval")?;
    let config_path = args.out.join("eval_config.toml");
    std::fs::write(&config_path, sim.to_toml())
        .with_context(|| format!("writing {}", config_path.display()))?;
    let figures_dir = args.out.join("figures");
    let mut figures = write_trajectory_figures(&report, &figures_dir)?;
    if let Some(csv) = &args.training_csv {
        // The curves are an extra: a run too short to have logged a row must not fail its evaluation.
        let out = figures_dir.join("training_curves.svg");
        match write_training_curves(csv, &out) {
            Ok(()) => figures.push(out),
            Err(e) => say(&format!("no training curves drawn: {e:#}")),
        }
    }
    print!("{}", std::fs::read_to_string(&md)?);
    say(&format!(
        "wrote {}, {}, {} and {} figures in {}",
        md.display(),
        json.display(),
        config_path.display(),
        figures.len(),
        figures_dir.display()
    ));
    Ok(())
}
