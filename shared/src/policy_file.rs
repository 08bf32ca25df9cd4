//! The policy file: the actor alone, as a safetensors file that the learner writes and the actor process, the
//! robot bridge and Python load without the learner. Writer and reader live together here so they cannot drift.
//!
//! Every tensor of [`crate::policy::PolicyLayout`] is stored under its layout name with its shape (row-major,
//! `fc{k}.weight` is `[in, out]` so `z = x W + b`). The metadata says everything needed to run it:
//! - `format` / `format_version`: this file's kind;
//! - `layout_hash`: the hash of `shared::policy`, checked on load so a changed layout is refused;
//! - `arch`: JSON `{obs_dim, action_dim, hidden, batch_norm, bn_eps, log_std_min, log_std_max}` (`obs_dim` is the
//!   network's input width), plus `features` when the network's input is not the raw observation
//!   (`"egocentric"`: see `crate::features`; absent = raw), plus `observation` when the observation's layout is
//!   not the paper's (a list of field names: see `crate::observation`; absent = the paper's 14 values);
//! - `observation`: JSON list of the observation's value names, in order (not normalised);
//! - `action`: JSON list of `{name, scale, unit}`: the policy outputs `tanh(mean)` in [-1, 1], multiplied by
//!   `scale` it is the target omega_c (rad/s) and phi_c (rad) before rate limiting;
//! - `inference`: a one-line description of the forward pass, for readers in other languages;
//! - `tensor_crc32` (format version 2): JSON `{name: "xxxxxxxx"}`, the CRC-32 (IEEE, zlib's) of every tensor's
//!   bytes, so that a file damaged on disk or in transfer is refused at load naming the tensor, instead of
//!   driving with weights that were never trained. Version 1 files, written before checksums, are still read,
//!   with a warning that their bytes cannot be verified.
//!
//! Values a trained network cannot have are refused at load too, naming the tensor: a non-finite value, a
//! magnitude above [`MAX_ABS_VALUE`] (1e6), a batch-normalisation running variance that is not positive.
//!
//! Files are written by [`write_safetensors_atomic`] (the checkpoints use it too): a temporary file of a name
//! unique to the writer beside the target, fsync, rename; on any failure the temporary file is removed, so a full
//! disk leaves the previous file as it was and no debris that keeps the disk full.
//!
//! In Python: `python/maneuvernet_policy.py` reads and runs the file with numpy alone (checked against
//! [`crate::policy::Policy`] by `learner-proc/tests/python_policy.rs`); with the `safetensors` package,
//! `safetensors.numpy.load_file(path)` gives the arrays and `safe_open(path, "np").metadata()` the rest.
//! The loader here returns the layout and the flat parameter vector that `crate::policy::Policy` runs.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use crate::features::InputFeatures;
use crate::policy::{PolicyArch, PolicyError, PolicyLayout};
use crate::observation::ObservationLayout;
use crate::robot::{ACTION_NAMES, RobotParams};
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

pub const FORMAT_NAME: &str = "maneuvernet-policy";
/// 2 adds `tensor_crc32`; version 1 files are read with a warning.
pub const FORMAT_VERSION: u32 = 2;
/// The metadata key of the per-tensor checksums, in policy files and checkpoints alike.
pub const META_CHECKSUMS: &str = "tensor_crc32";
/// No weight, bias or statistic of a trained policy comes near this: a larger magnitude is a damaged or
/// diverged file, whose actions would saturate or overflow.
pub const MAX_ABS_VALUE: f32 = 1e6;

const INFERENCE: &str = "x = obs; with arch.features = egocentric, \
x = [R(-yaw) (goal - pos), |goal - pos|, pos, cos yaw, sin yaw, then every other field of the observation in its order, \
the centre velocity as R(-yaw) (vx, vy)]; if batch_norm: x = (x - bn0.mean) / sqrt(bn0.var + bn_eps) * bn0.scale + bn0.bias; \
for k in 1..=len(hidden): x = relu(x @ fc{k}.weight + fc{k}.bias), then the same normalisation with bn{k}; \
out = x @ head.weight + head.bias; mean = out[:action_dim]; log_std = clip(out[action_dim:], log_std_min, log_std_max); \
action = tanh(mean) (deterministic) or tanh(mean + exp(log_std) * eps), eps ~ N(0, 1); target = action * scale";

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("policy file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("policy file {path} is not a readable safetensors file: {why}")]
    Corrupt { path: PathBuf, why: String },
    #[error("policy file metadata `{key}` is {got}, expected {expected}")]
    Metadata {
        key: &'static str,
        got: String,
        expected: String,
    },
    #[error("policy file tensor `{name}`: {why}")]
    Tensor { name: String, why: String },
    #[error("policy file {path}: {what} {why}")]
    Damaged {
        path: PathBuf,
        what: String,
        why: String,
    },
    #[error("policy file holds tensors the layout does not have: {0:?}")]
    Unexpected(Vec<String>),
    #[error(transparent)]
    Policy(#[from] PolicyError),
    #[error("could not encode policy file: {0}")]
    Encode(String),
    #[error("cannot average the policies: {0}")]
    Mismatch(String),
}

/// The architecture as written in the metadata (mirror of [`PolicyArch`], which is not serialisable).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArchMeta {
    obs_dim: usize,
    #[serde(default, skip_serializing_if = "is_raw")]
    features: InputFeatures,
    /// Absent: the paper's layout (files written before layouts existed say nothing).
    #[serde(default, skip_serializing_if = "ObservationLayout::is_paper")]
    observation: ObservationLayout,
    action_dim: usize,
    hidden: Vec<usize>,
    batch_norm: bool,
    bn_eps: f32,
    log_std_min: f32,
    log_std_max: f32,
}

