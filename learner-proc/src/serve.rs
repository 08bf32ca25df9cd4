//! `learner-proc train`: the learner of the three-process pipeline. It receives the simulator's transitions
//! into the replay buffer, runs the updates owed, publishes the actor's weights and paces the simulator with
//! step budgets; it writes the run directory (resolved config, training CSV, TensorBoard events, checkpoints,
//! final policy).
//!
//! # Counting
//! A *pool step* `k` is one batch of `pipeline.num_envs` observations, actions and transitions; transition
//! `k * num_envs + i` is env `i`'s at pool step `k`, and its sequence number says so. Weights carry version
//! `n_updates + 1` (0 means "no weights yet": the actor acts uniformly at random), so a version names the
//! exact parameters. A control record `StepBudget { step_budget: B, learner_step: R }` lets the simulator
//! take pool steps `k < B`; `R` is the number of pool steps the learner has received, where a simulator that
//! attaches (restart, resume) continues. `Stop` ends the run.
//!
//! # Lockstep (the default: SB3's serial loop spread over three processes)
//! With `P = ceil(learning_starts / num_envs)` random pool steps:
//! - learner: at start (having received `R` pool steps, 0 or the checkpoint's), if `R < P` it grants `B = P`
//!   and publishes nothing (the actor acts at random); otherwise it publishes the current weights and grants
//!   `R + 1`. On receiving pool step `k` (`c = k + 1` received) it stores the transitions; if
//!   `c * num_envs > learning_starts` and the buffer can be sampled (HER: a finished episode exists) it runs
//!   `utd * num_envs` updates; if `c >= P` it publishes the weights (version `n_updates + 1`) and only then
//!   grants `c + 1`. Except where none of these updates changes the actor (CrossQ and SAC step it only on
//!   every `policy_delay`-th update) and weights are out: then it grants `c + 1` before the updates and
//!   publishes nothing after them. The actions of pool step `c` come from the same parameters either way, and
//!   the sim and the actor no longer wait for the critics: with policy delay 3, two steps in three hide the
//!   four hand-offs between the processes behind the update.
//! - simulator: before pool step `k` it waits until `B > k`, reads the newest weights header on the weights
//!   stream (version `V`, 0 if none), publishes the observations, waits for the actions, and refuses actions
//!   whose `weights_version` is not `V`; then it steps, publishes the transitions and finished episodes.
//! - actor: on each observation batch it takes the newest weights, then answers. The learner published `V`
//!   before the budget that let the simulator send these observations, so the newest weights are `V`.
//!
//! The action at step `t` therefore comes from the weights after every update owed at `t`, the learner samples
//! its batches from the same ChaCha8 stream as `train_loop` (seed `learner.seed`, stream 2), and the same
//! seeds give the same run as the serial loop (`tests/pipeline_lockstep.rs` compares the weights).
//!
//! # Free-running
//! The learner stores transitions as they come and owes `utd * num_envs` updates per pool step past
//! `learning_starts`; between two updates it drains new transitions without waiting. It publishes weights
//! after every `policy_delay` updates, and grants `B = trained + max_lead_steps / num_envs`, with `trained`
//! the pool steps whose updates are all done (Reverb-style rate limiter): the simulator runs ahead with
//! slightly stale weights by at most `pipeline.max_lead_steps` env steps.
//!
//! # Several simulators (free-running)
//! With `S = pipeline.num_sims`, sim `s` stamps its batches with its sim id and process id, and its envs are
//! the replay buffer's `s * num_envs ..`. Pool steps and sequence numbers count per sim; `R` above is the
//! total over the sims, which the updates owed and the rate limiter use. Each control sample holds one record
//! per sim: its own budget and the pool steps received from it (where its successor continues). The room
//! the limiter leaves, `trained + max_lead_steps / num_envs - R`, is shared evenly: sim `s` may run to
//! `R_s + ceil(room / S)`, so the envs in flight stay within `max_lead_steps` (plus fewer than `S` pool
//! steps from the rounding), and a dead sim's share waits for its successor.
//!
//! # Peers
//! The learner looks for dead nodes every [`REAP_INTERVAL`] and cleans them up (a dead sim's control queue
//! would otherwise fill and stall the learner while the other sims run), and reports; it keeps its state,
//! republishes the newest budget and weights, and a restarted simulator continues at its pool step `R_s`.
//! A batch from a new process of a sim id (a new `incarnation` in its header) may repeat pool steps already
//! received: those are skipped and counted; any other repeat or gap of sequence numbers is an error naming
//! the numbers. SIGINT / SIGTERM stop the learner with a checkpoint and the exported policy, like the end of
//! the run; after its `Stop` it reads what the sims had sent until they are gone (at most
//! [`STOP_DRAIN_TIMEOUT`]). What it received from each sim and each of its processes is kept in
//! `learner_stats.json` in the run directory.

pub mod actor_mirror;
pub mod training_log;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shared::config::{Algo, Config, TimingMode};
use shared::console::{self, ProgressMode};
use shared::env::Env;
use shared::protocol::{
    BatchHeader, ControlKind, ControlRecord, LearnerPorts, ProtocolConfig, Role, RunName, RunNode,
    WeightsHeader,
};
use shared::robot::KinematicPlant;
use shared::run_stats::{IncarnationReceipt, LearnerStats, SimReceipt, StatsFile};

use crate::agent::Agent;
pub use crate::any_agent::AnyAgent;
use crate::checkpoint::{self, Checkpoint};
use crate::her::{HerConfig, HerSampler};
use crate::replay::{Batch, ReplayBuffer, Transition};
use crate::tensorboard::{EventWriter, RunScalars};
use crate::train_loop::{GoalSource, LoopSettings, TrainLoop};
use training_log::{EpisodeSummary, TrainingLog};

