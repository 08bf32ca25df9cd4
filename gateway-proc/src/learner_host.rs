//! The gateway of the learner's host: the remote sims' transitions and episodes come in through the gate (once
//! and in order) and are published here as if the sims were local; the learner's weights and control go out to
//! every sim host. It also stands in for the remote readers of the weights (one subscriber per remote sim and
//! actor, from their hosts' status), so the learner starts when every sim and actor of the run is there,
//! wherever it runs.
//!
//! One loop, in stages: forward the remote sims' batches; send the learner's weights and control; every
//! heartbeat tell the other hosts this host's state, resend the newest control (a host back from a cut reads
//! its budget), resend the weights to a host behind, and report a host lost; end when the learner is gone.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iceoryx2::prelude::*;
use protocol::remote::{HostStatus, RemoteStream, decode_frame, encode_frame};
use protocol::{
    BatchHeader, ControlInlet, ControlRecord, EpisodeOutlet, FinishedEpisodeRecord, Stream, TransitionOutlet,
    WeightsHeader, WeightsInlet,
};
use zenoh::bytes::ZBytes;
use zenoh::pubsub::Publisher;

use crate::link::{self, Heard, Inbox, Link, PeerHosts, Side, Wakeup};
use crate::relay::{Admit, Gate};
use crate::{Gateway, Heartbeat, POLL};

struct Ports {
    transitions: TransitionOutlet,
    episodes: EpisodeOutlet,
    weights: WeightsInlet,
    control: ControlInlet,
}

pub fn run(gateway: Gateway) -> Result<()> {
    let node = &gateway.node;
    let config = node.config();
    let ports = Ports {
        transitions: node.outlet(Stream::Transitions, config.transition_batch_words())?,
        episodes: node.outlet(Stream::Episodes, config.num_envs)?,
        weights: node.inlet(Stream::Weights)?,
        control: node.inlet(Stream::Control)?,
    };
    let link = Link::open(Side::Learner, &gateway.config.gateway, gateway.keys.clone())?;
    let keys = link.keys.clone();
    let wakeup = Wakeup::new()?;
    let mut host = LearnerHost {
        transitions_in: link.inbox(keys.all_transitions(), &wakeup)?,
        episodes_in: link.inbox(keys.all_episodes(), &wakeup)?,
        status_in: link.inbox(keys.any_config_status(), &wakeup)?,
        weights_out: link.publisher(RemoteStream::Weights)?,
        control_out: link.publisher(RemoteStream::Control)?,
        status_out: link.publisher(RemoteStream::Status)?,
        gate: Gate::default(),
        weights_stand_ins: Vec::new(),
        peers: PeerHosts::new(Duration::from_millis(gateway.config.gateway.host_timeout_ms)),
        newest_weights: None,
        newest_control: None,
        last_control_seq: None,
        learner_seen: false,
        episode_batches: 0,
        weights_sent: 0,
        weights_torn: 0,
        link,
        gateway: &gateway,
    };
    host.gateway.say(&format!(
        "learner host {:?} listening on {}",
        host.gateway.host, host.gateway.config.gateway.endpoint
    ));
    host.run(&ports, &wakeup)
}

struct LearnerHost<'a> {
    gateway: &'a Gateway,
    #[allow(dead_code)] // holds the session the ports below live on
    link: Link,
    transitions_in: Inbox,
    episodes_in: Inbox,
    status_in: Inbox,
    weights_out: Publisher<'static>,
    control_out: Publisher<'static>,
    status_out: Publisher<'static>,
    gate: Gate,
    /// Stand-ins for the remote readers of the weights, beyond this gateway's own.
    weights_stand_ins: Vec<WeightsInlet>,
    peers: PeerHosts,
    /// (version, frame) of the newest weights sent.
    newest_weights: Option<(u64, ZBytes)>,
    newest_control: Option<ZBytes>,
    last_control_seq: Option<u64>,
    learner_seen: bool,
    episode_batches: u64,
    weights_sent: u64,
    weights_torn: u64,
}

