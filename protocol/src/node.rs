//! A process's membership in a run ([`RunNode`]): its iceoryx2 node under the run's file prefix, the opening of
//! the run's services with the protocol-version (and observation-length) check on attach, the peers' config
//! hashes and the one learner of a run (read from the node names), the cleanup of dead peers, and the files a run
//! leaves behind.

use core::fmt::Debug;
use core::time::Duration;

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{
    event as event_service, publish_subscribe as pubsub_service,
};

use crate::PROTOCOL_VERSION;
use crate::error::{ProtocolError, ipc_error};
use crate::naming::{RunName, service_name};
use crate::payload::{Record, VersionedHeader};
use crate::qos::{ProtocolConfig, Stream, event_ids};

/// The service-attribute key holding the protocol version.
pub const PROTOCOL_VERSION_KEY: &str = "maneuvernet.protocol_version";
/// The service-attribute key holding the observation length (observation and transition services).
pub const OBSERVATION_LEN_KEY: &str = "maneuvernet.observation_len";
/// Opening a service that is being removed or created by another process is retried this often...
const OPEN_ATTEMPTS: u32 = 50;
/// ...this far apart.
const OPEN_RETRY_DELAY: Duration = Duration::from_millis(10);

/// How an attempt to open or create a service failed.
enum OpenFailure<E> {
    /// Another process is creating or removing the service: try again.
    InFlux(E),
    /// The service exists with another payload, QoS or protocol version.
    Incompatible(E),
    Other(E),
}

/// Which process a node belongs to; names the node so `Node::list` and error messages say who is who.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Sim,
    Actor,
    Learner,
    Bridge,
    Monitor,
    /// Carries a host's share of the run to and from the other hosts (`gateway-proc`).
    Gateway,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Sim => "sim",
            Role::Actor => "actor",
            Role::Learner => "learner",
            Role::Bridge => "bridge",
            Role::Monitor => "monitor",
            Role::Gateway => "gateway",
        }
    }
}

/// A process's membership in a run: the run's iceoryx2 config, its node and the protocol settings.
///
/// Drop every port of the run before its `RunNode`: the last process of a run to drop its `RunNode` removes the
/// run's persistent node counter, iceoryx2's one file per prefix that no cleanup removes.
pub struct RunNode {
    run: RunName,
    config: ProtocolConfig,
    node: Option<Node<ipc::Service>>,
    protocol_version: u32,
}

impl Drop for RunNode {
    fn drop(&mut self) {
        let Some(node) = self.node.take() else { return };
        let ice_config = node.config().clone();
        drop(node);
        let mut others = 0;
        let _ = Node::<ipc::Service>::list(&ice_config, |_| {
            others += 1;
            CallbackProgression::Continue
        });
        if others == 0 {
            remove_run_counter(&self.run);
        }
    }
}

/// iceoryx2 keeps a node counter per file prefix in a persistent segment; a run's prefix is used by this run
/// only, so once its last node is gone the counter can go too.
fn remove_run_counter(run: &RunName) {
    for name in leftover_shm_files(run) {
        if name.ends_with(".global_mgmt") {
            let _ = std::fs::remove_file(std::path::Path::new("/dev/shm").join(name));
        }
    }
}

impl Debug for RunNode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RunNode")
            .field("run", &self.run)
            .field("protocol_version", &self.protocol_version)
            .finish()
    }
}

/// The iceoryx2 config of a run: default settings with the run's file prefix.
pub fn iceoryx_config(run: &RunName) -> Result<Config, ProtocolError> {
    let mut config = Config::default();
    let prefix = run.shm_prefix();
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| ipc_error(format!("file prefix {prefix:?}"), e))?;
    Ok(config)
}

impl RunNode {
    /// Joins the run as `role`: creates this process's node under the run's config.
    pub fn open(run: &RunName, role: Role, config: &ProtocolConfig) -> Result<Self, ProtocolError> {
        Self::open_speaking(run, role, config, PROTOCOL_VERSION)
    }

