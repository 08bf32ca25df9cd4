//! What crosses hosts: the streams a gateway carries between hosts, the network keys they travel under, the
//! frames they travel in, and what a host tells the others about itself.
//!
//! Inside a host every process speaks iceoryx2 (the rest of this crate). Between hosts only the learner's
//! traffic travels: transitions and finished episodes (sim host -> learner host), weights and control (learner
//! host -> sim hosts). Observations and actions stay on the host of their sim (or bridge) and its actor, where a
//! round trip takes microseconds. One gateway process per host copies these streams between its host's
//! iceoryx2 services and the network (`gateway-proc`, over zenoh), so no other process knows which of its peers
//! are remote.
//!
//! Every key of a run lives under `<service root>/<run>/<config hash>/`, so that hosts of another run, or of
//! the same run with another config, never exchange a sample; a gateway that sees a host of the same run with
//! another hash (its status key) refuses it by name. A frame is a sample as it lies in shared memory: its
//! header, then its records, each as its `repr(C)` bytes, behind a small preamble that names the protocol
//! version and the sizes, so a frame of another version or layout is refused instead of misread.

use serde::{Deserialize, Serialize};

use crate::PROTOCOL_VERSION;
use crate::error::ProtocolError;
use crate::naming::RunName;
use crate::payload::{BatchHeader, ControlRecord, FinishedEpisodeRecord, WeightsHeader};

/// The streams that cross hosts, each under its own key.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RemoteStream {
    /// sim host -> learner host, one key per sim id.
    Transitions(u32),
    /// sim host -> learner host, one key per sim id.
    Episodes(u32),
    /// learner host -> sim hosts.
    Weights,
    /// learner host -> sim hosts.
    Control,
    /// every host -> the others: its [`HostStatus`], under its host name.
    Status,
}

impl RemoteStream {
    /// The key's part below the run's prefix.
    fn leaf(self) -> String {
        match self {
            RemoteStream::Transitions(sim) => format!("transitions/{sim}"),
            RemoteStream::Episodes(sim) => format!("episodes/{sim}"),
            RemoteStream::Weights => "weights".into(),
            RemoteStream::Control => "control".into(),
            RemoteStream::Status => "status".into(),
        }
    }
}

/// The network keys of one run and config.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RemoteKeys {
    prefix: String,
    run_prefix: String,
}

impl RemoteKeys {
    pub fn new(service_root: &str, run: &RunName, config_hash: &str) -> Self {
        let run_prefix = format!("{service_root}/{}", run.as_str());
        Self {
            prefix: format!("{run_prefix}/{config_hash}"),
            run_prefix,
        }
    }

    /// The key of `stream`.
    pub fn key(&self, stream: RemoteStream) -> String {
        format!("{}/{}", self.prefix, stream.leaf())
    }

    /// Every sim's transitions (a subscriber's key expression).
    pub fn all_transitions(&self) -> String {
        format!("{}/transitions/*", self.prefix)
    }

    /// Every sim's episodes.
    pub fn all_episodes(&self) -> String {
        format!("{}/episodes/*", self.prefix)
    }

    /// The status of the hosts of this run under any config hash: a host of another config is seen, so that it
    /// can be refused by name rather than ignored without a word.
    pub fn any_config_status(&self) -> String {
        format!("{}/*/status", self.run_prefix)
    }

    /// The liveliness token of host `host` (present while its gateway runs and is connected).
    pub fn alive(&self, host: &str) -> String {
        format!("{}/alive/{host}", self.prefix)
    }

    /// Every host's liveliness token.
    pub fn all_alive(&self) -> String {
        format!("{}/alive/*", self.prefix)
    }

    /// The host name in a liveliness key of [`RemoteKeys::all_alive`].
    pub fn host_of_alive<'a>(&self, key: &'a str) -> Option<&'a str> {
        key.strip_prefix(&self.prefix)?.strip_prefix("/alive/")
    }
}

/// A host name as it appears in keys: letters, digits, '-' and '_'.
pub fn check_host_name(host: &str) -> Result<(), ProtocolError> {
    let ok = !host.is_empty()
        && host.len() <= 64
        && host.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(ProtocolError::InvalidConfig {
            key: "--host",
            value: format!("{host:?}"),
            reason: "1-64 ASCII letters, digits, '-' or '_' (it is part of the network keys)",
        })
    }
}

