//! The actor's event loop: sleep in a `WaitSet` until observations, weights, a missed deadline or a signal;
//! answer every observation batch exactly once, in order, with the newest checked weights, or, with
//! `--classical`, with the classical controller (which needs no weights).
//!
//! Each sim's batches are answered on that sim's actions service (opened at its first batch). A batch asks
//! for weights at least as new as the sim has seen (`weights_version` of its header); a restarted actor that
//! has not received them yet keeps the batch until they arrive rather than answer at random. Every weights
//! sample is checked (layout, length, checksum) before use; a sample whose checksum does not match is a torn
//! read: it is counted and refused, and the actor keeps its weights. `--stats FILE` keeps the counts.
//!
//! A simulator that stops sending for `peer_timeout_ms` triggers a dead-node check: a killed peer is reported
//! and its resources cleaned up, and the actor keeps its weights and RNG state and answers the next simulator
//! that attaches to the run. SIGINT and SIGTERM end the loop; the ports, then the node, are dropped on return.

use std::collections::VecDeque;

use anyhow::{Context, Result};
use iceoryx2::prelude::*;
use protocol::{
    ActionOutlets, ActionRecord, ActorPorts, BatchHeader, ObservationBatch, ObservationInlet,
    PROTOCOL_VERSION, ProtocolError, Role, RunName, RunNode, StreamEvents, WeightsInlet,
};
use shared::run_stats::{ActorStats, StatsSink};

type Stats = StatsSink<ActorStats>;

use shared::policy::PolicyLayout;

use crate::brain::{Brain, ParamsOrigin};
use crate::classical::ClassicalDriver;
use crate::cli::ServeArgs;
use crate::policy_file;

/// What answers the observations.
enum Driver {
    Policy(Box<Brain>),
    Classical(ClassicalDriver),
}

impl Driver {
    fn weights_version(&self) -> u64 {
        match self {
            Driver::Policy(brain) => brain.weights_version(),
            Driver::Classical(_) => 0,
        }
    }

    fn act(
        &mut self,
        records: ObservationBatch<'_>,
        deterministic: bool,
        out: &mut [ActionRecord],
    ) -> Result<()> {
        match self {
            Driver::Policy(brain) => brain.act(records, deterministic, out),
            // Deterministic by construction.
            Driver::Classical(classical) => classical.act(records, out),
        }
    }
}

pub fn run(args: ServeArgs) -> Result<()> {
    let run = RunName::new(&args.run.run)?;
    let resolved = args.resolve()?;
    let mut protocol = resolved.protocol;
    let log = Log {
        run: run.as_str().to_string(),
    };
    let (mut driver, listen_to_learner, origin) = if args.classical {
        let classical = ClassicalDriver::new(&args.load_config()?, protocol.num_envs)?;
        let origin = format!(
            "the classical controller, planning turning radius {:.3} m",
            classical.turning_radius()
        );
        (Driver::Classical(classical), false, origin)
    } else {
        let (layout, file_params) = match &args.policy {
            Some(path) => {
                let (layout, params) = policy_file::load(path)?;
                if args.config.is_empty() {
                    // The file names what the policy observes; with a config, the run's layout must be it.
                    protocol.observation_len = layout.input_len();
                }
                (layout, Some(params))
            }
            None => (PolicyLayout::new(resolved.arch)?, None),
        };
        let mut brain = Brain::new(
            layout,
            protocol.num_envs,
            protocol.observation_len,
            resolved.seed,
            args.deterministic,
        )?;
        let listen_to_learner = file_params.is_none();
        if let Some(params) = file_params {
            brain.load_file_params(params)?;
        }
        let origin = format!(
            "layout hash {:#018x}, {} parameters, {}",
            brain.layout().hash,
            brain.layout().len,
            if listen_to_learner {
                "weights from the learner"
            } else {
                "weights from the policy file"
            }
        );
        (Driver::Policy(Box::new(brain)), listen_to_learner, origin)
    };

    let node = RunNode::open(&run, Role::Actor, &protocol)?;
    // A killed predecessor's observation queue would otherwise stay attached until someone cleans it up, and
    // the sims' lossless sends would wait on it once it is full.
    node.cleanup_dead_peers();
    let mut ports = ActorPorts::open(&node)?;
    let mut stats = Stats::open(
        args.stats.as_deref(),
        ActorStats {
            pid: std::process::id(),
            ..ActorStats::default()
        },
    )?;
    protocol::process::request_realtime_priority(resolved.realtime_priority)
        .map_err(anyhow::Error::msg)?;
    log.say(&format!(
        "serving (protocol version {PROTOCOL_VERSION}, {origin}, {}, config hash {})",
        protocol::process::describe(resolved.realtime_priority),
        node.config()
            .config_hash
            .as_deref()
            .unwrap_or("- (no config)")
    ));
    let stop = serve(
        &node,
        &mut ports,
        &mut driver,
        listen_to_learner,
        &log,
        &mut stats,
    )?;
    stats.stats.clean_exit = true;
    stats.write()?;
    if let Driver::Classical(classical) = &driver {
        log.say(&format!(
            "the classical controller saw {} goals",
            classical.goals()
        ));
        let s = classical.searches();
        if s.searches > 0 {
            log.say(&format!(
                "obstacle searches: {} ({} found no path), {} expansions, planning time mean {:.1} ms, longest {:.1} ms",
                s.searches,
                s.failed,
                s.expansions,
                1e3 * s.seconds / s.searches as f64,
                1e3 * s.longest_seconds
            ));
        }
    }
    log.say(&format!("stopping on {}", stop.name()));
    Ok(())
}

