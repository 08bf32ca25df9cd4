//! `actor-proc`: policy inference over iceoryx2. Wiring only; see `serve` and `bench`.

mod bench;
mod brain;
mod classical;
mod cli;
mod policy_file;
mod serve;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    let result = match cli.command {
        cli::Command::Serve(args) => serve::run(args),
        cli::Command::BenchRoundtrip(args) => bench::run(args),
        cli::Command::BusyLoop => bench::busy_loop(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("actor-proc: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
