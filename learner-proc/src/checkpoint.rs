//! Checkpoints: everything a run needs to resume exactly where it stopped, in one safetensors file.
//!
//! A checkpoint is a set of named tensors (f32 for weights, statistics and optimiser moments; u64 for step
//! counters and RNG positions; u8 / u32 for the replay buffer's flags and episode bookkeeping) plus string
//! metadata: the format name and version, the run's resolved config as JSON, and free counters. Sections are
//! named by prefix (`agent/`, `replay/`, `loop/`), so one file holds the agent, the replay buffer (optional) and
//! the training loop's own state.
//!
//! Files are written atomically and streamed by `shared::policy_file::write_safetensors_atomic`: to a
//! temporary file of a name unique to the writer beside the target, flushed to disk, then renamed over it, so a
//! crash leaves either the old checkpoint or the new one, never half of one, and a failed write (a full disk)
//! removes its temporary file and keeps the old checkpoint. Loading checks the format, the version, every
//! tensor's checksum (`tensor_crc32` in the metadata, as in policy files), the config and every tensor's name,
//! dtype and size, refuses non-finite weights and replay data, and names the first thing that does not match
//! instead of loading a state that would silently differ.
//!
//! The replay buffer is stored as the filled part of every env's ring only (format version 2), so a checkpoint
//! of an almost empty large buffer is small; restoring it into the buffer the config allocates gives the same
//! buffer. Version 1 checkpoints (the whole capacity, no checksums) are still read, with a warning.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs;
use std::io::Read;
use std::ops::Range;
use std::path::{Path, PathBuf};

use rand_chacha::ChaCha8Rng;
use safetensors::Dtype;
use shared::policy_file::{TensorBytes, verify_integrity, write_safetensors_atomic};

use crate::agent::{Agent, StateVisitor};
use crate::replay::{EnvRing, ReplayBuffer};

/// Written into every checkpoint; a reader refuses other formats.
pub const FORMAT_NAME: &str = "maneuvernet-checkpoint";
/// Bumped whenever the set or meaning of the stored tensors changes: 2 stores the filled part of the replay
/// rings and checksums; 1 (the whole capacity, no checksums) is still read.
pub const FORMAT_VERSION: u32 = 2;

const META_FORMAT: &str = "format";
const META_VERSION: &str = "format_version";
const META_CONFIG: &str = "config";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("checkpoint {path} is not a readable safetensors file: {why}")]
    Corrupt { path: PathBuf, why: String },
    #[error("checkpoint metadata `{key}` is {got:?}, expected {expected:?}")]
    Format {
        key: &'static str,
        got: String,
        expected: String,
    },
    #[error("checkpoint {path}: {what} {why}; resume from an intact checkpoint (a copy), or start the run again")]
    Damaged {
        path: PathBuf,
        what: String,
        why: String,
    },
    #[error("checkpoint has no tensor `{0}`")]
    Missing(String),
    #[error("checkpoint tensor `{name}` has dtype {got}, expected {expected}")]
    Dtype {
        name: String,
        got: String,
        expected: String,
    },
    #[error("checkpoint tensor `{name}` has {got} elements, expected {expected}")]
    Size {
        name: String,
        got: usize,
        expected: usize,
    },
    #[error(
        "checkpoint tensors not used by the restored state (saved by another configuration?): {0:?}"
    )]
    Unused(Vec<String>),
    #[error("checkpoint config differs at `{key}`: saved {saved}, current {current}")]
    ConfigMismatch {
        key: String,
        saved: String,
        current: String,
    },
    #[error("checkpoint value `{name}` = {value} is invalid: {why}")]
    BadValue {
        name: String,
        value: String,
        why: &'static str,
    },
    #[error(
        "checkpoint tensor `{name}` holds {value} at index {index}: a checkpoint of a diverged or damaged run, \
         which cannot be resumed; resume from an earlier copy of the checkpoint, or start the run again"
    )]
    NonFinite {
        name: String,
        index: usize,
        value: f32,
    },
    #[error(
        "checkpoint replay buffer has capacity {saved} in {saved_envs} env rings, the configured buffer \
         {current} in {current_envs}"
    )]
    ReplayCapacity {
        saved: u64,
        saved_envs: u64,
        current: usize,
        current_envs: usize,
    },
    #[error("could not encode checkpoint: {0}")]
    Encode(String),
    #[error(
        "cannot hold the checkpoint in memory ({0}); the previous checkpoint is kept: free memory or lower \
         learner.buffer_size"
    )]
    Unheld(String),
}

/// One stored tensor: dtype, shape and little-endian bytes.
#[derive(Clone, Debug, PartialEq)]
struct Entry {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

/// A value stored little-endian.
trait LeValue: Copy {
    const DTYPE: Dtype;
    const SIZE: usize;
    fn extend_le(&self, out: &mut Vec<u8>);
    fn from_le(bytes: &[u8]) -> Self;
}

macro_rules! le_value {
    ($t:ty, $dtype:expr) => {
        impl LeValue for $t {
            const DTYPE: Dtype = $dtype;
            const SIZE: usize = size_of::<$t>();
            fn extend_le(&self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
            fn from_le(bytes: &[u8]) -> Self {
                <$t>::from_le_bytes(bytes.try_into().expect("a chunk of the value's size"))
            }
        }
    };
}
le_value!(f32, Dtype::F32);
le_value!(u64, Dtype::U64);
le_value!(u32, Dtype::U32);
le_value!(u8, Dtype::U8);

/// An in-memory checkpoint: build it section by section, write it; or read it and take the sections back.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Checkpoint {
    entries: BTreeMap<String, Entry>,
    metadata: BTreeMap<String, String>,
    /// The first tensor whose copy could not be allocated: writing then fails with it, instead of the
    /// process aborting mid-checkpoint (the previous checkpoint stays as it was).
    unheld: Option<String>,
}

impl Checkpoint {
    /// An empty checkpoint for a run with `config` (serialised to JSON and compared on restore).
    pub fn new<C: serde::Serialize>(config: &C) -> Result<Self, CheckpointError> {
        let config =
            serde_json::to_string(config).map_err(|e| CheckpointError::Encode(e.to_string()))?;
        let mut metadata = BTreeMap::new();
        metadata.insert(META_FORMAT.to_string(), FORMAT_NAME.to_string());
        metadata.insert(META_VERSION.to_string(), FORMAT_VERSION.to_string());
        metadata.insert(META_CONFIG.to_string(), config);
        Ok(Self {
            entries: BTreeMap::new(),
            metadata,
            unheld: None,
        })
    }

