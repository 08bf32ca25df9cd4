//! The learner's memory, planned before anything large is allocated: a run whose replay buffer, networks and
//! checkpoint cannot fit in the memory the machine has left is refused at start, naming the key to lower, the
//! bytes it needs and the limit, instead of being killed hours later by the kernel or ending in an allocation
//! abort at its final checkpoint.
//!
//! What is counted (all of it allocated once, at start or at a checkpoint):
//! - the replay buffer at full capacity, [`replay_slot_bytes`] per slot (146 B for the paper's observation);
//! - the networks: every parameter with its gradient and two Adam moments (SAC's target critics, the
//!   batch-normalisation statistics), from the config's widths;
//! - what one gradient step needs per batch row: the minibatch, the activations and gradients of every layer
//!   of the actor and the critics (CrossQ's critics see the joint batch `[s; s']`, twice the rows), the input
//!   features and the step's scratch;
//! - a checkpoint: its tensors are copies of the filled part of the ring (at most the whole buffer) and of the
//!   networks' state, and reading one back on resume holds the file's bytes beside the decoded tensors, so
//!   twice that.
//!
//! The limit is the smaller of `MemAvailable` in `/proc/meminfo` and, in a cgroup with a memory limit (a
//! container, a systemd slice), what is left under it (`memory.max - memory.current` for cgroup v2 and every
//! ancestor, `memory.limit_in_bytes - memory.usage_in_bytes` for v1). Where neither can be read (not Linux),
//! nothing is refused. The allocations themselves are fallible too (see [`try_zeroed`]): a plan that
//! under-counts ends in an error naming the key, never in an abort.

use std::path::{Path, PathBuf};

use shared::config::{Algo, Config};
use shared::robot::ACTION_DIM;

/// Bytes of one replay slot for observations of `obs_dim` values: obs, next_obs, action and reward as f32, the
/// two flags, the episode bookkeeping (u32 start and length) and the sequence number (u64).
pub fn replay_slot_bytes(obs_dim: usize) -> u64 {
    ((2 * obs_dim + ACTION_DIM + 2) * 4 + 2 + 4 + 4 + 8) as u64
}

/// A vector of `len` zeros, or an error instead of an abort when the memory is not there.
pub fn try_zeroed<T: Clone + Default>(
    len: usize,
) -> Result<Vec<T>, std::collections::TryReserveError> {
    let mut v = Vec::new();
    v.try_reserve_exact(len)?;
    v.resize(len, T::default());
    Ok(v)
}

/// What a run's learner needs, in bytes, by part.
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryPlan {
    pub buffer_size: usize,
    pub batch_size: usize,
    pub replay: u64,
    pub networks: u64,
    /// Per batch row, times the batch size.
    pub batch: u64,
    /// Held while a checkpoint of a full buffer is written or read back.
    pub checkpoint: u64,
}

/// The limit a plan is checked against, and where it was read.
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryLimit {
    pub bytes: u64,
    pub source: String,
}

#[derive(Debug, thiserror::Error)]
pub enum MemoryError {
    #[error(
        "config key `{key}` = {value}: the learner would need {need} ({replay} for the replay buffer, {networks} \
         for the networks and their Adam state, {batch} for batches of learner.batch_size = {batch_size}, \
         {checkpoint} to write or read back a checkpoint of the full buffer), but only {limit} is available \
         ({origin}); {advice}"
    )]
    DoesNotFit {
        key: &'static str,
        value: usize,
        need: Bytes,
        replay: Bytes,
        networks: Bytes,
        batch: Bytes,
        batch_size: usize,
        checkpoint: Bytes,
        limit: Bytes,
        origin: String,
        /// The largest value of `key` that fits with the rest as configured (0: none does).
        fits: usize,
        advice: String,
    },
}

/// A byte count shown with its unit (GB = 1e9 B) and exactly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bytes(pub u64);

impl std::fmt::Display for Bytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let b = self.0 as f64;
        let (value, unit) = if b >= 1e9 {
            (b / 1e9, "GB")
        } else if b >= 1e6 {
            (b / 1e6, "MB")
        } else {
            (b / 1e3, "kB")
        };
        write!(f, "{value:.2} {unit} ({} B)", self.0)
    }
}

