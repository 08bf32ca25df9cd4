//! The simulator process: wires the command line to the subcommands.

mod eval;
mod reward_grid;
mod train;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use shared::config::{Backend, ConfigArgs};
use sim_proc::backend::AnyPlant;
use sim_proc::bench::{self, BenchPlan};
use sim_proc::recorder::Recorder;
use sim_proc::sim_config::SimConfig;
use sim_proc::{action_file, replay, robustness, selection, study, study_seeds};

#[derive(Debug, Parser)]
#[command(
    name = "sim-proc",
    version,
    about = "The RR100 simulator of maneuvernet"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, clap::Args)]
struct ReplayArgs {
    /// Plant to replay on; default: `physics.backend` of the config.
    #[arg(long, value_enum)]
    backend: Option<Backend>,
    /// CSV of actions, one `a0,a1` per line in [-1, 1], no header.
    #[arg(long, value_name = "FILE")]
    actions: PathBuf,
    /// Write the episode as JSON Lines, one object per step from the state after reset.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Goal `x,y` (m, frame of the start pose) for the recorded distance and reward; default: the first goal
    /// of `task.seed`.
    #[arg(long, value_name = "X,Y", value_parser = parse_point, allow_hyphen_values = true)]
    goal: Option<[f64; 2]>,
    #[command(flatten)]
    config: ConfigArgs,
}

#[derive(Debug, clap::Args)]
struct BenchArgs {
    /// Only this backend; default: both.
    #[arg(long, value_enum)]
    backend: Option<Backend>,
    /// The N of the many-env cases (the single-env case always runs); default: `pipeline.num_envs` when it is
    /// above 1, else 4.
    #[arg(long)]
    envs: Option<usize>,
    /// Pool steps per run.
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    /// Runs per case; the median is printed.
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Seed of the random actions.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    config: ConfigArgs,
}