    /// Free-form metadata (e.g. human-readable counters); keys of the format itself are reserved.
    pub fn set_meta(&mut self, key: &str, value: String) {
        self.metadata.insert(key.to_string(), value);
    }

    pub fn meta(&self, key: &str) -> Option<&str> {
        self.metadata.get(key).map(String::as_str)
    }

    pub fn tensor_names(&self) -> impl Iterator<Item = &str> {
        self.entries.keys().map(String::as_str)
    }

    /// Fails with the first key whose value differs between the saved config and `current`, except the keys
    /// of [`CHANGEABLE_ON_RESUME`]. A key the saved config lacks (a checkpoint older than the key) counts as
    /// its default, which is what a config without it resolves to: new keys default to the old behaviour.
    pub fn check_config<C: serde::Serialize + Default>(&self, current: &C) -> Result<(), CheckpointError> {
        let encode = |c: &C| serde_json::to_value(c).map_err(|e| CheckpointError::Encode(e.to_string()));
        let mut current = encode(current)?;
        let defaults = encode(&C::default())?;
        let saved_text = self.meta(META_CONFIG).unwrap_or("null");
        let mut saved: serde_json::Value =
            serde_json::from_str(saved_text).map_err(|e| CheckpointError::Format {
                key: META_CONFIG,
                got: format!("unparsable JSON ({e})"),
                expected: "the run's config as JSON".into(),
            })?;
        fill_absent(&mut saved, &defaults);
        for key in CHANGEABLE_ON_RESUME {
            forget_key(&mut saved, key);
            forget_key(&mut current, key);
        }
        match first_difference("", &saved, &current) {
            Some((key, saved, current)) => Err(CheckpointError::ConfigMismatch {
                key,
                saved,
                current,
            }),
            None => Ok(()),
        }
    }

    pub fn put_f32(&mut self, name: &str, data: &[f32]) {
        self.put_rows(name, data, 1, &[0..data.len()]);
    }

    pub fn put_u64(&mut self, name: &str, data: &[u64]) {
        self.put_rows(name, data, 1, &[0..data.len()]);
    }

    pub fn put_u32(&mut self, name: &str, data: &[u32]) {
        self.put_rows(name, data, 1, &[0..data.len()]);
    }

    pub fn put_u8(&mut self, name: &str, data: &[u8]) {
        self.put_rows(name, data, 1, &[0..data.len()]);
    }

    /// Stores rows `ranges` (of `width` values each) of `data`, one after the other.
    fn put_rows<T: LeValue>(&mut self, name: &str, data: &[T], width: usize, ranges: &[Range<usize>]) {
        let len: usize = ranges.iter().map(|r| r.len() * width).sum();
        let mut bytes = Vec::new();
        if let Err(e) = bytes.try_reserve_exact(len.saturating_mul(T::SIZE)) {
            self.unheld
                .get_or_insert_with(|| format!("tensor `{name}` of {len} values: {e}"));
            return;
        }
        for r in ranges {
            for v in &data[r.start * width..r.end * width] {
                v.extend_le(&mut bytes);
            }
        }
        self.insert(name, T::DTYPE, len, bytes);
    }

    fn insert(&mut self, name: &str, dtype: Dtype, len: usize, bytes: Vec<u8>) {
        self.entries.insert(
            name.to_string(),
            Entry {
                dtype,
                shape: vec![len],
                bytes,
            },
        );
    }

    /// Reads what [`Checkpoint::put_rows`] stored back into rows `ranges` of `out`.
    fn get_rows_into<T: LeValue>(
        &self,
        name: &str,
        out: &mut [T],
        width: usize,
        ranges: &[Range<usize>],
    ) -> Result<(), CheckpointError> {
        let len: usize = ranges.iter().map(|r| r.len() * width).sum();
        let entry = self.entry(name, T::DTYPE, len)?;
        let mut chunks = entry.bytes.chunks_exact(T::SIZE);
        for r in ranges {
            for (o, chunk) in out[r.start * width..r.end * width].iter_mut().zip(&mut chunks) {
                *o = T::from_le(chunk);
            }
        }
        Ok(())
    }

    fn entry(
        &self,
        name: &str,
        dtype: Dtype,
        expected_len: usize,
    ) -> Result<&Entry, CheckpointError> {
        let entry = self
            .entries
            .get(name)
            .ok_or_else(|| CheckpointError::Missing(name.to_string()))?;
        if entry.dtype != dtype {
            return Err(CheckpointError::Dtype {
                name: name.to_string(),
                got: format!("{:?}", entry.dtype),
                expected: format!("{dtype:?}"),
            });
        }
        let got = entry.bytes.len() / (dtype.bitsize() / 8);
        if got != expected_len {
            return Err(CheckpointError::Size {
                name: name.to_string(),
                got,
                expected: expected_len,
            });
        }
        Ok(entry)
    }

    pub fn get_f32_into(&self, name: &str, out: &mut [f32]) -> Result<(), CheckpointError> {
        let n = out.len();
        self.get_rows_into(name, out, 1, &[0..n])
    }

    pub fn get_u64_into(&self, name: &str, out: &mut [u64]) -> Result<(), CheckpointError> {
        let n = out.len();
        self.get_rows_into(name, out, 1, &[0..n])
    }

    pub fn get_u32_into(&self, name: &str, out: &mut [u32]) -> Result<(), CheckpointError> {
        let n = out.len();
        self.get_rows_into(name, out, 1, &[0..n])
    }

