//! The IPC protocol of maneuvernet: every iceoryx2 service of a run, its quality of service, its payloads and
//! the version checks, in one place.
//!
//! iceoryx2 fixes a service's QoS when the first process creates it, so every process opens its services
//! through this module and therefore asks for exactly the same QoS, whoever comes first. Each data stream is a
//! publish-subscribe service plus an event service of the same name: a sender loans a sample, writes it in place,
//! sends it and notifies; a receiver sleeps in a `WaitSet` on the event until data (or a deadline) arrives.
//!
//! A run is isolated twice: its services live under `maneuver/<run>/...` and all its shared-memory files carry
//! the prefix `mnv_<run>_`, so several runs (and the tests) share a machine, and dead-node cleanup stays inside
//! the run. Every service carries the attribute `maneuvernet.protocol_version`; a process of another protocol
//! version is refused on attach with a message naming both versions, and every sample's user header repeats the
//! version so a stray sample is refused too.
//!
//! Several simulators may feed one run (free-running only): each has a sim id (`0..pipeline.num_sims`), stamped
//! in the header of every batch it sends. Observations, transitions and episodes of all sims share one service
//! each (the receiver tells them apart by the header's sim id); the actions have one service per sim
//! (`.../actions/<sim id>`), so a sim only ever holds its own answers and a killed sim's full queue cannot block
//! the actor's answers to the others. Control samples carry one record per sim.

use core::fmt::Debug;
use core::time::Duration;

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::builder::event::{EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{
    event as event_service, publish_subscribe as pubsub_service,
};
use serde::{Deserialize, Serialize};

/// The version of the wire format. Bump it whenever a payload, a header, a service name or a QoS changes.
pub const PROTOCOL_VERSION: u32 = 2;

/// Float32 values per observation: the task's observation, in its order (SPEC §2).
pub const OBSERVATION_LEN: usize = crate::task::OBS_DIM;
/// Values per action: (a0, a1) in [-1, 1]^2, scaled to (omega_c, phi_c) by the robot's action pipeline.
pub const ACTION_LEN: usize = crate::robot::ACTION_NAMES.len();

/// The service-attribute key holding the protocol version.
pub const PROTOCOL_VERSION_KEY: &str = "maneuvernet.protocol_version";
/// Default root of every service name (`[protocol] service_root`).
pub const DEFAULT_SERVICE_ROOT: &str = "maneuver";
/// Prefix of every shared-memory file of a run (`mnv_<run>_...`).
pub const SHM_PREFIX: &str = "mnv_";
/// Opening a service that is being removed or created by another process is retried this often...
const OPEN_ATTEMPTS: u32 = 50;
/// ...this far apart.
const OPEN_RETRY_DELAY: Duration = Duration::from_millis(10);
/// The longest run name accepted: the shared-memory prefix must stay a short file name.
pub const MAX_RUN_NAME_LEN: usize = 48;

/// Event ids on the event service beside each data stream.
pub mod event_ids {
    /// A sender published one or more samples.
    pub const SAMPLE_SENT: usize = 1;
    /// A peer created its sender (iceoryx2's notifier-created event).
    pub const PEER_ATTACHED: usize = 2;
    /// A peer dropped its sender cleanly.
    pub const PEER_DETACHED: usize = 3;
    /// A peer's node was found dead and its resources were cleaned up.
    pub const PEER_DIED: usize = 4;
    /// The largest id in use.
    pub const MAX: usize = 4;
}

/// Errors of the protocol layer; each names the offending value.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error("invalid run name {name:?}: {reason}")]
    InvalidRunName { name: String, reason: &'static str },
    #[error("invalid protocol config: {key} = {value}: {reason}")]
    InvalidConfig {
        key: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error(
        "service {service:?} speaks protocol version {theirs}, this process speaks protocol version {ours}: \
         build every process of the run from the same source"
    )]
    VersionMismatch {
        service: String,
        ours: u32,
        theirs: String,
    },
    #[error(
        "sample on {service:?} carries protocol version {theirs}, this process speaks protocol version {ours}"
    )]
    SampleVersionMismatch {
        service: String,
        ours: u32,
        theirs: u32,
    },
    #[error(
        "service {service:?} exists with another payload type or QoS ({detail}); every process of a run must use \
         the same protocol version ({ours}) and the same [protocol] config"
    )]
    IncompatibleService {
        service: String,
        ours: u32,
        detail: String,
    },
    #[error(
        "weights refused: {what} is {got}, this process expects {expected} (the learner's network differs from \
         this process's)"
    )]
    WeightsMismatch {
        what: &'static str,
        got: String,
        expected: String,
    },
    #[error(
        "weights version {version}: checksum {payload:#010x} of the parameters read differs from {header:#010x} \
         in their header (a torn or corrupted read); the sample is refused"
    )]
    WeightsTorn {
        version: u64,
        header: u32,
        payload: u32,
    },
    #[error(
        "{service:?}: a receiver kept its queue full for {waited_ms} ms (send_timeout_ms) and lost a sample \
         ({attached} receiver(s) attached); it stopped consuming"
    )]
    ReceiverStalled {
        service: String,
        attached: usize,
        waited_ms: u64,
    },
    #[error("{stream}: sequence number {got} where {expected} was due (lost or repeated samples)")]
    SequenceGap {
        stream: String,
        expected: u64,
        got: u64,
    },
    #[error("{context}: {detail}")]
    Ipc { context: String, detail: String },
}

fn ipc_error(context: impl Into<String>, detail: impl Debug) -> ProtocolError {
    ProtocolError::Ipc {
        context: context.into(),
        detail: format!("{detail:?}"),
    }
}

/// The sizes of a run's services. Every process of a run must use the same values: the first process creates the
/// services with them, the others are refused if they ask for more.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProtocolConfig {
    /// Environments stepped together; one observation and one action record per env per step (SPEC §5: 1).
    pub num_envs: usize,
    /// Observation / action batches a receiver may have queued (lockstep needs 1; more allows pipelining).
    pub step_buffer: usize,
    /// Transition batches the learner may have queued before the sim waits.
    pub transition_buffer: usize,
    /// Finished-episode records queued per receiver.
    pub episode_buffer: usize,
    /// Control messages queued per receiver.
    pub control_buffer: usize,
    /// Ports of one kind per service, counting dead peers not yet cleaned up.
    pub max_ports_per_service: usize,
    /// Without any sample from its peer for this long, a process checks for dead nodes and reports.
    pub peer_timeout_ms: u64,
    /// A sender whose receiver's queue stays full for this long fails instead of waiting forever.
    pub send_timeout_ms: u64,
    /// Services are named `<service_root>/<run>/<stream>`.
    pub service_root: String,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        Self {
            num_envs: 1,
            // One pending batch per sim plus its resend to a restarted actor, for a few sims.
            step_buffer: 8,
            transition_buffer: 1024,
            episode_buffer: 256,
            control_buffer: 16,
            // A few sims, each possibly with a dead predecessor not yet cleaned up.
            max_ports_per_service: 8,
            peer_timeout_ms: 1000,
            send_timeout_ms: 10_000,
            service_root: DEFAULT_SERVICE_ROOT.to_string(),
        }
    }
}

