//! `sim-proc train`: the simulator of the three-process training pipeline. N envs (an [`EnvPool`]) step
//! together: each pool step publishes the observations, waits for the actor's actions, steps, and publishes
//! the transitions (one sequence number each) and the episodes that finished (return, success, final distance,
//! path length, straight and Reeds-Shepp lengths). `--record` writes every env step as JSON Lines.
//!
//! Pacing comes from the learner's control stream: the sim takes pool step `k` only once a step budget
//! `B > k` has arrived, and ends on `Stop`. It joins a run at the pool step the learner has received
//! (`learner_step` of the newest control record), so a restarted simulator continues the run; a simulator
//! that joins at pool step `k > 0` seeds env `i` with `task.seed + k * N + i` so it does not replay the first
//! session's goals. In lockstep it also reads the newest weights header before each step and refuses actions
//! chosen with any other version: that is the version the learner published before granting the step (the
//! whole protocol, who waits for what, is the crate doc of `protocol`).
//!
//! A peer silent for `peer_timeout_ms` triggers a dead-node check and a report; the sim keeps its envs and
//! waits, and resends the pending observations when a new actor attaches. SIGINT / SIGTERM stop it cleanly.
//! It logs its config's hash and, before its first step, refuses a learner or actor whose config hash differs
//! (`protocol::RunNode::refuse_other_configs`).
//!
//! Several sims (free-running, `pipeline.num_sims`): each runs with its own `--sim-id s`, stamps `s` and its
//! process id on every batch, reads its own record of each control sample, takes its actions from its own
//! service, and steps the learner's envs `s * N .. (s + 1) * N` (the env ids of its transitions and episodes).
//! Env `i` of sim `s` joining at pool step `k` is seeded `task.seed + (k * S + s) * N + i` with `S` sims, which
//! is the single-sim rule for `S = 1`. `--stats FILE` keeps the sim's counters and its observation-to-action
//! latencies in a file rewritten around every send (see `shared::run_stats`), so they survive a SIGKILL.

use std::fs::File;
use std::io::BufWriter;
use std::ops::ControlFlow;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetGuard;
use protocol::{
    BatchHeader, ControlInlet, ControlKind, DeadPeers, FinishedEpisodeRecord, ObservationOutlet,
    ProtocolConfig, ReceiverWatch, Role, RunName, RunNode, SimPorts,
};
use shared::config::{MeanActionEpisodes, TimingMode};
use shared::metrics::EpisodeRecord as EpisodeFacts;
use shared::run_stats::{SimStats, StatsSink};
use sim_proc::env_pool::{EnvPool, PoolStep};
use sim_proc::recorder::{Recorder, StepRecord};
use sim_proc::sim_config::SimConfig;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// The run's namespace (services `maneuver/<run>/...`), shared with learner-proc and actor-proc.
    #[arg(long)]
    pub run: String,
    /// Write every env step as JSON Lines (env and episode tagged).
    #[arg(long, value_name = "FILE")]
    pub record: Option<std::path::PathBuf>,
    /// This sim's id, `0..pipeline.num_sims`.
    #[arg(long, default_value_t = 0)]
    pub sim_id: u32,
    /// Keep this process's counters and latencies in FILE (JSON, rewritten in place as the sim goes).
    #[arg(long, value_name = "FILE")]
    pub stats: Option<std::path::PathBuf>,
}

/// What the learner last said.
#[derive(Default)]
struct Pacing {
    budget: u64,
    join_at: Option<u64>,
    stop: bool,
    /// Version of the newest weights on the stream (0: none yet).
    newest_version: u64,
}

/// Why waiting ended.
enum Wake {
    Ready,
    Signal,
}

/// The per-env episode under way.
#[derive(Clone, Copy, Default)]
struct Running {
    episode: u64,
    episode_return: f64,
}