/// The batch-sampling stream of `train_loop` (seed `learner.seed`): the same stream, so the same batches.
pub const SAMPLE_STREAM: u64 = 2;
/// File names in the run directory.
pub const CHECKPOINT_NAME: &str = "checkpoint.safetensors";
pub const POLICY_NAME: &str = "policy.safetensors";
/// Folder of the run directory with a copy of the policy at every checkpoint.
pub const POLICY_SNAPSHOT_DIR: &str = "policies";
pub const CONFIG_NAME: &str = "config.toml";
pub const STATS_NAME: &str = "learner_stats.json";
/// How often a waiting learner hands the newest budget and weights to receivers that attached meanwhile.
const HISTORY_TICK: Duration = Duration::from_millis(50);
/// How often the learner looks for dead peers, whatever arrives.
pub const REAP_INTERVAL: Duration = Duration::from_millis(100);
/// After its `Stop`, the learner reads the sims' last transitions for at most this long.
pub const STOP_DRAIN_TIMEOUT: Duration = Duration::from_secs(3);

/// What the learner has received from one sim id.
#[derive(Default)]
struct SimFeed {
    /// Pool steps received (stored).
    received: u64,
    /// Sequence number of the next transition due.
    expected_seq: u64,
    /// Sequence number of the first transition stored (this session, or the checkpoint's next).
    first_seq: Option<u64>,
    /// The process id on its newest batches.
    incarnation: Option<u32>,
    /// A new process took over from a dead one and may resend pool steps already received.
    rejoining: bool,
    /// The step budget last granted.
    last_budget: u64,
    /// What each of its processes delivered.
    incarnations: Vec<IncarnationReceipt>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// TOML configuration file; missing keys take their defaults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. `--set learner.total_steps=1000` (repeatable; applied after the file).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
    /// The run's namespace (services `maneuver/<run>/...`), shared with sim-proc and actor-proc.
    #[arg(long)]
    pub run: Option<String>,
    /// Run directory (config, training CSV, checkpoint, policy). Default: the --resume directory.
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// Continue the run whose checkpoint is in DIR.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// Run the serial in-process loop (`train_loop`) on the kinematic env instead of serving the pipeline.
    #[arg(long)]
    pub in_process: bool,
    /// Print the `actor-proc serve` flags of this config's policy network (and the env count) and exit.
    #[arg(long)]
    pub print_actor_args: bool,
    /// Seconds between progress lines.
    #[arg(long, default_value_t = 3.0)]
    pub progress_interval_s: f64,
    /// How progress is shown: `lines` (the progress lines on stderr), `bar` (also a bar redrawn on the
    /// terminal; scripts/train.sh passes it when its stderr is one) or `auto` (a bar instead of the lines when
    /// stderr is a terminal). See `shared::console`.
    #[arg(long, default_value = "lines", value_name = "lines|bar|auto")]
    pub progress: ProgressMode,
}

/// The `actor-proc serve` flags that give the actor the learner's policy layout, env count and seed.
pub fn actor_args(config: &Config) -> Vec<String> {
    let l = &config.learner;
    let (width, layers, batch_norm) = match l.algo {
        Algo::CrossQ => (l.crossq.actor_width, l.crossq.actor_layers, true),
        Algo::Sac => (l.sac.actor_width, l.sac.actor_layers, false),
    };
    let mut args = vec![
        "--num-envs".to_string(),
        config.pipeline.num_envs.to_string(),
        "--seed".into(),
        l.seed.to_string(),
        "--hidden".into(),
        vec![width.to_string(); layers].join(","),
        "--bn-eps".into(),
        (l.crossq.brn_eps as f32).to_string(),
        "--log-std-min".into(),
        (l.log_std_min as f32).to_string(),
        "--log-std-max".into(),
        (l.log_std_max as f32).to_string(),
    ];
    if !batch_norm {
        args.push("--no-batch-norm".into());
    }
    args.extend(["--features".into(), l.input_features.name().into()]);
    if config.pipeline.realtime_priority > 0 {
        args.extend([
            "--realtime-priority".into(),
            config.pipeline.realtime_priority.to_string(),
        ]);
    }
    args
}

/// The protocol sizes of a run: the config's env count, the protocol's defaults otherwise (the actor's command
/// line sets the same).
pub fn protocol_config(config: &Config) -> ProtocolConfig {
    ProtocolConfig {
        num_envs: config.pipeline.num_envs,
        ..ProtocolConfig::default()
    }
}