impl ProtocolConfig {
    /// Rejects sizes iceoryx2 cannot honour, naming the key.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        let positive = [
            ("num_envs", self.num_envs as u64),
            ("step_buffer", self.step_buffer as u64),
            ("transition_buffer", self.transition_buffer as u64),
            ("episode_buffer", self.episode_buffer as u64),
            ("control_buffer", self.control_buffer as u64),
            ("max_ports_per_service", self.max_ports_per_service as u64),
            ("peer_timeout_ms", self.peer_timeout_ms),
            ("send_timeout_ms", self.send_timeout_ms),
        ];
        for (key, value) in positive {
            if value == 0 {
                return Err(ProtocolError::InvalidConfig {
                    key,
                    value: value.to_string(),
                    reason: "must be > 0",
                });
            }
        }
        if self.num_envs > u32::MAX as usize {
            return Err(ProtocolError::InvalidConfig {
                key: "num_envs",
                value: self.num_envs.to_string(),
                reason: "env ids are u32",
            });
        }
        let root_ok = !self.service_root.is_empty()
            && !self.service_root.starts_with('/')
            && !self.service_root.ends_with('/')
            && self
                .service_root
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_/".contains(c));
        if !root_ok {
            return Err(ProtocolError::InvalidConfig {
                key: "service_root",
                value: format!("{:?}", self.service_root),
                reason: "ASCII letters, digits, '-', '_' and inner '/' only",
            });
        }
        Ok(())
    }

    pub fn peer_timeout(&self) -> Duration {
        Duration::from_millis(self.peer_timeout_ms)
    }

    pub fn send_timeout(&self) -> Duration {
        Duration::from_millis(self.send_timeout_ms)
    }
}

/// The data streams of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stream {
    /// sim -> actor: one [`ObservationRecord`] per env.
    Observations,
    /// actor -> sim: one [`ActionRecord`] per env, answering an observation batch.
    Actions,
    /// sim -> learner: [`Transition`]s, each with its own sequence number.
    Transitions,
    /// learner -> actor: the policy's flat parameter vector with a [`WeightsHeader`].
    Weights,
    /// sim -> learner and monitors: one [`EpisodeRecord`] per finished episode.
    Episodes,
    /// learner -> sim: [`ControlRecord`]s (step budget in lockstep, stop).
    Control,
}

impl Stream {
    pub const ALL: [Stream; 6] = [
        Stream::Observations,
        Stream::Actions,
        Stream::Transitions,
        Stream::Weights,
        Stream::Episodes,
        Stream::Control,
    ];

    /// The last component of the service name.
    pub fn leaf(self) -> &'static str {
        match self {
            Stream::Observations => "obs",
            Stream::Actions => "actions",
            Stream::Transitions => "transitions",
            Stream::Weights => "weights",
            Stream::Episodes => "episodes",
            Stream::Control => "control",
        }
    }

    /// Whether each sim has its own service of this stream (the actions: see the module doc).
    pub fn per_sim(self) -> bool {
        self == Stream::Actions
    }

    /// The stream's QoS; the single definition every process uses.
    pub fn qos(self, config: &ProtocolConfig) -> StreamQos {
        let lossless = |buffer| StreamQos {
            history: 0,
            buffer,
            safe_overflow: false,
        };
        match self {
            Stream::Observations | Stream::Actions => lossless(config.step_buffer),
            Stream::Transitions => lossless(config.transition_buffer),
            Stream::Episodes => lossless(config.episode_buffer),
            // Only the newest weights matter, and an actor that attaches late must still get them.
            Stream::Weights => StreamQos {
                history: 1,
                buffer: 1,
                safe_overflow: true,
            },
            // The newest record is what counts (budgets only grow, Stop is the last word), and a sim that attaches
            // late must get it. A full queue drops its oldest record rather than stall the learner: a sim that
            // is slow to read, not yet connected or dead (its queue stays until cleanup) loses nothing it needs.
            Stream::Control => StreamQos {
                history: 1,
                buffer: config.control_buffer,
                safe_overflow: true,
            },
        }
    }
}

/// The QoS of one stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamQos {
    /// Samples replayed to a receiver that attaches late.
    pub history: usize,
    /// Samples a receiver may have queued.
    pub buffer: usize,
    /// true: a full queue drops its oldest sample; false: the sender waits (bounded by `send_timeout_ms`).
    pub safe_overflow: bool,
}

/// The header of every observation, action, transition, episode and control sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("maneuvernet::BatchHeader")]
#[repr(C)]
pub struct BatchHeader {
    pub protocol_version: u32,
    /// [`BatchHeader::DETERMINISTIC`] and future flags.
    pub flags: u32,
    /// The sending simulator (`0..pipeline.num_sims`); an action batch repeats the one of the observations.
    pub sim_id: u32,
    /// The sending sim's process id (0 from other senders): tells a restarted sim's batches from its dead
    /// predecessor's; an action batch repeats the one of the observations.
    pub incarnation: u32,
    /// Sequence number of the batch on its stream (per sim); an action batch repeats the one of the observations
    /// it answers.
    pub seq: u64,
    /// On actions: version of the weights that chose them (0: random actions, no weights yet). On observations:
    /// the oldest version the sim accepts (the newest it has seen), so a restarted actor waits for the weights
    /// instead of answering at random.
    pub weights_version: u64,
}

impl BatchHeader {
    /// On observations: the sim asks for deterministic actions (evaluation).
    pub const DETERMINISTIC: u32 = 1;

    pub fn new(seq: u64) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            flags: 0,
            sim_id: 0,
            incarnation: 0,
            seq,
            weights_version: 0,
        }
    }

    /// The same header from simulator `sim_id`.
    pub fn from_sim(self, sim_id: u32) -> Self {
        Self { sim_id, ..self }
    }

    pub fn deterministic(&self) -> bool {
        self.flags & Self::DETERMINISTIC != 0
    }
}

/// One env's observation at one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("maneuvernet::ObservationRecord")]
#[repr(C)]
pub struct ObservationRecord {
    pub env_id: u32,
    pub reserved: u32,
    /// The env's step counter (counts every step since the env started, across episodes).
    pub step: u64,
    pub observation: [f32; OBSERVATION_LEN],
}

/// One env's action, answering the observation with the same env id and step.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("maneuvernet::ActionRecord")]
#[repr(C)]
pub struct ActionRecord {
    pub env_id: u32,
    pub reserved: u32,
    pub step: u64,
    pub action: [f32; ACTION_LEN],
}

/// One transition (s, a, r, s', terminated, truncated) of one env.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("maneuvernet::Transition")]
#[repr(C)]
pub struct Transition {
    /// Sequence number of this transition on the run (the learner detects loss and duplicates with it).
    pub seq: u64,
    pub env_id: u32,
    /// 1 when the episode ended by success (no bootstrap), else 0. A byte, not a bool: shared memory written by
    /// another process must not be able to hold an invalid bool.
    pub terminated: u8,
    /// 1 when the episode was cut by the time limit or by leaving the workspace (bootstrap), else 0.
    pub truncated: u8,
    pub reserved: [u8; 2],
    /// The env's step counter at s.
    pub step: u64,
    pub observation: [f32; OBSERVATION_LEN],
    pub action: [f32; ACTION_LEN],
    pub reward: f32,
    pub next_observation: [f32; OBSERVATION_LEN],
    pub reserved_tail: u32,
}

