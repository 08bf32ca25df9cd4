//! The gateway's end of the network: one zenoh session in peer mode with explicit endpoints and scouting off
//! (nothing is announced or discovered; the learner host listens on `gateway.endpoint`, the other hosts connect
//! to it and reconnect after a cut), the run's keys, and the other hosts as their status shows them.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use protocol::remote::{HostStatus, RemoteKeys, RemoteStream};
use shared::config::GatewayConfig;
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::sample::Sample;

/// Which side of the run a host is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The learner's host: listens.
    Learner,
    /// A host of sims (or of the robot's bridge) and their actor: connects to the learner host.
    Sims,
}

/// A zenoh session of the run.
pub struct Link {
    pub session: zenoh::Session,
    pub keys: RemoteKeys,
}

impl Link {
    pub fn open(side: Side, config: &GatewayConfig, keys: RemoteKeys) -> Result<Self> {
        let mut zenoh_config = if config.zenoh_config.is_empty() {
            zenoh::Config::default()
        } else {
            zenoh::Config::from_file(&config.zenoh_config)
                .map_err(|e| anyhow!("gateway.zenoh_config = {:?}: {e}", config.zenoh_config))?
        };
        let endpoint = serde_json_string(&config.endpoint);
        let set = |c: &mut zenoh::Config, key: &str, value: &str| {
            c.insert_json5(key, value)
                .map_err(|e| anyhow!("cannot set zenoh's {key} = {value}: {e}"))
        };
        set(&mut zenoh_config, "mode", "\"peer\"")?;
        set(&mut zenoh_config, "scouting/multicast/enabled", "false")?;
        set(&mut zenoh_config, "transport/link/tx/lease", &config.lease_ms.to_string())?;
        // Each sample carries its publisher's clock, so a host can tell how long the weights took to arrive.
        set(&mut zenoh_config, "timestamping/enabled", "{ router: true, peer: true, client: true }")?;
        match side {
            Side::Learner => set(&mut zenoh_config, "listen/endpoints", &format!("[{endpoint}]"))?,
            Side::Sims => {
                set(&mut zenoh_config, "listen/endpoints", "[]")?;
                set(&mut zenoh_config, "connect/endpoints", &format!("[{endpoint}]"))?;
                // Keep trying: the learner host may come later, or come back after a cut.
                set(&mut zenoh_config, "connect/timeout_ms", "-1")?;
                set(&mut zenoh_config, "connect/exit_on_failure", "false")?;
            }
        }
        let session = zenoh::open(zenoh_config).wait().map_err(|e| {
            anyhow!(
                "cannot open the zenoh session on gateway.endpoint = {:?}: {e}{}",
                config.endpoint,
                if side == Side::Learner {
                    " (is the address this host's, and the port free?)"
                } else {
                    ""
                }
            )
        })?;
        Ok(Self { session, keys })
    }

    pub fn publisher(&self, stream: RemoteStream) -> Result<Publisher<'static>> {
        let key = self.keys.key(stream);
        self.session
            .declare_publisher(key.clone())
            .wait()
            .map_err(|e| anyhow!("cannot declare the zenoh publisher {key:?}: {e}"))
    }

    pub fn subscriber(&self, key: String) -> Result<Subscriber<FifoChannelHandler<Sample>>> {
        self.session
            .declare_subscriber(key.clone())
            .wait()
            .map_err(|e| anyhow!("cannot declare the zenoh subscriber {key:?}: {e}"))
    }
}

/// Sends `bytes` on `publisher`; the network may drop it (a cut), which the protocol above repairs.
pub fn put(publisher: &Publisher<'static>, bytes: Vec<u8>) -> Result<()> {
    publisher
        .put(ZBytes::from(bytes))
        .wait()
        .map_err(|e| anyhow!("cannot publish on {}: {e}", publisher.key_expr()))
}

/// Every sample waiting on `subscriber`, without blocking.
pub fn drain(subscriber: &Subscriber<FifoChannelHandler<Sample>>) -> Result<Vec<Sample>> {
    let mut samples = Vec::new();
    while let Some(sample) = subscriber
        .try_recv()
        .map_err(|e| anyhow!("cannot receive on {}: {e}", subscriber.key_expr()))?
    {
        samples.push(sample);
    }
    Ok(samples)
}

fn serde_json_string(text: &str) -> String {
    format!("\"{}\"", text.replace('\\', "\\\\").replace('"', "\\\""))
}

/// A host as its newest status shows it.
pub struct PeerHost {
    pub status: HostStatus,
    pub heard: Instant,
}

/// The other hosts of the run, from their status; a host not heard from for the host timeout is lost.
pub struct PeerHosts {
    pub hosts: BTreeMap<String, PeerHost>,
    timeout: Duration,
    /// Hosts refused for another config, reported once each.
    refused: Vec<String>,
}

/// What a status brought.
pub enum Heard {
    /// A host not known before (or back after it was lost).
    Joined,
    Known,
    /// A host of the same run with another config or protocol: refused (the message names both).
    Refused(String),
    /// Refused before; not reported again.
    Ignored,
}

impl PeerHosts {
    pub fn new(timeout: Duration) -> Self {
        Self {
            hosts: BTreeMap::new(),
            timeout,
            refused: Vec::new(),
        }
    }

    /// Takes a status received from another host.
    pub fn hear(&mut self, status: HostStatus, ours: &HostStatus, now: Instant) -> Heard {
        if status.config_hash != ours.config_hash || status.protocol_version != ours.protocol_version {
            let name = format!("{}/{}", status.host, status.gateway_pid);
            if self.refused.contains(&name) {
                return Heard::Ignored;
            }
            self.refused.push(name);
            return Heard::Refused(format!(
                "host {:?} (gateway process {}) runs config {} with protocol {}, this host config {} with protocol \
                 {}: refused; start every host with the same config file and --set options and the same build",
                status.host,
                status.gateway_pid,
                status.config_hash,
                status.protocol_version,
                ours.config_hash,
                ours.protocol_version
            ));
        }
        let joined = !self.hosts.contains_key(&status.host);
        self.hosts.insert(status.host.clone(), PeerHost { status, heard: now });
        if joined { Heard::Joined } else { Heard::Known }
    }

    /// Sends this host's status and takes in the others' (not its own echo): what each brought.
    pub fn exchange(
        &mut self,
        ours: &HostStatus,
        out: &Publisher<'static>,
        inbox: &Subscriber<FifoChannelHandler<Sample>>,
    ) -> Result<Vec<(HostStatus, Heard)>> {
        put(out, ours.to_bytes())?;
        let now = Instant::now();
        let mut heard = Vec::new();
        for sample in drain(inbox)? {
            let theirs = status_of(&sample)?;
            if theirs.host == ours.host && theirs.gateway_pid == ours.gateway_pid {
                continue;
            }
            let what = self.hear(theirs.clone(), ours, now);
            heard.push((theirs, what));
        }
        Ok(heard)
    }

    /// Removes and returns the hosts not heard from for the timeout.
    pub fn lost(&mut self, now: Instant) -> Vec<PeerHost> {
        let gone: Vec<String> = self
            .hosts
            .iter()
            .filter(|(_, h)| now.duration_since(h.heard) >= self.timeout)
            .map(|(name, _)| name.clone())
            .collect();
        gone.iter().filter_map(|name| self.hosts.remove(name)).collect()
    }
}

/// A status sample's host status.
pub fn status_of(sample: &Sample) -> Result<HostStatus> {
    HostStatus::from_bytes(&sample.payload().to_bytes()).context("a status sample")
}
