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
//! whole protocol, who waits for what, is in the module doc of `learner_proc::serve`).
//!
//! A peer silent for `peer_timeout_ms` triggers a dead-node check and a report; the sim keeps its envs and
//! waits, and resends the pending observations when a new actor attaches. SIGINT / SIGTERM stop it cleanly.
//!
//! Several sims (free-running, `pipeline.num_sims`): each runs with its own `--sim-id s`, stamps `s` and its
//! process id on every batch, reads its own record of each control sample, takes its actions from its own
//! service, and steps the learner's envs `s * N .. (s + 1) * N` (the env ids of its transitions and episodes).
//! Env `i` of sim `s` joining at pool step `k` is seeded `task.seed + (k * S + s) * N + i` with `S` sims, which
//! is the single-sim rule for `S = 1`. `--stats FILE` keeps the sim's counters and its observation-to-action
//! latencies in a file rewritten around every send (see `shared::run_stats`), so they survive a SIGKILL.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shared::config::TimingMode;
use shared::metrics::EpisodeRecord as EpisodeFacts;
use shared::protocol::{
    ActionInlet, BatchHeader, ControlInlet, ControlKind, EpisodeOutlet, EpisodeRecord,
    ObservationOutlet, ProtocolConfig, ReceiverWatch, Role, RunName, RunNode, Stream, Transition,
    TransitionOutlet, WeightsInlet,
};
use shared::run_stats::{SimStats, StatsSink};
use shared::task::OBS_DIM;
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

/// The sim's ports, opened control first: a learner that sees our transitions sender attach hands its
/// newest budget to the control subscriber, which must exist by then.
struct Ports {
    control: ControlInlet,
    weights: WeightsInlet,
    actions: ActionInlet,
    observations: ObservationOutlet,
    transitions: TransitionOutlet,
    episodes: EpisodeOutlet,
}

impl Ports {
    fn open(node: &RunNode, sim_id: u32) -> Result<Self> {
        let n = node.config().num_envs;
        Ok(Self {
            control: node.inlet(Stream::Control)?,
            weights: node.inlet(Stream::Weights)?,
            actions: node.sim_inlet(Stream::Actions, sim_id)?,
            observations: node.outlet(Stream::Observations, n)?,
            transitions: node.outlet(Stream::Transitions, n)?,
            episodes: node.outlet(Stream::Episodes, n)?,
        })
    }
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

pub fn run(sim: &SimConfig, args: &TrainArgs) -> Result<()> {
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
    shared::latency::request_realtime_priority(config.pipeline.realtime_priority)
        .map_err(anyhow::Error::msg)?;
    let incarnation = std::process::id();
    let protocol = ProtocolConfig {
        num_envs,
        ..ProtocolConfig::default()
    };
    let node = RunNode::open(&run, Role::Sim, &protocol)?;
    // A predecessor killed with its ports still registered holds a port slot and a queue the learner and the
    // actor would fill; clean it up before taking its place.
    node.cleanup_dead_peers();
    let ports = Ports::open(&node, sim_id)?;
    let say = |m: &str| eprintln!("sim-proc [{}] sim {sim_id}: {m}", run.as_str());
    let mut sink = StatsSink::open(
        args.stats.as_deref(),
        SimStats {
            sim_id,
            pid: incarnation,
            ..SimStats::default()
        },
    )?;
    let header_of = |seq: u64| BatchHeader {
        incarnation,
        ..BatchHeader::new(seq).from_sim(sim_id)
    };
    let env_base = sim_id * num_envs as u32;
    let lockstep = config.pipeline.timing == TimingMode::Lockstep;
    let random_pool_steps = config.learner.learning_starts.div_ceil(num_envs as u64);

    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .context("cannot create the WaitSet")?;
    let _control_guard = waitset.attach_notification(&ports.control)?;
    let _actions_guard = waitset.attach_notification(&ports.actions)?;
    let _weights_guard = waitset.attach_notification(&ports.weights)?;
    let peer_timeout = node.config().peer_timeout();
    let mut pacing = Pacing::default();
    let mut watch = ReceiverWatch::new();

    // Waits until `ready` holds, reading control and weights on every wake-up; reports silent peers.
    let wait_until = |pacing: &mut Pacing,
                      what: &str,
                      ready: &mut dyn FnMut(&Pacing) -> Result<bool>|
     -> Result<Wake> {
        let mut since = Instant::now();
        loop {
            read_control(&ports.control, sim_id, pacing)?;
            if let Some(w) = ports.weights.receive_newest()? {
                pacing.newest_version = w.user_header().version;
            }
            if ready(pacing)? {
                return Ok(Wake::Ready);
            }
            let result = waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, peer_timeout)
                .context("waiting")?;
            if matches!(
                result,
                WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
            ) {
                return Ok(Wake::Signal);
            }
            for events in [
                ports.control.take_events()?,
                ports.actions.take_events()?,
                ports.weights.take_events()?,
            ] {
                if events.peers_died > 0 {
                    say(&format!(
                        "a dead peer was cleaned up while waiting for {what}; state kept"
                    ));
                }
            }
            if since.elapsed() >= peer_timeout {
                since = Instant::now();
                let dead = node.dead_peers();
                let cleaned = node.cleanup_dead_peers();
                if cleaned > 0 {
                    say(&format!(
                        "dead peer detected while waiting for {what}: {cleaned} node(s) {dead:?} cleaned up; state kept"
                    ));
                }
            }
        }
    };