impl Transition {
    pub fn is_terminated(&self) -> bool {
        self.terminated != 0
    }
    pub fn is_truncated(&self) -> bool {
        self.truncated != 0
    }
}

/// A finished episode (one goal), with what the paper's metrics need (SPEC §5).
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("maneuvernet::EpisodeRecord")]
#[repr(C)]
pub struct EpisodeRecord {
    pub env_id: u32,
    /// 1 when the goal was reached.
    pub success: u8,
    pub reserved: [u8; 3],
    /// Index of the episode in its env.
    pub episode: u64,
    /// Steps the episode took.
    pub steps: u64,
    /// Undiscounted sum of rewards.
    pub episode_return: f64,
    /// Distance from the robot centre to the goal at the end (m).
    pub final_distance: f64,
    /// Path length driven, forward and reverse (m).
    pub path_length: f64,
    /// Straight-line start-goal distance (m).
    pub straight_length: f64,
    /// Reeds-Shepp shortest path to the goal position (m).
    pub reeds_shepp_length: f64,
}

impl EpisodeRecord {
    pub fn is_success(&self) -> bool {
        self.success != 0
    }
}

/// What a control record asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// The sim may take steps up to `step_budget` (lockstep: the learner has done the updates owed).
    StepBudget = 1,
    /// The run is over: stop cleanly.
    Stop = 2,
}

/// learner -> sim.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("maneuvernet::ControlRecord")]
#[repr(C)]
pub struct ControlRecord {
    /// A [`ControlKind`] as u32 (read with [`ControlRecord::kind`]).
    pub kind: u32,
    /// The sim this record is for: a control sample holds one record per sim, in sim-id order.
    pub sim_id: u32,
    /// The sim may take its pool steps `k < step_budget`.
    pub step_budget: u64,
    /// Pool steps the learner has received from this sim: where a (restarted) sim continues.
    pub learner_step: u64,
}

impl ControlRecord {
    pub fn new(kind: ControlKind, step_budget: u64, learner_step: u64) -> Self {
        Self {
            kind: kind as u32,
            sim_id: 0,
            step_budget,
            learner_step,
        }
    }

    /// The same record for sim `sim_id`.
    pub fn for_sim(self, sim_id: u32) -> Self {
        Self { sim_id, ..self }
    }

    /// The kind, or an error naming the unknown value.
    pub fn kind(&self) -> Result<ControlKind, ProtocolError> {
        match self.kind {
            1 => Ok(ControlKind::StepBudget),
            2 => Ok(ControlKind::Stop),
            other => Err(ProtocolError::InvalidConfig {
                key: "ControlRecord.kind",
                value: other.to_string(),
                reason: "unknown control kind",
            }),
        }
    }
}

/// The header of a weights sample; the payload is the policy's flat `[f32]` parameter vector.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("maneuvernet::WeightsHeader")]
#[repr(C)]
pub struct WeightsHeader {
    pub protocol_version: u32,
    /// [`weights_checksum`] of the payload, written by the sending outlet after the parameters: a receiver that
    /// reads a sample while it is being overwritten (a torn read) sees a mismatch.
    pub checksum: u32,
    /// Hash of the parameter layout (shapes and order); a receiver refuses weights of another layout.
    pub layout_hash: u64,
    /// Increases with every publication.
    pub version: u64,
    /// The learner's gradient-step counter when the weights were taken.
    pub learner_step: u64,
}

impl WeightsHeader {
    pub fn new(layout_hash: u64, version: u64, learner_step: u64) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            checksum: 0,
            layout_hash,
            version,
            learner_step,
        }
    }

    /// Refuses weights of another protocol version, layout or length, naming what differs.
    pub fn check(
        &self,
        expected_layout_hash: u64,
        expected_len: usize,
        len: usize,
    ) -> Result<(), ProtocolError> {
        if self.protocol_version != PROTOCOL_VERSION {
            return Err(ProtocolError::WeightsMismatch {
                what: "protocol version",
                got: self.protocol_version.to_string(),
                expected: PROTOCOL_VERSION.to_string(),
            });
        }
        if self.layout_hash != expected_layout_hash {
            return Err(ProtocolError::WeightsMismatch {
                what: "layout hash",
                got: format!("{:#018x}", self.layout_hash),
                expected: format!("{expected_layout_hash:#018x}"),
            });
        }
        if len != expected_len {
            return Err(ProtocolError::WeightsMismatch {
                what: "parameter count",
                got: len.to_string(),
                expected: expected_len.to_string(),
            });
        }
        Ok(())
    }

    /// Refuses parameters whose checksum is not the header's (a torn or corrupted read).
    pub fn verify(&self, params: &[f32]) -> Result<(), ProtocolError> {
        let got = weights_checksum(params);
        if got != self.checksum {
            return Err(ProtocolError::WeightsTorn {
                version: self.version,
                header: self.checksum,
                payload: got,
            });
        }
        Ok(())
    }
}

/// A checksum of the parameters' bits (FNV-1a over 32-bit words): cheap next to an update, and any changed
/// value changes it.
pub fn weights_checksum(params: &[f32]) -> u32 {
    let mut h: u32 = 0x811c_9dc5;
    for p in params {
        h = (h ^ p.to_bits()).wrapping_mul(0x0100_0193);
    }
    h
}

/// Fills a header's integrity field from the payload just before the sample is sent.
pub trait Seal<T> {
    fn seal(&mut self, payload: &[T]);
}
impl<T> Seal<T> for BatchHeader {
    fn seal(&mut self, _payload: &[T]) {}
}
impl Seal<f32> for WeightsHeader {
    fn seal(&mut self, payload: &[f32]) {
        self.checksum = weights_checksum(payload);
    }
}

/// A record of a batch: plain data that may live in shared memory.
pub trait Record: Debug + Copy + Default + ZeroCopySend + 'static {}
impl<T: Debug + Copy + Default + ZeroCopySend + 'static> Record for T {}

/// A header that carries the protocol version, so receivers can refuse stray samples.
pub trait VersionedHeader: Debug + Copy + Default + ZeroCopySend + 'static {
    fn protocol_version(&self) -> u32;
    /// The same header claiming another version (only the version-check tests speak another version).
    fn with_version(self, protocol_version: u32) -> Self;
}
impl VersionedHeader for BatchHeader {
    fn protocol_version(&self) -> u32 {
        self.protocol_version
    }
    fn with_version(self, protocol_version: u32) -> Self {
        Self {
            protocol_version,
            ..self
        }
    }
}
impl VersionedHeader for WeightsHeader {
    fn protocol_version(&self) -> u32 {
        self.protocol_version
    }
    fn with_version(self, protocol_version: u32) -> Self {
        Self {
            protocol_version,
            ..self
        }
    }
}

/// The name of a run: letters, digits, `-` and `_`, at most [`MAX_RUN_NAME_LEN`] characters.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunName(String);