    pub fn get_u8_into(&self, name: &str, out: &mut [u8]) -> Result<(), CheckpointError> {
        let n = out.len();
        self.get_rows_into(name, out, 1, &[0..n])
    }

    /// The format version the checkpoint was written in.
    pub fn version(&self) -> u32 {
        self.meta(META_VERSION).and_then(|v| v.parse().ok()).unwrap_or(FORMAT_VERSION)
    }

    pub fn get_u64(&self, name: &str) -> Result<u64, CheckpointError> {
        let mut value = [0u64];
        self.get_u64_into(name, &mut value)?;
        Ok(value[0])
    }

    /// Stored length of a tensor, if present.
    pub fn len_of(&self, name: &str) -> Option<usize> {
        self.entries.get(name).map(|e| e.shape.iter().product())
    }

    fn tensor_bytes(&self) -> Vec<TensorBytes<'_>> {
        self.entries
            .iter()
            .map(|(name, e)| TensorBytes {
                name,
                dtype: e.dtype,
                shape: &e.shape,
                bytes: &e.bytes,
            })
            .collect()
    }

    fn check_held(&self) -> Result<(), CheckpointError> {
        match &self.unheld {
            Some(why) => Err(CheckpointError::Unheld(why.clone())),
            None => Ok(()),
        }
    }

    /// Encodes the checkpoint as safetensors bytes, with the tensors' checksums.
    pub fn to_bytes(&self) -> Result<Vec<u8>, CheckpointError> {
        self.check_held()?;
        let metadata: HashMap<String, String> = self.metadata.clone().into_iter().collect();
        shared::policy_file::safetensors_bytes(&self.tensor_bytes(), metadata).map_err(CheckpointError::Encode)
    }

    /// Decodes safetensors bytes, checks the format name and version and every tensor's checksum. `origin`
    /// names the source in errors.
    pub fn from_bytes(bytes: &[u8], origin: &Path) -> Result<Self, CheckpointError> {
        let corrupt = |why: String| CheckpointError::Corrupt {
            path: origin.to_path_buf(),
            why,
        };
        let (tensors, metadata) = shared::policy_file::read_safetensors(bytes).map_err(corrupt)?;
        let version = check_format(&metadata)?;
        verify_integrity(&tensors, &metadata, &version, "checkpoint", origin, FORMAT_VERSION).map_err(
            |(what, why)| CheckpointError::Damaged {
                path: origin.to_path_buf(),
                what,
                why,
            },
        )?;
        // The checksums describe the file, not the state: a checkpoint written again gets its own.
        let mut metadata = metadata;
        metadata.remove(shared::policy_file::META_CHECKSUMS);
        let mut entries = BTreeMap::new();
        for (name, view) in tensors.iter() {
            entries.insert(
                name.to_string(),
                Entry {
                    dtype: view.dtype(),
                    shape: view.shape().to_vec(),
                    bytes: view.data().to_vec(),
                },
            );
        }
        Ok(Self {
            entries,
            metadata,
            unheld: None,
        })
    }

    /// Writes atomically, streamed: a temporary file unique to this writer beside `path`, fsync, rename; on a
    /// failure the temporary file is removed and the previous checkpoint stays as it was.
    pub fn write_atomic(&self, path: &Path) -> Result<(), CheckpointError> {
        self.check_held()?;
        let metadata: HashMap<String, String> = self.metadata.clone().into_iter().collect();
        write_safetensors_atomic(path, &self.tensor_bytes(), metadata).map_err(|source| {
            CheckpointError::Io {
                path: path.to_path_buf(),
                source,
            }
        })
    }

    /// The metadata alone (format, version, the run's config), from the file's header without its tensors: what
    /// a resume is checked against ([`Checkpoint::check_config`]) before anything is loaded or written.
    pub fn read_metadata(path: &Path) -> Result<Self, CheckpointError> {
        let io = |source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        };
        let corrupt = |why: String| CheckpointError::Corrupt {
            path: path.to_path_buf(),
            why,
        };
        let mut file = fs::File::open(path).map_err(io)?;
        let mut len = [0u8; 8];
        file.read_exact(&mut len).map_err(io)?;
        let (len, size) = (u64::from_le_bytes(len), file.metadata().map_err(io)?.len());
        if len > size.saturating_sub(8) {
            return Err(corrupt(format!(
                "a header of {len} bytes in a file of {size}"
            )));
        }
        let mut header = vec![0u8; len as usize];
        file.read_exact(&mut header).map_err(io)?;
        #[derive(serde::Deserialize)]
        struct Header {
            #[serde(rename = "__metadata__", default)]
            metadata: BTreeMap<String, String>,
        }
        let header: Header = serde_json::from_slice(&header)
            .map_err(|e| corrupt(format!("unreadable header ({e})")))?;
        check_format(&header.metadata)?;
        Ok(Self {
            entries: BTreeMap::new(),
            metadata: header.metadata,
            unheld: None,
        })
    }

    pub fn read(path: &Path) -> Result<Self, CheckpointError> {
        let bytes = fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path)
    }

    /// Tensor names under `prefix` that are not in `used` (state the restoring side does not know about).
    fn unused_under(&self, prefix: &str, used: &BTreeSet<String>) -> Vec<String> {
        self.entries
            .keys()
            .filter(|k| k.starts_with(prefix) && !used.contains(*k))
            .cloned()
            .collect()
    }
}

/// Refuses another format name or version than this build's, naming the key and both values.
/// Checks the format name and version; returns the version (1, before checksums and filled-part rings, is
/// still read).
fn check_format(metadata: &BTreeMap<String, String>) -> Result<String, CheckpointError> {
    let found = |key: &'static str| {
        metadata
            .get(key)
            .cloned()
            .unwrap_or_else(|| "<absent>".into())
    };
    if found(META_FORMAT) != FORMAT_NAME {
        return Err(CheckpointError::Format {
            key: META_FORMAT,
            got: found(META_FORMAT),
            expected: FORMAT_NAME.into(),
        });
    }
    let version = found(META_VERSION);
    if version != "1" && version != FORMAT_VERSION.to_string() {
        return Err(CheckpointError::Format {
            key: META_VERSION,
            got: version,
            expected: format!("1 or {FORMAT_VERSION}"),
        });
    }
    Ok(version)
}