/// Figures the sim reports at exit (the tests read them).
#[derive(Default)]
struct Tally {
    first_seq: Option<u64>,
    next_seq: u64,
    pool_steps: u64,
    versions_checked: u64,
    min_version: Option<u64>,
    max_version: u64,
    episodes: u64,
}

/// Ends a pool step early with the run's end, or gives the value of a stage that went on: the loop body then
/// reads as its list of stages.
macro_rules! proceed {
    ($stage:expr) => {
        match $stage {
            ControlFlow::Continue(value) => value,
            ControlFlow::Break(reason) => return Ok(ControlFlow::Break(reason)),
        }
    };
}

/// A stage's outcome: go on (with a value), or end the run for the reason given.
type Flow<T = ()> = ControlFlow<&'static str, T>;

pub fn run(sim: &SimConfig, args: &TrainArgs) -> Result<()> {
    let link = Link::setup(sim, args)?;
    let sink = link.open_stats()?;
    let _attached = link.attach()?;
    let mut pacing = Pacing::default();
    link.say(&format!(
        "waiting for the learner's first step budget (config hash {})",
        link.node.config().config_hash.as_deref().unwrap_or("-")
    ));
    let Some(start) = link.wait_for_join(&mut pacing)? else {
        link.say("stopping on a signal before the run started");
        return Ok(());
    };
    let mut rollout = Rollout::reset(&link, sim, args.record.as_deref(), pacing, sink, start)?;
    let reason = loop {
        if let ControlFlow::Break(reason) = rollout.pool_step()? {
            break reason;
        }
    };
    rollout.report(reason)
}

/// Setup: what stays fixed for the whole run, the ports to the learner and the actor and the wait on them.
struct Link {
    run: RunName,
    sim_id: u32,
    num_envs: usize,
    num_sims: usize,
    /// This process, stamped on every batch so that answers to a predecessor are told apart.
    incarnation: u32,
    /// The learner's id of this sim's first env.
    env_base: u32,
    lockstep: bool,
    /// Pool steps acted with random actions, before any weights exist.
    random_pool_steps: u64,
    realtime_priority: u8,
    timing: TimingMode,
    stats_path: Option<std::path::PathBuf>,
    ports: SimPorts,
    waitset: WaitSet<ipc::Service>,
    peer_timeout: std::time::Duration,
    /// After the ports: fields drop in order, and a `RunNode` dropped before its ports still counts as a node of
    /// the run, so a sim that left last kept the run's node counter file in /dev/shm.
    node: RunNode,
}

impl Link {
    fn setup(sim: &SimConfig, args: &TrainArgs) -> Result<Self> {
        let run = RunName::new(&args.run)?;
        let config = &sim.config;
        if config.pipeline.timing == TimingMode::RealTime {
            bail!(
                "pipeline.timing = real-time is the robot bridge's; sim-proc train runs lockstep or free-running"
            );
        }
        let num_envs = config.pipeline.num_envs;
        let num_sims = config.pipeline.num_sims;
        let sim_id = args.sim_id;
        if sim_id as usize >= num_sims {
            bail!(
                "--sim-id {sim_id} is not below pipeline.num_sims = {num_sims}: sim ids are 0..{num_sims}"
            );
        }
        protocol::process::request_realtime_priority(config.pipeline.realtime_priority)
            .map_err(anyhow::Error::msg)?;
        let node = RunNode::open(&run, Role::Sim, &ProtocolConfig::of_run(&config))?;
        // A predecessor killed with its ports still registered holds a port slot and a queue the learner and
        // the actor would fill; clean it up before taking its place.
        node.cleanup_dead_peers();
        let ports = SimPorts::open(&node, sim_id)?;
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .context("cannot create the WaitSet")?;
        Ok(Self {
            sim_id,
            num_envs,
            num_sims,
            incarnation: std::process::id(),
            env_base: sim_id * num_envs as u32,
            lockstep: config.pipeline.timing == TimingMode::Lockstep,
            random_pool_steps: config.learner.learning_starts.div_ceil(num_envs as u64),
            realtime_priority: config.pipeline.realtime_priority,
            timing: config.pipeline.timing,
            stats_path: args.stats.clone(),
            peer_timeout: node.config().peer_timeout(),
            run,
            node,
            ports,
            waitset,
        })
    }

