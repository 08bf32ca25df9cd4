//! `learner-proc train`: the learner of the three-process pipeline. It receives the simulator's transitions
//! into the replay buffer, runs the updates owed, publishes the actor's weights and paces the simulator with
//! step budgets; it writes the run directory (resolved config, training CSV, TensorBoard events, checkpoints,
//! final policy), which it holds for the run's life (`run_dir`), and refuses peers of another config.
//!
//! Its loop is a list of stages (drain, update, publish weights, grant budget, checkpoint, reap dead peers,
//! wait) around the learner core the in-process loop shares; the state the stages keep is split by concern:
//! what was received (`feeds`), how the sims are paced (`pacing`), the clocks (`progress`) and the
//! files written (`outputs`).
//!
//! The protocol it speaks with the simulator and the actor (who waits for what, budgets, weights versions,
//! stop) is the crate doc of `protocol`.

mod feeds;
mod outputs;
mod pacing;
pub(crate) mod progress;
pub mod training_log;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use protocol::{
    BatchHeader, ControlKind, DeadPeers, LearnerPorts, ProtocolConfig, Role, RunName, RunNode,
    WeightsHeader, signals::StopSignal,
};
use shared::config::{Algo, Config, ConfigArgs, TimingMode};
use shared::console::{self, ProgressMode};
use shared::run_stats::LearnerStats;

use crate::agent::Agent;
pub use crate::any_agent::AnyAgent;
use crate::checkpoint::Checkpoint;
use crate::core::LearnerCore;
use crate::her::HerConfig;
use crate::replay::ReplayBuffer;
use crate::run_dir;
use feeds::SimFeeds;
use outputs::RunOutputs;
use pacing::Pacing;
use progress::{Progress, ServingTime};
use training_log::EpisodeSummary;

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

#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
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
    /// Refuse to start unless the config read has this hash (the one `learner-proc prepare` printed): the run
    /// trains the config that was written for it.
    #[arg(long, value_name = "HASH")]
    pub config_hash: Option<String>,
    /// Seconds between progress lines.
    #[arg(long, default_value_t = 3.0)]
    pub progress_interval_s: f64,
    /// How progress is shown: `lines` (the progress lines on stderr), `bar` (also a bar redrawn on the
    /// terminal; scripts/train.sh passes it when its stderr is one) or `auto` (a bar instead of the lines when
    /// stderr is a terminal). See `shared::console`.
    #[arg(long, value_enum, default_value_t = ProgressMode::Lines)]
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
    if config.pipeline.service_root != shared::config::PipelineConfig::default().service_root {
        args.extend(["--service-root".into(), config.pipeline.service_root.clone()]);
    }
    if config.pipeline.realtime_priority > 0 {
        args.extend([
            "--realtime-priority".into(),
            config.pipeline.realtime_priority.to_string(),
        ]);
    }
    args
}


/// Floating-point operations of the run's widest matrix product: a critic's hidden layer over the minibatch
/// (CrossQ's joint pass has twice its rows), or the actor's when it is the wider.
fn widest_product_flops(config: &Config) -> u64 {
    let l = &config.learner;
    let (rows, critic, actor) = match l.algo {
        Algo::CrossQ => (2 * l.batch_size, l.crossq.critic_width, l.crossq.actor_width),
        Algo::Sac => (l.batch_size, l.sac.critic_width, l.sac.actor_width),
    };
    let widest = critic.max(actor);
    crate::nn::matmul::flops(rows, widest, widest)
}

/// Refuses a config no training run can use, before anything is written.
pub fn refuse_untrainable(config: &Config) -> Result<()> {
    if config.pipeline.timing == TimingMode::RealTime {
        bail!(
            "pipeline.timing = real-time is paced by the robot bridge; training runs lockstep or free-running"
        );
    }
    Ok(())
}

