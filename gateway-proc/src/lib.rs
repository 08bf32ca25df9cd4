//! `gateway-proc`: one per host of a run that spans several machines. It carries the host's share of the run
//! between the host's iceoryx2 services and the other hosts over zenoh: the transitions and finished episodes of
//! a host's sims go to the learner's host, the learner's weights and control come back. Nothing else crosses:
//! observations and actions stay between a sim (or the robot's bridge) and its actor on their host. The other
//! processes are the same as on one machine and do not know which of their peers are remote.
//!
//! The modules: [`link`] (the zenoh session, keys and the other hosts), [`relay`] (exactly once across cuts: the
//! sim host's outbox and the learner host's gate), [`sim_host`] and [`learner_host`] (each side's loop).

pub mod learner_host;
pub mod link;
pub mod relay;
pub mod sim_host;

use std::time::Duration;

use anyhow::Result;
use protocol::remote::{HostStatus, RemoteKeys};
use protocol::{PROTOCOL_VERSION, ProtocolConfig, Role, RunName, RunNode};
use shared::config::{Config, TimingMode};

/// The longest a loop sleeps without a look at its timers (heartbeat, resends): samples from the network and
/// from the host wake it at once ([`link::Wakeup`], the iceoryx2 events).
pub const POLL: Duration = Duration::from_millis(10);

/// The heartbeat of a gateway's loop: due at once, then every `gateway.heartbeat_ms`.
pub struct Heartbeat {
    every: Duration,
    last: Option<std::time::Instant>,
}

impl Heartbeat {
    pub fn new(config: &shared::config::GatewayConfig) -> Self {
        Self {
            every: Duration::from_millis(config.heartbeat_ms),
            last: None,
        }
    }

    /// True (and the next one starts) when a beat is due.
    pub fn due(&mut self) -> bool {
        let now = std::time::Instant::now();
        let due = self.last.is_none_or(|last| now.duration_since(last) >= self.every);
        if due {
            self.last = Some(now);
        }
        due
    }
}

/// A host's gateway: its run, config and node.
pub struct Gateway {
    pub host: String,
    pub run: RunName,
    pub config: Config,
    pub keys: RemoteKeys,
    pub num_sims: usize,
    // Dropped last: the ports of both sides live on it.
    pub node: RunNode,
}

impl Gateway {
    /// Joins `run` on this host as its gateway, after checking what a run across hosts needs.
    pub fn open(host: &str, run: &str, config: Config) -> Result<Self> {
        protocol::remote::check_host_name(host)?;
        if config.pipeline.timing != TimingMode::FreeRunning {
            anyhow::bail!(
                "pipeline.timing = {:?}: a run across hosts is free-running (set pipeline.timing = \
                 \"free-running\"); lockstep would put a network round trip in every step",
                config.pipeline.timing
            );
        }
        let run = RunName::new(run)?;
        let protocol = ProtocolConfig::of_run(&config);
        let node = RunNode::open(&run, Role::Gateway, &protocol)?;
        let keys = RemoteKeys::new(&protocol.service_root, &run, &config.hash());
        Ok(Self {
            host: host.to_string(),
            num_sims: config.pipeline.num_sims,
            run,
            config,
            keys,
            node,
        })
    }

    /// This host's status, before the side fills in its counts.
    pub fn status(&self, learner_host: bool) -> HostStatus {
        HostStatus {
            host: self.host.clone(),
            learner_host,
            gateway_pid: std::process::id(),
            protocol_version: PROTOCOL_VERSION,
            config_hash: self.node.config().config_hash.clone().unwrap_or_default(),
            ..HostStatus::default()
        }
    }

    pub fn say(&self, message: &str) {
        eprintln!("gateway-proc [{}] {}: {message}", self.run.as_str(), self.host);
    }
}