impl RunName {
    pub fn new(name: &str) -> Result<Self, ProtocolError> {
        let invalid = |reason| ProtocolError::InvalidRunName {
            name: name.to_string(),
            reason,
        };
        if name.is_empty() {
            return Err(invalid("must not be empty"));
        }
        if name.len() > MAX_RUN_NAME_LEN {
            return Err(invalid("longer than 48 characters"));
        }
        if !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(invalid(
                "only ASCII letters, digits, '-' and '_' are allowed",
            ));
        }
        Ok(Self(name.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The prefix of every shared-memory file of this run.
    pub fn shm_prefix(&self) -> String {
        format!("{SHM_PREFIX}{}_", self.0)
    }
}

/// Which process a node belongs to; names the node so `Node::list` and error messages say who is who.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Sim,
    Actor,
    Learner,
    Bridge,
    Monitor,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Sim => "sim",
            Role::Actor => "actor",
            Role::Learner => "learner",
            Role::Bridge => "bridge",
            Role::Monitor => "monitor",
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
        let node_name = format!("{}-{}", role.as_str(), std::process::id());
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
        let base = format!(
            "{}/{}/{}",
            self.config.service_root,
            self.run.as_str(),
            stream.leaf()
        );
        if stream.per_sim() {
            format!("{base}/{sim_id}")
        } else {
            base
        }
    }

    fn version_attribute(&self) -> Result<AttributeVerifier, ProtocolError> {
        let key = PROTOCOL_VERSION_KEY
            .try_into()
            .map_err(|e| ipc_error("attribute key", e))?;
        let value = self.protocol_version.to_string();
        let value = value
            .as_str()
            .try_into()
            .map_err(|e| ipc_error("attribute value", e))?;
        AttributeVerifier::new()
            .require(&key, &value)
            .map_err(|e| ipc_error("attribute", e))
    }

    /// The protocol version an existing service was created with, read from its attributes.
    fn existing_version(&self, name: &str) -> String {
        let mut found = String::from("unknown (no version attribute)");
        let _ = ipc::Service::list(self.node().config(), |service| {
            if service.static_details.name().as_str() == name {
                for attribute in service.static_details.attributes().iter() {
                    if attribute.key() == PROTOCOL_VERSION_KEY {
                        found = attribute.value().to_string();
                    }
                }
            }
            CallbackProgression::Continue
        });
        found
    }

    fn refuse(&self, name: &str, detail: impl Debug) -> ProtocolError {
        let theirs = self.existing_version(name);
        if theirs != self.protocol_version.to_string() && !theirs.starts_with("unknown") {
            ProtocolError::VersionMismatch {
                service: name.to_string(),
                ours: self.protocol_version,
                theirs,
            }
        } else {
            ProtocolError::IncompatibleService {
                service: name.to_string(),
                ours: self.protocol_version,
                detail: format!("{detail:?}"),
            }
        }
    }

    fn open_data_service<T: Record, H: VersionedHeader>(
        &self,
        stream: Stream,
        name: &str,
    ) -> Result<pubsub_service::PortFactory<ipc::Service, [T], H>, ProtocolError> {
        let qos = stream.qos(&self.config);
        let ports = self.config.max_ports_per_service;
        let service_name =
            ServiceName::new(name).map_err(|e| ipc_error(format!("service name {name:?}"), e))?;
        let verifier = self.version_attribute()?;
        let mut attempts = 0;
        loop {
            let result = self
                .node()
                .service_builder(&service_name)
                .publish_subscribe::<[T]>()
                .user_header::<H>()
                .enable_safe_overflow(qos.safe_overflow)
                .history_size(qos.history)
                .subscriber_max_buffer_size(qos.buffer)
                .max_publishers(ports)
                .max_subscribers(ports)
                .max_nodes(4 * ports)
                .open_or_create_with_attributes(&verifier);
            use PublishSubscribeOpenError as Open;
            use PublishSubscribeOpenOrCreateError as E;
            match result {
                Ok(service) => return Ok(service),
                // The last user of the service is leaving, or another process is creating it: try again.
                Err(
                    E::SystemInFlux | E::PublishSubscribeOpenError(Open::IsMarkedForDestruction),
                ) if attempts < OPEN_ATTEMPTS => {
                    attempts += 1;
                    std::thread::sleep(OPEN_RETRY_DELAY);
                }
                Err(
                    e @ E::PublishSubscribeOpenError(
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
                    ),
                ) => return Err(self.refuse(name, e)),
                Err(e) => {
                    return Err(ipc_error(
                        format!("cannot open or create service {name:?}"),
                        e,
                    ));
                }
            }
        }
    }

    fn open_event_service(
        &self,
        name: &str,
    ) -> Result<event_service::PortFactory<ipc::Service>, ProtocolError> {
        let ports = self.config.max_ports_per_service;
        let service_name =
            ServiceName::new(name).map_err(|e| ipc_error(format!("service name {name:?}"), e))?;
        let verifier = self.version_attribute()?;
        let mut attempts = 0;
        loop {
            let result = self
                .node()
                .service_builder(&service_name)
                .event()
                .event_id_max_value(event_ids::MAX)
                .max_notifiers(ports)
                .max_listeners(ports)
                .max_nodes(4 * ports)
                .notifier_created_event(EventId::new(event_ids::PEER_ATTACHED))
                .notifier_dropped_event(EventId::new(event_ids::PEER_DETACHED))
                .notifier_dead_event(EventId::new(event_ids::PEER_DIED))
                .open_or_create_with_attributes(&verifier);
            use EventOpenError as Open;
            use EventOpenOrCreateError as E;
            match result {
                Ok(service) => return Ok(service),
                Err(E::SystemInFlux | E::EventOpenError(Open::IsMarkedForDestruction))
                    if attempts < OPEN_ATTEMPTS =>
                {
                    attempts += 1;
                    std::thread::sleep(OPEN_RETRY_DELAY);
                }
                Err(
                    e @ E::EventOpenError(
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
                    ),
                ) => return Err(self.refuse(name, e)),
                Err(e) => {
                    return Err(ipc_error(
                        format!("cannot open or create event service {name:?}"),
                        e,
                    ));
                }
            }
        }
    }

    /// The sending end of `stream` for records of type `P` (`[T]` for batches). `initial_len` is the slice length
    /// the sender expects (envs per batch, parameter count), so its shared memory is sized once.
    pub fn outlet<T, H>(
        &self,
        stream: Stream,
        initial_len: usize,
    ) -> Result<Outlet<T, H>, ProtocolError>
    where
        T: Record,
        H: VersionedHeader + Seal<T>,
    {
        self.sim_outlet(stream, 0, initial_len)
    }