    /// Like [`RunNode::open`] but claims another protocol version: only for tests of the version check.
    #[doc(hidden)]
    pub fn open_speaking(
        run: &RunName,
        role: Role,
        config: &ProtocolConfig,
        protocol_version: u32,
    ) -> Result<Self, ProtocolError> {
        config.validate()?;
        let ice_config = iceoryx_config(run)?;
        let node_name = node_name(role, std::process::id(), config.config_hash.as_deref());
        let node = NodeBuilder::new()
            .name(
                &NodeName::new(&node_name)
                    .map_err(|e| ipc_error(format!("node name {node_name:?}"), e))?,
            )
            .config(&ice_config)
            .create::<ipc::Service>()
            .map_err(|e| {
                ipc_error(
                    format!(
                        "cannot create the {} node of run {:?}",
                        role.as_str(),
                        run.as_str()
                    ),
                    e,
                )
            })?;
        Ok(Self {
            run: run.clone(),
            config: config.clone(),
            node: Some(node),
            protocol_version,
        })
    }

    pub fn run(&self) -> &RunName {
        &self.run
    }

    pub fn config(&self) -> &ProtocolConfig {
        &self.config
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        self.node.as_ref().expect("the node lives until drop")
    }

    /// `maneuver/<run>/<leaf>` (the actions: sim 0's, `maneuver/<run>/actions/0`).
    pub fn service_name(&self, stream: Stream) -> String {
        self.sim_service_name(stream, 0)
    }

    /// `maneuver/<run>/<leaf>`, and `maneuver/<run>/actions/<sim_id>` for the actions of sim `sim_id`.
    pub fn sim_service_name(&self, stream: Stream, sim_id: u32) -> String {
        service_name(&self.config.service_root, &self.run, stream, sim_id)
    }

    /// The protocol version this node speaks (another one only in the version-check tests).
    pub(crate) fn protocol_version(&self) -> u32 {
        self.protocol_version
    }

    /// The attributes every service of the run is created with and checked against on attach: the protocol
    /// version, and on the streams whose records hold observations the observation length too.
    fn attributes(&self, carries_observations: bool) -> Result<AttributeVerifier, ProtocolError> {
        let mut verifier = AttributeVerifier::new();
        let mut required = vec![(PROTOCOL_VERSION_KEY, self.protocol_version.to_string())];
        if carries_observations {
            required.push((OBSERVATION_LEN_KEY, self.config.observation_len.to_string()));
        }
        for (key, value) in required {
            let key = key.try_into().map_err(|e| ipc_error("attribute key", e))?;
            let value = value
                .as_str()
                .try_into()
                .map_err(|e| ipc_error("attribute value", e))?;
            verifier = verifier
                .require(&key, &value)
                .map_err(|e| ipc_error("attribute", e))?;
        }
        Ok(verifier)
    }

    /// The value of attribute `key` of an existing service.
    fn existing_attribute(&self, name: &str, key: &str) -> Option<String> {
        let mut found = None;
        let _ = ipc::Service::list(self.node().config(), |service| {
            if service.static_details.name().as_str() == name {
                for attribute in service.static_details.attributes().iter() {
                    if attribute.key() == key {
                        found = Some(attribute.value().to_string());
                    }
                }
            }
            CallbackProgression::Continue
        });
        found
    }

    /// Why an existing service refused us, naming both values of what differs.
    fn refuse(&self, name: &str, detail: impl Debug) -> ProtocolError {
        let ours = self.protocol_version.to_string();
        match self.existing_attribute(name, PROTOCOL_VERSION_KEY) {
            Some(theirs) if theirs != ours => {
                return ProtocolError::VersionMismatch {
                    service: name.to_string(),
                    ours: self.protocol_version,
                    theirs,
                };
            }
            _ => {}
        }
        let ours = self.config.observation_len.to_string();
        match self.existing_attribute(name, OBSERVATION_LEN_KEY) {
            Some(theirs) if theirs != ours => ProtocolError::ObservationLenMismatch {
                service: name.to_string(),
                ours: self.config.observation_len,
                theirs,
            },
            _ => ProtocolError::IncompatibleService {
                service: name.to_string(),
                ours: self.protocol_version,
                detail: format!("{detail:?}"),
            },
        }
    }

