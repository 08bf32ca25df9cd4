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
    protocol::signals::install();
    let cli = cli::Cli::parse();
    let result = match cli.command {
        cli::Command::Serve(args) => serve::run(args),
        cli::Command::BenchRoundtrip(args) => bench::run(args),
        cli::Command::BusyLoop => bench::busy_loop(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // What a stop signal interrupted (the opening of a service, say) is no failure: it was told to stop.
        Err(e) if protocol::signals::stop_requested().is_some() => {
            eprintln!(
                "actor-proc: stopped by {} while: {e:#}",
                protocol::signals::stop_requested().map_or("a signal", |s| s.name())
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("actor-proc: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