    /// Like [`RunNode::outlet`], on sim `sim_id`'s service of a per-sim stream (the actions).
    pub fn sim_outlet<T, H>(
        &self,
        stream: Stream,
        sim_id: u32,
        initial_len: usize,
    ) -> Result<Outlet<T, H>, ProtocolError>
    where
        T: Record,
        H: VersionedHeader + Seal<T>,
    {
        let name = self.sim_service_name(stream, sim_id);
        let data = self.open_data_service::<T, H>(stream, &name)?;
        let events = self.open_event_service(&name)?;
        let send_timeout = self.config.send_timeout();
        let publisher = data
            .publisher_builder()
            .initial_max_slice_len(initial_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                if info.elapsed_time < send_timeout {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardDataAndFail
                }
            })
            .create()
            .map_err(|e| ipc_error(format!("cannot create a publisher on {name:?}"), e))?;
        let notifier = events
            .notifier_builder()
            .default_event_id(EventId::new(event_ids::SAMPLE_SENT))
            .create()
            .map_err(|e| ipc_error(format!("cannot create a notifier on {name:?}"), e))?;
        Ok(Outlet {
            name,
            protocol_version: self.protocol_version,
            publisher,
            notifier,
            data,
            events,
            lossless: !stream.qos(&self.config).safe_overflow,
            send_timeout,
        })
    }

    /// The receiving end of `stream`.
    pub fn inlet<T, H>(&self, stream: Stream) -> Result<Inlet<T, H>, ProtocolError>
    where
        T: Record,
        H: VersionedHeader,
    {
        self.sim_inlet(stream, 0)
    }

    /// Like [`RunNode::inlet`], on sim `sim_id`'s service of a per-sim stream (the actions).
    pub fn sim_inlet<T, H>(&self, stream: Stream, sim_id: u32) -> Result<Inlet<T, H>, ProtocolError>
    where
        T: Record,
        H: VersionedHeader,
    {
        let name = self.sim_service_name(stream, sim_id);
        let data = self.open_data_service::<T, H>(stream, &name)?;
        let events = self.open_event_service(&name)?;
        let subscriber = data
            .subscriber_builder()
            .create()
            .map_err(|e| ipc_error(format!("cannot create a subscriber on {name:?}"), e))?;
        let listener = events
            .listener_builder()
            .create()
            .map_err(|e| ipc_error(format!("cannot create a listener on {name:?}"), e))?;
        Ok(Inlet {
            name,
            protocol_version: self.protocol_version,
            subscriber,
            listener,
            data,
            _events: events,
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

/// The sending end of a stream: a publisher of `[T]` slices with header `H`, and the notifier that wakes receivers.
pub struct Outlet<T: Record, H: VersionedHeader + Seal<T>> {
    name: String,
    protocol_version: u32,
    publisher: Publisher<ipc::Service, [T], H>,
    notifier: Notifier<ipc::Service>,
    data: pubsub_service::PortFactory<ipc::Service, [T], H>,
    events: event_service::PortFactory<ipc::Service>,
    /// The stream must not lose samples: a receiver whose queue stayed full is an error.
    lossless: bool,
    send_timeout: Duration,
}

impl<T: Record, H: VersionedHeader + Seal<T>> Outlet<T, H> {
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// Receivers attached to the stream that can also be woken (both their subscriber and their listener exist):
    /// a sample sent before then may sleep unnoticed until the receiver's next deadline.
    pub fn receivers(&self) -> usize {
        let subscribers = self.data.dynamic_config().number_of_subscribers();
        subscribers.min(self.events.dynamic_config().number_of_listeners())
    }

    /// Loans `len` records, lets `fill` write them and the header in place, sends and notifies.
    /// Returns how many receivers got the sample.
    pub fn send_with<F>(&self, len: usize, header: H, fill: F) -> Result<usize, ProtocolError>
    where
        F: FnOnce(&mut [T]),
    {
        let mut sample = self.loan(len, header)?;
        fill(sample.payload_mut());
        self.send(sample)
    }

    /// Loans `len` default records with `header` set; write them, then [`Outlet::send`].
    pub fn loan(
        &self,
        len: usize,
        header: H,
    ) -> Result<SampleMut<ipc::Service, [T], H>, ProtocolError> {
        debug_assert_eq!(
            header.protocol_version(),
            PROTOCOL_VERSION,
            "headers are built with the current version"
        );
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| ipc_error(format!("cannot loan {len} records on {:?}", self.name), e))?;
        *sample.user_header_mut() = self.stamp(header);
        Ok(sample.write_from_fn(|_| T::default()))
    }

    /// Copies `records` into a loaned sample, sends and notifies.
    pub fn send_copy(&self, header: H, records: &[T]) -> Result<usize, ProtocolError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(records.len())
            .map_err(|e| {
                ipc_error(
                    format!("cannot loan {} records on {:?}", records.len(), self.name),
                    e,
                )
            })?;
        *sample.user_header_mut() = self.stamp(header);
        self.send(sample.write_from_slice(records))
    }

    /// Sends a filled sample and wakes the receivers; the header's integrity field is filled here, after the
    /// payload was written.
    pub fn send(
        &self,
        mut sample: SampleMut<ipc::Service, [T], H>,
    ) -> Result<usize, ProtocolError> {
        let mut header = *sample.user_header();
        header.seal(sample.payload());
        *sample.user_header_mut() = header;
        let attached = self.data.dynamic_config().number_of_subscribers();
        let stalled = || ProtocolError::ReceiverStalled {
            service: self.name.clone(),
            attached,
            waited_ms: self.send_timeout.as_millis() as u64,
        };
        let delivered = match sample.send() {
            Ok(delivered) => delivered,
            Err(SendError::UnableToDeliver) => return Err(stalled()),
            Err(e) => return Err(ipc_error(format!("cannot send on {:?}", self.name), e)),
        };
        // A receiver that never looked at its queue is skipped without the wait: only the count shows it.
        if self.lossless && delivered < attached {
            return Err(stalled());
        }
        self.notifier
            .notify()
            .map_err(|e| ipc_error(format!("cannot notify on {:?}", self.name), e))?;
        Ok(delivered)
    }

    /// Ids of the receivers attached now (dead ones count until cleaned up).
    pub fn receiver_ids(&self) -> Vec<u128> {
        let mut ids = Vec::new();
        self.data.dynamic_config().list_subscribers(|details| {
            ids.push(details.subscriber_id.value());
            CallbackProgression::Continue
        });
        ids.sort_unstable();
        ids
    }

    /// Waits (setup only: it polls) until at least `count` receivers can be woken; false after `timeout`.
    pub fn wait_for_receivers(&self, count: usize, timeout: Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        while self.receivers() < count {
            if std::time::Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        true
    }

    /// Hands the history (weights, control) to receivers that attached since the last send. iceoryx2 delivers
    /// history only when the publisher updates its connections, so a sender of a history stream calls this in
    /// its loop; every send does it too.
    pub fn deliver_history(&self) -> Result<(), ProtocolError> {
        self.publisher.update_connections().map_err(|e| {
            ipc_error(
                format!("cannot update the connections of {:?}", self.name),
                e,
            )
        })
    }

    fn stamp(&self, header: H) -> H {
        // The header follows the node's version, so a node speaking another version (tests) is consistent.
        header.with_version(self.protocol_version)
    }
}

/// What happened on a stream's event service since the last look.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamEvents {
    pub samples_sent: bool,
    pub peers_attached: u32,
    pub peers_detached: u32,
    pub peers_died: u32,
}

/// The receiving end of a stream; attach it to a `WaitSet` (it is the listener's file descriptor).
pub struct Inlet<T: Record, H: VersionedHeader> {
    name: String,
    protocol_version: u32,
    subscriber: Subscriber<ipc::Service, [T], H>,
    listener: Listener<ipc::Service>,
    data: pubsub_service::PortFactory<ipc::Service, [T], H>,
    _events: event_service::PortFactory<ipc::Service>,
}

impl<T: Record, H: VersionedHeader> Debug for Inlet<T, H> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Inlet").field("name", &self.name).finish()
    }
}