    /// Opens a service with `attempt`, again while another process creates or removes it (`classify` tells);
    /// a service of another payload, QoS, version or observation length is refused naming both values.
    fn open_retrying<S, E: Debug>(
        &self,
        what: &str,
        name: &str,
        mut attempt: impl FnMut() -> Result<S, E>,
        classify: impl Fn(E) -> OpenFailure<E>,
    ) -> Result<S, ProtocolError> {
        let mut attempts = 0;
        loop {
            let error = match attempt() {
                Ok(service) => return Ok(service),
                Err(e) => e,
            };
            match classify(error) {
                OpenFailure::InFlux(_) if attempts < OPEN_ATTEMPTS => {
                    attempts += 1;
                    std::thread::sleep(OPEN_RETRY_DELAY);
                }
                OpenFailure::Incompatible(e) => return Err(self.refuse(name, e)),
                OpenFailure::InFlux(e) | OpenFailure::Other(e) => {
                    return Err(ipc_error(
                        format!("cannot open or create {what} {name:?}"),
                        e,
                    ));
                }
            }
        }
    }

    pub(crate) fn open_data_service<T: Record, H: VersionedHeader>(
        &self,
        stream: Stream,
        name: &str,
    ) -> Result<pubsub_service::PortFactory<ipc::Service, [T], H>, ProtocolError> {
        let qos = stream.qos(&self.config);
        let ports = self.config.max_ports_per_service;
        let service_name =
            ServiceName::new(name).map_err(|e| ipc_error(format!("service name {name:?}"), e))?;
        let verifier = self.attributes(stream.carries_observations())?;
        let attempt = || {
            self.node()
                .service_builder(&service_name)
                .publish_subscribe::<[T]>()
                .user_header::<H>()
                .enable_safe_overflow(qos.safe_overflow)
                .history_size(qos.history)
                .subscriber_max_buffer_size(qos.buffer)
                .max_publishers(ports)
                .max_subscribers(ports)
                .max_nodes(4 * ports)
                .open_or_create_with_attributes(&verifier)
        };
        use PublishSubscribeOpenError as Open;
        use PublishSubscribeOpenOrCreateError as E;
        self.open_retrying("service", name, attempt, |e| match e {
            // The last user of the service is leaving, or another process is creating it.
            E::SystemInFlux | E::PublishSubscribeOpenError(Open::IsMarkedForDestruction) => {
                OpenFailure::InFlux(e)
            }
            // A signal that is no stop (a SIGCONT after a Ctrl-Z) interrupted the opening: again.
            E::PublishSubscribeOpenError(Open::Interrupt)
            | E::PublishSubscribeCreateError(PublishSubscribeCreateError::Interrupt)
                if crate::signals::stop_requested().is_none() =>
            {
                OpenFailure::InFlux(e)
            }
            E::PublishSubscribeOpenError(
                Open::IncompatibleAttributes
                | Open::IncompatibleTypes
                | Open::IncompatibleMessagingPattern
                | Open::IncompatibleOverflowBehavior
                | Open::DoesNotSupportRequestedMinBufferSize
                | Open::DoesNotSupportRequestedMinHistorySize
                | Open::DoesNotSupportRequestedMinSubscriberBorrowedSamples
                | Open::DoesNotSupportRequestedAmountOfPublishers
                | Open::DoesNotSupportRequestedAmountOfSubscribers
                | Open::DoesNotSupportRequestedAmountOfNodes,
            ) => OpenFailure::Incompatible(e),
            _ => OpenFailure::Other(e),
        })
    }

