//! What every learning algorithm offers the training loop and the checkpoints.
//!
//! The training loop only needs to act, to update from a batch and to publish the actor's weights; checkpoints
//! need every piece of mutable state by name. Keeping both behind [`Agent`] lets CrossQ and SAC share one loop.

use rand_chacha::ChaCha8Rng;

/// A minibatch of transitions, borrowed, row-major: `obs` and `next_obs` are `size * obs_dim`, `actions` is
/// `size * action_dim`, `rewards` and `terminated` (0 or 1) are `size` long.
#[derive(Clone, Copy, Debug)]
pub struct BatchRef<'a> {
    pub size: usize,
    pub obs: &'a [f32],
    pub actions: &'a [f32],
    pub rewards: &'a [f32],
    pub next_obs: &'a [f32],
    pub terminated: &'a [f32],
}

/// What one gradient step measured. Actor and temperature figures are those of the last actor update
/// (`actor_updated` says whether this step made one).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    pub critic_loss: f32,
    pub actor_loss: f32,
    pub alpha_loss: f32,
    pub alpha: f32,
    /// -mean(log_prob) of the actor's actions in the last actor update.
    pub entropy: f32,
    pub mean_q: f32,
    pub actor_updated: bool,
    /// Gradient steps done so far, this one included.
    pub n_updates: u64,
}

/// Receives every piece of an agent's state by name: once to save it (read the slices), once to restore it
/// (write into them). Names are stable across runs of the same configuration.
pub trait StateVisitor {
    fn tensor(&mut self, name: &str, data: &mut [f32]);
    fn counter(&mut self, name: &str, value: &mut u64);
}

/// Errors an agent reports instead of poisoning its state.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("batch field `{field}` has {got} values, expected {expected} (batch size {size})")]
    BatchShape {
        field: &'static str,
        got: usize,
        expected: usize,
        size: usize,
    },
    #[error("batch size {got} does not match the agent's preallocated batch size {expected}")]
    BatchSize { got: usize, expected: usize },
    #[error("batch field `{field}` holds a non-finite value {value} at index {index}")]
    NonFinite {
        field: &'static str,
        index: usize,
        value: f32,
    },
    #[error("observation has {got} values, expected {expected}")]
    ObsShape { got: usize, expected: usize },
    #[error("update produced a non-finite {what}; state left as before the step where possible")]
    Diverged { what: &'static str },
    #[error("invalid parameter `{key}` = {value}: {why}")]
    Config {
        key: &'static str,
        value: String,
        why: &'static str,
    },
}

