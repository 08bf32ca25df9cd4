//! A [`Controller`] that lives in another process: the evaluation runner of [`shared::evaluation`] drives it
//! like an in-process controller, and each `act` publishes the observation on the run's observation service
//! (flagged [`BatchHeader::DETERMINISTIC`]: evaluation uses the test-time policy) and waits for the answer on the
//! action service. Whatever serves those services answers: `actor-proc serve --policy FILE --deterministic`,
//! `actor-proc serve --classical`, or anything else speaking the protocol.
//!
//! Why a separate controller process and not the policy in the simulator: the evaluated controller is then
//! exactly the process that drives the robot through the bridge, on the same services.
//!
//! The peer can be absent or die; neither may hang the evaluation. [`RemoteController::connect`] waits at most
//! the connect deadline for a receiver of the observations. While an answer is awaited, every
//! `peer_timeout_ms` without one the controller's liveness is checked (a detached receiver or a dead node is an
//! error naming it at once), and the answer deadline bounds a controller that lives but does not answer. A
//! SIGINT / SIGTERM ends the wait too ([`RemoteController::interrupted`] then says so).
//!
//! The runner's [`Controller::reset`] at a new goal is not sent anywhere: the other side sees the new goal in
//! the observation ([`shared::evaluation::ResetOnNewGoal`]), as it does behind the robot bridge.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSet;
use protocol::{BatchHeader, RunNode, StepPorts};
use shared::error::Error;
use shared::evaluation::Controller;

/// How far past a wait slice a look at the clock must come to count as a suspension, not a slow wake-up.
const SUSPENSION: Duration = Duration::from_secs(1);

/// How long the evaluation waits for its controller.
#[derive(Clone, Copy, Debug)]
pub struct Deadlines {
    /// For a controller to attach before the first step.
    pub connect: Duration,
    /// For one answer of a controller that is alive.
    pub answer: Duration,
}

/// The controller process behind the run's services.
pub struct RemoteController<'a> {
    node: &'a RunNode,
    ports: &'a StepPorts,
    waitset: &'a WaitSet<ipc::Service>,
    deadlines: Deadlines,
    /// Sequence number of the next observation batch.
    seq: u64,
    interrupted: bool,
    /// Time spent from publishing an observation to its answer, over all steps.
    waited: Duration,
}

/// How to start a controller on this run, for the error messages.
fn start_hint(run: &str) -> String {
    format!(
        "start one on this run: `actor-proc serve --run {run} --policy FILE --deterministic` or \
         `actor-proc serve --run {run} --classical` (scripts/eval.sh starts both sides)"
    )
}

impl<'a> RemoteController<'a> {
    /// Waits up to `deadlines.connect` for a controller on the observation service. `waitset` must have the
    /// action inlet attached, so that answers wake it.
    pub fn connect(
        node: &'a RunNode,
        ports: &'a StepPorts,
        waitset: &'a WaitSet<ipc::Service>,
        deadlines: Deadlines,
    ) -> Result<Self, Error> {
        let mut controller = Self {
            node,
            ports,
            waitset,
            deadlines,
            seq: 0,
            interrupted: false,
            waited: Duration::ZERO,
        };
        let start = Instant::now();
        // Setup only: polling a few times a second costs nothing and lets a signal through.
        const POLL: Duration = Duration::from_millis(50);
        while ports.observations.receivers() == 0 {
            if start.elapsed() >= deadlines.connect {
                return Err(controller.error(format!(
                    "no controller attached to {:?} within {:.1} s (--connect-timeout); {}",
                    ports.observations.service_name(),
                    deadlines.connect.as_secs_f64(),
                    start_hint(node.run().as_str())
                )));
            }
            controller.wait(POLL)?;
        }
        Ok(controller)
    }

    /// True when a signal ended the evaluation.
    pub fn interrupted(&self) -> bool {
        self.interrupted
    }

    /// Observation batches answered so far.
    pub fn steps(&self) -> u64 {
        self.seq
    }

    /// Mean time from an observation to its answer.
    pub fn mean_round_trip(&self) -> Duration {
        self.waited / self.seq.max(1) as u32
    }

    fn error(&self, message: String) -> Error {
        Error::Peer {
            what: format!("controller of run {:?}", self.node.run().as_str()),
            message,
        }
    }

