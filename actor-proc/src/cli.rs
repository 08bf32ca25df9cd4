//! The command line of `actor-proc`: serving a run, or measuring the observation -> action round trip.
//!
//! Defaults are the paper's values (SPEC §4-5): actor 2 x 256 with BatchRenorm (eps 1e-3), log_std clipped to
//! [-20, 2], seed 9527.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use shared::policy::{PolicyArch, PolicyLayout};
use shared::protocol::{ACTION_LEN, OBSERVATION_LEN, ProtocolConfig};

/// SPEC §4: actor 2 x 256.
pub const DEFAULT_HIDDEN: &str = "256,256";
/// SPEC §4: BatchRenorm eps.
pub const DEFAULT_BN_EPS: f32 = 1e-3;
/// SPEC §4: log_std clip.
pub const DEFAULT_LOG_STD_MIN: f32 = -20.0;
pub const DEFAULT_LOG_STD_MAX: f32 = 2.0;
/// SPEC §5: the training seed.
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
}

/// The policy network the actor runs (ignored with --policy: the file says).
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
}

impl NetArgs {
    pub fn layout(&self) -> Result<PolicyLayout> {
        Ok(PolicyLayout::new(PolicyArch {
            obs_dim: OBSERVATION_LEN,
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
    /// The run's namespace: services `maneuver/<run>/...`.
    #[arg(long)]
    pub run: String,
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
            ..ProtocolConfig::default()
        }
    }
}

#[derive(Args, Debug)]
pub struct ServeArgs {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub net: NetArgs,
    /// Always act with tanh(mean) (evaluation); otherwise only batches flagged deterministic are.
    #[arg(long)]
    pub deterministic: bool,
    /// Drive with an exported policy file instead of the learner's weights.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Seed of the random actions and the exploration noise.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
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
    #[command(flatten)]
    pub net: NetArgs,
}