/// Trains; the stop signal when one ended the run before its `total_steps` (after the checkpoint and policy
/// were written), None when it completed.
pub fn run(args: TrainArgs) -> Result<Option<StopSignal>> {
    console::init(args.progress, protocol::process::terminal_width);
    let config = args.config.load()?;
    if args.print_actor_args {
        println!("{}", actor_args(&config).join(" "));
        return Ok(None);
    }
    if let Some(expected) = args.config_hash.as_deref().filter(|h| *h != config.hash()) {
        bail!(
            "the config read has hash {}, not {expected} as `learner-proc prepare` wrote it: the run directory's \
             config.toml changed since (another run preparing the same directory?); start the run again",
            config.hash()
        );
    }
    let run_dir = run_dir::chosen(args.run_dir.as_deref(), args.resume.as_deref())?;
    let holder = |command| run_dir::Holder {
        command,
        run: args.run.as_deref(),
    };
    if args.in_process {
        let taken = run_dir::open_run(
            &run_dir,
            &config,
            args.resume.as_deref(),
            &holder("learner-proc train --in-process"),
        )?;
        taken.write_config(&config)?;
        return crate::in_process::run(&config, &run_dir, args.resume.is_some(), args.progress_interval_s);
    }
    refuse_untrainable(&config)?;
    let run = RunName::new(
        args.run
            .as_deref()
            .context("--run NAME is required (the namespace sim-proc and actor-proc use)")?,
    )?;
    // A stop signal that interrupted the opening of the run's services: stopped before anything was learnt
    // here, so nothing to write (a resumed run's checkpoint stays as it was).
    let stopped_while_joining = |e: anyhow::Error| match protocol::signals::stop_requested() {
        Some(signal) => {
            console::message(&format!(
                "learner-proc: stopped by {} while joining the run, nothing written: {e}",
                signal.name()
            ));
            Ok(Some(signal))
        }
        None => Err(e),
    };
    // The namespace first, then the directory: a refused learner has changed neither.
    let node = match RunNode::open(&run, Role::Learner, &ProtocolConfig::of_run(&config)) {
        Ok(node) => node,
        Err(e) => return stopped_while_joining(e.into()),
    };
    node.refuse_second_learner()?;
    let taken = run_dir::open_run(
        &run_dir,
        &config,
        args.resume.as_deref(),
        &holder("learner-proc train"),
    )?;
    let mut learner = Learner::new(&config, &run_dir, args.progress_interval_s)?;
    if let Some(dir) = &args.resume {
        learner.resume(&dir.join(CHECKPOINT_NAME))?;
    }
    taken.write_config(&config)?;
    learner.outputs.open_events(&run_dir, learner.env_steps());
    let ports = match LearnerPorts::open(
        &node,
        learner.core.agent.policy_layout().len,
        config.pipeline.num_sims,
    ) {
        Ok(ports) => ports,
        Err(e) => return stopped_while_joining(e.into()),
    };
    learner.say(&format!(
        "{:?} training, {} sim(s) of {} envs, observation {} ({} observation values, {} features), {} of {} env \
         steps done, {} updates, matrix products in {}; run {:?}, run dir {}, config hash {}",
        config.pipeline.timing,
        config.pipeline.num_sims,
        config.pipeline.num_envs,
        config.task.observation.describe(),
        config.task.observation.len(),
        config.learner.input_features.name(),
        learner.env_steps(),
        config.learner.total_steps,
        learner.core.agent.n_updates(),
        crate::nn::matmul::effective_name_at(config.learner.matmul, widest_product_flops(&config)),
        run.as_str(),
        run_dir.display(),
        config.hash()
    ));
    let outcome = learner.serve(&node, &ports);
    let updates_per_s = learner.core.updates_per_s();
    let finish = learner.finish();
    let stopped = outcome?;
    finish?;
    learner.write_stats(true)?;
    let ending = match stopped {
        None => "run complete".to_string(),
        Some(signal) => format!("stopped by {}", signal.name()),
    };
    learner.say(&format!(
        "{}: received {} transitions exactly once (seq {}), {} skipped from a restarted simulator, \
         {} updates, last weights version {}, {} episodes; updates_per_s={:.2} (from the first update on), {:.3} ms per update in sampling and \
         the update itself; {} checkpoints on the way, {:.2} s in all",
        ending,
        learner.feeds.received_transitions,
        learner.feeds.seq_ranges(),
        learner.feeds.skipped_transitions,
        learner.core.agent.n_updates(),
        learner.pacing.published_version,
        learner.outputs.log.episodes,
        updates_per_s,
        1e3 * learner.core.update_time().as_secs_f64() / learner.core.agent.n_updates().max(1) as f64,
        learner.checkpoints_written,
        learner.checkpoint_time.as_secs_f64()
    ));
    Ok(stopped)
}