pub fn run(args: TrainArgs) -> Result<()> {
    console::init(args.progress);
    let config = Config::load(args.config.as_deref(), &args.set)?;
    if args.print_actor_args {
        println!("{}", actor_args(&config).join(" "));
        return Ok(());
    }
    let run_dir = match (&args.run_dir, &args.resume) {
        (Some(dir), _) => dir.clone(),
        (None, Some(dir)) => dir.clone(),
        (None, None) => bail!("--run-dir DIR is required (or --resume DIR)"),
    };
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("cannot create the run directory {}", run_dir.display()))?;
    std::fs::write(run_dir.join(CONFIG_NAME), config.to_toml())
        .with_context(|| format!("cannot write the config into {}", run_dir.display()))?;
    if args.in_process {
        return run_in_process(&config, &run_dir, args.progress_interval_s);
    }
    if config.pipeline.timing == TimingMode::RealTime {
        bail!(
            "pipeline.timing = real-time is paced by the robot bridge; training runs lockstep or free-running"
        );
    }
    let run = RunName::new(
        args.run
            .as_deref()
            .context("--run NAME is required (the namespace sim-proc and actor-proc use)")?,
    )?;
    let mut learner = Learner::new(&config, &run_dir, args.progress_interval_s)?;
    if let Some(dir) = &args.resume {
        learner.resume(&dir.join(CHECKPOINT_NAME))?;
    }
    learner.events = Some(EventWriter::create(&run_dir, learner.env_steps()));
    let node = RunNode::open(&run, Role::Learner, &protocol_config(&config))?;
    let ports = LearnerPorts::open(
        &node,
        learner.agent.policy_layout().len,
        config.pipeline.num_sims,
    )?;
    learner.say(&format!(
        "{:?} training, {} sim(s) of {} envs, {} of {} env steps done, {} updates, matrix products in {}; run {:?}, run dir {}",
        config.pipeline.timing,
        config.pipeline.num_sims,
        config.pipeline.num_envs,
        learner.env_steps(),
        config.learner.total_steps,
        learner.agent.n_updates(),
        crate::nn::matmul::MatMulBackend::from(config.learner.matmul).effective_name(),
        run.as_str(),
        run_dir.display()
    ));
    let outcome = learner.serve(&node, &ports);
    let updates_per_s = learner.updates_per_s();
    let finish = learner.finish();
    let stopped = outcome?;
    finish?;
    learner.write_stats(true)?;
    let ranges: Vec<String> = learner
        .sims
        .iter()
        .map(|f| {
            format!(
                "{}..{}",
                f.first_seq.unwrap_or(f.expected_seq),
                f.expected_seq
            )
        })
        .collect();
    learner.say(&format!(
        "{}: received {} transitions exactly once (seq {}), {} skipped from a restarted simulator, \
         {} updates, last weights version {}, {} episodes; updates_per_s={:.2} (from the first update on), {:.3} ms per update in sampling and \
         the update itself",
        stopped,
        learner.received_transitions,
        ranges.join(", "),
        learner.skipped_transitions,
        learner.agent.n_updates(),
        learner.published_version,
        learner.log.episodes,
        updates_per_s,
        1e3 * learner.update_time.as_secs_f64() / learner.agent.n_updates().max(1) as f64
    ));
    Ok(())
}

/// The learner's whole state.
pub struct Learner {
    config: Config,
    run_dir: PathBuf,
    pub agent: AnyAgent,
    replay: ReplayBuffer,
    her: Option<HerSampler>,
    batch: Batch,
    sample_rng: ChaCha8Rng,
    num_envs: u64,
    random_pool_steps: u64,
    total_pool_steps: u64,
    /// Pool steps received, over all sims.
    received: u64,
    /// Per sim id.
    sims: Vec<SimFeed>,
    received_transitions: u64,
    skipped_transitions: u64,
    /// Updates owed and not yet done (free-running).
    owed: u64,
    published_version: u64,
    /// Header sequence number of the next control record.
    control_seq: u64,
    log: TrainingLog,
    wall_offset_s: f64,
    started: Instant,
    last_checkpoint_steps: u64,
    progress_interval: Duration,
    last_progress: Instant,
    progress_mark: (Instant, u64, u64),
    sim_attached: bool,
    stats_file: Option<StatsFile>,
    /// When the first update of this process was made, and the update count then: the rate's origin.
    first_update: Option<(Instant, u64)>,
    /// Time spent sampling and updating, for the closing line (what the pipeline costs is the rest).
    update_time: Duration,
    /// The TensorBoard event file (opened once the session's first env step is known) and its next point.
    events: Option<EventWriter>,
    scalars: RunScalars,
    /// Env steps per second for the progress bar.
    bar_rate: console::Rate,
}

impl Learner {
    pub fn new(config: &Config, run_dir: &Path, progress_interval_s: f64) -> Result<Self> {
        let l = &config.learner;
        let num_envs = config.pipeline.num_envs as u64;
        let agent = AnyAgent::from_config(config)?;
        let replay = ReplayBuffer::with_envs(
            l.buffer_size,
            config.pipeline.num_envs * config.pipeline.num_sims,
        )?;
        let her = l
            .her
            .enabled
            .then(|| HerSampler::new(HerConfig::from_config(config)))
            .transpose()?;
        let mut sample_rng = ChaCha8Rng::seed_from_u64(l.seed);
        sample_rng.set_stream(SAMPLE_STREAM);
        let log = TrainingLog::open(
            run_dir,
            config.pipeline.log_window_episodes,
            config.pipeline.log_interval_episodes,
        )?;
        if !(progress_interval_s.is_finite() && progress_interval_s > 0.0) {
            bail!(
                "--progress-interval-s {progress_interval_s} must be a positive number of seconds"
            );
        }
        let now = Instant::now();
        Ok(Self {
            config: config.clone(),
            run_dir: run_dir.to_path_buf(),
            agent,
            replay,
            her,
            batch: Batch::new(l.batch_size),
            sample_rng,
            num_envs,
            random_pool_steps: l.learning_starts.div_ceil(num_envs),
            total_pool_steps: l.total_steps.div_ceil(num_envs),
            received: 0,
            sims: (0..config.pipeline.num_sims)
                .map(|_| SimFeed::default())
                .collect(),
            received_transitions: 0,
            skipped_transitions: 0,
            owed: 0,
            published_version: 0,
            control_seq: 0,
            log,
            wall_offset_s: 0.0,
            started: now,
            last_checkpoint_steps: 0,
            progress_interval: Duration::from_secs_f64(progress_interval_s),
            last_progress: now,
            progress_mark: (now, 0, 0),
            sim_attached: false,
            stats_file: None,
            first_update: None,
            update_time: Duration::ZERO,
            events: None,
            scalars: RunScalars::default(),
            bar_rate: console::Rate::new(),
        })
    }

    /// Updates per second since this process's first update.
    pub fn updates_per_s(&self) -> f64 {
        self.first_update.map_or(0.0, |(t, u0)| {
            (self.agent.n_updates() - u0) as f64 / t.elapsed().as_secs_f64().max(1e-9)
        })
    }

    fn say(&self, message: &str) {
        console::message(&format!("learner-proc: {message}"));
    }