    /// The sim's counters and latencies, in `--stats FILE` if given, from the start so that even a sim that
    /// never joined leaves its record.
    fn open_stats(&self) -> Result<StatsSink<SimStats>> {
        Ok(StatsSink::open(
            self.stats_path.as_deref(),
            SimStats {
                sim_id: self.sim_id,
                pid: self.incarnation,
                ..SimStats::default()
            },
        )?)
    }

    /// The wake-ups of the wait: a control record, actions or weights arrived.
    fn attach(&self) -> Result<[WaitSetGuard<'_, '_, ipc::Service>; 3]> {
        Ok([
            self.waitset.attach_notification(&self.ports.control)?,
            self.waitset.attach_notification(&self.ports.actions)?,
            self.waitset.attach_notification(&self.ports.weights)?,
        ])
    }

    /// The run's env steps before pool step `k`: every sim steps its envs once per pool step.
    fn run_env_steps(&self, k: u64) -> u64 {
        k * (self.num_envs * self.num_sims) as u64
    }

    fn say(&self, m: &str) {
        eprintln!("sim-proc [{}] sim {}: {m}", self.run.as_str(), self.sim_id);
    }

    fn header_of(&self, seq: u64) -> BatchHeader {
        BatchHeader {
            incarnation: self.incarnation,
            ..BatchHeader::new(seq).from_sim(self.sim_id)
        }
    }

    /// The pool step to join the run at, once the learner granted a budget (`None`: a signal came first).
    fn wait_for_join(&self, pacing: &mut Pacing) -> Result<Option<u64>> {
        // Not one step with a learner or actor of another config: the transitions would train the wrong run.
        let wake = self.wait_until(pacing, "the learner", &mut |p| {
            self.node.refuse_other_configs()?;
            Ok(p.join_at.is_some() || p.stop)
        })?;
        Ok(match wake {
            Wake::Ready => Some(pacing.join_at.unwrap_or(0)),
            Wake::Signal => None,
        })
    }

    /// Waits until `ready` holds, reading control and weights on every wake-up; reports silent peers.
    fn wait_until(
        &self,
        pacing: &mut Pacing,
        what: &str,
        ready: &mut dyn FnMut(&Pacing) -> Result<bool>,
    ) -> Result<Wake> {
        let ports = &self.ports;
        let mut since = Instant::now();
        loop {
            read_control(&ports.control, self.sim_id, pacing)?;
            if let Some(w) = ports.weights.receive_newest()? {
                pacing.newest_version = w.user_header().version;
            }
            if ready(pacing)? {
                return Ok(Wake::Ready);
            }
            // Only SIGINT and SIGTERM stop; another signal that wakes the wait (a SIGCONT after a stop) is
            // waited through (see `protocol::signals`).
            if protocol::signals::stop_requested().is_some() {
                return Ok(Wake::Signal);
            }
            self.waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    self.peer_timeout,
                )
                .context("waiting")?;
            if protocol::signals::stop_requested().is_some() {
                return Ok(Wake::Signal);
            }
            for events in [
                ports.control.take_events()?,
                ports.actions.take_events()?,
                ports.weights.take_events()?,
            ] {
                if events.peers_died > 0 {
                    self.say(&format!(
                        "a dead peer was cleaned up while waiting for {what}; state kept"
                    ));
                }
            }
            if since.elapsed() >= self.peer_timeout {
                since = Instant::now();
                let DeadPeers { names, cleaned } = self.node.reap_dead_peers();
                if cleaned > 0 {
                    self.say(&format!(
                        "dead peer detected while waiting for {what}: {cleaned} node(s) {names:?} cleaned up; state kept"
                    ));
                }
            }
        }
    }
}