fn parse_point(text: &str) -> std::result::Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let parse = |s: &str| s.parse::<f64>().ok().filter(|v| v.is_finite());
    match parts.as_slice() {
        [x, y] => match (parse(x), parse(y)) {
            (Some(x), Some(y)) => Ok([x, y]),
            _ => Err(format!("{text:?} is not two finite numbers x,y")),
        },
        _ => Err(format!("{text:?} is not of the form x,y")),
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print a reward over a grid of goal offsets (robot frame) as CSV `dx,dy,reward`.
    RewardGrid {
        #[command(flatten)]
        grid: reward_grid::RewardGridArgs,
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Replay an action file open loop from reset (no goal termination) and optionally record the episode.
    Replay(ReplayArgs),
    /// Actions per second of each backend with 1 and N envs, medians of a few runs, one line per case.
    Bench(BenchArgs),
    /// Step N envs for training: observations to actor-proc, transitions and episodes to learner-proc.
    Train {
        #[command(flatten)]
        train: train::TrainArgs,
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Run the paper's evaluation protocol against a controller process on the run's observation / action
    /// services; write eval.md, eval.json and figures.
    Eval {
        #[command(flatten)]
        eval: eval::EvalArgs,
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// The robustness table's conditions (`plan`) and their assembly into robustness.md / .json (`table`);
    /// `scripts/robustness.sh` runs one evaluation per condition between the two.
    Robustness {
        #[command(subcommand)]
        step: RobustnessStep,
    },
    /// Choosing a run's exported policy among its last snapshots and their average on validation goals: the
    /// overrides of a candidate's validation evaluation (`plan`), the average of snapshots (`average`) and the
    /// comparison, which copies the best candidate into <run>/selected/ (`table`); `scripts/select.sh`
    /// evaluates each candidate between them.
    Selection {
        #[command(subcommand)]
        step: SelectionStep,
    },
    /// The rows of the reward and baseline study (`plan`) and their assembly into tables II and III
    /// (`table`); `scripts/study.sh` trains and evaluates each row between the two.
    Study {
        #[command(subcommand)]
        step: StudyStep,
    },
}

#[derive(Debug, Subcommand)]
enum StudyStep {
    /// Print one line per row and training seed: `dir<TAB>--set overrides` on top of configs/quick.toml, dir
    /// relative to the study directory (seed 1: `<row>`, seed k: `seed-<k>/<row>` with learner.seed=k).
    Plan {
        /// Training seeds per row.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
        seeds: u32,
        /// Only these rows (comma-separated names, as the plan prints them), in the study's order.
        #[arg(long, value_name = "NAME,...")]
        rows: Option<String>,
    },
    /// Read every row's eval/ and eval-benchmark/ under DIR (and DIR/seed-<k>/ for --seeds above 1) and write
    /// DIR/study.md and DIR/study.json.
    Table {
        /// The study directory (scripts/study.sh --out).
        #[arg(long, value_name = "DIR")]
        dir: PathBuf,
        /// Training seeds per row: above 1, each cell is the mean, spread and worst seed, and the tables say
        /// which differences between rows are established.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
        seeds: u32,
        /// Only these rows (the plan's --rows).
        #[arg(long, value_name = "NAME,...")]
        rows: Option<String>,
    },
    /// Print table III and the benchmark over several training seeds of one recipe: per cell the SR's mean,
    /// standard deviation and worst seed, from each seed's full-protocol evaluation (scripts/eval.sh).
    Seeds {
        /// One eval.json per training seed.
        #[arg(required = true, value_name = "EVAL_JSON")]
        evaluations: Vec<PathBuf>,
    },
}

#[derive(Debug, Subcommand)]
enum SelectionStep {
    /// Print the `--set` overrides of a snapshot's validation evaluation, one per line.
    Plan {
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Write the element-wise mean of snapshots as RUN/policies/average-<steps>-....safetensors and print
    /// its candidate name.
    Average {
        /// The run directory.
        #[arg(long, value_name = "DIR")]
        run: PathBuf,
        /// The snapshots' env steps, comma separated (RUN/policies/policy-<steps>.safetensors).
        #[arg(long, value_delimiter = ',', required = true)]
        snapshots: Vec<u64>,
    },
    /// Read RUN/selection/<candidate>/eval.json of every candidate, write RUN/selection.md and .json, and
    /// copy the best candidate and the run's config into RUN/selected/.
    Table {
        /// The run directory.
        #[arg(long, value_name = "DIR")]
        run: PathBuf,
        /// The run's config (its config.toml).
        #[command(flatten)]
        config: ConfigArgs,
    },
}

#[derive(Debug, Subcommand)]
enum RobustnessStep {
    /// Print one line per condition: `name<TAB>backend<TAB>--set overrides`, nominal first.
    Plan {
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Read DIR/robustness/<condition>/eval.json of every condition and write DIR/robustness.md and .json.
    Table {
        /// Directory holding robustness/<condition>/ and receiving the table.
        #[arg(long, value_name = "DIR")]
        dir: PathBuf,
        /// The config the conditions were planned with (the same as for `plan`).
        #[command(flatten)]
        config: ConfigArgs,
    },
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::RewardGrid { grid, config } => {
            reward_grid::write_grid(&config.load()?, &grid, &mut std::io::stdout().lock())
        }
        Command::Replay(args) => run_replay(&args),
        Command::Bench(args) => run_bench(&args),
        Command::Train { train, config } => train::run(&SimConfig::from_args(&config)?, &train),
        Command::Eval { eval, config } => eval::run(&SimConfig::from_args(&config)?, &eval),
        Command::Robustness { step } => run_robustness(step),
        Command::Selection { step } => run_selection(step),
        Command::Study { step } => run_study(step),
    }
}

fn run_selection(step: SelectionStep) -> Result<()> {
    match step {
        SelectionStep::Plan { config } => {
            print_out(&(selection::overrides(&config.load()?)?.join("\n") + "\n"))?
        }
        SelectionStep::Average { run, snapshots } => {
            print_out(&(selection::write_average(&run, &snapshots)? + "\n"))?
        }
        SelectionStep::Table { run, config } => {
            let chosen = selection::assemble(&config.load()?, &run)?;
            let selected = selection::write(&chosen, &run)?;
            print_out(&selection::markdown(&chosen))?;
            eprintln!(
                "sim-proc: wrote {}/selection.md and .json; the candidate {} is {}/policy.safetensors",
                run.display(),
                chosen.chosen,
                selected.display()
            );
        }
    }
    Ok(())
}

fn run_study(step: StudyStep) -> Result<()> {
    match step {
        StudyStep::Plan { seeds, rows } => {
            print_out(&study::plan_lines(&study::select_rows(rows.as_deref())?, seeds as usize))?
        }
        StudyStep::Table { dir, seeds: 1, rows } => {
            let report = study::assemble(&dir, &study::select_rows(rows.as_deref())?)?;
            let (md, json) = study::write(&report, &dir)?;
            print_out(&study::markdown(&report))?;
            eprintln!("sim-proc: wrote {} and {}", md.display(), json.display());
        }
        StudyStep::Seeds { evaluations } => {
            print_out(&study_seeds::protocol_markdown(&study_seeds::protocol_spread(&evaluations)?))?
        }
        StudyStep::Table { dir, seeds, rows } => {
            let rows = study::select_rows(rows.as_deref())?;
            let report = study_seeds::assemble(
                &dir,
                &rows,
                seeds as usize,
                study_seeds::first_learner_seed(&dir, &rows)?,
                study_seeds::REPLICATES,
            )?;
            let (md, json) = study_seeds::write(&report, &dir)?;
            print_out(&study_seeds::markdown(&report))?;
            eprintln!("sim-proc: wrote {} and {}", md.display(), json.display());
        }
    }
    Ok(())
}

fn run_robustness(step: RobustnessStep) -> Result<()> {
    match step {
        RobustnessStep::Plan { config } => {
            let config = SimConfig::from_args(&config)?.config;
            print_out(&robustness::plan_lines(&robustness::conditions(&config)))?;
        }
        RobustnessStep::Table { dir, config } => {
            let report = robustness::assemble(&SimConfig::from_args(&config)?.config, &dir)?;
            let (md, json) = robustness::write(&report, &dir)?;
            print_out(&robustness::markdown(&report))?;
            eprintln!("sim-proc: wrote {} and {}", md.display(), json.display());
        }
    }
    Ok(())
}

fn run_replay(args: &ReplayArgs) -> Result<()> {
    let sim = SimConfig::from_args(&args.config)?;
    let backend = args.backend.unwrap_or(sim.backend);
    let actions = action_file::read_actions(&args.actions)?;
    let goal = match args.goal {
        Some(goal) => goal,
        None => replay::default_goal(&sim.config)?,
    };
    let mut plant = AnyPlant::new(backend, &sim)?;
    let records = replay::replay(&mut plant, &sim.config, &actions, goal)?;
    if let Some(path) = &args.record {
        let mut recorder = Recorder::create(path)?;
        for record in &records {
            recorder.write(record)?;
        }
        recorder.finish()?;
    }
    let last = records
        .last()
        .expect("a replay records at least the reset state");
    eprintln!(
        "replayed {} actions on {}: x={:.4} y={:.4} yaw={:.4} distance={:.4}",
        actions.len(),
        backend.name(),
        last.x,
        last.y,
        last.yaw,
        last.distance
    );
    Ok(())
}

fn run_bench(args: &BenchArgs) -> Result<()> {
    let sim = SimConfig::from_args(&args.config)?;
    let many = args.envs.unwrap_or(match sim.config.pipeline.num_envs {
        n if n > 1 => n,
        _ => 4,
    });
    let mut env_counts = vec![1];
    if many > 1 {
        env_counts.push(many);
    }
    let plan = BenchPlan {
        backends: args
            .backend
            .map_or_else(|| vec![Backend::Rapier, Backend::Kinematic], |b| vec![b]),
        env_counts,
        steps: args.steps,
        repeats: args.repeats,
        seed: args.seed,
    };
    // The first failed write (a closed pipe) ends the output; it is the command's result.
    let mut written = Ok(());
    bench::run(&sim, &plan, |line| {
        if written.is_ok() {
            written = print_out(&format!("{line}\n"));
        }
    })?;
    written
}

/// Standard output that reports a closed pipe as an error instead of panicking as `print!` does.
fn print_out(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()?;
    Ok(())
}

fn main() -> ExitCode {
    protocol::signals::install();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if shared::console::is_broken_pipe(e.as_ref()) => ExitCode::SUCCESS,
        // What a stop signal interrupted (the opening of a service, say) is no failure: the process was told
        // to stop, and it did.
        Err(e) if protocol::signals::stop_requested().is_some() => {
            shared::console::clear();
            shared::console::message(&format!(
                "sim-proc: stopped by {} while: {e:#}",
                protocol::signals::stop_requested().map_or("a signal", |s| s.name())
            ));
            ExitCode::SUCCESS
        }
        Err(e) => {
            // On the terminal of a progress bar too (`sim-proc eval --progress bar`).
            shared::console::clear();
            shared::console::message(&format!("error: {e:#}"));
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parse_point;

    #[test]
    fn goals_parse_as_two_finite_numbers() {
        assert_eq!(parse_point("1.5,-2").unwrap(), [1.5, -2.0]);
        assert!(parse_point("1").unwrap_err().contains("x,y"));
        assert!(parse_point("1,nan").unwrap_err().contains("finite"));
    }
}