    fn env_steps(&self) -> u64 {
        self.received * self.num_envs
    }

    fn wall_s(&self) -> f64 {
        self.wall_offset_s + self.started.elapsed().as_secs_f64()
    }

    fn lockstep(&self) -> bool {
        self.config.pipeline.timing == TimingMode::Lockstep
    }

    fn can_sample(&self) -> bool {
        if self.her.is_some() {
            self.replay.valid_len() > 0
        } else {
            !self.replay.is_empty()
        }
    }

    /// Updates owed once `received` pool steps are in (the loop's rule, per pool step).
    fn updates_owed_now(&self) -> u64 {
        if self.received * self.num_envs > self.config.learner.learning_starts && self.can_sample()
        {
            u64::from(self.config.learner.utd) * self.num_envs
        } else {
            0
        }
    }

    fn update_once(&mut self) -> Result<()> {
        let started = Instant::now();
        match &mut self.her {
            Some(her) => her.sample(&self.replay, &mut self.sample_rng, &mut self.batch)?,
            None => self
                .replay
                .sample_uniform(&mut self.sample_rng, &mut self.batch)?,
        }
        let stats = self.agent.update(&self.batch.view())?;
        self.update_time += started.elapsed();
        self.scalars.add(&stats);
        if self.first_update.is_none() {
            self.first_update = Some((Instant::now(), self.agent.n_updates()));
        }
        Ok(())
    }