/// Config keys a resumed run may change: how long it runs, how its learning rates and target entropy decay
/// towards the end, how often it saves, how its processes are scheduled, and the actuators' faults of the whole
/// `[actuation]` section, so that a trained policy can be trained on under faults (also absent from checkpoints
/// older than the key), and the collision monitor of the whole `[shield]` section, so that a trained policy can be
/// trained on behind it. Every other key shapes the state in the checkpoint or the run's course, so a difference
/// there is refused.
pub const CHANGEABLE_ON_RESUME: [&str; 10] = [
    "learner.total_steps",
    "learner.lr_decay_from",
    "learner.lr_final_scale",
    "learner.entropy_decay_from",
    "learner.entropy_decay_until",
    "learner.target_entropy_final",
    "pipeline.checkpoint_interval",
    "pipeline.realtime_priority",
    "actuation",
    "shield",
];

/// Adds to the object tree `value` every key of `defaults` it lacks, at every depth.
fn fill_absent(value: &mut serde_json::Value, defaults: &serde_json::Value) {
    let (Some(object), Some(defaults)) = (value.as_object_mut(), defaults.as_object()) else {
        return;
    };
    for (key, default) in defaults {
        match object.get_mut(key) {
            Some(present) => fill_absent(present, default),
            None => {
                object.insert(key.clone(), default.clone());
            }
        }
    }
}

/// Removes the dotted `key` from a JSON object tree, if it is there.
fn forget_key(value: &mut serde_json::Value, key: &str) {
    let mut node = value;
    let mut parts = key.split('.').peekable();
    while let Some(part) = parts.next() {
        let Some(object) = node.as_object_mut() else {
            return;
        };
        if parts.peek().is_none() {
            object.remove(part);
            return;
        }
        match object.get_mut(part) {
            Some(child) => node = child,
            None => return,
        }
    }
}

/// The first key path where two JSON values differ, with both values.
fn first_difference(
    path: &str,
    saved: &serde_json::Value,
    current: &serde_json::Value,
) -> Option<(String, String, String)> {
    use serde_json::Value;
    match (saved, current) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for key in keys {
                let sub = if path.is_empty() {
                    key.clone()
                } else {
                    format!("{path}.{key}")
                };
                match (a.get(key), b.get(key)) {
                    (Some(x), Some(y)) => {
                        if let Some(d) = first_difference(&sub, x, y) {
                            return Some(d);
                        }
                    }
                    (x, y) => return Some((sub, show(x), show(y))),
                }
            }
            None
        }
        _ if saved == current => None,
        _ => Some((
            if path.is_empty() {
                "<root>".into()
            } else {
                path.into()
            },
            saved.to_string(),
            current.to_string(),
        )),
    }
}

fn show(v: Option<&serde_json::Value>) -> String {
    v.map_or_else(|| "<absent>".into(), |v| v.to_string())
}

const AGENT: &str = "agent/";

/// Stores every tensor and counter the agent visits under `agent/`.
pub fn save_agent(checkpoint: &mut Checkpoint, agent: &mut dyn Agent) {
    struct Saver<'a>(&'a mut Checkpoint);
    impl StateVisitor for Saver<'_> {
        fn tensor(&mut self, name: &str, data: &mut [f32]) {
            self.0.put_f32(&format!("{AGENT}{name}"), data);
        }
        fn counter(&mut self, name: &str, value: &mut u64) {
            self.0.put_u64(&format!("{AGENT}{name}"), &[*value]);
        }
    }
    agent.visit_state(&mut Saver(checkpoint));
}

/// Restores the agent's state from `agent/`. Every visited name must exist with the right size and finite
/// values, and every stored `agent/` tensor must be visited. On error the agent may be partly overwritten: discard it.
pub fn restore_agent(
    checkpoint: &Checkpoint,
    agent: &mut dyn Agent,
) -> Result<(), CheckpointError> {
    struct Loader<'a> {
        checkpoint: &'a Checkpoint,
        used: BTreeSet<String>,
        error: Option<CheckpointError>,
    }
    impl StateVisitor for Loader<'_> {
        fn tensor(&mut self, name: &str, data: &mut [f32]) {
            let key = format!("{AGENT}{name}");
            if self.error.is_none() {
                match self.checkpoint.get_f32_into(&key, data) {
                    Err(e) => self.error = Some(e),
                    Ok(()) => {
                        if let Some(index) = data.iter().position(|v| !v.is_finite()) {
                            self.error = Some(CheckpointError::NonFinite {
                                name: key.clone(),
                                index,
                                value: data[index],
                            });
                        }
                    }
                }
            }
            self.used.insert(key);
        }
        fn counter(&mut self, name: &str, value: &mut u64) {
            let key = format!("{AGENT}{name}");
            if self.error.is_none() {
                match self.checkpoint.get_u64(&key) {
                    Ok(v) => *value = v,
                    Err(e) => self.error = Some(e),
                }
            }
            self.used.insert(key);
        }
    }
    let mut loader = Loader {
        checkpoint,
        used: BTreeSet::new(),
        error: None,
    };
    agent.visit_state(&mut loader);
    if let Some(e) = loader.error {
        return Err(e);
    }
    let unused = checkpoint.unused_under(AGENT, &loader.used);
    if !unused.is_empty() {
        return Err(CheckpointError::Unused(unused));
    }
    Ok(())
}

const REPLAY: &str = "replay/";

/// The slots of every env's ring a checkpoint stores: the filled part (version 2; a ring fills its partition
/// from its start), or every slot (version 1).
fn stored_ranges(buffer: &ReplayBuffer, rings: &[EnvRing], whole: bool) -> Vec<Range<usize>> {
    let part = buffer.partition();
    rings
        .iter()
        .enumerate()
        .map(|(env, r)| env * part..env * part + if whole { part } else { r.len })
        .collect()
}

