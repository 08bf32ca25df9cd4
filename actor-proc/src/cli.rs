//! The command line of `actor-proc`: serving a run, or measuring the observation -> action round trip.
//!
//! Defaults are the paper's values: actor 2 x 256 with BatchRenorm (eps 1e-3), log_std clipped to
//! [-20, 2], seed 9527.

use std::path::PathBuf;

use anyhow::Result;
use clap::{ArgGroup, Args, Parser, Subcommand};
use protocol::{ACTION_LEN, ProtocolConfig};
use shared::config::{Config, ConfigArgs};
use shared::features::InputFeatures;
use shared::observation::ObservationLayout;
use shared::policy::{PolicyArch, PolicyLayout};

/// The paper's actor: 2 x 256.
pub const DEFAULT_HIDDEN: &str = "256,256";
/// The paper's BatchRenorm eps.
pub const DEFAULT_BN_EPS: f32 = 1e-3;
/// The paper's log_std clip.
pub const DEFAULT_LOG_STD_MIN: f32 = -20.0;
pub const DEFAULT_LOG_STD_MAX: f32 = 2.0;
/// The paper's training seed.
pub const DEFAULT_SEED: u64 = 9527;

#[derive(Parser, Debug)]
#[command(
    name = "actor-proc",
    about = "Policy inference over iceoryx2: observations in, actions out"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Answer the run's observations with actions until SIGINT / SIGTERM.
    Serve(ServeArgs),
    /// Measure observation -> action round trips through iceoryx2 against a spawned `actor-proc serve`.
    BenchRoundtrip(BenchArgs),
    /// Spin until killed: the benchmark's stand-in for other work on the machine.
    #[command(hide = true)]
    BusyLoop,
}

/// The policy network the actor runs over the paper's observation (ignored with --policy: the file says; with
/// --config the run's config says).
#[derive(Args, Debug, Clone)]
pub struct NetArgs {
    /// Hidden widths of the actor, comma separated.
    #[arg(long, default_value = DEFAULT_HIDDEN, value_delimiter = ',')]
    pub hidden: Vec<usize>,
    /// No BatchRenorm (the SAC baseline's actor).
    #[arg(long)]
    pub no_batch_norm: bool,
    #[arg(long, default_value_t = DEFAULT_BN_EPS)]
    pub bn_eps: f32,
    #[arg(long, default_value_t = DEFAULT_LOG_STD_MIN, allow_hyphen_values = true)]
    pub log_std_min: f32,
    #[arg(long, default_value_t = DEFAULT_LOG_STD_MAX, allow_hyphen_values = true)]
    pub log_std_max: f32,
    /// What the network sees of an observation: raw (the paper), egocentric or egocentric_near
    /// (`learner.input_features`).
    #[arg(long, default_value = "raw", value_enum)]
    pub features: InputFeatures,
}

impl NetArgs {
    pub fn layout(&self) -> Result<PolicyLayout> {
        let observation = ObservationLayout::paper();
        Ok(PolicyLayout::new(PolicyArch {
            obs_dim: self.features.dim(&observation),
            observation: Some(observation),
            features: self.features,
            action_dim: ACTION_LEN,
            hidden: self.hidden.clone(),
            batch_norm: !self.no_batch_norm,
            bn_eps: self.bn_eps,
            log_std_min: self.log_std_min,
            log_std_max: self.log_std_max,
        })?)
    }

    /// The same flags, for a child process.
    pub fn to_args(&self) -> Vec<String> {
        let hidden: Vec<String> = self.hidden.iter().map(|h| h.to_string()).collect();
        let mut args = vec![
            "--hidden".into(),
            hidden.join(","),
            "--bn-eps".into(),
            self.bn_eps.to_string(),
            "--log-std-min".into(),
            self.log_std_min.to_string(),
            "--log-std-max".into(),
            self.log_std_max.to_string(),
            "--features".into(),
            self.features.name().into(),
        ];
        if self.no_batch_norm {
            args.push("--no-batch-norm".into());
        }
        args
    }
}

/// The run and its service sizes (must match every other process of the run).
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// The run's namespace: services `<service root>/<run>/...`.
    #[arg(long)]
    pub run: String,
    /// The root of the run's service names (`pipeline.service_root`).
    #[arg(long, default_value_t = ProtocolConfig::default().service_root)]
    pub service_root: String,
    /// Envs per observation batch.
    #[arg(long, default_value_t = ProtocolConfig::default().num_envs)]
    pub num_envs: usize,
    /// Observation / action batches a receiver may have queued.
    #[arg(long, default_value_t = ProtocolConfig::default().step_buffer)]
    pub step_buffer: usize,
    /// Without observations for this long, check for a dead simulator.
    #[arg(long, default_value_t = ProtocolConfig::default().peer_timeout_ms)]
    pub peer_timeout_ms: u64,
}

impl RunArgs {
    pub fn protocol(&self) -> ProtocolConfig {
        ProtocolConfig {
            num_envs: self.num_envs,
            step_buffer: self.step_buffer,
            peer_timeout_ms: self.peer_timeout_ms,
            service_root: self.service_root.clone(),
            ..ProtocolConfig::default()
        }
    }
}