    pub(crate) fn open_event_service(
        &self,
        name: &str,
    ) -> Result<event_service::PortFactory<ipc::Service>, ProtocolError> {
        let ports = self.config.max_ports_per_service;
        let service_name =
            ServiceName::new(name).map_err(|e| ipc_error(format!("service name {name:?}"), e))?;
        let verifier = self.attributes(false)?;
        let attempt = || {
            self.node()
                .service_builder(&service_name)
                .event()
                .event_id_max_value(event_ids::MAX)
                .max_notifiers(ports)
                .max_listeners(ports)
                .max_nodes(4 * ports)
                .notifier_created_event(EventId::new(event_ids::PEER_ATTACHED))
                .notifier_dropped_event(EventId::new(event_ids::PEER_DETACHED))
                .notifier_dead_event(EventId::new(event_ids::PEER_DIED))
                .open_or_create_with_attributes(&verifier)
        };
        use EventOpenError as Open;
        use EventOpenOrCreateError as E;
        self.open_retrying("event service", name, attempt, |e| match e {
            E::SystemInFlux | E::EventOpenError(Open::IsMarkedForDestruction) => {
                OpenFailure::InFlux(e)
            }
            E::EventOpenError(Open::Interrupt) | E::EventCreateError(EventCreateError::Interrupt)
                if crate::signals::stop_requested().is_none() =>
            {
                OpenFailure::InFlux(e)
            }
            E::EventOpenError(
                Open::IncompatibleAttributes
                | Open::IncompatibleMessagingPattern
                | Open::IncompatibleDeadline
                | Open::IncompatibleNotifierCreatedEvent
                | Open::IncompatibleNotifierDroppedEvent
                | Open::IncompatibleNotifierDeadEvent
                | Open::DoesNotSupportRequestedAmountOfNotifiers
                | Open::DoesNotSupportRequestedAmountOfListeners
                | Open::DoesNotSupportRequestedMaxEventId
                | Open::DoesNotSupportRequestedAmountOfNodes,
            ) => OpenFailure::Incompatible(e),
            _ => OpenFailure::Other(e),
        })
    }

    /// Removes the resources of dead nodes of this run; returns how many were cleaned up. Their services' listeners
    /// get [`event_ids::PEER_DIED`].
    pub fn cleanup_dead_peers(&self) -> u64 {
        self.node().try_cleanup_dead_nodes().cleanups
    }

    /// Names of the dead nodes of this run still registered (cleanup pending).
    pub fn dead_peers(&self) -> Vec<String> {
        let mut dead = Vec::new();
        let _ = Node::<ipc::Service>::list(self.node().config(), |state| {
            if let NodeState::Dead(view) = state {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().to_string())
                    .unwrap_or_else(|| "?".into());
                dead.push(name);
            }
            CallbackProgression::Continue
        });
        dead
    }
}

/// A node's name: `<role>-<pid>`, and `-<config hash>` for a process that has the run's config, so that every
/// peer can read who is who and which config each runs (iceoryx2's node names need not be unique).
fn node_name(role: Role, pid: u32, config_hash: Option<&str>) -> String {
    match config_hash {
        Some(hash) => format!("{}-{pid}-{hash}", role.as_str()),
        None => format!("{}-{pid}", role.as_str()),
    }
}

/// A live peer of the run as its node name describes it.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Peer {
    name: String,
    role: String,
    pid: String,
    config_hash: Option<String>,
}

impl Peer {
    fn parse(name: &str) -> Self {
        let mut parts = name.splitn(3, '-');
        Self {
            name: name.to_string(),
            role: parts.next().unwrap_or_default().to_string(),
            pid: parts.next().unwrap_or("?").to_string(),
            config_hash: parts.next().map(str::to_string),
        }
    }
}

impl RunNode {
    /// The other live nodes of this run.
    fn live_peers(&self) -> Vec<Peer> {
        let own = self.node().id().clone();
        let mut peers = Vec::new();
        let _ = Node::<ipc::Service>::list(self.node().config(), |state| {
            if let NodeState::Alive(view) = state
                && *view.id() != own
                && let Some(details) = view.details()
            {
                peers.push(Peer::parse(details.name().as_str()));
            }
            CallbackProgression::Continue
        });
        peers
    }