impl Wake {
    /// A signal ends the run wherever the sim waits.
    fn flow(self) -> Flow {
        match self {
            Wake::Ready => ControlFlow::Continue(()),
            Wake::Signal => ControlFlow::Break("a signal"),
        }
    }
}

/// The envs and what the sim keeps of their episodes.
struct Envs {
    pool: EnvPool,
    obs: Vec<Vec<f32>>,
    actions: Vec<[f32; 2]>,
    steps: Vec<PoolStep>,
    finished: Vec<FinishedEpisodeRecord>,
    running: Vec<Running>,
    recorder: Option<Recorder<BufWriter<File>>>,
    turning_radius: f64,
}

/// The run under way: the envs, the pacing the learner sets, and the counters.
struct Rollout<'a> {
    link: &'a Link,
    pacing: Pacing,
    watch: ReceiverWatch,
    sink: StatsSink<SimStats>,
    envs: Envs,
    tally: Tally,
    /// The pool step due.
    k: u64,
    /// The episodes acted with the mean action (`learner.deterministic_episodes`).
    mean_action_episodes: MeanActionEpisodes,
}

impl<'a> Rollout<'a> {
    /// Reset: the envs of a sim joining at pool step `start`, seeded so that it does not replay the goals of
    /// the steps before, and the counters from there.
    fn reset(
        link: &'a Link,
        sim: &SimConfig,
        record: Option<&std::path::Path>,
        pacing: Pacing,
        mut sink: StatsSink<SimStats>,
        start: u64,
    ) -> Result<Self> {
        let num_envs = link.num_envs;
        let mut sim = sim.clone();
        sim.config.task.seed = sim.config.task.seed.wrapping_add(
            (start.wrapping_mul(link.num_sims as u64))
                .wrapping_add(u64::from(link.sim_id))
                .wrapping_mul(num_envs as u64),
        );
        let mut pool = EnvPool::from_config(&sim)?;
        pool.set_run_env_steps(link.run_env_steps(start));
        let mut obs = vec![Vec::new(); num_envs];
        pool.reset(&mut obs);
        let recorder = record
            .map(Recorder::create)
            .transpose()
            .context("cannot create the record file")?;
        let envs = Envs {
            pool,
            obs,
            actions: vec![[0.0f32; 2]; num_envs],
            steps: Vec::with_capacity(num_envs),
            finished: Vec::with_capacity(num_envs),
            running: vec![Running::default(); num_envs],
            recorder,
            turning_radius: sim.config.robot.min_turning_radius(),
        };
        let tally = Tally {
            next_seq: start * num_envs as u64,
            ..Tally::default()
        };
        sink.stats.first_seq = tally.next_seq;
        sink.stats.next_seq = tally.next_seq;
        sink.write()?;
        link.say(&format!(
            "{:?}, {} envs on {}, joining at pool step {start}, {}",
            link.timing,
            num_envs,
            sim.backend.name(),
            protocol::process::describe(link.realtime_priority)
        ));
        let a = &sim.config.actuation;
        if a.randomise {
            let from = a.randomise_from_step(sim.config.learner.total_steps);
            link.say(&format!(
                "actuation faults drawn for every episode that begins from run env step {from} on \
                 (actuation.randomise_from = {}): servo lag {:?} s, command delay {:?} steps, steering offset \
                 {:?} rad, wheel-speed gain {:?}",
                a.randomise_from,
                a.servo_lag_range,
                a.command_delay_range,
                a.steering_offset_range,
                a.wheel_speed_gain_range
            ));
        }
        let mean = sim.config.learner.mean_action_episodes();
        if mean.share > 0.0 {
            link.say(&format!(
                "{:.0} % of the episodes acted with the policy's mean action from run env step {} on \
                 (learner.deterministic_episodes, learner.deterministic_episodes_from)",
                100.0 * mean.share,
                mean.from_step
            ));
        }
        let near = &sim.config.task.near_goals;
        if near.share > 0.0 {
            link.say(&format!(
                "{:.0} % of the goals near the robot (task.near_goals): within {} m and {} rad of its heading",
                100.0 * near.share,
                near.radius,
                near.heading
            ));
        }
        Ok(Self {
            link,
            pacing,
            watch: ReceiverWatch::new(),
            sink,
            envs,
            tally,
            k: start,
            mean_action_episodes: sim.config.learner.mean_action_episodes(),
        })
    }

