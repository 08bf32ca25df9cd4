//! The gateway of a host of sims (or of the robot's bridge) and their actor: its sims' transitions and episodes
//! go to the learner host, kept until the learner acknowledges them; the learner's weights and control come
//! back and are published here, where the sims and the actor read them as if the learner were local.
//!
//! One loop, in stages: take what the sims sent and forward it; publish what the learner host sent; resend
//! what waits too long for its acknowledgement; every heartbeat tell the other hosts this host's state; end
//! once the learner said `Stop` and the sims are gone.

use std::collections::BTreeMap;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result};
use iceoryx2::prelude::*;
use protocol::remote::{HostStatus, RemoteStream, decode_frame, encode_frame};
use protocol::{
    BatchHeader, ControlKind, ControlOutlet, ControlRecord, EpisodeInlet, Stream, TransitionInlet, WeightsHeader,
    WeightsOutlet,
};
use shared::run_stats::LatencyHistogram;
use zenoh::bytes::ZBytes;
use zenoh::pubsub::Publisher;

use crate::link::{self, Heard, Inbox, Link, PeerHosts, Side, Wakeup};
use crate::relay::Outbox;
use crate::{Gateway, Heartbeat, POLL};

/// What the sims of this host sent, and what reached them.
#[derive(Default)]
struct Counters {
    transition_batches: u64,
    episode_batches: u64,
    weights_published: u64,
    weights_torn: u64,
    controls_published: u64,
    /// From the learner host's send (its clock) to the weights' publication here (this host's clock).
    weights_latency: LatencyHistogram,
}

struct Ports {
    transitions: TransitionInlet,
    episodes: EpisodeInlet,
    weights: WeightsOutlet,
    control: ControlOutlet,
}

pub fn run(gateway: Gateway) -> Result<()> {
    let node = &gateway.node;
    let ports = Ports {
        // The control first, as a sim opens it: a sim that attaches finds the newest budget.
        control: node.outlet(Stream::Control, gateway.num_sims)?,
        weights: node.outlet(Stream::Weights, 1)?,
        transitions: node.inlet(Stream::Transitions)?,
        episodes: node.inlet(Stream::Episodes)?,
    };
    let link = Link::open(Side::Sims, &gateway.config.gateway, gateway.keys.clone())?;
    let wakeup = Wakeup::new()?;
    let mut host = SimHost {
        weights_in: link.inbox(link.keys.key(RemoteStream::Weights), &wakeup)?,
        control_in: link.inbox(link.keys.key(RemoteStream::Control), &wakeup)?,
        status_in: link.inbox(link.keys.any_config_status(), &wakeup)?,
        status_out: link.publisher(RemoteStream::Status)?,
        publishers: BTreeMap::new(),
        outbox: Outbox::default(),
        peers: PeerHosts::new(Duration::from_millis(gateway.config.gateway.host_timeout_ms)),
        counters: Counters::default(),
        last_control: None,
        weights_version: 0,
        stop_seen: false,
        sims_seen: false,
        unreached_since: Some(Instant::now()),
        link,
        gateway: &gateway,
        ports: &ports,
    };
    host.gateway.say(&format!(
        "sim host {:?} connecting to the learner host at {}",
        host.gateway.host, host.gateway.config.gateway.endpoint
    ));
    host.run(&wakeup)
}

struct SimHost<'a> {
    gateway: &'a Gateway,
    ports: &'a Ports,
    link: Link,
    weights_in: Inbox,
    control_in: Inbox,
    status_in: Inbox,
    status_out: Publisher<'static>,
    /// Per sim id: its transitions' and its episodes' publishers.
    publishers: BTreeMap<u32, (Publisher<'static>, Publisher<'static>)>,
    outbox: Outbox<ZBytes>,
    peers: PeerHosts,
    counters: Counters,
    /// The newest control sample published here, as its frame (a repeat is not published again).
    last_control: Option<Vec<u8>>,
    weights_version: u64,
    stop_seen: bool,
    sims_seen: bool,
    /// Since when the learner host has not been heard from, until it is (then None): said once after a host
    /// timeout, since a link that does not come up is otherwise silent.
    unreached_since: Option<Instant>,
}