    /// Sleeps in the WaitSet up to `timeout`; a signal is an error (and marks the controller interrupted).
    fn wait(&mut self, timeout: Duration) -> Result<(), Error> {
        self.waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(|e| self.error(format!("waiting on the action service failed: {e:?}")))?;
        // A wake-up by another signal (a SIGCONT after a stop) is no interruption (see `protocol::signals`).
        if protocol::signals::stop_requested().is_some() {
            self.interrupted = true;
            return Err(self.error(format!(
                "interrupted by a signal at step {}; no report written",
                self.seq
            )));
        }
        // The events only wake us; consumed here so that the next wait sleeps again.
        self.ports
            .actions
            .take_events()
            .map_err(|e| self.error(format!("reading the action service's events: {e}")))?;
        Ok(())
    }

    /// An error when the controller is gone: its node died or it detached from the observations.
    fn check_alive(&self, waiting_for: &str) -> Result<(), Error> {
        let dead = self.node.reap_dead_peers().names;
        if !dead.is_empty() {
            return Err(self.error(format!(
                "the controller process died while {waiting_for} (dead node(s) {dead:?}, cleaned up); see its log"
            )));
        }
        if self.ports.observations.receivers() == 0 {
            return Err(self.error(format!(
                "the controller detached from {:?} while {waiting_for} (its process ended?); {}",
                self.ports.observations.service_name(),
                start_hint(self.node.run().as_str())
            )));
        }
        Ok(())
    }
}

impl Controller for RemoteController<'_> {
    fn reset(&mut self, _obs: &[f32]) {}

    fn act(&mut self, obs: &[f32]) -> Result<[f32; 2], Error> {
        let seq = self.seq;
        let header = BatchHeader {
            flags: BatchHeader::DETERMINISTIC,
            ..BatchHeader::new(seq)
        };
        let sent_at = Instant::now();
        self.ports
            .observations
            .send_observations(1, header, |_, mut record| record.write(0, seq, obs))
            .map_err(|e| self.error(format!("cannot send observation {seq}: {e}")))?;
        let waiting_for = format!("waiting for the answer to observation {seq}");
        let peer_timeout = self.node.config().peer_timeout();
        // The answer's deadline counts from the observation, or from the end of a suspension: a look at the
        // clock far later than any wait slice means this process was stopped (Ctrl-Z, SIGSTOP) or the machine
        // slept, and the controller most likely with it, so the wait for it starts again.
        let mut deadline_from = sent_at;
        let mut looked = sent_at;
        loop {
            let sample = self
                .ports
                .actions
                .receive()
                .map_err(|e| self.error(format!("{waiting_for}: {e}")))?;
            if let Some(sample) = sample {
                let h = *sample.user_header();
                if h.seq != seq {
                    return Err(self.error(format!(
                        "answer for observation {} where {seq} was due (another simulator on this run?)",
                        h.seq
                    )));
                }
                if !h.deterministic() {
                    return Err(self.error(format!(
                        "the answer to observation {seq} is not flagged deterministic"
                    )));
                }
                let [answer] = sample.payload() else {
                    return Err(self.error(format!(
                        "{} action records for observation {seq}, 1 expected",
                        sample.payload().len()
                    )));
                };
                let action = answer.action;
                drop(sample);
                self.waited += sent_at.elapsed();
                self.seq += 1;
                return Ok(action);
            }
            let now = Instant::now();
            if now.duration_since(looked) > peer_timeout + SUSPENSION {
                deadline_from = now;
            }
            looked = now;
            let waited = now.duration_since(deadline_from);
            if waited >= self.deadlines.answer {
                return Err(self.error(format!(
                    "no answer to observation {seq} within {:.1} s (--answer-timeout), though the controller \
                     is attached; is it stuck?",
                    self.deadlines.answer.as_secs_f64()
                )));
            }
            let slice = peer_timeout.min(self.deadlines.answer - waited);
            let before = Instant::now();
            self.wait(slice)?;
            // Woken without an event: a deadline passed; the peer may be gone.
            if before.elapsed() >= slice {
                self.check_alive(&waiting_for)?;
            }
        }
    }
}