/// When the serve loop last saw data and last looked for dead peers, and whether the run has started.
struct LoopClock {
    peer_timeout: Duration,
    last_data: Instant,
    last_reap: Instant,
    /// Every sim and the actor attached, the first budget granted.
    started: bool,
}

/// The pipeline's driver of the learner core: what it receives, how it paces the sims, its clocks and its
/// outputs, each in its own part.
pub struct Learner {
    config: Config,
    run_dir: PathBuf,
    /// The agent, the replay buffer and the updates, as the in-process loop has them.
    pub core: LearnerCore<AnyAgent>,
    feeds: SimFeeds,
    pacing: Pacing,
    progress: Progress,
    outputs: RunOutputs,
    /// The run's learning-rate and target-entropy schedules, resolved once.
    schedules: shared::config::Schedules,
    /// Checkpoints (each with its policy snapshot) written by the loop so far.
    checkpoints_written: u64,
    /// The time they took, part of the training clock.
    checkpoint_time: Duration,
    serving: ServingTime,
}

impl Learner {
    pub fn new(config: &Config, run_dir: &Path, progress_interval_s: f64) -> Result<Self> {
        crate::memory::check(config)?;
        let l = &config.learner;
        let core = LearnerCore::new(
            AnyAgent::from_config(config)?,
            ReplayBuffer::with_envs(
                l.buffer_size,
                config.pipeline.num_envs * config.pipeline.num_sims,
                config.task.observation.len(),
            )?,
            l.her.enabled.then(|| HerConfig::from_config(config)),
            l.batch_size,
            l.seed,
        )?;
        let outputs = RunOutputs::open(config, run_dir)?;
        let progress = Progress::new(config, progress_interval_s)?;
        Ok(Self {
            config: config.clone(),
            run_dir: run_dir.to_path_buf(),
            core,
            feeds: SimFeeds::new(config.pipeline.num_sims, config.pipeline.num_envs as u64),
            pacing: Pacing::new(config),
            progress,
            outputs,
            schedules: config.learner.schedules(),
            checkpoints_written: 0,
            checkpoint_time: Duration::ZERO,
            serving: ServingTime::default(),
        })
    }

    fn say(&self, message: &str) {
        console::message(&format!("learner-proc: {message}"));
    }

    fn env_steps(&self) -> u64 {
        self.feeds.env_steps()
    }

    fn update_once(&mut self) -> Result<()> {
        let at = self.schedules.at(self.env_steps());
        let stats = self.core.update(at)?;
        self.outputs.add_update(&stats);
        self.serving.updated();
        Ok(())
    }

    /// The pipeline's loop, one stage after another (each stage below says what it does); the run ends
    /// complete (None) or on a stop signal (that signal).
    fn serve(&mut self, node: &RunNode, ports: &LearnerPorts) -> Result<Option<StopSignal>> {
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .context("cannot create the WaitSet")?;
        // Attached for the life of the loop: their notifications are what wakes the wait stage.
        let _transitions_guard = waitset
            .attach_notification(&ports.transitions)
            .context("cannot attach the transitions to the WaitSet")?;
        let _episodes_guard = waitset
            .attach_notification(&ports.episodes)
            .context("cannot attach the episodes to the WaitSet")?;
        let mut clock = LoopClock {
            peer_timeout: node.config().peer_timeout(),
            last_data: Instant::now(),
            last_reap: Instant::now(),
            started: false,
        };
        loop {
            let mut got_data = self.start_or_drain(node, ports, &mut clock)?;
            while self.pacing.owes_free_running_updates() {
                self.update_owed()?;
                self.publish_weights_when_due(ports)?;
                self.grant(ports)?;
                got_data |= self.drain(ports)?;
                self.checkpoint_and_progress()?;
                self.reap_dead_peers(node, ports, &mut clock, false)?;
                if let Some(signal) = protocol::signals::stop_requested() {
                    return self.stop_on_signal(ports, &waitset, signal);
                }
            }
            self.checkpoint_and_progress()?;
            if clock.started && self.pacing.run_complete(&self.feeds) {
                return self.stop_complete(ports, &waitset);
            }
            if got_data {
                clock.last_data = Instant::now();
            }
            if let Some(signal) = self.wait(ports, &waitset, &clock)? {
                return self.stop_on_signal(ports, &waitset, signal);
            }
            self.reap_dead_peers(node, ports, &mut clock, true)?;
        }
    }

