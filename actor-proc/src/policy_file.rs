//! Reads a policy exported by the learner, so the actor can drive without a learner. The format and its checks
//! (format version, layout hash, every tensor's name, shape and dtype, finite parameters) live in
//! [`shared::policy_file`], beside the writer.

use std::path::Path;

use anyhow::Result;
use shared::policy::PolicyLayout;

/// The layout and flat parameters of a policy file.
pub fn load(path: &Path) -> Result<(PolicyLayout, Vec<f32>)> {
    let policy = shared::policy_file::load_policy(path)?;
    Ok((policy.layout, policy.params))
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::policy::PolicyArch;
    use shared::robot::RobotParams;

    fn file(dir: &Path) -> (std::path::PathBuf, PolicyLayout, Vec<f32>) {
        let layout = PolicyLayout::new(PolicyArch {
            obs_dim: 14,
            observation: Some(shared::observation::ObservationLayout::paper()),
            features: shared::features::InputFeatures::Raw,
            action_dim: 2,
            hidden: vec![4],
            batch_norm: false,
            bn_eps: 1e-3,
            log_std_min: -20.0,
            log_std_max: 2.0,
        })
        .unwrap();
        let params: Vec<f32> = (0..layout.len).map(|i| i as f32 * 0.01).collect();
        let path = dir.join("policy.safetensors");
        shared::policy_file::export_policy(&path, &layout, &params, &RobotParams::default())
            .unwrap();
        (path, layout, params)
    }

    fn temp_dir(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("actor-policy-file-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_policy_file_round_trips() {
        let dir = temp_dir("round-trip");
        let (path, layout, params) = file(&dir);
        let (got_layout, got_params) = load(&path).unwrap();
        assert_eq!(got_layout, layout);
        assert_eq!(got_params, params);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_missing_file_is_refused_by_name() {
        let err = format!(
            "{:#}",
            load(Path::new("no-such-policy.safetensors")).unwrap_err()
        );
        assert!(err.contains("no-such-policy.safetensors"), "{err}");
    }
}
