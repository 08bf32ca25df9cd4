//! `gateway-proc`: wires the command line to the side of the run this host is. See the crate doc.

use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use gateway_proc::{Gateway, learner_host, sim_host};
use shared::config::ConfigArgs;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Side {
    /// The host of the learner: listens on gateway.endpoint.
    Learner,
    /// A host of sims (or the robot's bridge) and their actor: connects to the learner host.
    Sims,
}

/// Carries this host's share of a run to and from the other hosts over zenoh (docs/hosts.md).
#[derive(Debug, Parser)]
#[command(name = "gateway-proc", version)]
struct Cli {
    /// Which side of the run this host is.
    #[arg(long, value_enum)]
    side: Side,
    /// This host's name in the run (letters, digits, '-', '_'), as the other hosts report it.
    #[arg(long)]
    host: String,
    /// The run's name, as given to the other processes on this host.
    #[arg(long)]
    run: String,
    #[command(flatten)]
    config: ConfigArgs,
}

fn main() -> ExitCode {
    protocol::signals::install();
    // zenoh's own log (why a link does not come up: an address, a certificate) when RUST_LOG asks for it.
    zenoh::try_init_log_from_env();
    let cli = Cli::parse();
    let result = cli
        .config
        .load()
        .map_err(anyhow::Error::from)
        .and_then(|config| Gateway::open(&cli.host, &cli.run, config))
        .and_then(|gateway| match cli.side {
            Side::Learner => learner_host::run(gateway),
            Side::Sims => sim_host::run(gateway),
        });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gateway-proc: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