/// Stores the filled part of the replay buffer under `replay/` (about 146 B per stored transition): an
/// almost empty buffer makes a small checkpoint whatever its capacity.
pub fn save_replay(checkpoint: &mut Checkpoint, buffer: &ReplayBuffer) {
    let (rings, next_seq, valid) = buffer.cursor();
    checkpoint.put_u64(
        &format!("{REPLAY}cursor"),
        &[
            buffer.capacity() as u64,
            buffer.n_envs() as u64,
            next_seq,
            valid as u64,
        ],
    );
    let words: Vec<u64> = rings
        .iter()
        .flat_map(|r| [r.pos as u64, r.len as u64, r.current_ep_start as u64])
        .collect();
    checkpoint.put_u64(&format!("{REPLAY}rings"), &words);
    let ranges = stored_ranges(buffer, rings, false);
    let (d, a) = (buffer.obs_dim(), crate::replay::ACTION_DIM);
    checkpoint.put_rows(&format!("{REPLAY}obs"), &buffer.obs, d, &ranges);
    checkpoint.put_rows(&format!("{REPLAY}actions"), &buffer.actions, a, &ranges);
    checkpoint.put_rows(&format!("{REPLAY}rewards"), &buffer.rewards, 1, &ranges);
    checkpoint.put_rows(&format!("{REPLAY}goal_free_rewards"), &buffer.goal_free_rewards, 1, &ranges);
    checkpoint.put_rows(&format!("{REPLAY}next_obs"), &buffer.next_obs, d, &ranges);
    checkpoint.put_rows(&format!("{REPLAY}terminated"), &buffer.terminated, 1, &ranges);
    checkpoint.put_rows(&format!("{REPLAY}truncated"), &buffer.truncated, 1, &ranges);
    checkpoint.put_rows(&format!("{REPLAY}ep_start"), &buffer.ep_start, 1, &ranges);
    checkpoint.put_rows(&format!("{REPLAY}ep_length"), &buffer.ep_length, 1, &ranges);
    checkpoint.put_rows(&format!("{REPLAY}seq"), &buffer.seq, 1, &ranges);
}

/// True when the checkpoint carries a replay buffer.
pub fn has_replay(checkpoint: &Checkpoint) -> bool {
    checkpoint.len_of(&format!("{REPLAY}cursor")).is_some()
}

/// Restores a replay buffer of the same capacity and env count as `buffer` from `replay/`: the same buffer
/// as the one saved, slot for slot. Non-finite transition values are refused (a buffer never stores one).
pub fn restore_replay(
    checkpoint: &Checkpoint,
    buffer: &mut ReplayBuffer,
) -> Result<(), CheckpointError> {
    let mut cursor = [0u64; 4];
    checkpoint.get_u64_into(&format!("{REPLAY}cursor"), &mut cursor)?;
    let [capacity, n_envs, next_seq, valid] = cursor;
    if capacity != buffer.capacity() as u64 || n_envs != buffer.n_envs() as u64 {
        return Err(CheckpointError::ReplayCapacity {
            saved: capacity,
            saved_envs: n_envs,
            current: buffer.capacity(),
            current_envs: buffer.n_envs(),
        });
    }
    let mut words = vec![0u64; 3 * buffer.n_envs()];
    checkpoint.get_u64_into(&format!("{REPLAY}rings"), &mut words)?;
    let part = buffer.partition() as u64;
    let bad = |name: String, value: u64| CheckpointError::BadValue {
        name,
        value: value.to_string(),
        why: "outside the env's ring",
    };
    let mut rings = Vec::with_capacity(buffer.n_envs());
    for (env, w) in words.chunks_exact(3).enumerate() {
        let [pos, len, current_ep_start] = [w[0], w[1], w[2]];
        for (field, value, limit) in [
            ("pos", pos, part - 1),
            ("len", len, part),
            ("current_ep_start", current_ep_start, part - 1),
        ] {
            if value > limit {
                return Err(bad(format!("{REPLAY}rings[{env}].{field}"), value));
            }
        }
        rings.push(EnvRing {
            pos: pos as usize,
            len: len as usize,
            current_ep_start: current_ep_start as usize,
        });
    }
    if valid > capacity {
        return Err(bad(format!("{REPLAY}valid"), valid));
    }
    let ranges = stored_ranges(buffer, &rings, checkpoint.version() == 1);
    let (d, a) = (buffer.obs_dim(), crate::replay::ACTION_DIM);
    // A checkpoint from before goal-free rewards had none: zeros, which is what its transitions carried.
    let has_goal_free = checkpoint.len_of(&format!("{REPLAY}goal_free_rewards")).is_some();
    buffer.goal_free_rewards.fill(0.0);
    let mut fields = vec![
        ("obs", &mut buffer.obs, d),
        ("actions", &mut buffer.actions, a),
        ("rewards", &mut buffer.rewards, 1),
        ("next_obs", &mut buffer.next_obs, d),
    ];
    if has_goal_free {
        fields.push(("goal_free_rewards", &mut buffer.goal_free_rewards, 1));
    }
    for (field, data, width) in fields {
        let name = format!("{REPLAY}{field}");
        checkpoint.get_rows_into(&name, data, width, &ranges)?;
        for r in &ranges {
            let rows = &data[r.start * width..r.end * width];
            if let Some(i) = rows.iter().position(|v| !v.is_finite()) {
                return Err(CheckpointError::NonFinite {
                    name,
                    index: r.start * width + i,
                    value: rows[i],
                });
            }
        }
    }
    checkpoint.get_rows_into(&format!("{REPLAY}terminated"), &mut buffer.terminated, 1, &ranges)?;
    checkpoint.get_rows_into(&format!("{REPLAY}truncated"), &mut buffer.truncated, 1, &ranges)?;
    checkpoint.get_rows_into(&format!("{REPLAY}ep_start"), &mut buffer.ep_start, 1, &ranges)?;
    checkpoint.get_rows_into(&format!("{REPLAY}ep_length"), &mut buffer.ep_length, 1, &ranges)?;
    checkpoint.get_rows_into(&format!("{REPLAY}seq"), &mut buffer.seq, 1, &ranges)?;
    buffer.set_cursor(&rings, next_seq, valid as usize);
    Ok(())
}