/// f32 values per row of one multi-layer perceptron's forward and backward buffers (`nn::mlp`): the input (and
/// its normalised copy), every hidden layer's activation (and its normalised copy), the output, two gradient
/// buffers of the widest layer and the input's gradient.
fn mlp_row_floats(input: usize, hidden: &[usize], output: usize, batch_norm: bool) -> u64 {
    let bn = 1 + batch_norm as usize;
    let widest = hidden
        .iter()
        .copied()
        .chain([input, output])
        .max()
        .unwrap_or(0);
    (hidden.iter().sum::<usize>() * bn + input * bn + output + 2 * widest + input) as u64
}

/// Parameters of a perceptron (weights and biases), plus 4 statistics per width with batch normalisation.
fn mlp_params(input: usize, hidden: &[usize], output: usize, batch_norm: bool) -> u64 {
    let mut n = 0;
    let mut fan_in = input;
    for &w in hidden.iter().chain([&output]) {
        n += fan_in * w + w;
        fan_in = w;
    }
    if batch_norm {
        // Scale, bias, running mean and variance of the input and of every hidden layer, plus the
        // renormalisation's correction buffers.
        n += 8 * (input + hidden.iter().sum::<usize>());
    }
    n as u64
}

impl MemoryPlan {
    /// The plan of a run of `config`.
    pub fn of(config: &Config) -> Self {
        let l = &config.learner;
        let obs = config.task.observation.len();
        let input = l.input_features.dim(&config.task.observation);
        let (section_actor, actor_layers, critic_width, critic_layers, n_critics) = match l.algo {
            Algo::CrossQ => (
                l.crossq.actor_width,
                l.crossq.actor_layers,
                l.crossq.critic_width,
                l.crossq.critic_layers,
                l.crossq.n_critics,
            ),
            Algo::Sac => (
                l.sac.actor_width,
                l.sac.actor_layers,
                l.sac.critic_width,
                l.sac.critic_layers,
                l.sac.n_critics,
            ),
        };
        let crossq = l.algo == Algo::CrossQ;
        let actor_hidden = vec![section_actor; actor_layers];
        let critic_hidden = vec![critic_width; critic_layers];
        let critic_in = input + ACTION_DIM;
        let actor_params = mlp_params(input, &actor_hidden, 2 * ACTION_DIM, crossq);
        let critic_params = mlp_params(critic_in, &critic_hidden, 1, crossq) * n_critics as u64;
        // Value, gradient and two Adam moments per parameter; SAC's target critics are networks of their own,
        // built as the critics are.
        let critic_copies = if crossq { 1 } else { 2 };
        // And 1 MB for the small allocations around them (layouts, names, per-width scratch).
        let networks = 4 * 4 * (actor_params + critic_copies * critic_params) + (1 << 20);
        // CrossQ's critics run on [s; s'] (two rows per batch row); SAC has critics and target critics.
        let critic_rows = 2 * n_critics as u64;
        let per_row_floats = critic_rows * mlp_row_floats(critic_in, &critic_hidden, 1, crossq)
            + mlp_row_floats(input, &actor_hidden, 2 * ACTION_DIM, crossq)
            // The actor's noise, pre-squash and squashed actions, log-probabilities and head gradient.
            + (5 * ACTION_DIM + 1) as u64
            // The critic step's targets and gradients, the actor step's scratch (argmin as usize).
            + 2 * n_critics as u64 * 2 + 3 * n_critics as u64 + (ACTION_DIM + 3 + 2) as u64
            // The input features of s and s', HER's slot list.
            + 2 * input as u64 + 2
            // The minibatch itself.
            + (2 * obs + ACTION_DIM + 2) as u64;
        let replay = l.buffer_size as u64 * replay_slot_bytes(obs);
        let batch = l.batch_size as u64 * per_row_floats * 4;
        let checkpoint_state = replay + networks * 3 / 4;
        Self {
            buffer_size: l.buffer_size,
            batch_size: l.batch_size,
            replay,
            networks,
            batch,
            checkpoint: 2 * checkpoint_state,
        }
    }

    pub fn total(&self) -> u64 {
        self.replay + self.networks + self.batch + self.checkpoint
    }