fn is_raw(f: &InputFeatures) -> bool {
    *f == InputFeatures::Raw
}

impl From<&PolicyArch> for ArchMeta {
    fn from(a: &PolicyArch) -> Self {
        Self {
            obs_dim: a.obs_dim,
            features: a.features,
            observation: a.observation.clone().unwrap_or_default(),
            action_dim: a.action_dim,
            hidden: a.hidden.clone(),
            batch_norm: a.batch_norm,
            bn_eps: a.bn_eps,
            log_std_min: a.log_std_min,
            log_std_max: a.log_std_max,
        }
    }
}

impl From<ArchMeta> for PolicyArch {
    fn from(a: ArchMeta) -> Self {
        Self {
            obs_dim: a.obs_dim,
            observation: Some(a.observation),
            features: a.features,
            action_dim: a.action_dim,
            hidden: a.hidden,
            batch_norm: a.batch_norm,
            bn_eps: a.bn_eps,
            log_std_min: a.log_std_min,
            log_std_max: a.log_std_max,
        }
    }
}

/// How an output of the policy becomes a command.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionScale {
    pub name: String,
    pub scale: f64,
    pub unit: String,
}

/// A loaded policy: what `crate::policy::Policy::new` and the actor need.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportedPolicy {
    pub layout: PolicyLayout,
    pub params: Vec<f32>,
    pub observation: Vec<String>,
    pub action: Vec<ActionScale>,
}

fn action_scales(robot: &RobotParams) -> Vec<ActionScale> {
    vec![
        ActionScale {
            name: ACTION_NAMES[0].into(),
            scale: robot.max_omega_c,
            unit: "rad/s".into(),
        },
        ActionScale {
            name: ACTION_NAMES[1].into(),
            scale: robot.max_phi_c,
            unit: "rad".into(),
        },
    ]
}

/// Encodes the actor's flat parameters (as the learner's agent writes them) with its
/// layout and the robot's action scaling.
pub fn policy_to_bytes(
    layout: &PolicyLayout,
    params: &[f32],
    robot: &RobotParams,
) -> Result<Vec<u8>, ExportError> {
    let (metadata, bytes) = policy_parts(layout, params, &action_scales(robot))?;
    safetensors_bytes(&tensor_refs(&bytes), metadata).map_err(ExportError::Encode)
}

/// The metadata and the tensors (name, shape, bytes) of a policy file.
#[allow(clippy::type_complexity)]
fn policy_parts(
    layout: &PolicyLayout,
    params: &[f32],
    action: &[ActionScale],
) -> Result<(HashMap<String, String>, Vec<(String, Vec<usize>, Vec<u8>)>), ExportError> {
    layout.check_params(params)?;
    let encode = |e: serde_json::Error| ExportError::Encode(e.to_string());
    let observation = layout.arch.observation.as_ref().ok_or_else(|| {
        ExportError::Encode("a policy file names its observation layout; this network has none".into())
    })?;
    let mut metadata = HashMap::new();
    metadata.insert("format".to_string(), FORMAT_NAME.to_string());
    metadata.insert("format_version".to_string(), FORMAT_VERSION.to_string());
    metadata.insert("layout_hash".to_string(), format!("{:#018x}", layout.hash));
    metadata.insert(
        "arch".to_string(),
        serde_json::to_string(&ArchMeta::from(&layout.arch)).map_err(encode)?,
    );
    metadata.insert(
        "observation".to_string(),
        serde_json::to_string(&observation.value_names()).map_err(encode)?,
    );
    metadata.insert(
        "action".to_string(),
        serde_json::to_string(action).map_err(encode)?,
    );
    metadata.insert("inference".to_string(), INFERENCE.to_string());

    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = layout
        .tensors
        .iter()
        .map(|t| {
            let data = &params[t.offset..t.offset + t.len()];
            (
                t.name.clone(),
                t.shape.clone(),
                data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            )
        })
        .collect();
    Ok((metadata, bytes))
}

/// Writes the policy file atomically (see [`write_safetensors_atomic`]).
pub fn export_policy(
    path: &Path,
    layout: &PolicyLayout,
    params: &[f32],
    robot: &RobotParams,
) -> Result<(), ExportError> {
    write_parts(path, layout, params, &action_scales(robot))
}

/// Writes a loaded (or averaged) policy atomically, with its own action scaling.
pub fn write_policy(path: &Path, policy: &ExportedPolicy) -> Result<(), ExportError> {
    write_parts(path, &policy.layout, &policy.params, &policy.action)
}