    /// One pool step, stage by stage.
    fn pool_step(&mut self) -> Result<Flow> {
        proceed!(self.obey_budget()?);
        proceed!(self.wait_for_weights()?);
        // The actor must answer with weights at least this new (a restarted actor waits for them).
        let required = self.pacing.newest_version.max(self.tally.max_version);
        proceed!(self.wait_for_actor()?);
        let (obs_header, obs_sent) = self.observe(required)?;
        let version = proceed!(self.wait_for_actions(obs_header)?);
        self.sink.stats.latency.record(obs_sent.elapsed());
        self.check_version(version, required)?;
        self.envs.pool.set_run_env_steps(self.link.run_env_steps(self.k));
        self.envs
            .pool
            .step(&self.envs.actions, &mut self.envs.steps)?;
        self.send_transitions(version)?;
        self.close_episodes()?;
        self.send_episodes()?;
        self.count_step()?;
        Ok(ControlFlow::Continue(()))
    }

    /// Budget and stop: pool step `k` only once the learner granted it.
    fn obey_budget(&mut self) -> Result<Flow> {
        let k = self.k;
        proceed!(
            self.link
                .wait_until(&mut self.pacing, "a step budget", &mut |p| {
                    Ok(p.stop || p.budget > k)
                })?
                .flow()
        );
        if self.pacing.stop {
            return Ok(ControlFlow::Break("the learner's stop"));
        }
        Ok(ControlFlow::Continue(()))
    }

    /// Weights exist once learning started; in lockstep the version must be the one published last.
    fn wait_for_weights(&mut self) -> Result<Flow> {
        if !(self.link.lockstep && self.k >= self.link.random_pool_steps) {
            return Ok(ControlFlow::Continue(()));
        }
        Ok(self
            .link
            .wait_until(&mut self.pacing, "the weights", &mut |p| {
                Ok(p.newest_version > 0)
            })?
            .flow())
    }

    fn wait_for_actor(&mut self) -> Result<Flow> {
        let observations = &self.link.ports.observations;
        if observations.receivers() > 0 {
            return Ok(ControlFlow::Continue(()));
        }
        self.link.say("waiting for an actor");
        Ok(self
            .link
            .wait_until(&mut self.pacing, "an actor", &mut |_| {
                Ok(observations.receivers() > 0)
            })?
            .flow())
    }

    /// Observe: the observations of pool step `k` to the actor; their header and when they went out.
    fn observe(&mut self, required: u64) -> Result<(BatchHeader, Instant)> {
        let link = self.link;
        let obs_header = BatchHeader {
            weights_version: required,
            flags: if self.deterministic_now() { BatchHeader::DETERMINISTIC } else { 0 },
            ..link.header_of(self.k)
        };
        send_observations(
            &link.ports.observations,
            obs_header,
            link.env_base,
            &self.envs.obs,
        )?;
        let obs_sent = Instant::now();
        // The receivers that saw this step's observations; a count alone misses a dead actor replaced between
        // two looks, so the watch compares receiver ids.
        self.watch.newcomers(&link.ports.observations);
        Ok((obs_header, obs_sent))
    }

    /// Whether the actor is to answer pool step `k` with the mean action: the current episode is one of
    /// `learner.deterministic_episodes` (the config holds this sim to one env) and the policy acts already.
    fn deterministic_now(&self) -> bool {
        self.k >= self.link.random_pool_steps
            && self.mean_action_episodes.acts_with_mean(
                self.link.run_env_steps(self.k),
                self.link.env_base,
                self.envs.running[0].episode,
            )
    }

