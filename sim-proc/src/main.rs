//! The simulator process: wires the command line to the subcommands.

mod reward_grid;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use shared::config::Config;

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

/// How every subcommand gets its configuration: defaults, then a TOML file, then `--set` overrides.
#[derive(Debug, Clone, clap::Args)]
struct ConfigArgs {
    /// TOML configuration file; missing keys take their defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Override one key, e.g. `--set task.d_th=0.1` (repeatable; applied after the file).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
}

impl ConfigArgs {
    fn load(&self) -> Result<Config> {
        Ok(Config::load(self.config.as_deref(), &self.set)?)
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
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::RewardGrid { grid, config } => {
            reward_grid::write_grid(&config.load()?, &grid, &mut std::io::stdout().lock())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