    fn serve(&mut self, node: &RunNode, ports: &LearnerPorts) -> Result<&'static str> {
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .context("cannot create the WaitSet")?;
        let transitions_guard = waitset
            .attach_notification(&ports.transitions)
            .context("cannot attach the transitions to the WaitSet")?;
        let episodes_guard = waitset
            .attach_notification(&ports.episodes)
            .context("cannot attach the episodes to the WaitSet")?;
        let peer_timeout = node.config().peer_timeout();
        let mut last_data = Instant::now();
        let mut last_reap = Instant::now();
        let mut started = false;
        // Every sim (which checks versions) and the actor read the weights stream.
        let run_peers = self.sims.len() + 1;
        loop {
            let mut got_data = false;
            if !started {
                // Once every sim and the actor are there, nothing published from now on can miss any of them.
                if ports.weights.receivers() >= run_peers {
                    started = true;
                    self.say(&format!(
                        "{} simulator(s) and the actor attached: starting",
                        self.sims.len()
                    ));
                    self.grant(ports)?;
                }
            } else {
                got_data = self.drain(ports)?;
            }
            // Free-running: work off the updates owed, looking for new transitions between two updates.
            while !self.lockstep() && self.owed > 0 {
                self.update_once()?;
                self.owed -= 1;
                let since = self.agent.n_updates() + 1 - self.published_version;
                if self.published_version == 0
                    || since >= u64::from(self.policy_delay())
                    || self.owed == 0
                {
                    self.publish_weights(ports)?;
                }
                self.grant(ports)?;
                got_data |= self.drain(ports)?;
                self.maybe_progress_and_checkpoint()?;
                if last_reap.elapsed() >= REAP_INTERVAL {
                    last_reap = Instant::now();
                    self.check_for_dead_peers(node, ports)?;
                }
                if self.signalled(&waitset)? {
                    return self.stop_on_signal(ports, &waitset);
                }
            }
            self.maybe_progress_and_checkpoint()?;
            if started && self.received >= self.total_pool_steps && self.owed == 0 {
                self.drain(ports)?;
                self.send_control(ports, ControlKind::Stop)?;
                self.drain_until_sims_gone(ports, &waitset)?;
                return Ok("run complete");
            }
            if got_data {
                last_data = Instant::now();
            }
            let result = waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        let _ = id.has_event_from(&transitions_guard)
                            || id.has_event_from(&episodes_guard);
                        CallbackProgression::Continue
                    },
                    HISTORY_TICK.min(peer_timeout),
                )
                .context("waiting for transitions")?;
            if matches!(
                result,
                WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
            ) {
                return self.stop_on_signal(ports, &waitset);
            }
            let events = ports.transitions.take_events()?;
            ports.episodes.take_events()?;
            // A receiver that attached since the last send (a restarted simulator or actor) gets the newest
            // budget and weights only when the publishers update their connections.
            ports.control.deliver_history()?;
            ports.weights.deliver_history()?;
            if events.peers_died > 0 && self.sim_attached {
                self.sim_attached = false;
                self.say(&format!(
                    "a dead simulator was cleaned up by another process; state kept ({} env steps, {} updates); \
                     waiting for a simulator to continue at pool step {}",
                    self.env_steps(),
                    self.agent.n_updates(),
                    self.received
                ));
            }
            if last_data.elapsed() >= peer_timeout || last_reap.elapsed() >= REAP_INTERVAL {
                last_data = Instant::now();
                last_reap = Instant::now();
                self.check_for_dead_peers(node, ports)?;
            }
        }
    }

    /// A signal ends the run here: the simulators are told to stop too (the state is saved by `finish`).
    fn stop_on_signal(
        &mut self,
        ports: &LearnerPorts,
        waitset: &WaitSet<ipc::Service>,
    ) -> Result<&'static str> {
        self.send_control(ports, ControlKind::Stop)?;
        self.drain_until_sims_gone(ports, waitset)?;
        Ok("stopped by a signal")
    }

    /// After a `Stop`: takes what the sims sent before they read it, until every sim is gone or
    /// [`STOP_DRAIN_TIMEOUT`] passed (a sim killed meanwhile would otherwise be waited for).
    fn drain_until_sims_gone(
        &mut self,
        ports: &LearnerPorts,
        waitset: &WaitSet<ipc::Service>,
    ) -> Result<()> {
        let deadline = Instant::now() + STOP_DRAIN_TIMEOUT;
        loop {
            self.drain_stored_only(ports)?;
            if ports.transitions.senders() == 0 || Instant::now() >= deadline {
                return Ok(());
            }
            waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, HISTORY_TICK)
                .context("waiting for the last transitions")?;
            ports.transitions.take_events()?;
        }
    }

    fn policy_delay(&self) -> u32 {
        match self.config.learner.algo {
            Algo::CrossQ => self.config.learner.crossq.policy_delay,
            Algo::Sac => self.config.learner.sac.policy_delay,
        }
        .max(1)
    }

    fn signalled(&self, waitset: &WaitSet<ipc::Service>) -> Result<bool> {
        let result = waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, Duration::ZERO)
            .context("checking for signals")?;
        Ok(matches!(
            result,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
        ))
    }

    /// Takes every pool step and episode that has arrived; in lockstep each pool step is answered (updates,
    /// weights, budget) before the next is read. True when anything came.
    fn drain(&mut self, ports: &LearnerPorts) -> Result<bool> {
        let mut got = false;
        while let Some(sample) = ports.transitions.receive()? {
            got = true;
            if !self.store(sample.user_header(), sample.payload())? {
                continue;
            }
            drop(sample);
            self.drain_episodes(ports)?;
            let owed = self.updates_owed_now();
            if self.lockstep() {
                // Updates that leave the actor as it is (critic steps between two policy-delay steps) cannot
                // change the next actions: the next step is granted first, and the sim and the actor work
                // while the critics learn.
                let granted_early = self.published_version > 0
                    && self.received >= self.random_pool_steps
                    && !self.agent.actor_changes_within(owed);
                if granted_early {
                    self.grant(ports)?;
                }
                for _ in 0..owed {
                    self.update_once()?;
                }
                if !granted_early && self.received >= self.random_pool_steps {
                    self.publish_weights(ports)?;
                }
                self.grant(ports)?;
                self.maybe_progress_and_checkpoint()?;
            } else {
                self.owed += owed;
                self.grant(ports)?;
            }
        }
        got |= self.drain_episodes(ports)?;
        Ok(got)
    }

    /// Like [`Learner::drain`] without updates or grants: after the `Stop`, only what was sent is taken in.
    fn drain_stored_only(&mut self, ports: &LearnerPorts) -> Result<()> {
        while let Some(sample) = ports.transitions.receive()? {
            self.store(sample.user_header(), sample.payload())?;
        }
        self.drain_episodes(ports)?;
        Ok(())
    }

    /// Checks a pool step's numbers and puts its transitions into the replay buffer. False when it repeats pool
    /// steps already received from a sim's predecessor (skipped and counted).
    fn store(
        &mut self,
        header: &BatchHeader,
        payload: &[shared::protocol::Transition],
    ) -> Result<bool> {
        let num_sims = self.sims.len();
        let sim = header.sim_id as usize;
        let Some(feed) = self.sims.get_mut(sim) else {
            bail!(
                "transitions from sim {sim}, but pipeline.num_sims = {num_sims}: give every sim-proc a --sim-id \
                 below it and the same config as the learner"
            );
        };
        if !self.sim_attached {
            self.sim_attached = true;
            console::message(&format!(
                "learner-proc: simulator attached (pool step {})",
                header.seq
            ));
        }
        if feed.incarnation != Some(header.incarnation) {
            // A new process of this sim id: after a predecessor, it may resend what was received already.
            feed.rejoining = feed.incarnation.is_some();
            feed.incarnation = Some(header.incarnation);
            feed.incarnations.push(IncarnationReceipt {
                pid: header.incarnation,
                ..IncarnationReceipt::default()
            });
        }
        let receipt = feed.incarnations.last_mut().expect("pushed above");
        let pool_step = header.seq;
        if pool_step < feed.received && feed.rejoining {
            receipt.resent += payload.len() as u64;
            self.skipped_transitions += payload.len() as u64;
            return Ok(false);
        }
        if pool_step != feed.received {
            bail!(
                "transitions of sim {sim}: pool step {pool_step} arrived where {} was due (lost or repeated samples)",
                feed.received
            );
        }
        feed.rejoining = false;
        for t in payload {
            if t.seq != feed.expected_seq {
                bail!(
                    "transitions of sim {sim}: sequence number {} where {} was due (lost or repeated samples)",
                    t.seq,
                    feed.expected_seq
                );
            }
            feed.first_seq.get_or_insert(t.seq);
            feed.expected_seq += 1;
            receipt.stored += 1;
            self.received_transitions += 1;
            self.replay
                .push_env(t.env_id as usize, &Transition::from(t))
                .with_context(|| format!("transition {} of sim {sim}", t.seq))?;
        }
        feed.received += 1;
        self.received += 1;
        Ok(true)
    }

    fn drain_episodes(&mut self, ports: &LearnerPorts) -> Result<bool> {
        let mut got = false;
        while let Some(sample) = ports.episodes.receive()? {
            got = true;
            for record in sample.payload() {
                let (steps, updates, wall) =
                    (self.env_steps(), self.agent.n_updates(), self.wall_s());
                self.log
                    .record(EpisodeSummary::from(record), steps, updates, wall)?;
            }
        }
        Ok(got)
    }

    /// Publishes the current actor parameters when they are newer than the last publication.
    fn publish_weights(&mut self, ports: &LearnerPorts) -> Result<()> {
        let version = self.agent.n_updates() + 1;
        if version == self.published_version {
            return Ok(());
        }
        let layout = self.agent.policy_layout();
        let header = WeightsHeader::new(layout.hash, version, self.agent.n_updates());
        let mut sample = ports.weights.loan(layout.len, header)?;
        self.agent.write_actor_params(sample.payload_mut());
        ports.weights.send(sample)?;
        self.published_version = version;
        Ok(())
    }

    /// The budgets the timing mode allows now; sent when they grew.
    fn grant(&mut self, ports: &LearnerPorts) -> Result<()> {
        let budgets: Vec<u64> = if self.lockstep() {
            // One sim (the config refuses more in lockstep).
            let budget = if self.received < self.random_pool_steps {
                self.random_pool_steps
            } else {
                if self.published_version == 0 {
                    self.publish_weights(ports)?;
                }
                self.received + 1
            };
            vec![budget.min(self.total_pool_steps)]
        } else {
            let per_step = u64::from(self.config.learner.utd) * self.num_envs;
            let untrained = self.owed.div_ceil(per_step.max(1));
            let trained = self.received - untrained;
            let lead = (self.config.pipeline.max_lead_steps / self.num_envs).max(1);
            let limit = (trained + lead)
                .max(self.random_pool_steps)
                .min(self.total_pool_steps);
            let sims = self.sims.len() as u64;
            let share = limit.saturating_sub(self.received).div_ceil(sims);
            let budgets: Vec<u64> = self
                .sims
                .iter()
                .map(|f| (f.received + share).max(f.last_budget))
                .collect();
            // Small increments are batched: a simulator is far from its limit when it moves by little.
            let step = (lead / sims / 8).max(1);
            let worth_sending = self.control_seq == 0
                || limit >= self.total_pool_steps
                || budgets
                    .iter()
                    .zip(&self.sims)
                    .any(|(b, f)| *b >= f.last_budget + step);
            if !worth_sending {
                return Ok(());
            }
            budgets
        };
        let grew = budgets
            .iter()
            .zip(&self.sims)
            .any(|(b, f)| *b > f.last_budget);
        if grew || self.control_seq == 0 {
            for (feed, budget) in self.sims.iter_mut().zip(budgets) {
                feed.last_budget = feed.last_budget.max(budget);
            }
            self.send_control(ports, ControlKind::StepBudget)?;
        }
        Ok(())
    }

    /// One record per sim: its budget granted last and the pool steps received from it.
    fn send_control(&mut self, ports: &LearnerPorts, kind: ControlKind) -> Result<()> {
        let records: Vec<ControlRecord> = self
            .sims
            .iter()
            .enumerate()
            .map(|(i, f)| ControlRecord::new(kind, f.last_budget, f.received).for_sim(i as u32))
            .collect();
        ports
            .control
            .send_copy(BatchHeader::new(self.control_seq), &records)?;
        self.control_seq += 1;
        Ok(())
    }

    fn check_for_dead_peers(&mut self, node: &RunNode, ports: &LearnerPorts) -> Result<()> {
        let dead = node.dead_peers();
        let cleaned = if dead.is_empty() {
            0
        } else {
            node.cleanup_dead_peers()
        };
        if cleaned > 0 {
            self.say(&format!(
                "dead peer detected: {cleaned} node(s) {dead:?} cleaned up; state kept ({} env steps, {} updates, \
                 weights version {})",
                self.env_steps(),
                self.agent.n_updates(),
                self.published_version
            ));
        }
        if self.sim_attached && ports.transitions.senders() == 0 {
            self.sim_attached = false;
            self.say(&format!(
                "simulator gone; waiting for a simulator to continue at pool step {}",
                self.received
            ));
        }
        if cleaned > 0 && self.control_seq > 0 {
            // The newest budgets again, so a successor reads where to continue.
            self.send_control(ports, ControlKind::StepBudget)?;
        }
        Ok(())
    }

    /// Writes `learner_stats.json` (what was received from each sim and each of its processes).
    pub fn write_stats(&mut self, clean_exit: bool) -> Result<()> {
        let stats = LearnerStats {
            pid: std::process::id(),
            env_steps: self.env_steps(),
            updates: self.agent.n_updates(),
            weights_version: self.published_version,
            episodes: self.log.episodes,
            sims: self
                .sims
                .iter()
                .enumerate()
                .map(|(i, f)| SimReceipt {
                    sim_id: i as u32,
                    pool_steps: f.received,
                    first_seq: f.first_seq.unwrap_or(f.expected_seq),
                    next_seq: f.expected_seq,
                    incarnations: f.incarnations.clone(),
                })
                .collect(),
            clean_exit,
        };
        if self.stats_file.is_none() {
            self.stats_file = Some(StatsFile::create(&self.run_dir.join(STATS_NAME))?);
        }
        self.stats_file
            .as_mut()
            .expect("created above")
            .write(&stats)?;
        Ok(())
    }

    fn maybe_progress_and_checkpoint(&mut self) -> Result<()> {
        let steps = self.env_steps();
        if steps >= self.last_checkpoint_steps + self.config.pipeline.checkpoint_interval {
            self.save_checkpoint()?;
            self.export_policy()?;
        }
        if self.last_progress.elapsed() >= self.progress_interval {
            self.last_progress = Instant::now();
            self.progress(false);
            self.write_stats(false)?;
        }
        if console::bar_due() {
            let f = self.log.figures();
            let total = self.config.learner.total_steps;
            let success_rate = (f.episodes > 0).then_some(f.success_rate);
            console::training_bar(&mut self.bar_rate, steps, total, success_rate);
        }
        Ok(())
    }

    /// The progress line on stderr, and the same figures (with the losses) as one point of the TensorBoard
    /// curves at the current env step. The `last` one, at the end, is shown on the terminal of a bar too.
    fn progress(&mut self, last: bool) {
        let (t0, steps0, updates0) = self.progress_mark;
        let dt = t0.elapsed().as_secs_f64().max(1e-9);
        let (steps, updates) = (self.env_steps(), self.agent.n_updates());
        let steps_per_s = (steps - steps0) as f64 / dt;
        let updates_per_s = (updates - updates0) as f64 / dt;
        self.progress_mark = (Instant::now(), steps, updates);
        let total = self.config.learner.total_steps;
        let eta = if steps_per_s > 0.0 {
            format_duration(total.saturating_sub(steps) as f64 / steps_per_s)
        } else {
            "?".into()
        };
        let f = self.log.figures();
        let line = format!(
            "progress: env_steps {steps}/{total} ({:.1}%) episodes {} success_{w} {:.2} mean_return_{w} {:.1} \
             | {steps_per_s:.1} env steps/s {updates_per_s:.1} updates/s | elapsed {} ETA {eta}",
            100.0 * steps as f64 / total.max(1) as f64,
            self.log.episodes,
            f.success_rate,
            f.mean_return,
            format_duration(self.wall_s()),
            w = self.config.pipeline.log_window_episodes,
        );
        if last {
            console::clear();
            console::message(&line);
        } else {
            console::line(&line);
        }
        let point = self.scalars.take(&f, steps_per_s, updates_per_s);
        if let Some(events) = &mut self.events {
            events.scalars(steps, &point);
        }
    }

    /// Writes `<run_dir>/checkpoint.safetensors`: agent, replay buffer, sampling stream, counters, log window.
    pub fn save_checkpoint(&mut self) -> Result<()> {
        let mut ck = Checkpoint::new(&self.config)?;
        checkpoint::save_agent(&mut ck, &mut self.agent);
        checkpoint::save_replay(&mut ck, &self.replay);
        checkpoint::put_rng(&mut ck, "learner/sample_rng", &self.sample_rng);
        ck.put_u64(
            "learner/counters",
            &[
                self.received,
                self.sims[0].expected_seq,
                self.log.episodes,
                self.owed,
                self.wall_s().to_bits(),
            ],
        );
        // Per sim: pool steps received and the next sequence number due.
        let feeds: Vec<u64> = self
            .sims
            .iter()
            .flat_map(|f| [f.received, f.expected_seq])
            .collect();
        ck.put_u64("learner/sim_feeds", &feeds);
        let window: Vec<&EpisodeSummary> = self.log.window().collect();
        ck.put_u64(
            "learner/window/return",
            &window
                .iter()
                .map(|e| e.episode_return.to_bits())
                .collect::<Vec<_>>(),
        );
        ck.put_u8(
            "learner/window/success",
            &window.iter().map(|e| e.success as u8).collect::<Vec<_>>(),
        );
        ck.put_u64(
            "learner/window/steps",
            &window.iter().map(|e| e.steps).collect::<Vec<_>>(),
        );
        ck.put_u64(
            "learner/window/final_distance",
            &window
                .iter()
                .map(|e| e.final_distance.to_bits())
                .collect::<Vec<_>>(),
        );
        ck.set_meta("env_steps", self.env_steps().to_string());
        ck.set_meta("updates", self.agent.n_updates().to_string());
        ck.write_atomic(&self.run_dir.join(CHECKPOINT_NAME))?;
        self.last_checkpoint_steps = self.env_steps();
        Ok(())
    }

    /// Continues from a checkpoint of a run with the same config (refused by the first differing key).
    pub fn resume(&mut self, path: &Path) -> Result<()> {
        let ck = Checkpoint::read(path)?;
        ck.check_config(&self.config)?;
        checkpoint::restore_agent(&ck, &mut self.agent)?;
        checkpoint::restore_replay(&ck, &mut self.replay)?;
        self.sample_rng = checkpoint::get_rng(&ck, "learner/sample_rng")?;
        let mut counters = [0u64; 5];
        ck.get_u64_into("learner/counters", &mut counters)?;
        let [received, expected_seq, episodes, owed, wall] = counters;
        self.received = received;
        match ck.len_of("learner/sim_feeds") {
            Some(n) => {
                let mut feeds = vec![0u64; n];
                ck.get_u64_into("learner/sim_feeds", &mut feeds)?;
                for (feed, pair) in self.sims.iter_mut().zip(feeds.chunks_exact(2)) {
                    feed.received = pair[0];
                    feed.expected_seq = pair[1];
                }
            }
            // A checkpoint from before several sims: one sim had it all.
            None => {
                self.sims[0].received = received;
                self.sims[0].expected_seq = expected_seq;
            }
        }
        for feed in &mut self.sims {
            feed.first_seq = Some(feed.expected_seq);
        }
        self.owed = owed;
        self.wall_offset_s = f64::from_bits(wall);
        self.last_checkpoint_steps = self.env_steps();
        // The first rates of this session count from the checkpoint's figures, not from zero.
        self.progress_mark = (Instant::now(), self.env_steps(), self.agent.n_updates());
        let n = ck.len_of("learner/window/return").unwrap_or(0);
        let (mut ret, mut success, mut steps, mut dist) =
            (vec![0u64; n], vec![0u8; n], vec![0u64; n], vec![0u64; n]);
        ck.get_u64_into("learner/window/return", &mut ret)?;
        ck.get_u8_into("learner/window/success", &mut success)?;
        ck.get_u64_into("learner/window/steps", &mut steps)?;
        ck.get_u64_into("learner/window/final_distance", &mut dist)?;
        let window = (0..n)
            .map(|i| EpisodeSummary {
                episode_return: f64::from_bits(ret[i]),
                success: success[i] != 0,
                steps: steps[i],
                final_distance: f64::from_bits(dist[i]),
            })
            .collect();
        self.log.restore(episodes, window);
        self.say(&format!(
            "resumed from {}: {} env steps, {} updates, {} episodes",
            path.display(),
            self.env_steps(),
            self.agent.n_updates(),
            episodes
        ));
        Ok(())
    }

    /// Writes the policy to `<run_dir>/policy.safetensors` and keeps a copy as
    /// `<run_dir>/policies/policy-<env steps>.safetensors`, so a long run can be evaluated while it trains and
    /// its snapshots compared afterwards.
    fn export_policy(&self) -> Result<()> {
        let path = self.run_dir.join(POLICY_NAME);
        crate::export::export_agent(&path, &self.agent, &self.config.robot)?;
        let snapshots = self.run_dir.join(POLICY_SNAPSHOT_DIR);
        std::fs::create_dir_all(&snapshots)
            .with_context(|| format!("cannot create {}", snapshots.display()))?;
        let snapshot = snapshots.join(format!("policy-{}.safetensors", self.env_steps()));
        std::fs::copy(&path, &snapshot)
            .with_context(|| format!("cannot copy the policy to {}", snapshot.display()))?;
        Ok(())
    }

    /// The end of a run (complete or stopped): checkpoint and exported policy.
    fn finish(&mut self) -> Result<()> {
        self.progress(true);
        self.save_checkpoint()?;
        self.export_policy()?;
        self.say(&format!(
            "checkpoint and policy written to {} ({} env steps, {} updates)",
            self.run_dir.display(),
            self.env_steps(),
            self.agent.n_updates()
        ));
        Ok(())
    }
}