/// Types whose values are their bytes: `repr(C)`, no padding, every bit pattern valid.
///
/// # Safety
/// Only for such types; a frame is decoded by copying bytes into a value.
pub unsafe trait Plain: Copy + Default + 'static {
    /// The type's name in a frame's preamble, so that a frame of other types is refused, not misread.
    const NAME: &'static str;
}

/// `Plain` for each type, named as it is spelled.
macro_rules! plain {
    ($($ty:ty),*) => {
        // SAFETY: repr(C) structs of u32 / u64 / f64 / byte fields laid out without padding (checked by the sizes
        // in the test below), and the primitive words of the observation and transition records.
        $(unsafe impl Plain for $ty {
            const NAME: &'static str = stringify!($ty);
        })*
    };
}
plain!(BatchHeader, WeightsHeader, ControlRecord, FinishedEpisodeRecord, u32, f32);

const MAGIC: [u8; 4] = *b"MNVF";
/// magic, protocol version, header size, record size, record count, the types' tag.
const PREAMBLE: usize = 4 + 4 + 4 + 4 + 8 + 4;

/// The tag of a frame of header `H` and records `T`.
fn types_tag<H: Plain, T: Plain>() -> u32 {
    let name = format!("{}/{}", H::NAME, T::NAME);
    shared::policy::fnv1a64(name.as_bytes()) as u32
}

/// A sample as a frame: the preamble, the header's bytes, the records' bytes.
pub fn encode_frame<H: Plain, T: Plain>(header: &H, records: &[T]) -> Vec<u8> {
    let (h, r) = (size_of::<H>(), size_of::<T>());
    let mut bytes = Vec::with_capacity(PREAMBLE + h + r * records.len());
    bytes.extend_from_slice(&MAGIC);
    bytes.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    bytes.extend_from_slice(&(h as u32).to_le_bytes());
    bytes.extend_from_slice(&(r as u32).to_le_bytes());
    bytes.extend_from_slice(&(records.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&types_tag::<H, T>().to_le_bytes());
    // SAFETY: Plain values are their bytes.
    unsafe {
        bytes.extend_from_slice(core::slice::from_raw_parts((header as *const H).cast::<u8>(), h));
        bytes.extend_from_slice(core::slice::from_raw_parts(records.as_ptr().cast::<u8>(), r * records.len()));
    }
    bytes
}

/// The header and records of a frame made by [`encode_frame`] with the same types; refuses a frame of another
/// protocol version, header or record size, or a truncated one, naming what differs.
pub fn decode_frame<H: Plain, T: Plain>(
    what: &str,
    bytes: &[u8],
    records: &mut Vec<T>,
) -> Result<H, ProtocolError> {
    let bad = |detail: String| ProtocolError::Ipc {
        context: format!("a {what} frame from another host"),
        detail,
    };
    if bytes.len() < PREAMBLE || bytes[..4] != MAGIC {
        return Err(bad(format!("{} bytes without the frame preamble", bytes.len())));
    }
    let word = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
    let theirs = word(4);
    if theirs != PROTOCOL_VERSION {
        return Err(bad(format!(
            "protocol version {theirs}, this gateway speaks {PROTOCOL_VERSION}: build every host from the \
             same version"
        )));
    }
    let (h, r) = (size_of::<H>(), size_of::<T>());
    let (their_h, their_r) = (word(8) as usize, word(12) as usize);
    if (their_h, their_r) != (h, r) {
        return Err(bad(format!(
            "header / record sizes {their_h} / {their_r} bytes where {h} / {r} were expected"
        )));
    }
    if word(24) != types_tag::<H, T>() {
        return Err(bad(format!(
            "a frame of other types than {} with {} records",
            H::NAME,
            T::NAME
        )));
    }
    let count = u64::from_le_bytes(bytes[16..24].try_into().expect("8 bytes")) as usize;
    let body = &bytes[PREAMBLE..];
    if count.checked_mul(r).and_then(|n| n.checked_add(h)) != Some(body.len()) {
        return Err(bad(format!(
            "{} bytes after the preamble for {count} records of {r} bytes and a {h}-byte header",
            body.len()
        )));
    }
    let mut header = H::default();
    records.clear();
    records.resize(count, T::default());
    // SAFETY: Plain values are their bytes; the lengths were checked above.
    unsafe {
        core::ptr::copy_nonoverlapping(body.as_ptr(), (&mut header as *mut H).cast::<u8>(), h);
        core::ptr::copy_nonoverlapping(body[h..].as_ptr(), records.as_mut_ptr().cast::<u8>(), r * count);
    }
    Ok(header)
}

/// What a gateway tells the other hosts about its own, every heartbeat.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HostStatus {
    pub host: String,
    /// The learner host's gateway, or a sim host's.
    pub learner_host: bool,
    pub gateway_pid: u32,
    pub protocol_version: u32,
    pub config_hash: String,
    /// Receivers of the weights on this host (its sims and actors): the learner host's gateway holds as many
    /// there, so the learner waits for remote sims and actors as for local ones.
    pub weights_receivers: usize,
    /// Senders of transitions on this host (its sims).
    pub transition_senders: usize,
    /// The newest weights version this host has (a learner host resends its newest weights to a host behind).
    pub weights_version: u64,
    /// The host saw the learner's `Stop` and its sims are gone.
    pub finished: bool,
}