impl<T: Record, H: VersionedHeader> FileDescriptorBased for Inlet<T, H> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<T: Record, H: VersionedHeader> SynchronousMultiplexing for Inlet<T, H> {}

impl<T: Record, H: VersionedHeader> Inlet<T, H> {
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// Senders currently attached to the stream (dead ones count until cleaned up).
    pub fn senders(&self) -> usize {
        self.data.dynamic_config().number_of_publishers()
    }

    /// Consumes the pending events without blocking.
    pub fn take_events(&self) -> Result<StreamEvents, ProtocolError> {
        let mut events = StreamEvents::default();
        self.listener
            .try_wait(|activation| match activation.id.as_value() {
                event_ids::SAMPLE_SENT => events.samples_sent = true,
                event_ids::PEER_ATTACHED => events.peers_attached += 1,
                event_ids::PEER_DETACHED => events.peers_detached += 1,
                event_ids::PEER_DIED => events.peers_died += 1,
                _ => {}
            })
            .map_err(|e| ipc_error(format!("cannot read events of {:?}", self.name), e))?;
        Ok(events)
    }

    /// Blocks up to `timeout` for events, then consumes them (for simple single-stream loops).
    pub fn wait_events(&self, timeout: Duration) -> Result<StreamEvents, ProtocolError> {
        let mut events = StreamEvents::default();
        self.listener
            .timed_wait(
                |activation| match activation.id.as_value() {
                    event_ids::SAMPLE_SENT => events.samples_sent = true,
                    event_ids::PEER_ATTACHED => events.peers_attached += 1,
                    event_ids::PEER_DETACHED => events.peers_detached += 1,
                    event_ids::PEER_DIED => events.peers_died += 1,
                    _ => {}
                },
                timeout,
            )
            .map_err(|e| ipc_error(format!("cannot wait on events of {:?}", self.name), e))?;
        let more = self.take_events()?;
        events.samples_sent |= more.samples_sent;
        events.peers_attached += more.peers_attached;
        events.peers_detached += more.peers_detached;
        events.peers_died += more.peers_died;
        Ok(events)
    }

    /// The next sample, read in place; a sample of another protocol version is refused.
    pub fn receive(&self) -> Result<Option<Sample<ipc::Service, [T], H>>, ProtocolError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| ipc_error(format!("cannot receive on {:?}", self.name), e))?;
        if let Some(sample) = &sample {
            let theirs = sample.user_header().protocol_version();
            if theirs != self.protocol_version {
                return Err(ProtocolError::SampleVersionMismatch {
                    service: self.name.clone(),
                    ours: self.protocol_version,
                    theirs,
                });
            }
        }
        Ok(sample)
    }

    /// The next sample, sleeping on the stream's event for at most `timeout` (None: nothing came in time).
    pub fn receive_within(
        &self,
        timeout: Duration,
    ) -> Result<Option<Sample<ipc::Service, [T], H>>, ProtocolError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(sample) = self.receive()? {
                return Ok(Some(sample));
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.wait_events(left)?;
        }
    }

    /// Drops every queued sample but the newest (weights, control).
    pub fn receive_newest(&self) -> Result<Option<Sample<ipc::Service, [T], H>>, ProtocolError> {
        let mut newest = None;
        while let Some(sample) = self.receive()? {
            newest = Some(sample);
        }
        Ok(newest)
    }
}

/// Observations of one step for every env of a batch.
pub type ObservationOutlet = Outlet<ObservationRecord, BatchHeader>;
pub type ObservationInlet = Inlet<ObservationRecord, BatchHeader>;
pub type ActionOutlet = Outlet<ActionRecord, BatchHeader>;
pub type ActionInlet = Inlet<ActionRecord, BatchHeader>;
pub type TransitionOutlet = Outlet<Transition, BatchHeader>;
pub type TransitionInlet = Inlet<Transition, BatchHeader>;
pub type EpisodeOutlet = Outlet<EpisodeRecord, BatchHeader>;
pub type EpisodeInlet = Inlet<EpisodeRecord, BatchHeader>;
pub type ControlOutlet = Outlet<ControlRecord, BatchHeader>;
pub type ControlInlet = Inlet<ControlRecord, BatchHeader>;
pub type WeightsOutlet = Outlet<f32, WeightsHeader>;
pub type WeightsInlet = Inlet<f32, WeightsHeader>;

/// The actor's ports: observations in, actions out (one outlet per sim), weights in.
pub struct ActorPorts {
    pub observations: ObservationInlet,
    pub actions: ActionOutlets,
    pub weights: WeightsInlet,
}

impl ActorPorts {
    /// Sim 0's actions outlet is opened at once, so a single sim (or the bridge) finds it when it attaches.
    pub fn open(node: &RunNode) -> Result<Self, ProtocolError> {
        let mut actions = ActionOutlets::new(node.config().num_envs);
        actions.get(node, 0)?;
        Ok(Self {
            observations: node.inlet(Stream::Observations)?,
            actions,
            weights: node.inlet(Stream::Weights)?,
        })
    }
}

/// The actor's outlets on the per-sim actions services, opened when a sim's first observations arrive.
pub struct ActionOutlets {
    num_envs: usize,
    outlets: std::collections::BTreeMap<u32, ActionOutlet>,
}

impl ActionOutlets {
    pub fn new(num_envs: usize) -> Self {
        Self {
            num_envs,
            outlets: Default::default(),
        }
    }

    /// The outlet answering sim `sim_id`.
    pub fn get(&mut self, node: &RunNode, sim_id: u32) -> Result<&ActionOutlet, ProtocolError> {
        if !self.outlets.contains_key(&sim_id) {
            let outlet = node.sim_outlet(Stream::Actions, sim_id, self.num_envs)?;
            self.outlets.insert(sim_id, outlet);
        }
        Ok(&self.outlets[&sim_id])
    }
}

/// The sim's ports: observations, transitions and episodes out; actions and control in.
pub struct SimPorts {
    pub observations: ObservationOutlet,
    pub actions: ActionInlet,
    pub transitions: TransitionOutlet,
    pub episodes: EpisodeOutlet,
    pub control: ControlInlet,
}

impl SimPorts {
    pub fn open(node: &RunNode, sim_id: u32) -> Result<Self, ProtocolError> {
        let num_envs = node.config().num_envs;
        Ok(Self {
            observations: node.outlet(Stream::Observations, num_envs)?,
            actions: node.sim_inlet(Stream::Actions, sim_id)?,
            transitions: node.outlet(Stream::Transitions, num_envs)?,
            episodes: node.outlet(Stream::Episodes, 1)?,
            control: node.inlet(Stream::Control)?,
        })
    }
}