    /// Refuses the run when a live peer runs another config than this process's (both hashes named); peers that
    /// do not know the run's config (an actor serving from its flags, a monitor) are not judged. Nothing is
    /// refused by a process without a config hash.
    pub fn refuse_other_configs(&self) -> Result<(), ProtocolError> {
        let Some(ours) = &self.config.config_hash else {
            return Ok(());
        };
        match self
            .live_peers()
            .into_iter()
            .find(|p| p.config_hash.as_ref().is_some_and(|theirs| theirs != ours))
        {
            Some(peer) => Err(ProtocolError::ConfigMismatch {
                peer: format!("{} (node {}, process {})", peer.role, peer.name, peer.pid),
                ours: ours.clone(),
                theirs: peer.config_hash.unwrap_or_default(),
            }),
            None => Ok(()),
        }
    }

    /// Refuses a second learner in the run namespace, naming the one there. Called by a learner once its own
    /// node exists: of two learners starting together each sees the other, so at most one goes on; a killed
    /// learner's node is dead, not live, and does not count.
    pub fn refuse_second_learner(&self) -> Result<(), ProtocolError> {
        match self
            .live_peers()
            .into_iter()
            .find(|p| p.role == Role::Learner.as_str())
        {
            Some(holder) => Err(ProtocolError::SecondLearner {
                run: self.run.as_str().to_string(),
                holder: format!("node {}", holder.name),
                pid: holder.pid,
            }),
            None => Ok(()),
        }
    }
}

/// The dead nodes a [`RunNode::reap_dead_peers`] found and cleaned up.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DeadPeers {
    /// The names of the dead nodes, as registered (`sim-<pid>`, ...).
    pub names: Vec<String>,
    /// Nodes whose resources were removed.
    pub cleaned: u64,
}

impl RunNode {
    /// Looks for dead nodes of this run and, if there are any, removes their resources (their services' listeners
    /// get [`event_ids::PEER_DIED`]). A process that waits on a silent peer calls this: a killed peer's ports hold
    /// port slots and queues until someone cleans them up.
    pub fn reap_dead_peers(&self) -> DeadPeers {
        let names = self.dead_peers();
        let cleaned = if names.is_empty() {
            0
        } else {
            self.cleanup_dead_peers()
        };
        DeadPeers { names, cleaned }
    }
}