/// Stores a ChaCha8 generator's full state as 8 u64: seed (4), stream, word position (low, high), and a zero
/// kept for alignment of future fields.
pub fn put_rng(checkpoint: &mut Checkpoint, name: &str, rng: &ChaCha8Rng) {
    let seed = rng.get_seed();
    let mut words = [0u64; 8];
    for (i, chunk) in seed.chunks_exact(8).enumerate() {
        words[i] = u64::from_le_bytes(chunk.try_into().expect("8-byte chunk"));
    }
    let pos = rng.get_word_pos();
    words[4] = rng.get_stream();
    words[5] = pos as u64;
    words[6] = (pos >> 64) as u64;
    checkpoint.put_u64(name, &words);
}

/// Rebuilds a ChaCha8 generator saved by [`put_rng`].
pub fn get_rng(checkpoint: &Checkpoint, name: &str) -> Result<ChaCha8Rng, CheckpointError> {
    use rand::SeedableRng;
    let mut words = [0u64; 8];
    checkpoint.get_u64_into(name, &mut words)?;
    let mut seed = [0u8; 32];
    for (i, w) in words[..4].iter().enumerate() {
        seed[i * 8..(i + 1) * 8].copy_from_slice(&w.to_le_bytes());
    }
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(words[4]);
    rng.set_word_pos((words[5] as u128) | ((words[6] as u128) << 64));
    Ok(rng)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Transition;
    const OBS_DIM: usize = 14;
    use rand::{Rng, SeedableRng};

    #[derive(serde::Serialize, Default)]
    struct Config {
        lr: f64,
        critic: Net,
    }
    #[derive(serde::Serialize, Default)]
    struct Net {
        width: usize,
    }

    fn tmp_path(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("maneuvernet-ckpt-{}-{name}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        dir.join("state.safetensors")
    }

    #[test]
    fn round_trip_through_a_file_keeps_every_value() {
        let config = Config {
            lr: 1e-3,
            critic: Net { width: 1024 },
        };
        let mut ck = Checkpoint::new(&config).unwrap();
        ck.put_f32("a", &[1.5, -2.25, f32::MIN_POSITIVE]);
        ck.put_u64("b", &[u64::MAX, 7]);
        ck.put_u8("c", &[0, 1, 255]);
        ck.put_u32("d", &[42]);
        let path = tmp_path("round");
        ck.write_atomic(&path).unwrap();
        let names: Vec<_> = fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["state.safetensors"], "no temporary file is left");
        let back = Checkpoint::read(&path).unwrap();
        assert_eq!(back, ck);
        back.check_config(&config).unwrap();
        // The header alone gives the same config check, without the tensors.
        let header_only = Checkpoint::read_metadata(&path).unwrap();
        assert_eq!(header_only.tensor_names().count(), 0);
        header_only.check_config(&config).unwrap();
        let other = Config {
            lr: 2e-3,
            critic: Net { width: 1024 },
        };
        let err = header_only.check_config(&other).unwrap_err().to_string();
        assert!(err.contains("`lr`"), "{err}");
        let mut a = [0.0f32; 3];
        back.get_f32_into("a", &mut a).unwrap();
        assert_eq!(a, [1.5, -2.25, f32::MIN_POSITIVE]);
        fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn a_resumed_run_may_change_its_length_save_interval_scheduling_faults_and_shield_only() {
        let saved = shared::config::Config::default();
        let ck = Checkpoint::new(&saved).unwrap();
        let mut longer = saved.clone();
        longer.learner.total_steps *= 2;
        longer.pipeline.checkpoint_interval += 1;
        longer.pipeline.realtime_priority = 10;
        longer.actuation.randomise = true;
        longer.actuation.servo_lag_range = [0.0, 0.1];
        longer.shield.enabled = true;
        longer.shield.margin = 0.1;
        ck.check_config(&longer).unwrap();
        let mut other = saved.clone();
        other.learner.batch_size = 128;
        let err = ck.check_config(&other).unwrap_err().to_string();
        assert!(err.contains("`learner.batch_size`"), "{err}");
    }

    #[test]
    fn a_key_newer_than_the_checkpoint_counts_as_its_default() {
        // A checkpoint of a version without [actuation] and task.heading_th.
        let config = shared::config::Config::default();
        let mut saved = serde_json::to_value(&config).unwrap();
        let object = saved.as_object_mut().unwrap();
        object.remove("actuation");
        object["task"].as_object_mut().unwrap().remove("heading_th");
        let mut ck = Checkpoint::new(&config).unwrap();
        ck.metadata.insert(META_CONFIG.to_string(), saved.to_string());
        ck.check_config(&config).unwrap();
        // A current value other than the default is a change of the run, and refused.
        let mut stricter = config.clone();
        stricter.task.heading_th = 0.1;
        let err = ck.check_config(&stricter).unwrap_err().to_string();
        assert!(err.contains("`task.heading_th`"), "{err}");
    }

    #[test]
    fn mismatches_name_what_differs() {
        let mut ck = Checkpoint::new(&Config {
            lr: 1e-3,
            critic: Net { width: 1024 },
        })
        .unwrap();
        ck.put_f32("w", &[0.0; 4]);
        let err = ck
            .check_config(&Config {
                lr: 1e-3,
                critic: Net { width: 512 },
            })
            .unwrap_err();
        assert_eq!(
            err.to_string(),
            "checkpoint config differs at `critic.width`: saved 1024, current 512"
        );
        let err = ck.get_f32_into("w", &mut [0.0; 5]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "checkpoint tensor `w` has 4 elements, expected 5"
        );
        let err = ck.get_u64_into("w", &mut [0; 4]).unwrap_err();
        assert!(
            err.to_string().contains("`w` has dtype F32, expected U64"),
            "{err}"
        );
        let err = ck.get_f32_into("x", &mut [0.0; 4]).unwrap_err();
        assert_eq!(err.to_string(), "checkpoint has no tensor `x`");
    }

    #[test]
    fn corrupt_and_foreign_files_are_refused() {
        let mut ck = Checkpoint::new(&0u8).unwrap();
        ck.put_f32("w", &[1.0; 16]);
        let bytes = ck.to_bytes().unwrap();
        let origin = Path::new("x.safetensors");
        let err = Checkpoint::from_bytes(&bytes[..bytes.len() - 3], origin).unwrap_err();
        assert!(matches!(err, CheckpointError::Corrupt { .. }), "{err}");
        let err = Checkpoint::from_bytes(b"garbage", origin).unwrap_err();
        assert!(matches!(err, CheckpointError::Corrupt { .. }), "{err}");

        let mut foreign = ck.clone();
        foreign.set_meta(META_VERSION, "0".into());
        let err = Checkpoint::from_bytes(&foreign.to_bytes().unwrap(), origin).unwrap_err();
        assert_eq!(
            err.to_string(),
            "checkpoint metadata `format_version` is \"0\", expected \"1 or 2\""
        );
    }

    #[test]
    fn multi_env_replay_round_trips_and_refuses_another_split() {
        let mut buffer = ReplayBuffer::with_envs(12, 3, OBS_DIM).unwrap();
        for step in 0..10 {
            let mut obs = [0.0; OBS_DIM];
            obs[0] = step as f32;
            let t = Transition {
                obs: obs.to_vec(),
                action: [0.0, 0.0],
                reward: 0.0,
                goal_free_reward: 0.0,
                next_obs: obs.to_vec(),
                terminated: false,
                truncated: step % 3 == 2,
            };
            buffer.push_env(step % 3, &t).unwrap();
        }
        let mut ck = Checkpoint::new(&()).unwrap();
        save_replay(&mut ck, &buffer);
        let mut back = ReplayBuffer::with_envs(12, 3, OBS_DIM).unwrap();
        restore_replay(&ck, &mut back).unwrap();
        assert_eq!(back.cursor(), buffer.cursor());
        assert_eq!(
            (back.len(), back.valid_len()),
            (buffer.len(), buffer.valid_len())
        );
        let err = restore_replay(&ck, &mut ReplayBuffer::with_envs(12, 2, OBS_DIM).unwrap()).unwrap_err();
        assert!(err.to_string().contains("12 in 3 env rings"), "{err}");
    }

    fn step(step: usize, ends: bool) -> Transition {
        let mut obs = [0.0; OBS_DIM];
        obs[0] = step as f32 + 1.0;
        Transition {
            obs: obs.to_vec(),
            action: [0.5, -0.5],
            reward: -(step as f32),
            // Every third step collides.
            goal_free_reward: if step % 3 == 2 { -5.0 } else { 0.0 },
            next_obs: obs.to_vec(),
            terminated: false,
            truncated: ends,
        }
    }

    fn assert_same_buffer(a: &ReplayBuffer, b: &ReplayBuffer) {
        assert_eq!(a.cursor(), b.cursor());
        assert!(a.obs == b.obs && a.next_obs == b.next_obs && a.actions == b.actions);
        assert!(a.rewards == b.rewards && a.terminated == b.terminated && a.truncated == b.truncated);
        assert!(a.goal_free_rewards == b.goal_free_rewards);
        assert!(a.ep_start == b.ep_start && a.ep_length == b.ep_length && a.seq == b.seq);
    }

    #[test]
    fn a_checkpoint_holds_the_filled_part_of_a_large_buffer_and_restores_it_whole() {
        let mut buffer = ReplayBuffer::with_envs(1_000_000, 2, OBS_DIM).unwrap();
        for i in 0..30 {
            buffer.push_env(i % 2, &step(i, i % 10 == 9)).unwrap();
        }
        let mut ck = Checkpoint::new(&()).unwrap();
        save_replay(&mut ck, &buffer);
        let bytes = ck.to_bytes().unwrap();
        // 30 transitions of 146 B, the cursor and the header: a few kB, not 146 MB.
        assert!(bytes.len() < 30 * 146 + 4096, "{} bytes", bytes.len());
        assert_restores(&Checkpoint::from_bytes(&bytes, Path::new("ck")).unwrap(), &buffer);
    }

    /// `ck` restored into a buffer of `buffer`'s shape is `buffer`, slot for slot.
    fn assert_restores(ck: &Checkpoint, buffer: &ReplayBuffer) {
        let mut restored = ReplayBuffer::with_envs(buffer.capacity(), buffer.n_envs(), OBS_DIM).unwrap();
        restore_replay(ck, &mut restored).unwrap();
        assert_same_buffer(&restored, buffer);
    }

    #[test]
    fn wrapped_rings_round_trip_slot_for_slot() {
        let mut buffer = ReplayBuffer::with_envs(20, 2, OBS_DIM).unwrap();
        for i in 0..57 {
            buffer.push_env(i % 3 % 2, &step(i, i % 7 == 6)).unwrap();
        }
        let mut ck = Checkpoint::new(&()).unwrap();
        save_replay(&mut ck, &buffer);
        assert_restores(&ck, &buffer);
    }

    #[test]
    fn a_version_1_checkpoint_of_the_whole_capacity_still_restores() {
        let mut buffer = ReplayBuffer::with_envs(12, 2, OBS_DIM).unwrap();
        for i in 0..7 {
            buffer.push_env(i % 2, &step(i, i == 4)).unwrap();
        }
        let mut ck = Checkpoint::new(&()).unwrap();
        save_replay(&mut ck, &buffer);
        ck.set_meta(META_VERSION, "1".into());
        ck.put_f32("replay/obs", &buffer.obs);
        ck.put_f32("replay/actions", &buffer.actions);
        ck.put_f32("replay/rewards", &buffer.rewards);
        ck.put_f32("replay/next_obs", &buffer.next_obs);
        ck.put_u8("replay/terminated", &buffer.terminated);
        ck.put_u8("replay/truncated", &buffer.truncated);
        ck.put_u32("replay/ep_start", &buffer.ep_start);
        ck.put_u32("replay/ep_length", &buffer.ep_length);
        ck.put_u64("replay/seq", &buffer.seq);
        // Version 1 knew no goal-free rewards: they restore as the zeros its transitions carried.
        ck.entries.remove("replay/goal_free_rewards");
        let mut restored = ReplayBuffer::with_envs(12, 2, OBS_DIM).unwrap();
        restore_replay(&ck, &mut restored).unwrap();
        assert!(restored.goal_free_rewards.iter().all(|&r| r == 0.0));
        restored.goal_free_rewards.clone_from(&buffer.goal_free_rewards);
        assert_same_buffer(&restored, &buffer);
    }

    #[test]
    fn nan_replay_data_damaged_bytes_and_nan_weights_are_refused_by_name() {
        let mut buffer = ReplayBuffer::new(8, OBS_DIM).unwrap();
        for i in 0..5 {
            buffer.push(&step(i, false)).unwrap();
        }
        let mut ck = Checkpoint::new(&()).unwrap();
        save_replay(&mut ck, &buffer);
        let mut rewards = vec![0.0f32; 5];
        ck.get_f32_into("replay/rewards", &mut rewards).unwrap();
        rewards[3] = f32::NAN;
        ck.put_f32("replay/rewards", &rewards);
        let back = Checkpoint::from_bytes(&ck.to_bytes().unwrap(), Path::new("ck")).unwrap();
        let e = restore_replay(&back, &mut ReplayBuffer::new(8, OBS_DIM).unwrap()).unwrap_err();
        assert!(e.to_string().starts_with("checkpoint tensor `replay/rewards` holds NaN at index 3"), "{e}");

        let mut bytes = ck.to_bytes().unwrap();
        let n = bytes.len();
        bytes[n - 40..n - 8].fill(0xff);
        let e = Checkpoint::from_bytes(&bytes, Path::new("ck")).unwrap_err().to_string();
        assert!(e.starts_with("checkpoint ck: tensor `replay/") && e.contains("does not match its checksum"), "{e}");

        let mut c = shared::config::Config::default();
        c.learner.batch_size = 8;
        c.learner.crossq.actor_width = 8;
        c.learner.crossq.critic_width = 256;
        let mut agent = crate::any_agent::AnyAgent::from_config(&c).unwrap();
        let mut ck = Checkpoint::new(&c).unwrap();
        save_agent(&mut ck, &mut agent);
        restore_agent(&ck, &mut crate::any_agent::AnyAgent::from_config(&c).unwrap()).unwrap();
        let name = ck.tensor_names().find(|n| n.contains("weight")).unwrap().to_string();
        let mut w = vec![0.0f32; ck.len_of(&name).unwrap()];
        ck.get_f32_into(&name, &mut w).unwrap();
        w[1] = f32::NAN;
        ck.put_f32(&name, &w);
        let e = restore_agent(&ck, &mut agent).unwrap_err().to_string();
        assert!(e.starts_with(&format!("checkpoint tensor `{name}` holds NaN at index 1")), "{e}");
    }

    #[test]
    fn a_tensor_that_cannot_be_held_fails_the_write_and_leaves_the_previous_file() {
        let path = tmp_path("unheld");
        let mut ck = Checkpoint::new(&()).unwrap();
        ck.put_f32("w", &[1.0; 4]);
        ck.write_atomic(&path).unwrap();
        let before = fs::read(&path).unwrap();
        // More values than any machine holds: the copy's allocation fails, and is reported rather than fatal.
        ck.put_rows::<f32>("replay/obs", &[], 1, &[0..isize::MAX as usize / 2]);
        let e = ck.write_atomic(&path).unwrap_err().to_string();
        assert!(e.starts_with("cannot hold the checkpoint in memory (tensor `replay/obs` of"), "{e}");
        assert_eq!(fs::read(&path).unwrap(), before);
        fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn rng_resumes_mid_stream() {
        let mut rng = ChaCha8Rng::seed_from_u64(9527);
        for _ in 0..13 {
            rng.next_u32();
        }
        let mut ck = Checkpoint::new(&()).unwrap();
        put_rng(&mut ck, "rng/x", &rng);
        let mut back = get_rng(&ck, "rng/x").unwrap();
        for _ in 0..100 {
            assert_eq!(rng.next_u64(), back.next_u64());
        }
    }

    #[test]
    fn replay_buffer_round_trips() {
        let mut buffer = ReplayBuffer::new(8, OBS_DIM).unwrap();
        for step in 0..13 {
            let mut obs = [0.0; OBS_DIM];
            obs[0] = step as f32;
            buffer
                .push(&Transition {
                    obs: obs.to_vec(),
                    action: [0.5, -0.5],
                    reward: step as f32,
                    goal_free_reward: 0.0,
                    next_obs: obs.to_vec(),
                    terminated: step == 4,
                    truncated: step == 10,
                })
                .unwrap();
        }
        let mut ck = Checkpoint::new(&()).unwrap();
        save_replay(&mut ck, &buffer);
        let mut back = ReplayBuffer::new(8, OBS_DIM).unwrap();
        restore_replay(&ck, &mut back).unwrap();
        assert_eq!(back.cursor(), buffer.cursor());
        assert_eq!(back.obs, buffer.obs);
        assert_eq!(back.ep_length, buffer.ep_length);
        let mut smaller = ReplayBuffer::new(4, OBS_DIM).unwrap();
        let err = restore_replay(&ck, &mut smaller).unwrap_err();
        assert_eq!(
            err.to_string(),
            "checkpoint replay buffer has capacity 8 in 1 env rings, the configured buffer 4 in 1"
        );
    }
}