fn write_parts(path: &Path, layout: &PolicyLayout, params: &[f32], action: &[ActionScale]) -> Result<(), ExportError> {
    let (metadata, bytes) = policy_parts(layout, params, action)?;
    write_safetensors_atomic(path, &tensor_refs(&bytes), metadata).map_err(|source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The element-wise mean of the parameters of `policies`, snapshots of one run (stochastic weight averaging,
/// Izmailov et al. 2018): the mean of late iterates is a better deterministic policy than any one of them,
/// whose mean action swings between snapshots (`docs/RESULTS.md`). The batch-norm statistics are averaged
/// like the weights. Refuses an empty list and policies of different layouts or action scales.
pub fn average(policies: &[ExportedPolicy]) -> Result<ExportedPolicy, ExportError> {
    let Some(first) = policies.first() else {
        return Err(ExportError::Mismatch("no policies given".into()));
    };
    let mut sum = vec![0f64; first.params.len()];
    for (i, p) in policies.iter().enumerate() {
        if p.layout.hash != first.layout.hash || p.params.len() != first.params.len() {
            return Err(ExportError::Mismatch(format!(
                "policy {} has layout {:#018x} ({} values), the first {:#018x} ({} values)",
                i + 1,
                p.layout.hash,
                p.params.len(),
                first.layout.hash,
                first.params.len()
            )));
        }
        if p.action != first.action {
            return Err(ExportError::Mismatch(format!(
                "policy {} scales its actions as {:?}, the first as {:?}",
                i + 1,
                p.action,
                first.action
            )));
        }
        for (s, v) in sum.iter_mut().zip(&p.params) {
            *s += f64::from(*v);
        }
    }
    let n = policies.len() as f64;
    Ok(ExportedPolicy {
        layout: first.layout.clone(),
        params: sum.iter().map(|s| (s / n) as f32).collect(),
        observation: first.observation.clone(),
        action: first.action.clone(),
    })
}

/// One tensor to write: name, dtype, shape and little-endian bytes.
pub struct TensorBytes<'a> {
    pub name: &'a str,
    pub dtype: Dtype,
    pub shape: &'a [usize],
    pub bytes: &'a [u8],
}

impl safetensors::View for &TensorBytes<'_> {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

fn tensor_refs(owned: &[(String, Vec<usize>, Vec<u8>)]) -> Vec<TensorBytes<'_>> {
    owned
        .iter()
        .map(|(name, shape, bytes)| TensorBytes {
            name,
            dtype: Dtype::F32,
            shape,
            bytes,
        })
        .collect()
}

/// Encodes `tensors` with `metadata` and their checksums as safetensors bytes (in memory: for small files).
pub fn safetensors_bytes(
    tensors: &[TensorBytes<'_>],
    mut metadata: HashMap<String, String>,
) -> Result<Vec<u8>, String> {
    metadata.insert(META_CHECKSUMS.into(), checksums(tensors));
    safetensors::serialize(tensors.iter().map(|t| (t.name, t)), Some(metadata)).map_err(|e| e.to_string())
}

/// Writes `tensors` with `metadata` and their checksums ([`META_CHECKSUMS`]) as a safetensors file at `path`,
/// streamed (no second copy of the tensors in memory), atomically ([`crate::atomic_file::write_with`]: a
/// temporary file unique to this writer beside `path`, fsync, rename). On any failure the temporary file is
/// removed and `path` is left as it was; the error names the file and the operating system's reason (for a full
/// disk, "No space left on device").
pub fn write_safetensors_atomic(
    path: &Path,
    tensors: &[TensorBytes<'_>],
    mut metadata: HashMap<String, String>,
) -> std::io::Result<()> {

    metadata.insert(META_CHECKSUMS.into(), checksums(tensors));
    // The order safetensors itself writes: by descending dtype alignment, then by name.
    let mut order: Vec<&TensorBytes<'_>> = tensors.iter().collect();
    order.sort_by(|a, b| b.dtype.cmp(&a.dtype).then(a.name.cmp(b.name)));
    let mut offset = 0;
    let infos = order
        .iter()
        .map(|t| {
            let info = safetensors::tensor::TensorInfo {
                dtype: t.dtype,
                shape: t.shape.to_vec(),
                data_offsets: (offset, offset + t.bytes.len()),
            };
            offset += t.bytes.len();
            (t.name.to_string(), info)
        })
        .collect();
    let header = safetensors::tensor::Metadata::new(Some(metadata), infos)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e.to_string()))?;
    let mut header = serde_json::to_vec(&header)?;
    header.resize(header.len().next_multiple_of(8), b' ');

    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    crate::atomic_file::write_with(path, |out| {
        out.write_all(&(header.len() as u64).to_le_bytes())?;
        out.write_all(&header)?;
        for t in &order {
            out.write_all(t.bytes)?;
        }
        Ok(())
    })
}

/// CRC-32 (IEEE 802.3, the polynomial of zlib, gzip and PNG; Python's `zlib.crc32`) of `bytes`, eight bytes
/// at a time.
pub fn crc32(bytes: &[u8]) -> u32 {
    const fn tables() -> [[u32; 256]; 8] {
        let mut t = [[0u32; 256]; 8];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
                k += 1;
            }
            t[0][i] = c;
            i += 1;
        }
        let mut i = 0;
        while i < 256 {
            let mut s = 1;
            while s < 8 {
                let prev = t[s - 1][i];
                t[s][i] = (prev >> 8) ^ t[0][(prev & 0xff) as usize];
                s += 1;
            }
            i += 1;
        }
        t
    }
    static T: [[u32; 256]; 8] = tables();
    let mut crc = !0u32;
    let mut chunks = bytes.chunks_exact(8);
    for c in &mut chunks {
        let lo = u32::from_le_bytes([c[0], c[1], c[2], c[3]]) ^ crc;
        let hi = u32::from_le_bytes([c[4], c[5], c[6], c[7]]);
        crc = T[7][(lo & 0xff) as usize]
            ^ T[6][((lo >> 8) & 0xff) as usize]
            ^ T[5][((lo >> 16) & 0xff) as usize]
            ^ T[4][(lo >> 24) as usize]
            ^ T[3][(hi & 0xff) as usize]
            ^ T[2][((hi >> 8) & 0xff) as usize]
            ^ T[1][((hi >> 16) & 0xff) as usize]
            ^ T[0][(hi >> 24) as usize];
    }
    for &b in chunks.remainder() {
        crc = T[0][((crc ^ u32::from(b)) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// The [`META_CHECKSUMS`] value of `tensors`: JSON `{name: "xxxxxxxx"}`.
pub fn checksums(tensors: &[TensorBytes<'_>]) -> String {
    let map: BTreeMap<&str, String> = tensors
        .iter()
        .map(|t| (t.name, format!("{:08x}", crc32(t.bytes))))
        .collect();
    serde_json::to_string(&map).expect("a map of strings is JSON")
}

/// What [`verify_checksums`] found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Checksums {
    /// Every tensor matches its checksum.
    Verified,
    /// The file has no checksums (written before they existed): nothing could be verified.
    Absent,
}

/// Checks a file of `kind` ("policy file", "checkpoint") at `origin`, of format `version`, against its
/// checksums: a version-1 file, written before checksums, passes with a warning that it could not be verified
/// (`current` is the version written today); a later one must have them. The error names what is wrong (the
/// tensor, or the metadata key) and why.
pub fn verify_integrity(
    tensors: &SafeTensors<'_>,
    metadata: &BTreeMap<String, String>,
    version: &str,
    kind: &str,
    origin: &Path,
    current: u32,
) -> Result<(), (String, String)> {
    match verify_checksums(tensors, metadata)? {
        Checksums::Verified => Ok(()),
        Checksums::Absent if version == "1" => {
            crate::console::message(&format!(
                "warning: {kind} {} is of format version 1, written before checksums: its tensors cannot be \
                 verified (writing it again writes version {current})",
                origin.display()
            ));
            Ok(())
        }
        Checksums::Absent => Err((
            format!("metadata `{META_CHECKSUMS}`"),
            format!("is absent, and format version {version} has it"),
        )),
    }
}

/// Checks every tensor of a file against the checksums in its metadata. The error names the tensor and why
/// (a checksum that does not match, a tensor without one, a checksum without its tensor).
pub fn verify_checksums(
    tensors: &SafeTensors<'_>,
    metadata: &BTreeMap<String, String>,
) -> Result<Checksums, (String, String)> {
    let Some(text) = metadata.get(META_CHECKSUMS) else {
        return Ok(Checksums::Absent);
    };
    let expected: BTreeMap<String, String> = serde_json::from_str(text).map_err(|e| {
        (
            format!("metadata `{META_CHECKSUMS}`"),
            format!("is not a JSON map of tensor names to checksums ({e})"),
        )
    })?;
    for (name, view) in tensors.iter() {
        let got = format!("{:08x}", crc32(view.data()));
        match expected.get(name) {
            None => return Err((format!("tensor `{name}`"), "has no checksum in the file's metadata".into())),
            Some(want) if *want != got => {
                return Err((
                    format!("tensor `{name}`"),
                    format!(
                        "does not match its checksum (CRC-32 {got}, the file says {want}): the file was damaged \
                         after it was written"
                    ),
                ));
            }
            Some(_) => {}
        }
    }
    if let Some(name) = expected.keys().find(|n| tensors.tensor(n).is_err()) {
        return Err((format!("tensor `{name}`"), "has a checksum but is not in the file".into()));
    }
    Ok(Checksums::Verified)
}

/// Parses a safetensors file into its tensors and its metadata map (empty when it has none); the error says
/// why the bytes are not a safetensors file. The checkpoint reader uses it too.
pub fn read_safetensors(
    bytes: &[u8],
) -> Result<(SafeTensors<'_>, BTreeMap<String, String>), String> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
    let tensors = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    let metadata = header
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    Ok((tensors, metadata))
}

/// Refuses values no trained policy has: a magnitude above [`MAX_ABS_VALUE`] and a batch-normalisation running
/// variance that is not positive (its square root divides the input). The error names the tensor (what) and the
/// value (why).
pub fn check_values(layout: &PolicyLayout, params: &[f32]) -> Result<(), (String, String)> {
    for t in &layout.tensors {
        let values = &params[t.offset..t.offset + t.len()];
        let bad = |index: usize, why: &str| {
            (
                format!("tensor `{}`", t.name),
                format!("holds {:?} at index {index}: {why}", values[index]),
            )
        };
        if let Some(i) = values.iter().position(|v| v.abs() > MAX_ABS_VALUE) {
            return Err(bad(i, "above 1e6 in magnitude, a damaged or diverged policy"));
        }
        if t.name.ends_with(".var")
            && let Some(i) = values.iter().position(|v| *v <= 0.0)
        {
            return Err(bad(i, "not a positive running variance"));
        }
    }
    Ok(())
}

pub fn load_policy(path: &Path) -> Result<ExportedPolicy, ExportError> {
    let bytes = std::fs::read(path).map_err(|source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    policy_from_bytes(&bytes, path)
}

/// Decodes a policy file; `origin` names it in errors. Refuses another format or version, a tensor whose bytes
/// do not match their checksum, a layout whose hash differs from what `shared::policy` derives today, a
/// missing, extra, mis-shaped or non-f32 tensor, and values no trained policy has ([`check_values`]).
pub fn policy_from_bytes(bytes: &[u8], origin: &Path) -> Result<ExportedPolicy, ExportError> {
    let corrupt = |why: String| ExportError::Corrupt {
        path: origin.to_path_buf(),
        why,
    };
    let (tensors, metadata) = read_safetensors(bytes).map_err(corrupt)?;
    let get = |key: &'static str| -> Result<&str, ExportError> {
        metadata
            .get(key)
            .map(String::as_str)
            .ok_or(ExportError::Metadata {
                key,
                got: "absent".into(),
                expected: "present".into(),
            })
    };
    let expect = |key: &'static str, expected: &str| -> Result<(), ExportError> {
        let got = get(key)?;
        if got != expected {
            return Err(ExportError::Metadata {
                key,
                got: format!("{got:?}"),
                expected: format!("{expected:?}"),
            });
        }
        Ok(())
    };
    expect("format", FORMAT_NAME)?;
    let version = get("format_version")?;
    if version != "1" && version != FORMAT_VERSION.to_string() {
        return Err(ExportError::Metadata {
            key: "format_version",
            got: format!("{version:?}"),
            expected: format!("\"1\" or \"{FORMAT_VERSION}\""),
        });
    }
    verify_integrity(&tensors, &metadata, version, "policy file", origin, FORMAT_VERSION).map_err(
        |(what, why)| ExportError::Damaged {
            path: origin.to_path_buf(),
            what,
            why,
        },
    )?;
    let json = |key: &'static str, e: serde_json::Error| ExportError::Metadata {
        key,
        got: format!("unparsable ({e})"),
        expected: "valid JSON".into(),
    };
    let arch: ArchMeta = serde_json::from_str(get("arch")?).map_err(|e| json("arch", e))?;
    let observation: Vec<String> =
        serde_json::from_str(get("observation")?).map_err(|e| json("observation", e))?;
    let action: Vec<ActionScale> =
        serde_json::from_str(get("action")?).map_err(|e| json("action", e))?;
    let expected_names = arch.observation.value_names();
    if observation != expected_names || action.len() != arch.action_dim {
        return Err(ExportError::Metadata {
            key: "observation",
            got: format!(
                "{} observation names {observation:?} and {} action names",
                observation.len(),
                action.len()
            ),
            expected: format!(
                "the names of the layout {} ({expected_names:?}) and action_dim {} of `arch`",
                arch.observation.describe(),
                arch.action_dim
            ),
        });
    }
    let input_dim = arch.features.dim(&arch.observation);
    if arch.obs_dim != input_dim {
        return Err(ExportError::Metadata {
            key: "arch",
            got: format!("obs_dim {}", arch.obs_dim),
            expected: format!(
                "obs_dim {input_dim}: the {} features of the layout {}",
                arch.features.name(),
                arch.observation.describe()
            ),
        });
    }
    let layout = PolicyLayout::new(arch.into())?;
    expect("layout_hash", &format!("{:#018x}", layout.hash))?;

    let mut params = vec![0.0f32; layout.len];
    for t in &layout.tensors {
        let tensor_err = |why: String| ExportError::Tensor {
            name: t.name.clone(),
            why,
        };
        let view = tensors
            .tensor(&t.name)
            .map_err(|_| tensor_err("missing".into()))?;
        if view.dtype() != Dtype::F32 {
            return Err(tensor_err(format!(
                "dtype {:?}, expected F32",
                view.dtype()
            )));
        }
        if view.shape() != t.shape.as_slice() {
            return Err(tensor_err(format!(
                "shape {:?}, expected {:?}",
                view.shape(),
                t.shape
            )));
        }
        for (out, chunk) in params[t.offset..t.offset + t.len()]
            .iter_mut()
            .zip(view.data().chunks_exact(4))
        {
            *out = f32::from_le_bytes(chunk.try_into().expect("4-byte chunk"));
        }
    }
    let unexpected: Vec<String> = tensors
        .names()
        .into_iter()
        .filter(|n| layout.tensor(n).is_none())
        .map(str::to_string)
        .collect();
    if !unexpected.is_empty() {
        return Err(ExportError::Unexpected(unexpected));
    }
    layout.check_params(&params)?;
    check_values(&layout, &params).map_err(|(what, why)| ExportError::Damaged {
        path: origin.to_path_buf(),
        what,
        why,
    })?;
    Ok(ExportedPolicy {
        layout,
        params,
        observation,
        action,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    const OBS_DIM: usize = 14;
    const EGOCENTRIC_DIM: usize = 16;

    fn arch() -> PolicyArch {
        PolicyArch {
            obs_dim: OBS_DIM,
            observation: Some(ObservationLayout::paper()),
            features: crate::features::InputFeatures::Raw,
            action_dim: 2,
            hidden: vec![8, 4],
            batch_norm: true,
            bn_eps: 1e-3,
            log_std_min: -20.0,
            log_std_max: 2.0,
        }
    }

    /// Values of every sign, positive running variances (as a trained network has).
    fn some_params(layout: &PolicyLayout) -> Vec<f32> {
        let mut params: Vec<f32> = (0..layout.len).map(|i| (i as f32 * 0.37).sin()).collect();
        for t in layout.tensors.iter().filter(|t| t.name.ends_with(".var")) {
            for v in &mut params[t.offset..t.offset + t.len()] {
                *v = v.abs() + 0.5;
            }
        }
        params
    }

    #[test]
    fn export_then_load_gives_the_same_policy() {
        let layout = PolicyLayout::new(arch()).unwrap();
        let params = some_params(&layout);
        let dir = std::env::temp_dir().join(format!("maneuvernet-export-{}", std::process::id()));
        let path = dir.join("policy.safetensors");
        export_policy(&path, &layout, &params, &RobotParams::default()).unwrap();
        let back = load_policy(&path).unwrap();
        assert_eq!(back.layout, layout);
        assert_eq!(back.params, params);
        assert_eq!(back.observation.len(), OBS_DIM);
        assert_eq!(back.observation[2], "goal x");
        assert_eq!(back.action[1].scale, 0.347);
        // Tensors carry their own shapes, so a reader without our layout code can use them.
        let bytes = std::fs::read(&path).unwrap();
        let file = SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(file.tensor("fc1.weight").unwrap().shape(), &[OBS_DIM, 8]);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn the_average_of_snapshots_is_their_elementwise_mean_and_survives_the_file() {
        let layout = PolicyLayout::new(arch()).unwrap();
        let a = some_params(&layout);
        let b: Vec<f32> = a.iter().map(|v| 3.0 * v.abs() + 0.25).collect();
        let file = |params: &[f32]| {
            policy_from_bytes(&policy_to_bytes(&layout, params, &RobotParams::default()).unwrap(), Path::new("p"))
                .unwrap()
        };
        let mean = average(&[file(&a), file(&b)]).unwrap();
        for ((m, x), y) in mean.params.iter().zip(&a).zip(&b) {
            assert!((m - (x + y) / 2.0).abs() < 1e-6, "{m} {x} {y}");
        }
        let dir = std::env::temp_dir().join(format!("maneuvernet-average-{}", std::process::id()));
        let path = dir.join("average.safetensors");
        write_policy(&path, &mean).unwrap();
        assert_eq!(load_policy(&path).unwrap(), file(&mean.params));
        std::fs::remove_dir_all(dir).unwrap();

        let other = PolicyLayout::new(PolicyArch { hidden: vec![8, 8], ..arch() }).unwrap();
        let wider = policy_from_bytes(
            &policy_to_bytes(&other, &some_params(&other), &RobotParams::default()).unwrap(),
            Path::new("q"),
        )
        .unwrap();
        let err = average(&[file(&a), wider]).unwrap_err().to_string();
        assert!(err.contains("policy 2 has layout"), "{err}");
        let mut slower = file(&a);
        slower.action[0].scale = 1.0;
        let err = average(&[file(&a), slower]).unwrap_err().to_string();
        assert!(err.contains("scales its actions"), "{err}");
        assert!(average(&[]).is_err());
    }

    #[test]
    fn an_egocentric_policy_keeps_its_features_through_the_file() {
        let layout = PolicyLayout::new(PolicyArch {
            obs_dim: EGOCENTRIC_DIM,
            features: InputFeatures::Egocentric,
            ..arch()
        })
        .unwrap();
        let params = some_params(&layout);
        let bytes = policy_to_bytes(&layout, &params, &RobotParams::default()).unwrap();
        let back = policy_from_bytes(&bytes, Path::new("p.safetensors")).unwrap();
        assert_eq!(back.layout, layout);
        assert_eq!(back.layout.input_len(), OBS_DIM);
        // The file's input is still the env's observation; the network's first layer is the features'.
        assert_eq!(back.observation.len(), OBS_DIM);
        let file = SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(
            file.tensor("fc1.weight").unwrap().shape(),
            &[EGOCENTRIC_DIM, 8]
        );
        // The same tensors under a raw layout are another policy: refused by shape, not run wrongly.
        let raw = PolicyLayout::new(PolicyArch {
            obs_dim: OBS_DIM,
            features: InputFeatures::Raw,
            ..layout.arch.clone()
        })
        .unwrap();
        let (_, header) = SafeTensors::read_metadata(&policy_to_bytes(&raw, &some_params(&raw), &RobotParams::default()).unwrap()).unwrap();
        let forged = rewrite_metadata(&bytes, header.metadata().clone().unwrap());
        let e = policy_from_bytes(&forged, Path::new("p.safetensors")).unwrap_err().to_string();
        assert!(e.contains("fc1.weight") || e.contains("bn0"), "{e}");
    }

    #[test]
    fn a_near_feature_policy_names_its_features_through_the_file() {
        let dim = InputFeatures::EgocentricNear.dim(&ObservationLayout::paper());
        let layout = PolicyLayout::new(PolicyArch {
            obs_dim: dim,
            features: InputFeatures::EgocentricNear,
            ..arch()
        })
        .unwrap();
        let bytes = policy_to_bytes(&layout, &some_params(&layout), &RobotParams::default()).unwrap();
        let back = policy_from_bytes(&bytes, Path::new("p.safetensors")).unwrap();
        assert_eq!(back.layout.arch.features, InputFeatures::EgocentricNear);
        assert_eq!((back.layout.input_len(), back.layout.arch.obs_dim), (OBS_DIM, dim));
        // The egocentric features alone would be another first layer: another policy hash.
        assert_ne!(back.layout.hash, PolicyLayout::new(PolicyArch {
            obs_dim: EGOCENTRIC_DIM,
            features: InputFeatures::Egocentric,
            ..arch()
        })
        .unwrap()
        .hash);
    }

    #[test]
    fn a_policy_of_another_layout_names_it_and_its_values_through_the_file() {
        use crate::observation::ObsField::*;
        let observation = ObservationLayout::from_fields(vec![
            RobotPosition, GoalPosition, Yaw, RearSteeringAngles,
        ])
        .unwrap();
        let layout = PolicyLayout::new(PolicyArch {
            obs_dim: 9,
            observation: Some(observation.clone()),
            features: InputFeatures::Egocentric,
            ..arch()
        })
        .unwrap();
        let paper = PolicyLayout::new(PolicyArch {
            obs_dim: EGOCENTRIC_DIM,
            features: InputFeatures::Egocentric,
            ..arch()
        })
        .unwrap();
        assert_ne!(layout.hash, paper.hash);
        let bytes = policy_to_bytes(&layout, &some_params(&layout), &RobotParams::default()).unwrap();
        let back = policy_from_bytes(&bytes, Path::new("p.safetensors")).unwrap();
        assert_eq!(back.layout.arch.observation, Some(observation));
        assert_eq!(back.layout.input_len(), 7);
        assert_eq!(back.observation[6], "steering angle RR");
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let arch_json = &header.metadata().as_ref().unwrap()["arch"];
        assert!(arch_json.contains("rear_steering_angles") && arch_json.contains("\"obs_dim\":9"), "{arch_json}");
    }

    #[test]
    fn a_changed_layout_or_tensor_is_refused_by_name() {
        let layout = PolicyLayout::new(arch()).unwrap();
        let params = some_params(&layout);
        let origin = Path::new("p.safetensors");
        let bytes = policy_to_bytes(&layout, &params, &RobotParams::default()).unwrap();

        // Another architecture's tensors under this one's metadata.
        let mut other_arch = arch();
        other_arch.hidden = vec![8, 5];
        let other = PolicyLayout::new(other_arch).unwrap();
        let other_bytes =
            policy_to_bytes(&other, &some_params(&other), &RobotParams::default()).unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let forged = rewrite_metadata(&other_bytes, header.metadata().clone().unwrap());
        let err = policy_from_bytes(&forged, origin).unwrap_err();
        assert!(
            err.to_string().contains("fc2.weight") && err.to_string().contains("shape"),
            "{err}"
        );

        let err = policy_from_bytes(&bytes[..bytes.len() / 2], origin).unwrap_err();
        assert!(matches!(err, ExportError::Corrupt { .. }), "{err}");

        let mut bad = params.clone();
        bad[3] = f32::NAN;
        assert!(policy_to_bytes(&layout, &bad, &RobotParams::default()).is_err());
    }

    /// The same tensors with another metadata map (and their own checksums: a consistent forgery).
    fn rewrite_metadata(bytes: &[u8], metadata: HashMap<String, String>) -> Vec<u8> {
        let file = SafeTensors::deserialize(bytes).unwrap();
        let views = file.tensors();
        let tensors: Vec<TensorBytes<'_>> = views
            .iter()
            .map(|(name, v)| TensorBytes {
                name,
                dtype: v.dtype(),
                shape: v.shape(),
                bytes: v.data(),
            })
            .collect();
        safetensors_bytes(&tensors, metadata).unwrap()
    }

    #[test]
    fn a_failed_write_removes_its_temporary_file_and_names_the_target() {
        let (layout, params, _) = encoded();
        let dir = std::env::temp_dir().join(format!("maneuvernet-export-fail-{}", std::process::id()));
        // A non-empty directory where the file should go: the rename over it fails, whoever runs the test.
        let path = dir.join("policy.safetensors");
        std::fs::create_dir_all(path.join("occupied")).unwrap();
        let e = export_policy(&path, &layout, &params, &RobotParams::default()).unwrap_err().to_string();
        assert!(e.contains(&format!("cannot write {}", path.display())) && e.contains("(through "), "{e}");
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["policy.safetensors"], "the temporary file is gone");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn writers_in_parallel_never_share_a_temporary_file() {
        let (layout, params, _) = encoded();
        let dir = std::env::temp_dir().join(format!("maneuvernet-export-race-{}", std::process::id()));
        let path = dir.join("policy.safetensors");
        std::thread::scope(|s| {
            for _ in 0..4 {
                s.spawn(|| {
                    for _ in 0..10 {
                        export_policy(&path, &layout, &params, &RobotParams::default()).unwrap();
                    }
                });
            }
        });
        assert_eq!(load_policy(&path).unwrap().params, params);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "no temporary file left");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn crc32_is_zlibs() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
        // Every tail length of the eight-byte loop.
        let long: Vec<u8> = (0..1000u32).map(|i| (i * 7 + 3) as u8).collect();
        let bitwise = |b: &[u8]| {
            let mut c = !0u32;
            for &x in b {
                c ^= u32::from(x);
                for _ in 0..8 {
                    c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
                }
            }
            !c
        };
        for n in 990..1000 {
            assert_eq!(crc32(&long[..n]), bitwise(&long[..n]), "{n} bytes");
        }
    }

    #[test]
    fn damaged_bytes_and_impossible_values_are_refused_naming_the_tensor() {
        let (layout, params, bytes) = encoded();
        let origin = Path::new("p.safetensors");
        policy_from_bytes(&bytes, origin).unwrap();

        // 32 bytes overwritten inside the tensors (the last 32 bytes of the file).
        let mut damaged = bytes.clone();
        let n = damaged.len();
        damaged[n - 32..].copy_from_slice(&[0x7f; 32]);
        let e = policy_from_bytes(&damaged, origin).unwrap_err().to_string();
        assert!(e.contains("does not match its checksum") && e.contains("tensor `"), "{e}");

        // Consistent files (checksums of what they hold) with values no trained policy has.
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let meta = header.metadata().clone().unwrap();
        let huge = vec![3.4e38f32; layout.len];
        let huge_bytes = rewrite_with(&layout, &huge, &meta);
        let e = policy_from_bytes(&huge_bytes, origin).unwrap_err().to_string();
        assert!(e.contains("above 1e6 in magnitude") && e.contains("tensor `"), "{e}");
        let mut negative = params.clone();
        let var = layout.tensor("bn1.var").unwrap();
        policy_from_bytes(&rewrite_with(&layout, &negative, &meta), origin).unwrap();
        negative[var.offset + 2] = -0.25;
        let e = policy_from_bytes(&rewrite_with(&layout, &negative, &meta), origin).unwrap_err().to_string();
        assert_eq!(
            e,
            "policy file p.safetensors: tensor `bn1.var` holds -0.25 at index 2: not a positive running variance"
        );
    }

    /// The layout of [`arch`], some parameters and their policy file.
    fn encoded() -> (PolicyLayout, Vec<f32>, Vec<u8>) {
        let layout = PolicyLayout::new(arch()).unwrap();
        let params = some_params(&layout);
        let bytes = policy_to_bytes(&layout, &params, &RobotParams::default()).unwrap();
        (layout, params, bytes)
    }

    #[test]
    fn a_version_1_file_without_checksums_is_read_and_a_version_2_one_is_not() {
        let (_, params, bytes) = encoded();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let mut meta = header.metadata().clone().unwrap();
        meta.remove(META_CHECKSUMS);
        let file = SafeTensors::deserialize(&bytes).unwrap();
        let unchecked = safetensors::serialize(file.tensors(), Some(meta.clone())).unwrap();
        let e = policy_from_bytes(&unchecked, Path::new("p")).unwrap_err().to_string();
        assert!(e.contains("`tensor_crc32` is absent"), "{e}");
        meta.insert("format_version".into(), "1".into());
        let old = safetensors::serialize(file.tensors(), Some(meta)).unwrap();
        assert_eq!(policy_from_bytes(&old, Path::new("p")).unwrap().params, params);
    }

    /// A policy file of `params` with the metadata `meta` and checksums of `params`.
    fn rewrite_with(layout: &PolicyLayout, params: &[f32], meta: &HashMap<String, String>) -> Vec<u8> {
        let owned: Vec<(String, Vec<usize>, Vec<u8>)> = layout
            .tensors
            .iter()
            .map(|t| {
                let bytes = params[t.offset..t.offset + t.len()].iter().flat_map(|v| v.to_le_bytes()).collect();
                (t.name.clone(), t.shape.clone(), bytes)
            })
            .collect();
        safetensors_bytes(&tensor_refs(&owned), meta.clone()).unwrap()
    }
}