/// The files this run has in `/dev/shm` (empty once every process of the run is gone and cleaned up).
pub fn leftover_shm_files(run: &RunName) -> Vec<String> {
    let prefix = run.shm_prefix();
    std::fs::read_dir("/dev/shm")
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|name| name.starts_with(&prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// Fails the test, naming the files, when `run` left any behind.
#[cfg(test)]
pub(crate) fn assert_no_files_left(run: &RunName) {
    let left = leftover_shm_files(run);
    assert!(left.is_empty(), "{left:?}");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::*;

    #[test]
    fn each_sim_has_its_own_actions_service() {
        let run = crate::naming::unique_run("names");
        let node = RunNode::open(&run, Role::Sim, &ProtocolConfig::default()).unwrap();
        let base = format!("maneuver/{}", run.as_str());
        assert_eq!(
            node.service_name(Stream::Actions),
            format!("{base}/actions/0")
        );
        assert_eq!(
            node.sim_service_name(Stream::Actions, 3),
            format!("{base}/actions/3")
        );
        assert_eq!(
            node.sim_service_name(Stream::Transitions, 3),
            format!("{base}/transitions")
        );
    }

    #[test]
    fn another_protocol_version_is_refused_naming_both() {
        let run = crate::naming::unique_run("ver");
        let config = ProtocolConfig::default();
        let old = RunNode::open_speaking(&run, Role::Sim, &config, PROTOCOL_VERSION + 41).unwrap();
        let _outlet: ObservationOutlet = old
            .outlet(Stream::Observations, config.observation_batch_words())
            .unwrap();
        let new = RunNode::open(&run, Role::Actor, &config).unwrap();
        let err = new
            .inlet::<u32, BatchHeader>(Stream::Observations)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("protocol version {}", PROTOCOL_VERSION + 41)),
            "{err}"
        );
        assert!(
            err.contains(&format!("protocol version {PROTOCOL_VERSION}")),
            "{err}"
        );
    }

    #[test]
    fn another_observation_length_is_refused_naming_both() {
        let run = crate::naming::unique_run("obslen");
        let nine = ProtocolConfig {
            observation_len: 9,
            ..ProtocolConfig::default()
        };
        let thirty = ProtocolConfig {
            observation_len: 30,
            ..ProtocolConfig::default()
        };
        let sim = RunNode::open(&run, Role::Sim, &nine).unwrap();
        let _observations: ObservationOutlet = sim
            .outlet(Stream::Observations, nine.observation_batch_words())
            .unwrap();
        let _transitions: TransitionOutlet = sim
            .outlet(Stream::Transitions, nine.transition_batch_words())
            .unwrap();
        let actor = RunNode::open(&run, Role::Actor, &thirty).unwrap();
        let learner = RunNode::open(&run, Role::Learner, &thirty).unwrap();
        for err in [
            actor
                .inlet::<u32, BatchHeader>(Stream::Observations)
                .unwrap_err(),
            learner
                .inlet::<u32, BatchHeader>(Stream::Transitions)
                .unwrap_err(),
        ] {
            let err = err.to_string();
            assert!(
                err.contains("observations of 9 values") && err.contains("have 30 values"),
                "{err}"
            );
        }
        // The other streams do not depend on the observation length.
        let _weights: WeightsInlet = actor.inlet(Stream::Weights).unwrap();
        let same = RunNode::open(&run, Role::Monitor, &nine).unwrap();
        let _ok: ObservationInlet = same.inlet(Stream::Observations).unwrap();
    }

    #[test]
    fn a_peer_of_another_config_is_refused_naming_both_hashes() {
        let run = crate::naming::unique_run("cfghash");
        let with = |hash: Option<&str>| ProtocolConfig {
            config_hash: hash.map(str::to_string),
            ..ProtocolConfig::default()
        };
        let learner = RunNode::open(&run, Role::Learner, &with(Some("00000000000000aa"))).unwrap();
        let flags_only = RunNode::open(&run, Role::Actor, &with(None)).unwrap();
        // A peer without a config is not judged, and judges nobody.
        learner.refuse_other_configs().unwrap();
        flags_only.refuse_other_configs().unwrap();
        let same = RunNode::open(&run, Role::Actor, &with(Some("00000000000000aa"))).unwrap();
        learner.refuse_other_configs().unwrap();
        let sim = RunNode::open(&run, Role::Sim, &with(Some("00000000000000bb"))).unwrap();
        for (err, theirs) in [
            (learner.refuse_other_configs().unwrap_err(), "bb"),
            (sim.refuse_other_configs().unwrap_err(), "aa"),
        ] {
            let err = err.to_string();
            assert!(
                err.contains("00000000000000aa") && err.contains("00000000000000bb"),
                "{err}"
            );
            assert!(
                err.contains(&format!("runs config 00000000000000{theirs}")),
                "{err}"
            );
        }
        drop((same, sim));
        learner.refuse_other_configs().unwrap();
    }

    #[test]
    fn a_second_learner_is_refused_naming_the_first() {
        let run = crate::naming::unique_run("twolearners");
        let config = ProtocolConfig::default();
        let first = RunNode::open(&run, Role::Learner, &config).unwrap();
        let _sim = RunNode::open(&run, Role::Sim, &config).unwrap();
        first.refuse_second_learner().unwrap();
        let second = RunNode::open(&run, Role::Learner, &config).unwrap();
        let err = second.refuse_second_learner().unwrap_err().to_string();
        let pid = std::process::id();
        assert!(
            err.contains(&format!("node learner-{pid}"))
                && err.contains(&format!("kill -INT {pid}")),
            "{err}"
        );
        drop(second);
        first.refuse_second_learner().unwrap();
    }

    #[test]
    fn a_run_without_dead_peers_reaps_nothing() {
        let run = crate::naming::unique_run("reap");
        let node = RunNode::open(&run, Role::Monitor, &ProtocolConfig::default()).unwrap();
        assert_eq!(node.reap_dead_peers(), DeadPeers::default());
    }
}