    /// The actions of pool step `k`, and the weights version they were chosen with.
    fn wait_for_actions(&mut self, obs_header: BatchHeader) -> Result<Flow<u64>> {
        let Self {
            link,
            pacing,
            watch,
            sink,
            envs,
            k,
            ..
        } = self;
        let (k, ports, num_envs) = (*k, &link.ports, link.num_envs);
        let mut version = 0;
        let wake = link.wait_until(pacing, "the actions", &mut |_| {
            while let Some(sample) = ports.actions.receive()? {
                let header = *sample.user_header();
                // Stale, dropped: the answer to a predecessor's last observations, sent after it died; or to an
                // earlier step's, from an actor that joined late and read them from the service's history (one of
                // another config, which the learner then refuses). The step's own answer is still to come.
                if header.incarnation != link.incarnation || header.seq < k {
                    sink.stats.stale_actions += 1;
                    continue;
                }
                if header.seq > k {
                    bail!("actions for pool step {} where {k} was due", header.seq);
                }
                if sample.payload().len() != num_envs {
                    bail!(
                        "actions for pool step {k}: {} records for {num_envs} envs",
                        sample.payload().len()
                    );
                }
                for (slot, record) in envs.actions.iter_mut().zip(sample.payload()) {
                    *slot = record.action;
                }
                version = header.weights_version;
                return Ok(true);
            }
            // A new actor took the place of a dead one: it never saw this step's observations.
            if watch.newcomers(&ports.observations) {
                send_observations(&ports.observations, obs_header, link.env_base, &envs.obs)?;
            }
            Ok(false)
        })?;
        proceed!(wake.flow());
        Ok(ControlFlow::Continue(version))
    }

    /// In lockstep the actions come from exactly the weights required; free-running, never from older ones
    /// than before.
    fn check_version(&mut self, version: u64, required: u64) -> Result<()> {
        let (k, tally) = (self.k, &mut self.tally);
        if self.link.lockstep {
            if version != required {
                bail!(
                    "lockstep: the actions of pool step {k} come from weights version {version}, but the learner \
                     published version {required} before granting this step"
                );
            }
            tally.versions_checked += 1;
        } else if version < tally.max_version {
            bail!(
                "the actions of pool step {k} come from weights version {version}, older than version {} used before",
                tally.max_version
            );
        }
        tally.min_version = Some(tally.min_version.map_or(version, |v: u64| v.min(version)));
        tally.max_version = tally.max_version.max(version);
        Ok(())
    }

    /// The step's transitions to the learner, one sequence number each.
    fn send_transitions(&mut self, version: u64) -> Result<()> {
        let (link, k, envs) = (self.link, self.k, &self.envs);
        let num_envs = link.num_envs;
        let first_seq = self.tally.next_seq;
        let header = BatchHeader {
            weights_version: version,
            ..link.header_of(k)
        };
        // Counted before the send and confirmed after it: a sim killed in between is known to have been sending.
        self.sink.stats.next_seq = first_seq + num_envs as u64;
        self.sink.stats.sending = true;
        self.sink.write()?;
        link.ports
            .transitions
            .send_transitions(num_envs, header, |i, mut t| {
                let step = &envs.steps[i];
                t.set_seq(first_seq + i as u64);
                t.set_env_id(link.env_base + i as u32);
                t.set_flags(step.outcome.terminated, step.outcome.truncated);
                t.set_step(k);
                t.write_observation(&envs.obs[i]);
                t.set_action(&envs.actions[i]);
                t.set_reward(step.outcome.reward);
                t.set_goal_free_reward(step.outcome.goal_free_reward);
                t.write_next_observation(&step.outcome.obs);
            })?;
        self.tally.first_seq.get_or_insert(first_seq);
        self.tally.next_seq += num_envs as u64;
        Ok(())
    }