impl LearnerHost<'_> {
    fn run(&mut self, ports: &Ports, wakeup: &Wakeup) -> Result<()> {
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .context("cannot create the WaitSet")?;
        let _weights = waitset.attach_notification(&ports.weights)?;
        let _control = waitset.attach_notification(&ports.control)?;
        let _network = waitset.attach_notification(wakeup)?;
        let mut heartbeat = Heartbeat::new(&self.gateway.config.gateway);
        loop {
            if let Some(signal) = protocol::signals::stop_requested() {
                self.report(&format!("stopped by {}", signal.name()));
                return Ok(());
            }
            wakeup.clear();
            self.send_control(ports)?;
            self.forward_transitions(ports)?;
            self.forward_episodes(ports)?;
            self.send_weights(ports)?;
            if heartbeat.due() {
                self.heartbeat()?;
                if self.learner_seen && ports.weights.senders() == 0 {
                    self.report("the learner is gone");
                    return Ok(());
                }
            }
            waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, POLL)
                .context("waiting for the learner")?;
            ports.weights.take_events()?;
            ports.control.take_events()?;
        }
    }

    /// Forward stage: each remote pool step once, in order; what the gate drops comes again with a resend.
    fn forward_transitions(&mut self, ports: &Ports) -> Result<()> {
        let mut words = Vec::new();
        for sample in self.transitions_in.drain() {
            let header: BatchHeader = decode_frame("transitions", &sample.payload().to_bytes(), &mut words)?;
            let first = header.first_from_gateway();
            let verdict = self.gate.admit(header.sim_id, header.incarnation, header.seq, first);
            if matches!(verdict, Admit::Forward | Admit::AfterLoss) {
                let header = BatchHeader {
                    flags: header.flags | BatchHeader::FORWARDED,
                    ..header
                };
                ports.transitions.send_copy(header, &words)?;
            }
        }
        Ok(())
    }

    fn forward_episodes(&mut self, ports: &Ports) -> Result<()> {
        let mut records: Vec<FinishedEpisodeRecord> = Vec::new();
        for sample in self.episodes_in.drain() {
            let header: BatchHeader = decode_frame("episodes", &sample.payload().to_bytes(), &mut records)?;
            ports.episodes.send_copy(header, &records)?;
            self.episode_batches += 1;
        }
        Ok(())
    }

    /// Send stage: the learner's newest weights, checked whole, to every sim host.
    fn send_weights(&mut self, ports: &Ports) -> Result<()> {
        let Some(sample) = ports.weights.receive_newest()? else {
            return Ok(());
        };
        self.learner_seen = true;
        let header = *sample.user_header();
        if header.verify(sample.payload()).is_err() {
            self.weights_torn += 1;
            return Ok(());
        }
        let frame = ZBytes::from(encode_frame::<WeightsHeader, f32>(&header, sample.payload()));
        drop(sample);
        link::put(&self.weights_out, frame.clone())?;
        self.weights_sent += 1;
        self.newest_weights = Some((header.version, frame));
        Ok(())
    }

    /// The learner's control records to every sim host; each one also says how far the learner is per sim,
    /// where the gate starts (again, after the learner was resumed from its checkpoint).
    fn send_control(&mut self, ports: &Ports) -> Result<()> {
        while let Some(sample) = ports.control.receive()? {
            self.learner_seen = true;
            let header = *sample.user_header();
            let restart = self.last_control_seq.is_some_and(|last| header.seq < last);
            self.last_control_seq = Some(header.seq);
            for record in sample.payload() {
                self.gate.learner_holds(record.sim_id, record.learner_step, restart);
            }
            let frame = ZBytes::from(encode_frame::<BatchHeader, ControlRecord>(&header, sample.payload()));
            drop(sample);
            link::put(&self.control_out, frame.clone())?;
            self.newest_control = Some(frame);
        }
        Ok(())
    }

    /// Heartbeat stage.
    fn heartbeat(&mut self) -> Result<()> {
        let status = HostStatus {
            weights_version: self.newest_weights.as_ref().map_or(0, |(v, _)| *v),
            ..self.gateway.status(true)
        };
        for (theirs, heard) in self.peers.exchange(&status, &self.status_out, &self.status_in)? {
            let name = &theirs.host;
            match heard {
                Heard::Joined if theirs.learner_host => self.gateway.say(&format!(
                    "host {name:?} is a second learner host of this run: start one learner host and connect the \
                     others to it"
                )),
                Heard::Joined => self.gateway.say(&format!(
                    "host {name:?} joined: {} sim(s), {} reader(s) of the weights",
                    theirs.transition_senders, theirs.weights_receivers
                )),
                Heard::Refused(why) => self.gateway.say(&why),
                _ => {}
            }
        }
        for lost in self.peers.lost(Instant::now()) {
            let host = &lost.status.host;
            if lost.status.finished {
                self.gateway.say(&format!("host {host:?} left after the learner's Stop"));
            } else {
                self.gateway.say(&format!(
                    "host {host:?} lost (nothing for {} ms): its {} sim(s) wait for it; the learner keeps its state",
                    self.gateway.config.gateway.host_timeout_ms, lost.status.transition_senders
                ));
            }
        }
        // A host back from a cut reads its budget, and one behind gets the newest weights.
        if let Some(frame) = &self.newest_control {
            link::put(&self.control_out, frame.clone())?;
        }
        if let Some((version, frame)) = &self.newest_weights
            && self.peers.hosts.values().any(|h| h.status.weights_version < *version)
        {
            link::put(&self.weights_out, frame.clone())?;
        }
        self.stand_in_for_remote_readers()
    }

    /// Holds one weights subscriber per remote reader beyond this gateway's own subscriber.
    fn stand_in_for_remote_readers(&mut self) -> Result<()> {
        let remote: usize = self.peers.hosts.values().map(|h| h.status.weights_receivers).sum();
        let wanted = remote.saturating_sub(1);
        while self.weights_stand_ins.len() < wanted {
            self.weights_stand_ins.push(self.gateway.node.inlet(Stream::Weights)?);
        }
        self.weights_stand_ins.truncate(wanted);
        Ok(())
    }

    fn report(&self, reason: &str) {
        let g = &self.gate;
        self.gateway.say(&format!(
            "{reason}: forwarded {} transition batches ({} across a gap a dead sim-host gateway left; dropped {} \
             repeats, {} early, {} of replaced sim processes) and {} episode batches; sent {} weights versions ({} \
             torn refused)",
            g.forwarded,
            g.after_loss,
            g.repeats,
            g.early,
            g.retired,
            self.episode_batches,
            self.weights_sent,
            self.weights_torn
        ));
    }
}
