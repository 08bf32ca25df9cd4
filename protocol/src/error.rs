//! The protocol's errors. A process of a run usually fails because a peer differs from it (another version,
//! another config, another network) or stopped consuming; each error names the values that differ, so the
//! message alone says what to change.

use core::fmt::Debug;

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
        "service {service:?} carries observations of {theirs} values, this process's observations have \
         {ours} values: every process of a run must use the same observation layout"
    )]
    ObservationLenMismatch {
        service: String,
        ours: usize,
        theirs: String,
    },
    #[error(
        "{peer} runs config {theirs}, this process runs config {ours}: every process of a run must read the run's \
         one config (start them with --config RUN_DIR/config.toml and no --set, as scripts/train.sh does)"
    )]
    ConfigMismatch {
        peer: String,
        ours: String,
        theirs: String,
    },
    #[error(
        "run {run:?} already has a learner ({holder}, process {pid}): one learner per run namespace; stop it \
         (kill -INT {pid}) or give this learner another --run"
    )]
    SecondLearner {
        run: String,
        holder: String,
        pid: String,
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

/// An iceoryx2 failure, with what the process was doing.
pub(crate) fn ipc_error(context: impl Into<String>, detail: impl Debug) -> ProtocolError {
    ProtocolError::Ipc {
        context: context.into(),
        detail: format!("{detail:?}"),
    }
}
