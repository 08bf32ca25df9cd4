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
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender, channel};

use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};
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

/// zenoh's TLS keys for this side: the learner host listens with its certificate and checks the others' with
/// `tls_mutual`; the others check the learner host's against the root CA and present theirs with `tls_mutual`.
/// Every file is checked here first, so that a missing one is named rather than a link that never comes up.
fn tls_settings(side: Side, config: &GatewayConfig) -> Result<Vec<(&'static str, String)>> {
    let file = |key: &str, path: &str| -> Result<String> {
        std::fs::File::open(path).map_err(|e| anyhow!("gateway.{key} = {path:?}: cannot read it: {e}"))?;
        Ok(serde_json_string(path))
    };
    let mut settings = vec![
        ("transport/link/tls/root_ca_certificate", file("tls_root_ca", &config.tls_root_ca)?),
        ("transport/link/tls/enable_mtls", config.tls_mutual.to_string()),
    ];
    let (certificate, private_key) = match side {
        Side::Learner => ("transport/link/tls/listen_certificate", "transport/link/tls/listen_private_key"),
        Side::Sims => ("transport/link/tls/connect_certificate", "transport/link/tls/connect_private_key"),
    };
    if side == Side::Learner || config.tls_mutual {
        settings.push((certificate, file("tls_certificate", &config.tls_certificate)?));
        settings.push((private_key, file("tls_private_key", &config.tls_private_key)?));
    }
    Ok(settings)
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
        if config.endpoint.starts_with("tls/") {
            for (key, value) in tls_settings(side, config)? {
                set(&mut zenoh_config, key, &value)?;
            }
        }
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

    /// The samples of `key`, queued by zenoh's threads, each arrival waking `wakeup`.
    pub fn inbox(&self, key: String, wakeup: &Wakeup) -> Result<Inbox> {
        let (tx, rx): (Sender<Sample>, Receiver<Sample>) = channel();
        let fd = Arc::clone(&wakeup.fd);
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                // The loop is gone when its end of the queue is: nothing to wake.
                if tx.send(sample).is_ok() {
                    let one: u64 = 1;
                    // SAFETY: an 8-byte write to an eventfd this closure keeps open.
                    unsafe { libc::write(fd.as_raw_fd(), (&one as *const u64).cast(), 8) };
                }
            })
            .wait()
            .map_err(|e| anyhow!("cannot declare the zenoh subscriber {key:?}: {e}"))?;
        Ok(Inbox {
            rx,
            _subscriber: subscriber,
        })
    }
}

/// Sends `bytes` on `publisher`; the network may drop it (a cut), which the protocol above repairs.
pub fn put(publisher: &Publisher<'static>, bytes: impl Into<ZBytes>) -> Result<()> {
    publisher
        .put(bytes.into())
        .wait()
        .map_err(|e| anyhow!("cannot publish on {}: {e}", publisher.key_expr()))
}

/// The samples of one key that came from the network, in their order.
pub struct Inbox {
    rx: Receiver<Sample>,
    _subscriber: Subscriber<()>,
}

impl Inbox {
    /// Every sample waiting, without blocking.
    pub fn drain(&self) -> Vec<Sample> {
        self.rx.try_iter().collect()
    }
}

/// What wakes a gateway's loop (a `WaitSet` attachment, beside its iceoryx2 inlets) when a sample arrives from the
/// network: an eventfd that zenoh's threads write to, so a sample waits for no polling interval.
pub struct Wakeup {
    fd: Arc<OwnedFd>,
    view: FileDescriptor,
}

impl Wakeup {
    pub fn new() -> Result<Self> {
        // SAFETY: eventfd returns a new descriptor or -1.
        let raw = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if raw < 0 {
            return Err(anyhow!("cannot create an eventfd: {}", std::io::Error::last_os_error()));
        }
        // SAFETY: `raw` is ours; `view` does not close it and lives no longer than `fd`.
        let fd = Arc::new(unsafe { OwnedFd::from_raw_fd(raw) });
        let view = unsafe { FileDescriptor::non_owning_new_unchecked(raw) };
        Ok(Self { fd, view })
    }

    /// Takes the arrivals signalled so far, so that the next wait sleeps until a new one.
    pub fn clear(&self) {
        let mut count: u64 = 0;
        // SAFETY: an 8-byte read from our eventfd; EAGAIN when nothing arrived is fine.
        unsafe { libc::read(self.fd.as_raw_fd(), (&mut count as *mut u64).cast(), 8) };
    }
}

impl core::fmt::Debug for Wakeup {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Wakeup").field("fd", &self.fd.as_raw_fd()).finish()
    }
}

impl FileDescriptorBased for Wakeup {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.view
    }
}

impl SynchronousMultiplexing for Wakeup {}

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
        inbox: &Inbox,
    ) -> Result<Vec<(HostStatus, Heard)>> {
        put(out, ours.to_bytes())?;
        let now = Instant::now();
        let mut heard = Vec::new();
        for sample in inbox.drain() {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tls_settings_give_each_side_its_keys_and_name_a_missing_file() {
        let dir = std::env::temp_dir().join(format!("gateway-tls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = |name: &str| {
            let path = dir.join(name);
            std::fs::write(&path, "PEM").unwrap();
            path.display().to_string()
        };
        let mut config = GatewayConfig {
            endpoint: "tls/10.0.0.1:7447".into(),
            tls_root_ca: file("ca.pem"),
            tls_certificate: file("host.pem"),
            tls_private_key: file("host.key"),
            ..GatewayConfig::default()
        };
        let keys = |side, config: &GatewayConfig| -> Vec<&'static str> {
            tls_settings(side, config).unwrap().into_iter().map(|(k, _)| k).collect()
        };
        let listen = keys(Side::Learner, &config);
        assert!(listen.contains(&"transport/link/tls/listen_certificate"), "{listen:?}");
        let connect = keys(Side::Sims, &config);
        assert!(!connect.iter().any(|k| k.contains("certificate") && !k.contains("root_ca")), "{connect:?}");
        config.tls_mutual = true;
        let connect = keys(Side::Sims, &config);
        assert!(connect.contains(&"transport/link/tls/connect_private_key"), "{connect:?}");
        config.tls_private_key = dir.join("missing.key").display().to_string();
        let err = tls_settings(Side::Sims, &config).unwrap_err().to_string();
        assert!(err.contains("gateway.tls_private_key") && err.contains("missing.key"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
