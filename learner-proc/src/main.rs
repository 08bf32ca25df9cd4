//! The learner process's command line; each subcommand lives in its own module.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "learner-proc",
    about = "maneuvernet learner: CrossQ / SAC training, checkpoints, benchmarks"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Gradient steps per second of CrossQ on synthetic batches, with the time split.
    Bench(learner_proc::bench::BenchArgs),
    /// Train with sim-proc and actor-proc over iceoryx2 (or the serial loop with --in-process).
    Train(learner_proc::serve::TrainArgs),
    /// Take a run directory's decisions before a run starts (refuse another run's directory, a resume the
    /// checkpoint refuses), write its config.toml once, atomically, and print the config's hash.
    Prepare(learner_proc::run_dir::PrepareArgs),
}

fn main() {
    protocol::signals::install();
    let result = match Cli::parse().command {
        Command::Bench(args) if args.gemm_layouts => {
            learner_proc::bench::gemm_layouts(&args);
            Ok(None)
        }
        Command::Bench(args) => learner_proc::bench::run(&args).map(|r| {
            learner_proc::bench::print(&r);
            None
        }),
        Command::Train(args) => learner_proc::serve::run(args),
        Command::Prepare(args) => learner_proc::run_dir::prepare(args).map(|()| None),
    };
    match result {
        Ok(None) => {}
        // A run stopped before its end (its checkpoint and policy written): the status a shell gives a
        // command the signal ended, so that a script tells it from a run that reached its total_steps.
        Ok(Some(signal)) => std::process::exit(signal.exit_code()),
        // As `fn main() -> anyhow::Result<()>` reports it, and on the terminal of a progress bar too.
        Err(e) => {
            shared::console::clear();
            shared::console::message(&format!("Error: {e:?}"));
            std::process::exit(1);
        }
    }
}