    /// Refuses the plan when it does not fit `limit`, naming the key whose memory dominates (the buffer's or
    /// the batch's) and the largest value of it that would fit.
    pub fn check(&self, limit: &MemoryLimit) -> Result<(), MemoryError> {
        let need = self.total();
        if need <= limit.bytes {
            return Ok(());
        }
        // The replay buffer counts once in itself and twice in a checkpoint; the batch once.
        let per_slot = 3 * self.replay / self.buffer_size.max(1) as u64;
        let per_row = self.batch / self.batch_size.max(1) as u64;
        let (key, value, others, unit) = if self.batch > 3 * self.replay {
            (
                "learner.batch_size",
                self.batch_size,
                need - self.batch,
                per_row,
            )
        } else {
            (
                "learner.buffer_size",
                self.buffer_size,
                need - 3 * self.replay,
                per_slot,
            )
        };
        let fits = (limit.bytes.saturating_sub(others) / unit.max(1)) as usize;
        let advice = if fits > 0 {
            format!("lower `{key}` to at most {fits}")
        } else {
            format!(
                "lower learner.buffer_size and learner.batch_size: no value of `{key}` alone fits beside the rest"
            )
        };
        Err(MemoryError::DoesNotFit {
            key,
            value,
            need: Bytes(need),
            replay: Bytes(self.replay),
            networks: Bytes(self.networks),
            batch: Bytes(self.batch),
            batch_size: self.batch_size,
            checkpoint: Bytes(self.checkpoint),
            limit: Bytes(limit.bytes),
            origin: limit.source.clone(),
            fits,
            advice,
        })
    }
}

/// The memory this process may still use: `MemAvailable`, or less under a cgroup's limit. None where neither is
/// readable.
pub fn available() -> Option<MemoryLimit> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok();
    let mem_available = meminfo
        .as_deref()
        .and_then(parse_mem_available)
        .map(|bytes| MemoryLimit {
            bytes,
            source: "MemAvailable in /proc/meminfo".into(),
        });
    let cgroup = std::fs::read_to_string("/proc/self/cgroup")
        .ok()
        .and_then(|text| cgroup_left(&text, Path::new("/sys/fs/cgroup")));
    match (mem_available, cgroup) {
        (Some(m), Some(c)) if c.bytes < m.bytes => Some(c),
        (Some(m), _) => Some(m),
        (None, c) => c,
    }
}