/// A learning algorithm as the training loop sees it.
pub trait Agent {
    /// Action for one observation (`obs_dim` values) into `out` (`action_dim` values, in [-1, 1]):
    /// tanh(mean) when `deterministic`, otherwise a sample of the squashed Gaussian. The actor runs in eval mode.
    fn act(
        &mut self,
        obs: &[f32],
        out: &mut [f32],
        deterministic: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<(), AgentError>;
    /// One gradient step (critics, then actor and temperature when the policy delay says so).
    fn update(&mut self, batch: &BatchRef<'_>) -> Result<UpdateStats, AgentError>;
    /// The layout of the flat actor parameter vector, as `shared::policy` reads it.
    fn policy_layout(&self) -> &shared::policy::PolicyLayout;
    /// Writes the actor's parameters (weights and eval-mode statistics) into `out` following [`Agent::policy_layout`].
    fn write_actor_params(&self, out: &mut [f32]);
    /// Visits every tensor and counter of the agent's state (weights, normalisation statistics and step counters,
    /// Adam moments and steps, log_alpha, update counter, RNG state).
    fn visit_state(&mut self, visitor: &mut dyn StateVisitor);
    /// Gradient steps done so far.
    fn n_updates(&self) -> u64;
    /// Whether any of the next `updates` gradient steps changes what [`Agent::write_actor_params`] writes.
    /// In lockstep the learner grants the next env step before updates that do not: their actions come from
    /// the same parameters either way, so the sim and the actor work while the critics learn. The default, true,
    /// is always safe.
    fn actor_changes_within(&self, updates: u64) -> bool {
        updates > 0
    }
}

/// The policy-delay schedule of SBX shared by CrossQ and SAC: update `n` (counted from 1) steps the actor when
/// `n % policy_delay == 0`. True when one of the `updates` after the first `done` does.
pub fn actor_steps_within(done: u64, updates: u64, policy_delay: u64) -> bool {
    let delay = policy_delay.max(1);
    (done + updates) / delay > done / delay
}

impl BatchRef<'_> {
    /// Checks every field's length against `size` and the dimensions, and that every value is finite.
    pub fn validate(&self, obs_dim: usize, action_dim: usize) -> Result<(), AgentError> {
        let n = self.size;
        let fields: [(&'static str, &[f32], usize); 5] = [
            ("obs", self.obs, n * obs_dim),
            ("actions", self.actions, n * action_dim),
            ("rewards", self.rewards, n),
            ("next_obs", self.next_obs, n * obs_dim),
            ("terminated", self.terminated, n),
        ];
        for (field, data, expected) in fields {
            if data.len() != expected {
                return Err(AgentError::BatchShape {
                    field,
                    got: data.len(),
                    expected,
                    size: n,
                });
            }
            if let Some((index, &value)) = data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(AgentError::NonFinite {
                    field,
                    index,
                    value,
                });
            }
        }
        Ok(())
    }
}

impl<'a> From<&'a crate::replay::Batch> for BatchRef<'a> {
    fn from(b: &'a crate::replay::Batch) -> Self {
        Self {
            size: b.size,
            obs: &b.obs,
            actions: &b.actions,
            rewards: &b.rewards,
            next_obs: &b.next_obs,
            terminated: &b.terminated,
        }
    }
}

/// Visits a ChaCha8 generator's full state (seed, stream, word position) as counters and rebuilds it from
/// what the visitor leaves there, so the same call saves and restores it.
pub fn visit_chacha(name: &str, rng: &mut ChaCha8Rng, v: &mut dyn StateVisitor) {
    use rand::SeedableRng;
    let seed = rng.get_seed();
    let mut words: [u64; 4] =
        std::array::from_fn(|i| u64::from_le_bytes(seed[8 * i..8 * i + 8].try_into().unwrap()));
    for (i, w) in words.iter_mut().enumerate() {
        v.counter(&format!("{name}.seed{i}"), w);
    }
    let mut stream = rng.get_stream();
    v.counter(&format!("{name}.stream"), &mut stream);
    let pos = rng.get_word_pos();
    let (mut lo, mut hi) = (pos as u64, (pos >> 64) as u64);
    v.counter(&format!("{name}.word_pos_lo"), &mut lo);
    v.counter(&format!("{name}.word_pos_hi"), &mut hi);
    let mut bytes = [0u8; 32];
    for (i, w) in words.iter().enumerate() {
        bytes[8 * i..8 * i + 8].copy_from_slice(&w.to_le_bytes());
    }
    *rng = ChaCha8Rng::from_seed(bytes);
    rng.set_stream(stream);
    rng.set_word_pos(u128::from(lo) | (u128::from(hi) << 64));
}

#[cfg(test)]
mod tests {
    use super::actor_steps_within;

    #[test]
    fn the_policy_delay_schedule_counts_updates_from_one() {
        // Delay 3: updates 3, 6, 9, ... step the actor.
        let steps: Vec<bool> = (0..7).map(|done| actor_steps_within(done, 1, 3)).collect();
        assert_eq!(steps, [false, false, true, false, false, true, false]);
        assert!(actor_steps_within(0, 3, 3));
        assert!(!actor_steps_within(3, 2, 3));
        assert!(!actor_steps_within(5, 0, 3));
        // Delay 1 (SAC): every update; 0 is read as 1.
        assert!(actor_steps_within(7, 1, 1));
        assert!(actor_steps_within(7, 1, 0));
    }
}