/// `1h02m`, `3m05s`, `12s`.
fn format_duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match (s / 3600, (s % 3600) / 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, min, sec) => format!("{min}m{sec:02}s"),
        (h, min, _) => format!("{h}h{min:02}m"),
    }
}

/// The serial loop of `train_loop` on the kinematic env (env seed `task.seed`, the env's own goals), for the
/// same configuration: the reference the pipeline is measured against. Prints updates per second.
fn run_in_process(config: &Config, run_dir: &Path, progress_interval_s: f64) -> Result<()> {
    let env = Env::new(KinematicPlant::new(config.robot), config, config.task.seed)?;
    let agent = AnyAgent::from_config(config)?;
    let mut run = TrainLoop::new(
        env,
        agent,
        LoopSettings::from_config(config),
        GoalSource::Env,
    )?;
    let mut log = TrainingLog::open(
        run_dir,
        config.pipeline.log_window_episodes,
        config.pipeline.log_interval_episodes,
    )?;
    let total = config.learner.total_steps;
    let started = Instant::now();
    let progress_interval = Duration::from_secs_f64(progress_interval_s.max(0.1));
    let mut last_progress = (Instant::now(), 0u64, 0u64);
    let mut timed_from: Option<(Instant, u64)> = None;
    let mut events = EventWriter::create(run_dir, 0);
    let mut scalars = RunScalars::default();
    let mut bar_rate = console::Rate::new();
    // One point of the TensorBoard curves at every progress line and at the end, with the rates since the
    // previous one.
    let point = |events: &mut EventWriter,
                 scalars: &mut RunScalars,
                 run: &TrainLoop<_, AnyAgent>,
                 log: &TrainingLog,
                 last: (Instant, u64, u64)| {
        let dt = last.0.elapsed().as_secs_f64().max(1e-9);
        let (steps, updates) = (run.steps(), run.agent().n_updates());
        let values = scalars.take(
            &log.figures(),
            (steps - last.1) as f64 / dt,
            (updates - last.2) as f64 / dt,
        );
        events.scalars(steps, &values);
    };
    while run.steps() < total {
        let report = run.step()?;
        // The loop reports the last gradient step of each env step: every one at `learner.utd = 1`.
        if let Some(stats) = &report.update {
            scalars.add(stats);
        }
        if let Some(e) = report.episode_finished {
            let summary = EpisodeSummary {
                episode_return: e.episode_return,
                success: e.success,
                steps: e.length as u64,
                final_distance: e.final_distance,
            };
            let wall_s = started.elapsed().as_secs_f64();
            log.record(summary, run.steps(), run.agent().n_updates(), wall_s)?;
        }
        if timed_from.is_none() && run.agent().n_updates() > 0 {
            timed_from = Some((Instant::now(), run.agent().n_updates()));
        }
        if last_progress.0.elapsed() >= progress_interval {
            point(&mut events, &mut scalars, &run, &log, last_progress);
            let steps_per_s =
                (run.steps() - last_progress.1) as f64 / last_progress.0.elapsed().as_secs_f64();
            let f = log.figures();
            let eta =
                format_duration(total.saturating_sub(run.steps()) as f64 / steps_per_s.max(1e-9));
            console::line(&format!(
                "progress: env_steps {}/{total} ({:.1}%) episodes {} success_{w} {:.2} mean_return_{w} {:.1} \
                 | {steps_per_s:.1} env steps/s | elapsed {} ETA {eta}",
                run.steps(),
                100.0 * run.steps() as f64 / total.max(1) as f64,
                log.episodes,
                f.success_rate,
                f.mean_return,
                format_duration(started.elapsed().as_secs_f64()),
                w = config.pipeline.log_window_episodes,
            ));
            last_progress = (Instant::now(), run.steps(), run.agent().n_updates());
        }
        if console::bar_due() {
            let f = log.figures();
            let success_rate = (f.episodes > 0).then_some(f.success_rate);
            console::training_bar(&mut bar_rate, run.steps(), total, success_rate);
        }
    }
    console::clear();
    point(&mut events, &mut scalars, &run, &log, last_progress);
    let wall = started.elapsed().as_secs_f64();
    let updates = run.agent().n_updates();
    let updates_per_s = timed_from.map_or(0.0, |(t, u0)| {
        (updates - u0) as f64 / t.elapsed().as_secs_f64().max(1e-9)
    });
    crate::export::export_agent(&run_dir.join(POLICY_NAME), run.agent(), &config.robot)?;
    println!(
        "in-process loop: {} env steps, {updates} updates in {wall:.2} s; updates_per_s={updates_per_s:.2} \
         (from the first update on), {:.3} ms per update in sampling and the update itself; window success {:.2}",
        run.steps(),
        1e3 * run.update_time().as_secs_f64() / updates.max(1) as f64,
        run.summary().success_rate
    );
    Ok(())
}
