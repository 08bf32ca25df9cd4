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
}

fn main() {
    let result = match Cli::parse().command {
        Command::Bench(args) if args.gemm_layouts => {
            learner_proc::bench::gemm_layouts(&args);
            Ok(())
        }
        Command::Bench(args) => {
            learner_proc::bench::run(&args).map(|r| learner_proc::bench::print(&r))
        }
        Command::Train(args) => learner_proc::serve::run(args),
    };
    // As `fn main() -> anyhow::Result<()>` reports it, and on the terminal of a progress bar too.
    if let Err(e) = result {
        shared::console::clear();
        shared::console::message(&format!("Error: {e:?}"));
        std::process::exit(1);
    }
}
