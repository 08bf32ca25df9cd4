//! The minibatch, the one type replay sampling fills and every algorithm's update reads: owned ([`Batch`],
//! preallocated once and refilled in place) and borrowed ([`BatchRef`], what `update` takes, so callers with
//! their own storage need not copy). It sits below both the replay buffer and the agents so neither imports
//! the other.

use shared::robot::ACTION_DIM;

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

/// A minibatch in row-major layout, preallocated once per batch size and refilled in place by sampling.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    pub size: usize,
    /// size * obs_dim
    pub obs: Vec<f32>,
    /// size * ACTION_DIM
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    /// size * obs_dim
    pub next_obs: Vec<f32>,
    /// 1.0 where the transition terminated (no bootstrap), else 0.0. Truncation is not termination.
    pub terminated: Vec<f32>,
}

impl Batch {
    /// A batch of `size` rows of observations of `obs_dim` values.
    pub fn new(size: usize, obs_dim: usize) -> Self {
        Self {
            size,
            obs: vec![0.0; size * obs_dim],
            actions: vec![0.0; size * ACTION_DIM],
            rewards: vec![0.0; size],
            next_obs: vec![0.0; size * obs_dim],
            terminated: vec![0.0; size],
        }
    }
}

impl Batch {
    /// The borrowed view the agents' `update` takes.
    pub fn view(&self) -> BatchRef<'_> {
        BatchRef {
            size: self.size,
            obs: &self.obs,
            actions: &self.actions,
            rewards: &self.rewards,
            next_obs: &self.next_obs,
            terminated: &self.terminated,
        }
    }
}