/// The learner's ports: transitions and episodes in; weights and control out.
pub struct LearnerPorts {
    pub transitions: TransitionInlet,
    pub episodes: EpisodeInlet,
    pub weights: WeightsOutlet,
    pub control: ControlOutlet,
}

impl LearnerPorts {
    /// `weights_len`: the policy's parameter count; `num_sims`: the records of a control sample.
    pub fn open(
        node: &RunNode,
        weights_len: usize,
        num_sims: usize,
    ) -> Result<Self, ProtocolError> {
        Ok(Self {
            transitions: node.inlet(Stream::Transitions)?,
            episodes: node.inlet(Stream::Episodes)?,
            weights: node.outlet(Stream::Weights, weights_len)?,
            control: node.outlet(Stream::Control, num_sims)?,
        })
    }
}

/// Notices receivers a sender has not served yet, by identity: a receiver that replaced a dead one between two
/// looks leaves the count unchanged but is still a newcomer (e.g. a restarted actor that needs the pending
/// observations again).
#[derive(Clone, Debug, Default)]
pub struct ReceiverWatch {
    known: Vec<u128>,
}

impl ReceiverWatch {
    pub fn new() -> Self {
        Self::default()
    }

    /// True when a receiver appeared since the last call and every receiver can be woken (a receiver still
    /// creating its listener is reported at a later call).
    pub fn newcomers<T: Record, H: VersionedHeader + Seal<T>>(
        &mut self,
        outlet: &Outlet<T, H>,
    ) -> bool {
        let ids = outlet.receiver_ids();
        if outlet.receivers() < ids.len() {
            return false;
        }
        let new = ids.iter().any(|id| self.known.binary_search(id).is_err());
        self.known = ids;
        new
    }
}

/// Checks that sequence numbers (of transitions, of batches) arrive each exactly once, in order.
#[derive(Clone, Debug)]
pub struct SequenceCheck {
    stream: String,
    next: Option<u64>,
}

impl SequenceCheck {
    /// `stream` names the stream in errors. The first number seen starts the sequence (a receiver may attach late).
    pub fn new(stream: &str) -> Self {
        Self {
            stream: stream.to_string(),
            next: None,
        }
    }

    pub fn observe(&mut self, seq: u64) -> Result<(), ProtocolError> {
        if let Some(expected) = self.next
            && seq != expected
        {
            return Err(ProtocolError::SequenceGap {
                stream: self.stream.clone(),
                expected,
                got: seq,
            });
        }
        self.next = Some(seq + 1);
        Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_layouts_are_fixed() {
        // The wire format is these sizes; a change must bump PROTOCOL_VERSION.
        assert_eq!(core::mem::size_of::<BatchHeader>(), 32);
        assert_eq!(core::mem::size_of::<WeightsHeader>(), 32);
        assert_eq!(
            core::mem::size_of::<ObservationRecord>(),
            16 + 4 * OBSERVATION_LEN
        );
        assert_eq!(core::mem::size_of::<ActionRecord>(), 16 + 4 * ACTION_LEN);
        assert_eq!(
            core::mem::size_of::<Transition>(),
            24 + 4 * (2 * OBSERVATION_LEN + ACTION_LEN + 2)
        );
        assert_eq!(core::mem::size_of::<EpisodeRecord>(), 64);
        assert_eq!(core::mem::size_of::<ControlRecord>(), 24);
    }

    #[test]
    fn run_names_are_checked() {
        assert!(RunName::new("train-9527_a").is_ok());
        let err = RunName::new("a/b").unwrap_err().to_string();
        assert!(err.contains("\"a/b\""), "{err}");
        assert!(RunName::new("").is_err());
        assert!(RunName::new(&"x".repeat(MAX_RUN_NAME_LEN + 1)).is_err());
        assert_eq!(RunName::new("r1").unwrap().shm_prefix(), "mnv_r1_");
    }

    #[test]
    fn config_errors_name_the_key() {
        let config = ProtocolConfig {
            step_buffer: 0,
            ..ProtocolConfig::default()
        };
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("step_buffer") && err.contains("0"), "{err}");
        assert!(ProtocolConfig::default().validate().is_ok());
        let config = ProtocolConfig {
            service_root: "/abs".into(),
            ..ProtocolConfig::default()
        };
        let err = config.validate().unwrap_err().to_string();
        assert!(
            err.contains("service_root") && err.contains("/abs"),
            "{err}"
        );
        let parsed: ProtocolConfig = toml::from_str("num_envs = 8").unwrap();
        assert_eq!(parsed.num_envs, 8);
        assert_eq!(parsed.step_buffer, ProtocolConfig::default().step_buffer);
        assert!(toml::from_str::<ProtocolConfig>("num_env = 8").is_err());
    }

    #[test]
    fn transitions_and_steps_are_lossless_weights_keep_the_newest() {
        let config = ProtocolConfig::default();
        for stream in [
            Stream::Observations,
            Stream::Actions,
            Stream::Transitions,
            Stream::Episodes,
        ] {
            let qos = stream.qos(&config);
            assert!(!qos.safe_overflow, "{stream:?} must not drop samples");
            assert_eq!(
                qos.history, 0,
                "{stream:?} must not replay answered samples"
            );
        }
        let weights = Stream::Weights.qos(&config);
        assert!(weights.safe_overflow && weights.history == 1);
        let control = Stream::Control.qos(&config);
        assert!(control.safe_overflow && control.history == 1);
    }

    #[test]
    fn weights_check_names_what_differs() {
        let header = WeightsHeader::new(0xabc, 3, 100);
        assert!(header.check(0xabc, 10, 10).is_ok());
        let err = header.check(0xdef, 10, 10).unwrap_err().to_string();
        assert!(
            err.contains("0x0000000000000abc") && err.contains("0x0000000000000def"),
            "{err}"
        );
        let err = header.check(0xabc, 10, 9).unwrap_err().to_string();
        assert!(
            err.contains("parameter count") && err.contains("9") && err.contains("10"),
            "{err}"
        );
        let stale = header.with_version(PROTOCOL_VERSION + 1);
        assert_eq!(stale.layout_hash, 0xabc);
        let err = stale.check(0xabc, 10, 10).unwrap_err().to_string();
        assert!(err.contains("protocol version"), "{err}");
    }

    #[test]
    fn a_changed_parameter_fails_the_checksum() {
        let params = [0.5f32, -1.0, 3.25, 0.0];
        let mut header = WeightsHeader::new(1, 2, 3);
        Seal::seal(&mut header, &params[..]);
        assert!(header.verify(&params).is_ok());
        let mut torn = params;
        torn[2] = 3.5;
        let err = header.verify(&torn).unwrap_err().to_string();
        assert!(err.contains("torn") && err.contains("version 2"), "{err}");
    }