    /// Drain stage: until every sim and the actor are there, wait for them (then grant the first budget);
    /// afterwards take what has arrived. True when anything came.
    fn start_or_drain(
        &mut self,
        node: &RunNode,
        ports: &LearnerPorts,
        clock: &mut LoopClock,
    ) -> Result<bool> {
        if clock.started {
            return self.drain(ports);
        }
        node.refuse_other_configs()?;
        // Every sim (which checks versions) and the actor read the weights stream; once they are all there,
        // nothing published from now on can miss any of them.
        if ports.weights.receivers() > self.feeds.sims.len() {
            clock.started = true;
            self.serving.start();
            self.say(&format!(
                "{} simulator(s) and the actor attached: starting",
                self.feeds.sims.len()
            ));
            self.grant(ports)?;
        }
        Ok(false)
    }

    /// Update stage of the free-running loop: one of the updates owed.
    fn update_owed(&mut self) -> Result<()> {
        self.update_once()?;
        self.pacing.owed -= 1;
        Ok(())
    }

    /// Publish stage of the free-running loop: the first weights at once, then every `policy_delay` updates
    /// and when no update is owed any more.
    fn publish_weights_when_due(&mut self, ports: &LearnerPorts) -> Result<()> {
        if self
            .pacing
            .free_running_weights_due(self.core.agent.n_updates())
        {
            self.publish_weights(ports)?;
        }
        Ok(())
    }

    /// The end of a complete run: the last transitions, then `Stop`, then what the sims sent before reading it.
    fn stop_complete(
        &mut self,
        ports: &LearnerPorts,
        waitset: &WaitSet<ipc::Service>,
    ) -> Result<Option<StopSignal>> {
        self.drain(ports)?;
        self.send_control(ports, ControlKind::Stop)?;
        self.drain_until_sims_gone(ports, waitset)?;
        Ok(None)
    }