/// `MemAvailable` of `/proc/meminfo`, in bytes.
fn parse_mem_available(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

fn read_u64(path: &Path) -> Option<u64> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// What is left under the tightest memory limit of the cgroups in `proc_self_cgroup` (the text of
/// `/proc/self/cgroup`), mounted under `root`.
fn cgroup_left(proc_self_cgroup: &str, root: &Path) -> Option<MemoryLimit> {
    let mut best: Option<MemoryLimit> = None;
    let mut consider = |limit_file: PathBuf, usage_file: PathBuf| {
        // "max" (v2) or a huge number (v1, no limit) does not parse or exceeds any machine: no limit.
        let (Some(limit), Some(usage)) = (read_u64(&limit_file), read_u64(&usage_file)) else {
            return;
        };
        if limit >= 1 << 60 {
            return;
        }
        let left = limit.saturating_sub(usage);
        if best.as_ref().is_none_or(|b| left < b.bytes) {
            best = Some(MemoryLimit {
                bytes: left,
                source: format!(
                    "the cgroup limit {} = {limit} minus {} = {usage}",
                    limit_file.display(),
                    usage_file.display()
                ),
            });
        }
    };
    for line in proc_self_cgroup.lines() {
        let mut parts = line.splitn(3, ':');
        let (Some(_), Some(controllers), Some(path)) = (parts.next(), parts.next(), parts.next())
        else {
            continue;
        };
        let relative = path.trim_start_matches('/');
        if controllers.is_empty() {
            // cgroup v2: the process's group and every ancestor up to the root.
            let mut dir = root.join(relative);
            loop {
                consider(dir.join("memory.max"), dir.join("memory.current"));
                if dir == root || !dir.pop() || !dir.starts_with(root) {
                    break;
                }
            }
        } else if controllers.split(',').any(|c| c == "memory") {
            let dir = root.join("memory").join(relative);
            consider(
                dir.join("memory.limit_in_bytes"),
                dir.join("memory.usage_in_bytes"),
            );
        }
    }
    best
}

/// Refuses `config` when its learner does not fit the memory this machine has left (see the module doc).
pub fn check(config: &Config) -> Result<MemoryPlan, MemoryError> {
    let plan = MemoryPlan::of(config);
    if let Some(limit) = available() {
        plan.check(&limit)?;
    }
    Ok(plan)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(buffer_size: usize, batch_size: usize) -> Config {
        let mut c = Config::default();
        c.learner.buffer_size = buffer_size;
        c.learner.batch_size = batch_size;
        c
    }

    #[test]
    fn a_buffer_too_large_for_the_limit_is_refused_naming_the_key_the_bytes_and_the_limit() {
        let limit = MemoryLimit {
            bytes: 24_000_000_000,
            source: "MemAvailable in /proc/meminfo".into(),
        };
        let plan = MemoryPlan::of(&config(400_000_000, 256));
        assert_eq!(plan.replay, 400_000_000 * 146);
        let e = plan.check(&limit).unwrap_err().to_string();
        assert!(
            e.starts_with("config key `learner.buffer_size` = 400000000"),
            "{e}"
        );
        assert!(
            e.contains("58.40 GB (58400000000 B) for the replay buffer"),
            "{e}"
        );
        assert!(
            e.contains("24.00 GB (24000000000 B) is available (MemAvailable"),
            "{e}"
        );
        // The largest buffer it names does fit.
        let MemoryError::DoesNotFit { fits, .. } = plan.check(&limit).unwrap_err();
        assert!(MemoryPlan::of(&config(fits, 256)).check(&limit).is_ok());
        assert!(
            MemoryPlan::of(&config(fits + 1000, 256))
                .check(&limit)
                .is_err()
        );
        // The default run fits a small machine.
        MemoryPlan::of(&Config::default())
            .check(&MemoryLimit {
                bytes: 2_000_000_000,
                ..limit.clone()
            })
            .unwrap();
    }

    #[test]
    fn a_huge_batch_is_refused_by_its_own_key() {
        let limit = MemoryLimit {
            bytes: 8_000_000_000,
            source: "test".into(),
        };
        let e = MemoryPlan::of(&config(100_000_000, 50_000_000))
            .check(&limit)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("config key `learner.batch_size` = 50000000"),
            "{e}"
        );
    }

    #[test]
    fn the_limit_is_the_tightest_cgroup_and_meminfo_is_parsed() {
        assert_eq!(
            parse_mem_available("MemTotal: 100 kB\nMemAvailable:   2048 kB\n"),
            Some(2 * 1024 * 1024)
        );
        let root = std::env::temp_dir().join(format!("mnv-cgroup-{}", std::process::id()));
        let group = root.join("user.slice/run.scope");
        std::fs::create_dir_all(&group).unwrap();
        std::fs::write(root.join("user.slice/memory.max"), "3000\n").unwrap();
        std::fs::write(root.join("user.slice/memory.current"), "1000\n").unwrap();
        std::fs::write(group.join("memory.max"), "max\n").unwrap();
        std::fs::write(group.join("memory.current"), "500\n").unwrap();
        let left = cgroup_left("0::/user.slice/run.scope\n", &root).unwrap();
        assert_eq!(left.bytes, 2000);
        assert!(
            left.source.contains("user.slice/memory.max = 3000"),
            "{}",
            left.source
        );
        let v1 = root.join("memory/job");
        std::fs::create_dir_all(&v1).unwrap();
        std::fs::write(v1.join("memory.limit_in_bytes"), "1500").unwrap();
        std::fs::write(v1.join("memory.usage_in_bytes"), "1000").unwrap();
        assert_eq!(cgroup_left("4:memory:/job\n", &root).unwrap().bytes, 500);
        assert!(cgroup_left("4:cpu:/job\n", &root).is_none());
        std::fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn an_impossible_allocation_is_an_error() {
        assert!(try_zeroed::<f32>(usize::MAX / 2).is_err());
        assert_eq!(try_zeroed::<u8>(3).unwrap(), vec![0, 0, 0]);
    }
}