impl HostStatus {
    pub fn to_bytes(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("a status serialises")
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ProtocolError> {
        serde_json::from_slice(bytes).map_err(|e| ProtocolError::Ipc {
            context: "a host status from another host".into(),
            detail: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_types_have_no_padding() {
        assert_eq!(size_of::<BatchHeader>(), 4 * 4 + 2 * 8);
        assert_eq!(size_of::<WeightsHeader>(), 2 * 4 + 3 * 8);
        assert_eq!(size_of::<ControlRecord>(), 2 * 4 + 2 * 8);
        assert_eq!(size_of::<FinishedEpisodeRecord>(), 4 + 4 + 2 * 8 + 5 * 8);
    }

    #[test]
    fn a_frame_round_trips_and_a_foreign_one_is_refused() {
        let header = BatchHeader {
            sim_id: 2,
            incarnation: 77,
            ..BatchHeader::new(41)
        };
        let words: Vec<u32> = (0..39).collect();
        let bytes = encode_frame(&header, &words);
        let mut back = Vec::new();
        let got: BatchHeader = decode_frame("transitions", &bytes, &mut back).unwrap();
        assert_eq!((got, back.as_slice()), (header, words.as_slice()));

        let mut other_version = bytes.clone();
        other_version[4..8].copy_from_slice(&(PROTOCOL_VERSION + 1).to_le_bytes());
        let err = decode_frame::<BatchHeader, u32>("transitions", &other_version, &mut back).unwrap_err();
        assert!(err.to_string().contains(&format!("protocol version {}", PROTOCOL_VERSION + 1)), "{err}");

        let err = decode_frame::<BatchHeader, u32>("transitions", &bytes[..bytes.len() - 1], &mut back)
            .unwrap_err();
        assert!(err.to_string().contains("39 records"), "{err}");
        let err = decode_frame::<WeightsHeader, f32>("weights", &bytes, &mut Vec::new()).unwrap_err();
        assert!(err.to_string().contains("WeightsHeader with f32"), "{err}");
        assert!(decode_frame::<BatchHeader, u32>("x", b"nonsense", &mut back).is_err());
    }

    #[test]
    fn keys_separate_runs_and_configs() {
        let run = RunName::new("r1").unwrap();
        let keys = RemoteKeys::new("maneuver", &run, "00ff");
        assert_eq!(keys.key(RemoteStream::Transitions(3)), "maneuver/r1/00ff/transitions/3");
        assert_eq!(keys.all_transitions(), "maneuver/r1/00ff/transitions/*");
        assert_eq!(keys.any_config_status(), "maneuver/r1/*/status");
        assert_eq!(keys.host_of_alive(&keys.alive("sim-a")), Some("sim-a"));
        assert_ne!(
            keys.key(RemoteStream::Weights),
            RemoteKeys::new("maneuver", &run, "00fe").key(RemoteStream::Weights)
        );
        assert!(check_host_name("sim-host_2").is_ok());
        let err = check_host_name("a/b").unwrap_err().to_string();
        assert!(err.contains("\"a/b\""), "{err}");
    }

    #[test]
    fn a_status_round_trips() {
        let status = HostStatus {
            host: "sims-1".into(),
            weights_receivers: 3,
            transition_senders: 2,
            ..HostStatus::default()
        };
        assert_eq!(HostStatus::from_bytes(&status.to_bytes()).unwrap(), status);
        assert!(HostStatus::from_bytes(b"{").is_err());
    }
}