    say("waiting for the learner's first step budget");
    if let Wake::Signal = wait_until(&mut pacing, "the learner", &mut |p| {
        Ok(p.join_at.is_some() || p.stop)
    })? {
        say("stopping on a signal before the run started");
        return Ok(());
    }
    let start = pacing.join_at.unwrap_or(0);
    let mut sim = sim.clone();
    sim.config.task.seed = sim.config.task.seed.wrapping_add(
        (start.wrapping_mul(num_sims as u64))
            .wrapping_add(u64::from(sim_id))
            .wrapping_mul(num_envs as u64),
    );
    let mut pool = EnvPool::from_config(&sim)?;
    let mut obs = vec![[0.0f32; OBS_DIM]; num_envs];
    pool.reset(&mut obs);
    let mut recorder = args
        .record
        .as_deref()
        .map(Recorder::create)
        .transpose()
        .context("cannot create the record file")?;
    let turning_radius = sim.config.robot.min_turning_radius();
    let mut running = vec![Running::default(); num_envs];
    let mut actions = vec![[0.0f32; 2]; num_envs];
    let mut steps: Vec<PoolStep> = Vec::with_capacity(num_envs);
    let mut finished: Vec<EpisodeRecord> = Vec::with_capacity(num_envs);
    let mut tally = Tally {
        next_seq: start * num_envs as u64,
        ..Tally::default()
    };
    sink.stats.first_seq = tally.next_seq;
    sink.stats.next_seq = tally.next_seq;
    sink.write()?;
    say(&format!(
        "{:?}, {} envs on {}, joining at pool step {start}, {}",
        config.pipeline.timing,
        num_envs,
        sim.backend.name(),
        shared::latency::describe(config.pipeline.realtime_priority)
    ));
    let mut k = start;
    let reason = loop {
        let wake = wait_until(&mut pacing, "a step budget", &mut |p| {
            Ok(p.stop || p.budget > k)
        })?;
        if let Wake::Signal = wake {
            break "a signal";
        }
        if pacing.stop {
            break "the learner's stop";
        }
        // Weights exist once learning started; in lockstep the version must be the one published last.
        if lockstep && k >= random_pool_steps {
            let wake = wait_until(
                &mut pacing,
                "the weights",
                &mut |p| Ok(p.newest_version > 0),
            )?;
            if let Wake::Signal = wake {
                break "a signal";
            }
        }
        // The actor must answer with weights at least this new (a restarted actor waits for them).
        let required = pacing.newest_version.max(tally.max_version);
        if ports.observations.receivers() == 0 {
            say("waiting for an actor");
            if let Wake::Signal = wait_until(&mut pacing, "an actor", &mut |_| {
                Ok(ports.observations.receivers() > 0)
            })? {
                break "a signal";
            }
        }
        let obs_header = BatchHeader {
            weights_version: required,
            ..header_of(k)
        };
        send_observations(&ports.observations, obs_header, env_base, &obs)?;
        let obs_sent = Instant::now();
        // The receivers that saw this step's observations; a count alone misses a dead actor replaced between
        // two looks, so the watch compares receiver ids.
        watch.newcomers(&ports.observations);
        let mut version = 0;
        let wake = wait_until(&mut pacing, "the actions", &mut |_| {
            while let Some(sample) = ports.actions.receive()? {
                let header = *sample.user_header();
                if header.incarnation != incarnation {
                    // The answer to a predecessor's last observations, sent after it died.
                    sink.stats.stale_actions += 1;
                    continue;
                }
                if header.seq != k {
                    bail!("actions for pool step {} where {k} was due", header.seq);
                }
                if sample.payload().len() != num_envs {
                    bail!(
                        "actions for pool step {k}: {} records for {num_envs} envs",
                        sample.payload().len()
                    );
                }
                for (slot, record) in actions.iter_mut().zip(sample.payload()) {
                    *slot = record.action;
                }
                version = header.weights_version;
                return Ok(true);
            }
            // A new actor took the place of a dead one: it never saw this step's observations.
            if watch.newcomers(&ports.observations) {
                send_observations(&ports.observations, obs_header, env_base, &obs)?;
            }
            Ok(false)
        })?;
        if let Wake::Signal = wake {
            break "a signal";
        }
        sink.stats.latency.record(obs_sent.elapsed());
        if lockstep {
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

        pool.step(&actions, &mut steps)?;
        let first_seq = tally.next_seq;
        let header = BatchHeader {
            weights_version: version,
            ..header_of(k)
        };
        // Counted before the send and confirmed after it: a sim killed in between is known to have been sending.
        sink.stats.next_seq = first_seq + num_envs as u64;
        sink.stats.sending = true;
        sink.write()?;
        ports.transitions.send_with(num_envs, header, |records| {
            for (i, (t, step)) in records.iter_mut().zip(&steps).enumerate() {
                *t = Transition {
                    seq: first_seq + i as u64,
                    env_id: env_base + i as u32,
                    terminated: step.outcome.terminated as u8,
                    truncated: step.outcome.truncated as u8,
                    step: k,
                    observation: obs[i],
                    action: actions[i],
                    reward: step.outcome.reward,
                    next_observation: step.outcome.obs,
                    ..Transition::default()
                };
            }
        })?;
        tally.first_seq.get_or_insert(first_seq);
        tally.next_seq += num_envs as u64;
        finished.clear();
        for (i, step) in steps.iter().enumerate() {
            let r = &mut running[i];
            r.episode_return += f64::from(step.outcome.reward);
            if let Some(recorder) = recorder.as_mut() {
                recorder.write(
                    &StepRecord::of_step(&step.state, actions[i], &step.outcome)
                        .in_pool(i, r.episode),
                )?;
            }
            match step.next_obs {
                Some(next) => {
                    let facts = EpisodeFacts::from_final_step(&step.outcome, turning_radius);
                    finished.push(EpisodeRecord {
                        env_id: env_base + i as u32,
                        success: facts.success as u8,
                        episode: r.episode,
                        steps: u64::from(facts.steps),
                        episode_return: r.episode_return,
                        final_distance: facts.final_distance,
                        path_length: facts.path_length,
                        straight_length: facts.straight_distance,
                        reeds_shepp_length: facts.reeds_shepp_distance,
                        ..EpisodeRecord::default()
                    });
                    *r = Running {
                        episode: r.episode + 1,
                        episode_return: 0.0,
                    };
                    obs[i] = next;
                }
                None => obs[i] = step.outcome.obs,
            }
        }
        if !finished.is_empty() {
            ports.episodes.send_copy(header_of(k), &finished)?;
            tally.episodes += finished.len() as u64;
        }
        tally.pool_steps += 1;
        k += 1;
        sink.stats.sending = false;
        sink.stats.pool_steps = tally.pool_steps;
        sink.stats.episodes = tally.episodes;
        sink.write()?;
    };
    sink.stats.clean_exit = true;
    sink.write()?;
    if let Some(recorder) = recorder {
        recorder.finish()?;
    }
    say(&format!(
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
    obs: &[[f32; OBS_DIM]],
) -> Result<()> {
    outlet.send_with(obs.len(), header, |records| {
        for (i, (r, o)) in records.iter_mut().zip(obs).enumerate() {
            r.env_id = env_base + i as u32;
            r.step = header.seq;
            r.observation = *o;
        }
    })?;
    Ok(())
}