#[derive(Args, Debug)]
#[command(group(
    ArgGroup::new("set_by_the_config")
        .multiple(true)
        .args([
            "hidden", "no_batch_norm", "bn_eps", "log_std_min", "log_std_max", "num_envs", "seed", "service_root"
        ])
        .conflicts_with("config")
))]
pub struct ServeArgs {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub net: NetArgs,
    /// The run's config: the actor network (learner.algo and its actor_width / actor_layers / brn_eps,
    /// learner.log_std_*), pipeline.num_envs, pipeline.service_root and learner.seed come from it, so they match
    /// the learner's and the simulator's; the flags that set the same values are refused with `--config`.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Always act with tanh(mean) (evaluation); otherwise only batches flagged deterministic are.
    #[arg(long)]
    pub deterministic: bool,
    /// Drive with an exported policy file instead of the learner's weights.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Answer with the classical controller (Reeds-Shepp path, pure pursuit; `[classical]` and `[robot]` of the
    /// config) instead of a policy: the evaluation baseline, on the same services.
    #[arg(long, conflicts_with_all = [
        "policy", "hidden", "no_batch_norm", "bn_eps", "log_std_min", "log_std_max"
    ])]
    pub classical: bool,
    /// Seed of the random actions and the exploration noise.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Keep this process's counters (batches answered, weights read, torn reads) in FILE, rewritten in place.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<PathBuf>,
    /// Run under SCHED_FIFO at this priority (1-49; 0: the default scheduler), as `pipeline.realtime_priority`
    /// of the config does; needs CAP_SYS_NICE or an rtprio limit (see `protocol::process`).
    #[arg(long, value_name = "N")]
    pub realtime_priority: Option<u8>,
}

/// What the actor runs with, from the flags or from the run's config.
pub struct Resolved {
    pub protocol: ProtocolConfig,
    pub arch: PolicyArch,
    pub seed: u64,
    /// SCHED_FIFO priority, 0 for the default scheduler.
    pub realtime_priority: u8,
}

impl ServeArgs {
    /// The run's config (defaults, the file, the overrides): what the classical controller is built from.
    pub fn load_config(&self) -> Result<Config> {
        Ok(self.config.load()?)
    }

    pub fn resolve(&self) -> Result<Resolved> {
        if self.config.is_empty() {
            return Ok(Resolved {
                protocol: self.run.protocol(),
                arch: self.net.layout()?.arch,
                seed: self.seed,
                realtime_priority: self.realtime_priority.unwrap_or(0),
            });
        }
        let config = self.load_config()?;
        let learner = &config.learner;
        let flags = self.run.protocol();
        Ok(Resolved {
            protocol: ProtocolConfig {
                step_buffer: flags.step_buffer,
                peer_timeout_ms: flags.peer_timeout_ms,
                ..ProtocolConfig::of_run(&config)
            },
            arch: PolicyArch::from_config(&config),
            seed: learner.seed,
            realtime_priority: self
                .realtime_priority
                .unwrap_or(config.pipeline.realtime_priority),
        })
    }
}

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Measured round trips.
    #[arg(long, default_value_t = 20_000)]
    pub iterations: usize,
    /// Round trips before measuring (after the actor has the weights).
    #[arg(long, default_value_t = 2_000)]
    pub warmup: usize,
    /// Envs per observation batch.
    #[arg(long, default_value_t = 1)]
    pub num_envs: usize,
    /// Busy-loop processes running beside each measurement, comma-separated: one measurement per entry (0: the
    /// machine as it is; the number of cores: a busy machine). Each is in a session of its own, as other work on
    /// the machine would be, on the default scheduler.
    #[arg(long, value_delimiter = ',', default_values_t = [0, 2])]
    pub busy_processes: Vec<usize>,
    /// This process (the sim's side) and the spawned actor run under SCHED_FIFO at this priority (0: the
    /// default scheduler); the busy processes stay on the default scheduler.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub realtime_priority: u8,
    #[command(flatten)]
    pub net: NetArgs,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn serve(args: &[&str]) -> Result<ServeArgs, clap::Error> {
        let mut argv = vec!["actor-proc", "serve", "--run", "r"];
        argv.extend_from_slice(args);
        Cli::try_parse_from(argv).map(|cli| match cli.command {
            Command::Serve(args) => args,
            Command::BenchRoundtrip(_) | Command::BusyLoop => unreachable!(),
        })
    }

    #[test]
    fn defaults_are_the_papers_actor() {
        let resolved = serve(&[]).unwrap().resolve().unwrap();
        assert_eq!(resolved.arch.hidden, vec![256, 256]);
        assert!(resolved.arch.batch_norm);
        assert_eq!(
            (resolved.arch.log_std_min, resolved.arch.log_std_max),
            (-20.0, 2.0)
        );
        assert_eq!(resolved.seed, 9527);
    }

    #[test]
    fn the_run_config_sets_the_network_and_the_run_sizes() {
        let args = serve(&[
            "--set",
            "learner.algo=\"sac\"",
            "--set",
            "learner.sac.actor_width=64",
            "--set",
            "pipeline.num_envs=4",
        ])
        .unwrap();
        let resolved = args.resolve().unwrap();
        assert_eq!(resolved.arch.hidden, vec![64, 64]);
        assert!(!resolved.arch.batch_norm);
        assert_eq!(resolved.protocol.num_envs, 4);
    }

    #[test]
    fn classical_excludes_a_policy_and_network_flags() {
        assert!(serve(&["--classical"]).unwrap().classical);
        let err = serve(&["--classical", "--policy", "p.safetensors"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("--policy"), "{err}");
        assert!(serve(&["--classical", "--hidden", "8"]).is_err());
    }

    #[test]
    fn flags_that_the_config_sets_are_refused_with_it() {
        let err = serve(&["--config", "run.toml", "--hidden", "8,8"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("--hidden"), "{err}");
    }
}
