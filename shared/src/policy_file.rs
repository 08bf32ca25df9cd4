//! The policy file: the actor alone, as a safetensors file that the learner writes and the actor process, the
//! robot bridge and Python load without the learner. Writer and reader live together here so they cannot drift.
//!
//! Every tensor of [`crate::policy::PolicyLayout`] is stored under its layout name with its shape (row-major,
//! `fc{k}.weight` is `[in, out]` so `z = x W + b`). The metadata says everything needed to run it:
//! - `format` / `format_version`: this file's kind;
//! - `layout_hash`: the hash of `shared::policy`, checked on load so a changed layout is refused;
//! - `arch`: JSON `{obs_dim, action_dim, hidden, batch_norm, bn_eps, log_std_min, log_std_max}`, plus `features`
//!   when the network's input is not the raw observation (`"egocentric"`: see `crate::features`; absent = raw);
//! - `observation`: JSON list of the observation's value names, in order (SPEC §2, not normalised);
//! - `action`: JSON list of `{name, scale, unit}`: the policy outputs `tanh(mean)` in [-1, 1], multiplied by
//!   `scale` it is the target omega_c (rad/s) and phi_c (rad) before rate limiting;
//! - `inference`: a one-line description of the forward pass, for readers in other languages.
//!
//! In Python: `python/maneuvernet_policy.py` reads and runs the file with numpy alone (checked against
//! [`crate::policy::Policy`] by `learner-proc/tests/python_policy.rs`); with the `safetensors` package,
//! `safetensors.numpy.load_file(path)` gives the arrays and `safe_open(path, "np").metadata()` the rest.
//! The loader here returns the layout and the flat parameter vector that `crate::policy::Policy` runs.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use crate::features::InputFeatures;
use crate::policy::{PolicyArch, PolicyError, PolicyLayout};
use crate::robot::{ACTION_NAMES, RobotParams};
use crate::task::OBS_NAMES;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

pub const FORMAT_NAME: &str = "maneuvernet-policy";
pub const FORMAT_VERSION: u32 = 1;

const INFERENCE: &str = "x = obs; with arch.features = egocentric, \
x = [R(-yaw) (goal - pos), |goal - pos|, pos, cos yaw, sin yaw, obs[4:10], R(-yaw) (vx, vy), yaw rate]; if batch_norm: x = (x - bn0.mean) / sqrt(bn0.var + bn_eps) * bn0.scale + bn0.bias; \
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
    #[error("policy file holds tensors the layout does not have: {0:?}")]
    Unexpected(Vec<String>),
    #[error(transparent)]
    Policy(#[from] PolicyError),
    #[error("could not encode policy file: {0}")]
    Encode(String),
}

/// The architecture as written in the metadata (mirror of [`PolicyArch`], which is not serialisable).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArchMeta {
    obs_dim: usize,
    #[serde(default, skip_serializing_if = "is_raw")]
    features: InputFeatures,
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
    layout.check_params(params)?;
    let encode = |e: serde_json::Error| ExportError::Encode(e.to_string());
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
        serde_json::to_string(&OBS_NAMES).map_err(encode)?,
    );
    metadata.insert(
        "action".to_string(),
        serde_json::to_string(&action_scales(robot)).map_err(encode)?,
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
    let views = bytes
        .iter()
        .map(|(name, shape, data)| {
            safetensors::tensor::TensorView::new(Dtype::F32, shape.clone(), data)
                .map(|v| (name.as_str(), v))
                .map_err(|e| ExportError::Encode(e.to_string()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::serialize(views, Some(metadata)).map_err(|e| ExportError::Encode(e.to_string()))
}

/// Writes the policy file atomically (temporary file, fsync, rename).
pub fn export_policy(
    path: &Path,
    layout: &PolicyLayout,
    params: &[f32],
    robot: &RobotParams,
) -> Result<(), ExportError> {
    use std::io::Write;
    let bytes = policy_to_bytes(layout, params, robot)?;
    let io = |source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
    tmp_name.push(".tmp");
    let tmp = path.with_file_name(tmp_name);
    let mut file = std::fs::File::create(&tmp).map_err(io)?;
    file.write_all(&bytes).map_err(io)?;
    file.sync_all().map_err(io)?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(io)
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

pub fn load_policy(path: &Path) -> Result<ExportedPolicy, ExportError> {
    let bytes = std::fs::read(path).map_err(|source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    policy_from_bytes(&bytes, path)
}

/// Decodes a policy file; `origin` names it in errors. Refuses another format or version, a layout whose hash
/// differs from what `shared::policy` derives today, a missing, extra, mis-shaped or non-f32 tensor, and
/// non-finite parameters.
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
    expect("format_version", &FORMAT_VERSION.to_string())?;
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
    let input_len = match arch.features {
        InputFeatures::Raw => arch.obs_dim,
        _ => OBS_NAMES.len(),
    };
    if observation.len() != input_len || action.len() != arch.action_dim {
        return Err(ExportError::Metadata {
            key: "observation",
            got: format!(
                "{} observation and {} action names",
                observation.len(),
                action.len()
            ),
            expected: format!(
                "{input_len} observation values and action_dim {} of `arch`",
                arch.action_dim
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
    use crate::task::OBS_DIM;

    fn arch() -> PolicyArch {
        PolicyArch {
            obs_dim: OBS_DIM,
            features: crate::features::InputFeatures::Raw,
            action_dim: 2,
            hidden: vec![8, 4],
            batch_norm: true,
            bn_eps: 1e-3,
            log_std_min: -20.0,
            log_std_max: 2.0,
        }
    }

    fn some_params(layout: &PolicyLayout) -> Vec<f32> {
        (0..layout.len).map(|i| (i as f32 * 0.37).sin()).collect()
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
    fn an_egocentric_policy_keeps_its_features_through_the_file() {
        use crate::features::{EGOCENTRIC_DIM, InputFeatures};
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
        // The same tensors under a raw layout are another policy: refused by width, not run wrongly.
        assert!(
            PolicyLayout::new(PolicyArch {
                obs_dim: OBS_DIM,
                ..layout.arch.clone()
            })
            .is_err()
        );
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

    /// The same tensors with another metadata map.
    fn rewrite_metadata(bytes: &[u8], metadata: HashMap<String, String>) -> Vec<u8> {
        let file = SafeTensors::deserialize(bytes).unwrap();
        let tensors: Vec<(String, safetensors::tensor::TensorView<'_>)> = file.tensors();
        safetensors::serialize(tensors, Some(metadata)).unwrap()
    }
}
