//! For `pipeline_processes`: an agent that acts exactly as `actor-proc` does, so the serial in-process loop can be compared bit for bit
//! with the three-process pipeline.
//!
//! `actor-proc` runs `shared::policy` on the published eval-mode parameters and draws its noise with
//! `fill_standard_normal` from its own ChaCha8 generator, `seed_from_u64(seed)`. The learner's actor network
//! computes the same function with other kernels, so its actions may differ in the last bits, and the loop
//! draws from another stream. [`ActorMirror`] wraps any agent: updates and state go to the agent, actions are
//! computed the way the actor process computes them, from the parameters the learner would publish after the
//! last update and from a generator seeded as the actor's is.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shared::policy::{Policy, PolicyLayout, fill_standard_normal};

use learner_proc::agent::{Agent, AgentError, BatchRef, StateVisitor, UpdateStats};

pub struct ActorMirror<A: Agent> {
    inner: A,
    policy: Policy,
    params: Vec<f32>,
    rng: ChaCha8Rng,
    noise: Vec<f32>,
}

impl<A: Agent> ActorMirror<A> {
    /// `actor_seed`: the `--seed` the actor process is started with.
    pub fn new(inner: A, actor_seed: u64) -> Self {
        let layout = inner.policy_layout().clone();
        let mut params = vec![0.0; layout.len];
        inner.write_actor_params(&mut params);
        let action_dim = layout.arch.action_dim;
        Self {
            inner,
            policy: Policy::new(layout, 1),
            params,
            rng: ChaCha8Rng::seed_from_u64(actor_seed),
            noise: vec![0.0; action_dim],
        }
    }
}

impl<A: Agent> Agent for ActorMirror<A> {
    fn act(
        &mut self,
        obs: &[f32],
        out: &mut [f32],
        deterministic: bool,
        _loop_rng: &mut ChaCha8Rng,
    ) -> Result<(), AgentError> {
        let noise = if deterministic {
            None
        } else {
            fill_standard_normal(&mut self.rng, &mut self.noise);
            Some(self.noise.as_slice())
        };
        self.policy
            .act(&self.params, obs, 1, noise, out)
            .map_err(|e| AgentError::Config {
                key: "obs",
                value: format!("{obs:?}"),
                why: if e.to_string().contains("finite") {
                    "non-finite observation"
                } else {
                    "policy inference failed"
                },
            })
    }

    fn update(&mut self, batch: &BatchRef<'_>) -> Result<UpdateStats, AgentError> {
        let stats = self.inner.update(batch)?;
        self.inner.write_actor_params(&mut self.params);
        Ok(stats)
    }

    fn set_schedule(&mut self, at: shared::config::ScheduleAt) {
        self.inner.set_schedule(at)
    }

    fn policy_layout(&self) -> &PolicyLayout {
        self.inner.policy_layout()
    }

    fn write_actor_params(&self, out: &mut [f32]) {
        self.inner.write_actor_params(out)
    }

    fn visit_state(&mut self, visitor: &mut dyn StateVisitor) {
        self.inner.visit_state(visitor);
        self.inner.write_actor_params(&mut self.params);
    }

    fn n_updates(&self) -> u64 {
        self.inner.n_updates()
    }

    fn actor_changes_within(&self, updates: u64) -> bool {
        self.inner.actor_changes_within(updates)
    }
}