impl SimHost<'_> {
    fn run(&mut self, wakeup: &Wakeup) -> Result<()> {
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .context("cannot create the WaitSet")?;
        let _transitions = waitset.attach_notification(&self.ports.transitions)?;
        let _episodes = waitset.attach_notification(&self.ports.episodes)?;
        let _network = waitset.attach_notification(wakeup)?;
        let mut heartbeat = Heartbeat::new(&self.gateway.config.gateway);
        let resend_after = Duration::from_millis(self.gateway.config.gateway.resend_ms);
        loop {
            if let Some(signal) = protocol::signals::stop_requested() {
                self.report(&format!("stopped by {}", signal.name()));
                return Ok(());
            }
            wakeup.clear();
            self.forward_transitions()?;
            self.forward_episodes()?;
            self.publish_weights()?;
            self.publish_control()?;
            self.resend(resend_after)?;
            if heartbeat.due() {
                self.heartbeat()?;
                if self.finished() {
                    self.heartbeat()?;
                    self.report("the learner's Stop reached every sim of this host");
                    return Ok(());
                }
            }
            waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, POLL)
                .context("waiting for the sims")?;
            self.ports.transitions.take_events()?;
            self.ports.episodes.take_events()?;
        }
    }

    fn publishers_of(&mut self, sim: u32) -> Result<&(Publisher<'static>, Publisher<'static>)> {
        if !self.publishers.contains_key(&sim) {
            let pair = (
                self.link.publisher(RemoteStream::Transitions(sim))?,
                self.link.publisher(RemoteStream::Episodes(sim))?,
            );
            self.publishers.insert(sim, pair);
        }
        Ok(&self.publishers[&sim])
    }

    /// Forward stage: each transition batch goes out marked as forwarded and stays in the outbox.
    fn forward_transitions(&mut self) -> Result<()> {
        while let Some(sample) = self.ports.transitions.receive()? {
            self.sims_seen = true;
            let received = *sample.user_header();
            let first = !self.outbox.knows(received.sim_id, received.incarnation);
            let header = BatchHeader {
                flags: received.flags
                    | BatchHeader::FORWARDED
                    | if first { BatchHeader::FIRST_FROM_GATEWAY } else { 0 },
                ..received
            };
            let frame = ZBytes::from(encode_frame(&header, sample.payload()));
            drop(sample);
            link::put(&self.publishers_of(header.sim_id)?.0, frame.clone())?;
            self.outbox
                .keep(header.sim_id, header.incarnation, header.seq, frame, Instant::now());
            self.counters.transition_batches += 1;
        }
        Ok(())
    }

    fn forward_episodes(&mut self) -> Result<()> {
        while let Some(sample) = self.ports.episodes.receive()? {
            let header = BatchHeader {
                flags: sample.user_header().flags | BatchHeader::FORWARDED,
                ..*sample.user_header()
            };
            let frame = encode_frame(&header, sample.payload());
            drop(sample);
            link::put(&self.publishers_of(header.sim_id)?.1, frame)?;
            self.counters.episode_batches += 1;
        }
        Ok(())
    }

    /// Publish stage: the newest weights from the learner host, checked whole before the sims see them.
    fn publish_weights(&mut self) -> Result<()> {
        let Some(sample) = self.weights_in.drain().pop() else {
            return Ok(());
        };
        let mut params = Vec::new();
        let header: WeightsHeader = decode_frame("weights", &sample.payload().to_bytes(), &mut params)?;
        if header.verify(&params).is_err() {
            self.counters.weights_torn += 1;
            return Ok(());
        }
        if header.version != self.weights_version {
            self.ports.weights.send_copy(header, &params)?;
            if let Some(sent) = sample.timestamp() {
                let sent = sent.get_time().to_system_time();
                let waited = SystemTime::now().duration_since(sent).unwrap_or_default();
                self.counters.weights_latency.record(waited);
            }
            self.weights_version = header.version;
            self.counters.weights_published += 1;
        }
        Ok(())
    }

    /// The learner's control records: published here when new, and each one acknowledges what the learner holds.
    fn publish_control(&mut self) -> Result<()> {
        let now = Instant::now();
        for sample in self.control_in.drain() {
            let frame = sample.payload().to_bytes().into_owned();
            let mut records: Vec<ControlRecord> = Vec::new();
            let header: BatchHeader = decode_frame("control", &frame, &mut records)?;
            for record in &records {
                self.outbox.acknowledge(record.sim_id, record.learner_step, now);
                self.stop_seen |= matches!(ControlRecord::kind(record), Ok(ControlKind::Stop));
            }
            if self.last_control.as_ref() != Some(&frame) {
                self.ports.control.send_copy(header, &records)?;
                self.last_control = Some(frame);
                self.counters.controls_published += 1;
            }
        }
        Ok(())
    }

    /// Resend stage: batches without an acknowledgement for `gateway.resend_ms` go again, in order.
    fn resend(&mut self, after: Duration) -> Result<()> {
        for (sim, frame) in self.outbox.due_for_resend(after, Instant::now()) {
            link::put(&self.publishers_of(sim)?.0, frame)?;
        }
        Ok(())
    }

    /// Heartbeat stage: this host's status out, the other hosts' in, the newest budget and weights handed to
    /// sims and actors that attached since, dead local processes cleaned up.
    fn heartbeat(&mut self) -> Result<()> {
        let status = self.status();
        for (theirs, heard) in self.peers.exchange(&status, &self.status_out, &self.status_in)? {
            match heard {
                Heard::Joined if theirs.learner_host => {
                    self.unreached_since = None;
                    self.gateway.say(&format!("learner host {:?} reached", theirs.host))
                }
                Heard::Refused(why) => self.gateway.say(&why),
                _ => {}
            }
        }
        let timeout = Duration::from_millis(self.gateway.config.gateway.host_timeout_ms);
        if self.unreached_since.is_some_and(|since| since.elapsed() >= timeout) {
            self.unreached_since = None;
            let endpoint = &self.gateway.config.gateway.endpoint;
            self.gateway.say(&format!(
                "the learner host at {endpoint} not reached after {:.1} s; trying on. Check its address and port \
                 (is its gateway running?){}; RUST_LOG=zenoh=debug on this gateway shows zenoh's reason",
                timeout.as_secs_f64(),
                if endpoint.starts_with("tls/") { " and the certificates (docs/hosts.md)" } else { "" }
            ));
        }
        for lost in self.peers.lost(Instant::now()) {
            if lost.status.learner_host {
                self.gateway.say(&format!(
                    "learner host {:?} lost (nothing for {} ms): {} batches kept for it, the sims wait at their \
                     budget",
                    lost.status.host,
                    self.gateway.config.gateway.host_timeout_ms,
                    self.outbox.in_flight()
                ));
            }
        }
        self.ports.control.deliver_history()?;
        self.ports.weights.deliver_history()?;
        let dead = self.gateway.node.reap_dead_peers();
        if dead.cleaned > 0 {
            self.gateway
                .say(&format!("dead local process(es) {:?} cleaned up", dead.names));
        }
        Ok(())
    }

    fn status(&self) -> HostStatus {
        HostStatus {
            weights_receivers: self.ports.weights.receivers(),
            transition_senders: self.ports.transitions.senders(),
            weights_version: self.weights_version,
            finished: self.finished(),
            ..self.gateway.status(false)
        }
    }

    /// The learner said `Stop` and every sim of this host is gone.
    fn finished(&self) -> bool {
        self.stop_seen && self.ports.transitions.senders() == 0
    }

    fn report(&self, reason: &str) {
        let c = &self.counters;
        let ms = |q| c.weights_latency.quantile(q).map_or(f64::NAN, |d| d.as_secs_f64() * 1e3);
        self.gateway.say(&format!(
            "{reason}: forwarded {} transition batches ({} sent again, {} unacknowledged at the end) and {} episode \
             batches; published {} weights versions ({} torn frames refused; from the learner host's send to here p50 \
             {:.2} ms, p99 {:.2} ms, the hosts' clocks) and {} control samples; sims seen: {}",
            c.transition_batches,
            self.outbox.resent,
            self.outbox.in_flight(),
            c.episode_batches,
            c.weights_published,
            c.weights_torn,
            ms(0.5),
            ms(0.99),
            c.controls_published,
            self.sims_seen
        ));
    }
}