/// Lines on stderr, prefixed with the run, for the operator and the tests.
struct Log {
    run: String,
}

impl Log {
    fn say(&self, message: &str) {
        eprintln!("actor-proc [{}]: {message}", self.run);
    }
}

/// An observation batch kept until the weights it asks for arrive (its words, as sent).
struct Pending {
    header: BatchHeader,
    words: Vec<u32>,
}

/// Whether a simulator is feeding the actor, to report changes once.
#[derive(Default)]
struct PeerWatch {
    sim_attached: bool,
}

fn serve(
    node: &RunNode,
    ports: &mut ActorPorts,
    driver: &mut Driver,
    listen_to_learner: bool,
    log: &Log,
    stats: &mut Stats,
) -> Result<protocol::signals::StopSignal> {
    let ActorPorts {
        observations,
        actions,
        weights,
    } = ports;
    let (observations, weights) = (&*observations, &*weights);
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .context("cannot create the WaitSet")?;
    let obs_guard = waitset
        .attach_deadline(observations, node.config().peer_timeout())
        .context("cannot attach the observations to the WaitSet")?;
    let weights_guard = if listen_to_learner {
        Some(
            waitset
                .attach_notification(weights)
                .context("cannot attach the weights to the WaitSet")?,
        )
    } else {
        None
    };
    let mut watch = PeerWatch::default();
    let mut answered: u64 = 0;
    let mut pending: VecDeque<Pending> = VecDeque::new();
    loop {
        // Only SIGINT and SIGTERM stop; whatever else wakes the wait (a SIGCONT after a SIGSTOP or Ctrl-Z)
        // is waited through (see `protocol::signals`).
        if let Some(signal) = protocol::signals::stop_requested() {
            log.say(&format!("answered {answered} observation batches"));
            return Ok(signal);
        }
        let (mut obs_woke, mut weights_woke, mut missed) = (false, false, false);
        waitset
            .wait_and_process_once(|id| {
                if id.has_event_from(&obs_guard) {
                    obs_woke = true;
                }
                if id.has_missed_deadline(&obs_guard) {
                    missed = true;
                }
                if weights_guard.as_ref().is_some_and(|g| id.has_event_from(g)) {
                    weights_woke = true;
                }
                CallbackProgression::Continue
            })
            .context("waiting for observations")?;
        if protocol::signals::stop_requested().is_some() {
            continue;
        }
        if weights_woke {
            weights.take_events()?;
        }
        if let (true, Driver::Policy(brain)) = (listen_to_learner, &mut *driver) {
            take_newest_weights(weights, brain, log, &mut stats.stats)?;
        }
        if obs_woke {
            let events = observations.take_events()?;
            report_peer_events(&events, &mut watch, driver, log);
        }
        // Batches that waited for newer weights go first, in order.
        while let Some(first) = pending.front() {
            if !weights_ready(driver, listen_to_learner, &first.header) {
                break;
            }
            let first = pending.pop_front().expect("a front exists");
            let records = observations.shape().observations(&first.words);
            answer(node, actions, driver, &first.header, records)?;
            answered += 1;
        }
        // Also after a deadline: a batch sent before our listener existed woke nobody.
        while let Some(sample) = observations.receive()? {
            if !watch.sim_attached {
                watch.sim_attached = true;
                log.say("simulator attached");
            }
            if let (true, Driver::Policy(brain)) = (listen_to_learner, &mut *driver) {
                // In lockstep the learner publishes before the sim steps: act with those weights.
                take_newest_weights(weights, brain, log, &mut stats.stats)?;
            }
            let header = *sample.user_header();
            if pending.is_empty() && weights_ready(driver, listen_to_learner, &header) {
                let records = observations.shape().observations(sample.payload());
                answer(node, actions, driver, &header, records)?;
                answered += 1;
            } else {
                if pending.is_empty() {
                    log.say(&format!(
                        "sim {} asks for weights version {} or newer; waiting for them",
                        header.sim_id,
                        header.weights_version.max(1)
                    ));
                }
                if !driver_has_policy(driver) {
                    // A robot's bridge sends on without waiting for answers: only its newest observation is
                    // worth answering once the first weights come (a sim has one batch out at a time).
                    pending.retain(|p| p.header.sim_id != header.sim_id);
                }
                pending.push_back(Pending {
                    header,
                    words: sample.payload().to_vec(),
                });
            }
        }
        stats.stats.batches_answered = answered;
        stats.write()?;
        if missed {
            check_for_dead_peers(node, observations, &mut watch, driver, log);
        }
    }
}