    /// Wait stage: sleeps until transitions or episodes arrive (at most a history tick), then hands the newest
    /// budget and weights to receivers that attached meanwhile. The stop signal once one came. Any other signal
    /// that wakes the wait (a SIGCONT after a stop) changes nothing: see `protocol::signals`.
    fn wait(
        &mut self,
        ports: &LearnerPorts,
        waitset: &WaitSet<ipc::Service>,
        clock: &LoopClock,
    ) -> Result<Option<StopSignal>> {
        if let Some(signal) = protocol::signals::stop_requested() {
            return Ok(Some(signal));
        }
        let wait_start = Instant::now();
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                HISTORY_TICK.min(clock.peer_timeout),
            )
            .context("waiting for transitions")?;
        self.serving.waited(wait_start.elapsed());
        if let Some(signal) = protocol::signals::stop_requested() {
            return Ok(Some(signal));
        }
        let events = ports.transitions.take_events()?;
        ports.episodes.take_events()?;
        // A receiver that attached since the last send (a restarted simulator or actor) gets the newest
        // budget and weights only when the publishers update their connections.
        ports.control.deliver_history()?;
        ports.weights.deliver_history()?;
        if events.peers_died > 0 && self.feeds.attached {
            self.feeds.attached = false;
            self.say(&format!(
                "a dead simulator was cleaned up by another process; state kept ({} env steps, {} updates); \
                 waiting for a simulator to continue at pool step {}",
                self.env_steps(),
                self.core.agent.n_updates(),
                self.feeds.received
            ));
        }
        Ok(None)
    }

    /// Reap stage: every [`REAP_INTERVAL`], and after a wait (`after_wait`) also when nothing came for a peer
    /// timeout.
    fn reap_dead_peers(
        &mut self,
        node: &RunNode,
        ports: &LearnerPorts,
        clock: &mut LoopClock,
        after_wait: bool,
    ) -> Result<()> {
        let quiet = after_wait && clock.last_data.elapsed() >= clock.peer_timeout;
        if quiet || clock.last_reap.elapsed() >= REAP_INTERVAL {
            if after_wait {
                clock.last_data = Instant::now();
            }
            clock.last_reap = Instant::now();
            self.check_for_dead_peers(node, ports)?;
        }
        Ok(())
    }

    /// A signal ends the run here: the simulators are told to stop too (the state is saved by `finish`).
    fn stop_on_signal(
        &mut self,
        ports: &LearnerPorts,
        waitset: &WaitSet<ipc::Service>,
        signal: StopSignal,
    ) -> Result<Option<StopSignal>> {
        self.send_control(ports, ControlKind::Stop)?;
        self.drain_until_sims_gone(ports, waitset)?;
        Ok(Some(signal))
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

    /// Takes every pool step and episode that has arrived; in lockstep each pool step is answered (updates,
    /// weights, budget) before the next is read. True when anything came.
    fn drain(&mut self, ports: &LearnerPorts) -> Result<bool> {
        let mut got = false;
        while let Some(sample) = ports.transitions.receive()? {
            got = true;
            let records = ports.transitions.shape().transitions(sample.payload());
            if !self
                .feeds
                .store(sample.user_header(), records, &mut self.core.replay)?
            {
                continue;
            }
            drop(sample);
            self.drain_episodes(ports)?;
            let owed = self
                .pacing
                .updates_owed_now(&self.feeds, self.core.can_sample());
            if self.pacing.lockstep {
                // Updates that leave the actor as it is (critic steps between two policy-delay steps) cannot
                // change the next actions: the next step is granted first, and the sim and the actor work
                // while the critics learn.
                let past_random = self.feeds.received >= self.pacing.random_pool_steps;
                let granted_early = self.pacing.published_version > 0
                    && past_random
                    && !self.core.agent.actor_changes_within(owed);
                if granted_early {
                    self.grant(ports)?;
                }
                for _ in 0..owed {
                    self.update_once()?;
                }
                if !granted_early && past_random {
                    self.publish_weights(ports)?;
                }
                self.grant(ports)?;
                self.checkpoint_and_progress()?;
            } else {
                self.pacing.owed += owed;
                self.grant(ports)?;
            }
        }
        got |= self.drain_episodes(ports)?;
        Ok(got)
    }

    /// Like [`Learner::drain`] without updates or grants: after the `Stop`, only what was sent is taken in.
    fn drain_stored_only(&mut self, ports: &LearnerPorts) -> Result<()> {
        while let Some(sample) = ports.transitions.receive()? {
            let records = ports.transitions.shape().transitions(sample.payload());
            self.feeds
                .store(sample.user_header(), records, &mut self.core.replay)?;
        }
        self.drain_episodes(ports)?;
        Ok(())
    }

    fn drain_episodes(&mut self, ports: &LearnerPorts) -> Result<bool> {
        let mut got = false;
        while let Some(sample) = ports.episodes.receive()? {
            got = true;
            for record in sample.payload() {
                let (steps, updates, wall) = (
                    self.env_steps(),
                    self.core.agent.n_updates(),
                    self.progress.wall_s(),
                );
                self.outputs
                    .log
                    .record(EpisodeSummary::from(record), steps, updates, wall)?;
            }
        }
        Ok(got)
    }

    /// Publish stage: the current actor parameters, when they are newer than the last publication.
    fn publish_weights(&mut self, ports: &LearnerPorts) -> Result<()> {
        let version = self.core.agent.n_updates() + 1;
        if version == self.pacing.published_version {
            return Ok(());
        }
        let layout = self.core.agent.policy_layout();
        let header = WeightsHeader::new(layout.hash, version, self.core.agent.n_updates());
        let mut sample = ports.weights.loan(layout.len, header)?;
        self.core.agent.write_actor_params(sample.payload_mut());
        ports.weights.send(sample)?;
        self.pacing.published_version = version;
        Ok(())
    }

    /// Grant stage: the budgets the timing mode allows now, sent when they grew.
    fn grant(&mut self, ports: &LearnerPorts) -> Result<()> {
        if self.pacing.lockstep_needs_first_weights(&self.feeds) {
            self.publish_weights(ports)?;
        }
        if self.pacing.grant(&mut self.feeds) {
            self.send_control(ports, ControlKind::StepBudget)?;
        }
        Ok(())
    }

    /// One record per sim: its budget granted last and the pool steps received from it.
    fn send_control(&mut self, ports: &LearnerPorts, kind: ControlKind) -> Result<()> {
        ports.control.send_copy(
            BatchHeader::new(self.pacing.control_seq),
            &self.feeds.control_records(kind),
        )?;
        self.pacing.control_seq += 1;
        Ok(())
    }

    fn check_for_dead_peers(&mut self, node: &RunNode, ports: &LearnerPorts) -> Result<()> {
        // A simulator or actor restarted with another config is refused as one at the start is.
        node.refuse_other_configs()?;
        let DeadPeers {
            names: dead,
            cleaned,
        } = node.reap_dead_peers();
        if cleaned > 0 {
            self.say(&format!(
                "dead peer detected: {cleaned} node(s) {dead:?} cleaned up; state kept ({} env steps, {} updates, \
                 weights version {})",
                self.env_steps(),
                self.core.agent.n_updates(),
                self.pacing.published_version
            ));
        }
        if self.feeds.attached && ports.transitions.senders() == 0 {
            self.feeds.attached = false;
            self.say(&format!(
                "simulator gone; waiting for a simulator to continue at pool step {}",
                self.feeds.received
            ));
        }
        if cleaned > 0 && self.pacing.control_seq > 0 {
            // The newest budgets again, so a successor reads where to continue.
            self.send_control(ports, ControlKind::StepBudget)?;
        }
        Ok(())
    }

    /// Writes `learner_stats.json` (what was received from each sim and each of its processes).
    pub fn write_stats(&mut self, clean_exit: bool) -> Result<()> {
        let (serving_s, waiting_s) = self.serving.seconds();
        let stats = LearnerStats {
            pid: std::process::id(),
            env_steps: self.env_steps(),
            updates: self.core.agent.n_updates(),
            weights_version: self.pacing.published_version,
            episodes: self.outputs.log.episodes,
            sims: self.feeds.receipts(),
            clean_exit,
            serving_s,
            waiting_s,
        };
        self.outputs.write_stats(&stats)
    }

    /// Checkpoint stage: the checkpoint and policy every `pipeline.checkpoint_interval` env steps, the
    /// progress line (and stats) every progress interval, the bar when one is shown.
    fn checkpoint_and_progress(&mut self) -> Result<()> {
        let steps = self.env_steps();
        if self.progress.checkpoint_due(steps) {
            let start = Instant::now();
            self.save_checkpoint()?;
            self.export_policy()?;
            self.checkpoints_written += 1;
            self.checkpoint_time += start.elapsed();
        }
        if self.progress.line_due() {
            self.show_progress(false);
            self.write_stats(false)?;
        }
        self.progress.bar(steps, &self.outputs.log);
        Ok(())
    }

    /// The progress line on stderr, and the same figures (with the losses) as one point of the TensorBoard
    /// curves at the current env step. The `last` one, at the end, is shown on the terminal of a bar too.
    fn show_progress(&mut self, last: bool) {
        let (steps, updates) = (self.env_steps(), self.core.agent.n_updates());
        let f = self.outputs.log.figures();
        let line = self
            .progress
            .line(steps, updates, self.outputs.log.episodes, &f);
        if last {
            console::clear();
            console::message(&line.text);
        } else {
            console::line(&line.text);
        }
        self.outputs
            .point(steps, &f, line.steps_per_s, line.updates_per_s);
    }

    /// Writes `<run_dir>/checkpoint.safetensors`: agent, replay buffer, sampling stream, counters, log window.
    pub fn save_checkpoint(&mut self) -> Result<()> {
        let mut ck = Checkpoint::new(&self.config)?;
        self.core.save(&mut ck, "learner/sample_rng", true);
        ck.put_u64(
            "learner/counters",
            &[
                self.feeds.received,
                self.feeds.sims[0].expected_seq,
                self.outputs.log.episodes,
                self.pacing.owed,
                self.progress.wall_s().to_bits(),
            ],
        );
        ck.put_u64("learner/sim_feeds", &self.feeds.checkpoint_pairs());
        self.outputs
            .log
            .window()
            .save(&mut ck, "learner/window/", "steps");
        ck.set_meta("env_steps", self.env_steps().to_string());
        ck.set_meta("updates", self.core.agent.n_updates().to_string());
        ck.write_atomic(&self.run_dir.join(CHECKPOINT_NAME))?;
        self.progress.checkpointed(self.env_steps());
        Ok(())
    }

    /// Continues from a checkpoint of a run with the same config (refused by the first differing key).
    pub fn resume(&mut self, path: &Path) -> Result<()> {
        let ck = Checkpoint::read(path)?;
        ck.check_config(&self.config)?;
        self.core.restore(&ck, "learner/sample_rng", true)?;
        let mut counters = [0u64; 5];
        ck.get_u64_into("learner/counters", &mut counters)?;
        let [received, expected_seq, episodes, owed, wall] = counters;
        let pairs = match ck.len_of("learner/sim_feeds") {
            Some(n) => {
                let mut pairs = vec![0u64; n];
                ck.get_u64_into("learner/sim_feeds", &mut pairs)?;
                Some(pairs)
            }
            None => None,
        };
        self.feeds.restore(received, pairs.as_deref(), expected_seq);
        self.pacing.owed = owed;
        self.progress.resume(
            f64::from_bits(wall),
            self.env_steps(),
            self.core.agent.n_updates(),
        );
        let window = crate::core::load_window(&ck, "learner/window/", "steps")?;
        self.outputs.log.restore(episodes, window)?;
        self.say(&format!(
            "resumed from {}: {} env steps, {} updates, {} episodes",
            path.display(),
            self.env_steps(),
            self.core.agent.n_updates(),
            episodes
        ));
        Ok(())
    }

    /// Writes the policy to `<run_dir>/policy.safetensors` and keeps a copy as
    /// `<run_dir>/policies/policy-<env steps>.safetensors`, so a long run can be evaluated while it trains and
    /// its snapshots compared afterwards.
    fn export_policy(&self) -> Result<()> {
        let path = self.run_dir.join(POLICY_NAME);
        crate::export::export_agent(&path, &self.core.agent, &self.config.robot)?;
        let snapshots = self.run_dir.join(POLICY_SNAPSHOT_DIR);
        std::fs::create_dir_all(&snapshots)
            .with_context(|| format!("cannot create {}", snapshots.display()))?;
        let snapshot = snapshots.join(format!("policy-{}.safetensors", self.env_steps()));
        // Written as the policy is (not copied), so a full disk leaves no partial snapshot.
        crate::export::export_agent(&snapshot, &self.core.agent, &self.config.robot)?;
        Ok(())
    }

    /// The end of a run (complete or stopped): checkpoint and exported policy.
    fn finish(&mut self) -> Result<()> {
        self.show_progress(true);
        self.save_checkpoint()?;
        self.export_policy()?;
        self.say(&format!(
            "checkpoint and policy written to {} ({} env steps, {} updates)",
            self.run_dir.display(),
            self.env_steps(),
            self.core.agent.n_updates()
        ));
        Ok(())
    }
}
