//! `bridge-proc`: the command line of the robot bridge; the work is in the library.

use std::path::PathBuf;

use anyhow::{Result, bail};
use bridge_proc::config::BridgeConfig;
use bridge_proc::robot_state::Goal;
use clap::Parser;
use protocol::RunName;

#[derive(Parser, Debug)]
#[command(
    name = "bridge-proc",
    about = "Drives a ROS 1 or ROS 2 robot with the run's actor: robot state in, actions out, with safety stops"
)]
struct Cli {
    /// The run's namespace (services `maneuver/<run>/...`), shared with the actor.
    #[arg(long)]
    run: String,
    /// The bridge's TOML configuration (see docs/bridge.md); defaults: the RR100's ROS interface.
    #[arg(long)]
    config: Option<PathBuf>,
    /// A goal relative to the robot, "x,y" in metres, or "x,y,heading" (heading in rad) for a pose policy, driven
    /// to once the robot's state is known.
    #[arg(long, allow_hyphen_values = true)]
    goal: Option<String>,
    /// Print the resolved configuration as TOML and exit.
    #[arg(long)]
    print_config: bool,
}

fn parse_goal(text: &str) -> Result<Goal> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let parse = |v: &str, name: &str| -> Result<f64> {
        match v.parse::<f64>() {
            Ok(f) if f.is_finite() => Ok(f),
            _ => bail!("--goal {text:?}: {name} = {v:?} is not a finite number"),
        }
    };
    match parts[..] {
        [x, y] => Ok(Goal { position: [parse(x, "x")?, parse(y, "y")?], heading: None }),
        [x, y, heading] => Ok(Goal {
            position: [parse(x, "x")?, parse(y, "y")?],
            heading: Some(parse(heading, "heading")?),
        }),
        _ => bail!("--goal {text:?}: expected \"x,y\" in metres, or \"x,y,heading\" with the heading in rad"),
    }
}

fn main() -> Result<()> {
    protocol::signals::install();
    let cli = Cli::parse();
    let config = BridgeConfig::load(cli.config.as_deref())?;
    if cli.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    let goal = cli.goal.as_deref().map(parse_goal).transpose()?;
    let run = RunName::new(&cli.run)?;
    bridge_proc::control_loop::run(config, run, goal)
}