    /// Returns, records and the episodes that ended; the next observation of each env.
    fn close_episodes(&mut self) -> Result<()> {
        let env_base = self.link.env_base;
        let envs = &mut self.envs;
        envs.finished.clear();
        for (i, step) in envs.steps.iter().enumerate() {
            let r = &mut envs.running[i];
            r.episode_return += f64::from(step.outcome.reward);
            if let Some(recorder) = envs.recorder.as_mut() {
                recorder.write(
                    &StepRecord::of_step(&step.state, envs.actions[i], &step.outcome)
                        .in_pool(i, r.episode),
                )?;
            }
            match &step.next_obs {
                Some(next) => {
                    let facts = EpisodeFacts::from_final_step(&step.outcome, envs.turning_radius);
                    envs.finished.push(FinishedEpisodeRecord {
                        env_id: env_base + i as u32,
                        success: facts.success as u8,
                        episode: r.episode,
                        steps: u64::from(facts.steps),
                        episode_return: r.episode_return,
                        final_distance: facts.final_distance,
                        path_length: facts.path_length,
                        straight_length: facts.straight_distance,
                        reeds_shepp_length: facts.reeds_shepp_distance,
                        ..FinishedEpisodeRecord::default()
                    });
                    *r = Running {
                        episode: r.episode + 1,
                        episode_return: 0.0,
                    };
                    envs.obs[i].clone_from(next);
                }
                None => envs.obs[i].clone_from(&step.outcome.obs),
            }
        }
        Ok(())
    }

    fn send_episodes(&mut self) -> Result<()> {
        let finished = &self.envs.finished;
        if !finished.is_empty() {
            self.link
                .ports
                .episodes
                .send_copy(self.link.header_of(self.k), finished)?;
            self.tally.episodes += finished.len() as u64;
        }
        Ok(())
    }

    fn count_step(&mut self) -> Result<()> {
        self.tally.pool_steps += 1;
        self.k += 1;
        let stats = &mut self.sink.stats;
        stats.sending = false;
        stats.pool_steps = self.tally.pool_steps;
        stats.episodes = self.tally.episodes;
        self.sink.write()?;
        Ok(())
    }

    /// Report: the clean exit in the stats, the record file closed, and the summary the tests read.
    fn report(mut self, reason: &str) -> Result<()> {
        self.sink.stats.clean_exit = true;
        self.sink.write()?;
        if let Some(recorder) = self.envs.recorder {
            recorder.finish()?;
        }
        let tally = &self.tally;
        self.link.say(&format!(
            "stopped on {reason}: sent {} transitions (seq {}..{}) in {} pool steps, {} episodes; weights versions \
             {}..{}; lockstep version checks passed {}",
            tally.next_seq - tally.first_seq.unwrap_or(tally.next_seq),
            tally.first_seq.unwrap_or(tally.next_seq),
            tally.next_seq,
            tally.pool_steps,
            tally.episodes,
            tally.min_version.unwrap_or(0),
            tally.max_version,
            tally.versions_checked
        ));
        Ok(())
    }
}

fn read_control(control: &ControlInlet, sim_id: u32, pacing: &mut Pacing) -> Result<()> {
    while let Some(sample) = control.receive()? {
        for record in sample.payload().iter().filter(|r| r.sim_id == sim_id) {
            match record.kind()? {
                ControlKind::StepBudget => {
                    pacing.budget = pacing.budget.max(record.step_budget);
                    pacing.join_at.get_or_insert(record.learner_step);
                }
                ControlKind::Stop => pacing.stop = true,
            }
        }
    }
    Ok(())
}

fn send_observations(
    outlet: &ObservationOutlet,
    header: BatchHeader,
    env_base: u32,
    obs: &[Vec<f32>],
) -> Result<()> {
    outlet.send_observations(obs.len(), header, |i, mut r| {
        r.write(env_base + i as u32, header.seq, &obs[i]);
    })?;
    Ok(())
}
