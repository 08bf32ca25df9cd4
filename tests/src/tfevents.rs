//! Reads a directory's TensorBoard event files back with TensorBoard's own Python readers
//! (`read_tfevents.py` beside this file), for the learner's tests and the pipeline's: the test fails, saying so,
//! when the `tensorboard` package is missing.

use std::path::Path;
use std::process::Command;

/// The tags every run writes (once an episode ended and an actor update was made), spelt out here rather than
/// taken from the writer, so that a renamed tag fails the tests.
pub const TAGS: [&str; 10] = [
    "rollout/success_rate",
    "rollout/ep_rew_mean",
    "rollout/ep_len_mean",
    "rollout/final_distance",
    "train/critic_loss",
    "train/actor_loss",
    "train/ent_coef",
    "train/entropy",
    "time/updates_per_s",
    "time/env_steps_per_s",
];

/// What `read_tfevents.py` printed: `files` (per file: `name`, `records`, `file_version`, `session_starts`),
/// `file_version` and `scalars` (tag -> `[[step, value, wall_time], ...]`).
pub fn read_back(dir: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/read_tfevents.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(dir)
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run python3 ({e}): TensorBoard's reader needs Python 3 and `pip install tensorboard`")
        });
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.code() != Some(3),
        "TensorBoard's Python reader is not installed: pip install tensorboard ({stderr})"
    );
    assert!(
        out.status.success(),
        "TensorBoard's reader failed on {}: {stderr}",
        dir.display()
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{}: not JSON ({e}): {}",
            script.display(),
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// The `(step, value)` points of `tag`.
pub fn points(read: &serde_json::Value, tag: &str) -> Vec<(u64, f32)> {
    read["scalars"][tag]
        .as_array()
        .unwrap_or_else(|| panic!("no tag {tag} in {}", read["scalars"]))
        .iter()
        .map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap() as f32))
        .collect()
}