    #[test]
    fn each_sim_has_its_own_actions_service() {
        let run = unique_run("names");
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
    fn control_kind_rejects_unknown_values() {
        assert_eq!(
            ControlRecord::new(ControlKind::Stop, 0, 0).kind().unwrap(),
            ControlKind::Stop
        );
        let bad = ControlRecord {
            kind: 7,
            ..ControlRecord::default()
        };
        assert!(bad.kind().unwrap_err().to_string().contains('7'));
    }

    fn unique_run(tag: &str) -> RunName {
        RunName::new(&format!("ut-{tag}-{}", std::process::id())).unwrap()
    }

    #[test]
    fn a_batch_round_trips_in_process_and_leaves_no_files() {
        let run = unique_run("rt");
        {
            let config = ProtocolConfig {
                num_envs: 3,
                ..ProtocolConfig::default()
            };
            let sim = RunNode::open(&run, Role::Sim, &config).unwrap();
            let actor = RunNode::open(&run, Role::Actor, &config).unwrap();
            let inlet: ObservationInlet = actor.inlet(Stream::Observations).unwrap();
            let outlet: ObservationOutlet = sim.outlet(Stream::Observations, 3).unwrap();
            assert_eq!(outlet.receivers(), 1);
            let sent = outlet
                .send_with(3, BatchHeader::new(42), |records| {
                    for (i, r) in records.iter_mut().enumerate() {
                        r.env_id = i as u32;
                        r.step = 7;
                        r.observation[0] = i as f32;
                    }
                })
                .unwrap();
            assert_eq!(sent, 1);
            let events = inlet.wait_events(Duration::from_secs(1)).unwrap();
            assert!(events.samples_sent);
            let sample = inlet.receive().unwrap().expect("one sample");
            assert_eq!(sample.user_header().seq, 42);
            assert_eq!(sample.payload().len(), 3);
            assert_eq!(sample.payload()[2].observation[0], 2.0);
            assert!(inlet.receive().unwrap().is_none());
        }
        assert!(
            leftover_shm_files(&run).is_empty(),
            "{:?}",
            leftover_shm_files(&run)
        );
    }

    #[test]
    fn another_protocol_version_is_refused_naming_both() {
        let run = unique_run("ver");
        let config = ProtocolConfig::default();
        let old = RunNode::open_speaking(&run, Role::Sim, &config, PROTOCOL_VERSION + 41).unwrap();
        let _outlet: ObservationOutlet = old.outlet(Stream::Observations, 1).unwrap();
        let new = RunNode::open(&run, Role::Actor, &config).unwrap();
        let err = new
            .inlet::<ObservationRecord, BatchHeader>(Stream::Observations)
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
    fn a_late_receiver_gets_only_the_newest_weights() {
        let run = unique_run("hist");
        {
            let config = ProtocolConfig::default();
            let learner = RunNode::open(&run, Role::Learner, &config).unwrap();
            let weights: WeightsOutlet = learner.outlet(Stream::Weights, 4).unwrap();
            for version in 1..=3u64 {
                let params = [version as f32; 4];
                weights
                    .send_copy(WeightsHeader::new(9, version, 10 * version), &params)
                    .unwrap();
            }
            let actor = RunNode::open(&run, Role::Actor, &config).unwrap();
            let inlet: WeightsInlet = actor.inlet(Stream::Weights).unwrap();
            assert!(
                inlet.receive_newest().unwrap().is_none(),
                "history waits for the publisher"
            );
            weights.deliver_history().unwrap();
            let sample = inlet.receive_newest().unwrap().expect("the history sample");
            assert_eq!(sample.user_header().version, 3);
            assert_eq!(sample.payload(), &[3.0; 4]);
            drop(sample);
            // Newer weights overwrite older ones the actor has not read yet: safe overflow on this stream.
            weights
                .send_copy(WeightsHeader::new(9, 4, 40), &[4.0; 4])
                .unwrap();
            weights
                .send_copy(WeightsHeader::new(9, 5, 50), &[5.0; 4])
                .unwrap();
            let sample = inlet.receive().unwrap().expect("newest");
            assert_eq!(sample.user_header().version, 5);
            assert!(inlet.receive().unwrap().is_none());
        }
        assert!(
            leftover_shm_files(&run).is_empty(),
            "{:?}",
            leftover_shm_files(&run)
        );
    }

    #[test]
    fn a_full_lossless_queue_fails_the_sender_instead_of_dropping() {
        let run = unique_run("full");
        {
            let config = ProtocolConfig {
                step_buffer: 2,
                send_timeout_ms: 50,
                ..ProtocolConfig::default()
            };
            let sim = RunNode::open(&run, Role::Sim, &config).unwrap();
            let actor = RunNode::open(&run, Role::Actor, &config).unwrap();
            let inlet: ObservationInlet = actor.inlet(Stream::Observations).unwrap();
            let outlet: ObservationOutlet = sim.outlet(Stream::Observations, 1).unwrap();
            // A receiver that has looked once is connected; only then does the sender wait for it.
            assert!(inlet.receive().unwrap().is_none());
            for seq in 0..2 {
                outlet
                    .send_copy(BatchHeader::new(seq), &[ObservationRecord::default()])
                    .unwrap();
            }
            let err = outlet
                .send_copy(BatchHeader::new(2), &[ObservationRecord::default()])
                .unwrap_err();
            let text = err.to_string();
            assert!(
                text.contains("maneuver/") && text.contains("50 ms"),
                "{text}"
            );
            // Nothing was overwritten: the first two batches are still there, in order.
            assert_eq!(inlet.receive().unwrap().unwrap().user_header().seq, 0);
            assert_eq!(inlet.receive().unwrap().unwrap().user_header().seq, 1);
            assert!(inlet.receive().unwrap().is_none());
        }
        assert!(
            leftover_shm_files(&run).is_empty(),
            "{:?}",
            leftover_shm_files(&run)
        );
    }

    #[test]
    fn sequence_gaps_and_repeats_are_named() {
        let mut check = SequenceCheck::new("transitions");
        for seq in 5..9 {
            check.observe(seq).unwrap();
        }
        let err = check.observe(10).unwrap_err().to_string();
        assert!(
            err.contains("transitions") && err.contains("10") && err.contains('9'),
            "{err}"
        );
        let mut check = SequenceCheck::new("obs");
        check.observe(0).unwrap();
        assert!(check.observe(0).is_err(), "a repeat is refused");
    }

    #[test]
    fn a_receiver_replacing_another_is_a_newcomer() {
        let run = unique_run("watch");
        {
            let config = ProtocolConfig::default();
            let sim = RunNode::open(&run, Role::Sim, &config).unwrap();
            let outlet: ObservationOutlet = sim.outlet(Stream::Observations, 1).unwrap();
            let mut watch = ReceiverWatch::new();
            assert!(!watch.newcomers(&outlet));
            let actor = RunNode::open(&run, Role::Actor, &config).unwrap();
            let first: ObservationInlet = actor.inlet(Stream::Observations).unwrap();
            assert!(watch.newcomers(&outlet));
            assert!(!watch.newcomers(&outlet), "reported once");
            drop(first);
            let second: ObservationInlet = actor.inlet(Stream::Observations).unwrap();
            assert_eq!(outlet.receivers(), 1, "the count alone cannot tell");
            assert!(watch.newcomers(&outlet));
            drop(second);
        }
        assert!(
            leftover_shm_files(&run).is_empty(),
            "{:?}",
            leftover_shm_files(&run)
        );
    }
}