/// Whether a batch can be answered now (a policy file or the classical controller answer anything): an actor on
/// the learner's weights waits for the version the batch asks for, and a deterministic one (a robot watching a
/// policy learn) also for the learner's first weights, so that the robot does not drive with random actions
/// meanwhile.
fn weights_ready(driver: &Driver, listen_to_learner: bool, header: &BatchHeader) -> bool {
    !listen_to_learner || (driver_has_policy(driver) && driver.weights_version() >= header.weights_version)
}

fn driver_has_policy(driver: &Driver) -> bool {
    match driver {
        Driver::Policy(brain) => brain.has_policy_for_deterministic(),
        Driver::Classical(_) => true,
    }
}

fn take_newest_weights(
    weights: &WeightsInlet,
    brain: &mut Brain,
    log: &Log,
    counts: &mut ActorStats,
) -> Result<()> {
    if let Some(sample) = weights.receive_newest()? {
        let header = *sample.user_header();
        if brain.weights_version() == header.version && brain.origin() != ParamsOrigin::None {
            return Ok(());
        }
        counts.weights_read += 1;
        if header.version < brain.weights_version() {
            counts.weights_stale += 1;
            log.say(&format!(
                "weights version {} refused: older than version {} in use",
                header.version,
                brain.weights_version()
            ));
            return Ok(());
        }
        if let Err(e) = brain.load_weights(&header, sample.payload()) {
            if let Some(torn @ ProtocolError::WeightsTorn { .. }) =
                e.downcast_ref::<ProtocolError>()
            {
                counts.weights_torn += 1;
                log.say(&format!(
                    "{torn}; keeping version {}",
                    brain.weights_version()
                ));
                return Ok(());
            }
            return Err(e.context(format!(
                "weights version {} from {:?}",
                header.version,
                weights.service_name()
            )));
        }
        counts.weights_taken += 1;
        log.say(&format!(
            "acting with weights version {} (learner step {})",
            header.version, header.learner_step
        ));
    }
    Ok(())
}

fn answer(
    node: &RunNode,
    actions: &mut ActionOutlets,
    driver: &mut Driver,
    obs_header: &BatchHeader,
    records: ObservationBatch<'_>,
) -> Result<()> {
    let header = BatchHeader {
        protocol_version: PROTOCOL_VERSION,
        weights_version: driver.weights_version(),
        ..*obs_header
    };
    let outlet = actions.get(node, obs_header.sim_id)?;
    let mut sample = outlet.loan(records.len(), header)?;
    driver
        .act(records, obs_header.deterministic(), sample.payload_mut())
        .with_context(|| {
            format!(
                "observation batch {} of sim {}",
                obs_header.seq, obs_header.sim_id
            )
        })?;
    outlet.send(sample)?;
    Ok(())
}

fn report_peer_events(events: &StreamEvents, watch: &mut PeerWatch, driver: &Driver, log: &Log) {
    // Our own cleanup also raises PEER_DIED; report only deaths we had not noticed.
    if events.peers_died > 0 && watch.sim_attached {
        log.say(&format!(
            "a dead simulator was detected and cleaned up by another process; state kept (weights version {})",
            driver.weights_version()
        ));
        watch.sim_attached = false;
    }
    if events.peers_detached > 0 && watch.sim_attached {
        log.say("simulator detached");
        watch.sim_attached = false;
    }
}

fn check_for_dead_peers(
    node: &RunNode,
    observations: &ObservationInlet,
    watch: &mut PeerWatch,
    driver: &Driver,
    log: &Log,
) {
    let dead = node.reap_dead_peers();
    if dead.cleaned > 0 {
        log.say(&format!(
            "dead peer detected: {} node(s) {:?} cleaned up; state kept (weights version {})",
            dead.cleaned,
            dead.names,
            driver.weights_version()
        ));
    }
    if observations.senders() == 0 && watch.sim_attached {
        watch.sim_attached = false;
        log.say("simulator gone; waiting for a new one");
    }
}
