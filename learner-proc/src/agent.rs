//! What every learning algorithm offers the training loop and the checkpoints.
//!
//! The training loop only needs to act, to update from a batch and to publish the actor's weights; checkpoints
//! need every piece of mutable state by name. Keeping both behind [`Agent`] lets CrossQ and SAC share one loop.

use rand_chacha::ChaCha8Rng;

pub use crate::batch::BatchRef;
pub use crate::nn::state::{StateVisitor, visit_chacha};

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
    /// The critics' learning rate of this step (the configured one times the schedule's factor).
    pub learning_rate: f32,
    /// The temperature's target entropy of this step (the schedule's, when it falls).
    pub target_entropy: f32,
    pub actor_updated: bool,
    /// Gradient steps done so far, this one included.
    pub n_updates: u64,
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
    #[error(transparent)]
    InvalidConfig(#[from] shared::Error),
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
    /// The run's schedules for the steps that follow (`shared::config::Schedules`): the configured learning
    /// rates of actor and critics scaled by `at.lr_scale` (the temperature's stays as configured), and the
    /// temperature's target entropy.
    fn set_schedule(&mut self, at: shared::config::ScheduleAt);
    /// Whether any of the next `updates` gradient steps changes what [`Agent::write_actor_params`] writes.
    /// In lockstep the learner grants the next env step before updates that do not: their actions come from
    /// the same parameters either way, so the sim and the actor work while the critics learn. The default, true,
    /// is always safe.
    fn actor_changes_within(&self, updates: u64) -> bool {
        updates > 0
    }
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
