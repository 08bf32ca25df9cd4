//! Reads a policy exported by the learner (`maneuvernet-policy` safetensors: every tensor of the layout under
//! its name, the architecture and layout hash in the metadata), so the actor can drive without a learner.
//!
//! The architecture comes from the file; the layout derived from it today must hash to the file's
//! `layout_hash`, or the file was written by another version of the network code and is refused.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use safetensors::{Dtype, SafeTensors};
use serde::Deserialize;
use shared::policy::{PolicyArch, PolicyLayout};

const FORMAT_NAME: &str = "maneuvernet-policy";
const FORMAT_VERSION: &str = "1";

/// The `arch` metadata entry.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ArchMeta {
    obs_dim: usize,
    action_dim: usize,
    hidden: Vec<usize>,
    batch_norm: bool,
    bn_eps: f32,
    log_std_min: f32,
    log_std_max: f32,
}

/// The layout and flat parameters of a policy file.
pub fn load(path: &Path) -> Result<(PolicyLayout, Vec<f32>)> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("cannot read policy file {}", path.display()))?;
    decode(&bytes).with_context(|| format!("policy file {}", path.display()))
}

fn decode(bytes: &[u8]) -> Result<(PolicyLayout, Vec<f32>)> {
    let (_, header) = SafeTensors::read_metadata(bytes).context("not a safetensors file")?;
    let metadata: HashMap<String, String> = header.metadata().clone().unwrap_or_default();
    let get = |key: &str| {
        metadata
            .get(key)
            .map(String::as_str)
            .with_context(|| format!("metadata `{key}` absent"))
    };
    for (key, expected) in [("format", FORMAT_NAME), ("format_version", FORMAT_VERSION)] {
        let got = get(key)?;
        if got != expected {
            bail!("metadata `{key}` is {got:?}, expected {expected:?}");
        }
    }
    let arch: ArchMeta =
        serde_json::from_str(get("arch")?).context("metadata `arch` is not valid JSON")?;
    let layout = PolicyLayout::new(PolicyArch {
        obs_dim: arch.obs_dim,
        action_dim: arch.action_dim,
        hidden: arch.hidden,
        batch_norm: arch.batch_norm,
        bn_eps: arch.bn_eps,
        log_std_min: arch.log_std_min,
        log_std_max: arch.log_std_max,
    })?;
    let expected_hash = format!("{:#018x}", layout.hash);
    let file_hash = get("layout_hash")?;
    if file_hash != expected_hash {
        bail!(
            "metadata `layout_hash` is {file_hash}, this build derives {expected_hash} from the file's arch"
        );
    }
    let tensors = SafeTensors::deserialize(bytes).context("unreadable tensors")?;
    let mut params = vec![0.0f32; layout.len];
    for spec in &layout.tensors {
        let view = tensors
            .tensor(&spec.name)
            .with_context(|| format!("tensor `{}` absent", spec.name))?;
        if view.dtype() != Dtype::F32 || view.shape() != spec.shape.as_slice() {
            bail!(
                "tensor `{}` is {:?} {:?}, the layout needs F32 {:?}",
                spec.name,
                view.dtype(),
                view.shape(),
                spec.shape
            );
        }
        let dst = &mut params[spec.offset..spec.offset + spec.len()];
        for (value, chunk) in dst.iter_mut().zip(view.data().chunks_exact(4)) {
            *value = f32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
        }
    }
    if tensors.len() != layout.tensors.len() {
        let extra: Vec<&str> = tensors
            .names()
            .into_iter()
            .filter(|n| layout.tensor(n).is_none())
            .collect();
        bail!("tensors the layout does not have: {extra:?}");
    }
    layout.check_params(&params)?;
    Ok((layout, params))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(hash_override: Option<&str>) -> (Vec<u8>, PolicyLayout, Vec<f32>) {
        let arch_json = r#"{"obs_dim":14,"action_dim":2,"hidden":[4],"batch_norm":false,"bn_eps":0.001,"log_std_min":-20.0,"log_std_max":2.0}"#;
        let layout = PolicyLayout::new(PolicyArch {
            obs_dim: 14,
            action_dim: 2,
            hidden: vec![4],
            batch_norm: false,
            bn_eps: 1e-3,
            log_std_min: -20.0,
            log_std_max: 2.0,
        })
        .unwrap();
        let params: Vec<f32> = (0..layout.len).map(|i| i as f32 * 0.01).collect();
        let data: Vec<Vec<u8>> = layout
            .tensors
            .iter()
            .map(|t| {
                params[t.offset..t.offset + t.len()]
                    .iter()
                    .flat_map(|v| v.to_le_bytes())
                    .collect()
            })
            .collect();
        let views: Vec<(&str, safetensors::tensor::TensorView)> = layout
            .tensors
            .iter()
            .zip(&data)
            .map(|(t, d)| {
                (
                    t.name.as_str(),
                    safetensors::tensor::TensorView::new(Dtype::F32, t.shape.clone(), d).unwrap(),
                )
            })
            .collect();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT_NAME.to_string());
        meta.insert("format_version".to_string(), FORMAT_VERSION.to_string());
        meta.insert("arch".to_string(), arch_json.to_string());
        let hash = format!("{:#018x}", layout.hash);
        meta.insert(
            "layout_hash".to_string(),
            hash_override.unwrap_or(&hash).to_string(),
        );
        (
            safetensors::serialize(views, Some(meta)).unwrap(),
            layout,
            params,
        )
    }

    #[test]
    fn a_policy_file_round_trips() {
        let (bytes, layout, params) = file(None);
        let (got_layout, got_params) = decode(&bytes).unwrap();
        assert_eq!(got_layout, layout);
        assert_eq!(got_params, params);
    }

    #[test]
    fn another_layout_hash_is_refused_by_name() {
        let (bytes, _, _) = file(Some("0x0000000000000001"));
        let err = format!("{:#}", decode(&bytes).unwrap_err());
        assert!(
            err.contains("layout_hash") && err.contains("0x0000000000000001"),
            "{err}"
        );
    }
}
