//! CrossQ (Bhatt et al. 2024) with SBX 0.20.0's semantics: SAC without target networks, BatchRenorm in actor
//! and critics, and ONE train-mode critic forward pass over the joint batch `[s; s']`, `[a; a']`.
//!
//! Critic step: `a' ~ pi(.|s')` from the actor in eval mode; `Q_k` over the `2B` rows in train mode (the batch
//! statistics of all rows, so the gradient also flows through them); `y = r + (1 - terminated) * gamma *
//! (min_k Q_k(s', a') - alpha * log_prob(a'|s'))` from the second half, held constant; loss
//! `sum_k 0.5 * mean((y - Q_k(s, a))^2)` on the first half. Every `policy_delay`-th update (counted from 1, as
//! SBX's `(n_updates + 1) % policy_delay == 0` before counting) the actor and the temperature step, with the
//! critics in eval mode and their just-updated parameters (see [`crate::sac::actor_step`]).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shared::config::LearnerConfig;
use shared::policy::PolicyLayout;

use crate::agent::{Agent, AgentError, BatchRef, StateVisitor, UpdateStats, visit_chacha};
use crate::nn::Mode;
use crate::nn::actor::{Actor, ActorConfig};
use crate::nn::adam::{Adam, AdamConfig};
use crate::nn::batch_renorm::BatchRenormConfig;
use crate::nn::critic::{CriticConfig, Critics};
use crate::nn::matmul::MatMulConfig;
use crate::nn::mse::half_mse;
use crate::sac::{
    ActorStepBuffers, Temperature, act_with, actor_step, critic_adam_step, min_over_critics,
    validate_common,
};

/// CrossQ's hyperparameters (SPEC §4).
#[derive(Clone, Debug, PartialEq)]
pub struct CrossQParams {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub batch_size: usize,
    pub actor_hidden: Vec<usize>,
    pub critic_hidden: Vec<usize>,
    pub n_critics: usize,
    pub gamma: f32,
    pub critic_adam: AdamConfig,
    pub actor_adam: AdamConfig,
    pub alpha_adam: AdamConfig,
    pub policy_delay: u64,
    pub alpha_init: f32,
    pub target_entropy: f32,
    pub brn: BatchRenormConfig,
    pub log_std_min: f32,
    pub log_std_max: f32,
    pub seed: u64,
    pub matmul: MatMulConfig,
    /// Each critic on its own core (see `nn::critic`), rather than threaded matrix products.
    pub parallel_critics: bool,
}

impl Default for CrossQParams {
    fn default() -> Self {
        Self::from_config(
            &LearnerConfig::default(),
            shared::task::OBS_DIM,
            crate::replay::ACTION_DIM,
        )
    }
}

impl CrossQParams {
    /// The parameters of a run's `learner` section.
    pub fn from_config(l: &LearnerConfig, obs_dim: usize, action_dim: usize) -> Self {
        let c = &l.crossq;
        let adam = AdamConfig::new(
            c.lr as f32,
            c.beta1 as f32,
            c.beta2 as f32,
            c.adam_eps as f32,
        );
        Self {
            obs_dim,
            action_dim,
            batch_size: l.batch_size,
            actor_hidden: vec![c.actor_width; c.actor_layers],
            critic_hidden: vec![c.critic_width; c.critic_layers],
            n_critics: c.n_critics,
            gamma: l.gamma as f32,
            critic_adam: adam,
            actor_adam: adam,
            alpha_adam: AdamConfig {
                beta1: c.alpha_beta1 as f32,
                ..adam
            },
            policy_delay: u64::from(c.policy_delay),
            alpha_init: l.initial_alpha as f32,
            target_entropy: l.target_entropy as f32,
            brn: BatchRenormConfig {
                momentum: c.brn_momentum as f32,
                eps: c.brn_eps as f32,
                r_max: c.brn_r_max as f32,
                d_max: c.brn_d_max as f32,
                warmup_steps: c.brn_warmup_steps,
            },
            log_std_min: l.log_std_min as f32,
            log_std_max: l.log_std_max as f32,
            seed: l.seed,
            matmul: MatMulConfig {
                backend: l.matmul.into(),
                ..MatMulConfig::default()
            },
            parallel_critics: c.n_critics > 1,
        }
    }
}

pub struct CrossQ {
    pub params: CrossQParams,
    pub actor: Actor,
    pub critics: Critics,
    pub temperature: Temperature,
    critic_opt: Adam,
    actor_opt: Adam,
    rng: ChaCha8Rng,
    n_updates: u64,
    y: Vec<f32>,
    /// Per critic: dL/dQ_k over the joint batch, and its loss.
    d_q: Vec<(Vec<f32>, f32)>,
    next_actions: Vec<f32>,
    next_log_prob: Vec<f32>,
    actor_buf: ActorStepBuffers,
    last: UpdateStats,
}

impl CrossQ {
    pub fn new(params: CrossQParams) -> Result<Self, AgentError> {
        validate_common(
            params.batch_size,
            params.n_critics,
            params.policy_delay,
            params.gamma,
            params.alpha_init,
            [&params.actor_hidden, &params.critic_hidden],
        )?;
        let brn = params.brn;
        // Range checks written so that NaN fails them.
        if !(0.0..1.0).contains(&brn.momentum) {
            return Err(AgentError::Config {
                key: "brn_momentum",
                value: brn.momentum.to_string(),
                why: "must be in [0, 1)",
            });
        }
        let eps_ok = brn.eps.is_finite() && brn.eps > 0.0;
        if !eps_ok
            || !(1.0..=f32::MAX).contains(&brn.r_max)
            || !(0.0..=f32::MAX).contains(&brn.d_max)
        {
            return Err(AgentError::Config {
                key: "brn_eps / brn_r_max / brn_d_max",
                value: format!("{} / {} / {}", brn.eps, brn.r_max, brn.d_max),
                why: "need eps > 0, r_max >= 1, d_max >= 0",
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let b = params.batch_size;
        let actor = Actor::new(
            ActorConfig {
                obs_dim: params.obs_dim,
                action_dim: params.action_dim,
                hidden: params.actor_hidden.clone(),
                batch_norm: Some(brn),
                log_std_min: params.log_std_min,
                log_std_max: params.log_std_max,
                max_rows: b,
            },
            params.matmul,
            &mut rng,
        );
        let critics = Critics::new(
            CriticConfig {
                obs_dim: params.obs_dim,
                action_dim: params.action_dim,
                hidden: params.critic_hidden.clone(),
                n_critics: params.n_critics,
                batch_norm: Some(brn),
                max_rows: 2 * b,
                parallel: params.parallel_critics,
            },
            params.matmul,
            &mut rng,
        );
        Ok(Self {
            actor,
            critics,
            temperature: Temperature::new(
                params.alpha_init,
                params.target_entropy,
                params.alpha_adam,
            ),
            critic_opt: Adam::new(params.critic_adam),
            actor_opt: Adam::new(params.actor_adam),
            rng,
            n_updates: 0,
            y: vec![0.0; b],
            d_q: vec![(vec![0.0; 2 * b], 0.0); params.n_critics],
            next_actions: vec![0.0; b * params.action_dim],
            next_log_prob: vec![0.0; b],
            actor_buf: ActorStepBuffers::new(b, params.action_dim, params.n_critics),
            last: UpdateStats::default(),
            params,
        })
    }

    /// The critic step alone (no actor, no counting): returns (critic loss, mean Q(s, a) of the first critic).
    pub fn critic_step(&mut self, batch: &BatchRef<'_>) -> Result<(f32, f32), AgentError> {
        let p = &self.params;
        let b = p.batch_size;
        let alpha = self.temperature.alpha();
        self.actor
            .sample(batch.next_obs, b, Mode::Eval, &mut self.rng);
        self.next_actions.copy_from_slice(self.actor.actions());
        self.next_log_prob.copy_from_slice(self.actor.log_probs());
        self.critics.forward(
            &[
                (batch.obs, batch.actions),
                (batch.next_obs, &self.next_actions),
            ],
            Mode::Train,
        );
        for r in 0..b {
            let next_v = min_over_critics(&self.critics, b + r) - alpha * self.next_log_prob[r];
            self.y[r] = batch.rewards[r] + (1.0 - batch.terminated[r]) * p.gamma * next_v;
        }
        let mean_q = self.critics.q(0)[..b].iter().sum::<f32>() / b as f32;
        let y = &self.y;
        self.critics
            .for_each_member_with(&mut self.d_q, |_, net, (d_q, loss)| {
                // The s' half gets no direct gradient; it still shapes every row's gradient through the batch
                // statistics.
                d_q[b..].fill(0.0);
                *loss = half_mse(&net.output()[..b], y, &mut d_q[..b]);
                if loss.is_finite() {
                    net.backward(d_q, true, false);
                }
            });
        let critic_loss: f32 = self.d_q.iter().map(|(_, l)| l).sum();
        if !critic_loss.is_finite() {
            return Err(AgentError::Diverged {
                what: "critic loss",
            });
        }
        critic_adam_step(&mut self.critics, &mut self.critic_opt);
        Ok((critic_loss, mean_q))
    }
}

impl Agent for CrossQ {
    fn act(
        &mut self,
        obs: &[f32],
        out: &mut [f32],
        deterministic: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<(), AgentError> {
        act_with(&mut self.actor, obs, out, deterministic, rng)
    }

    fn update(&mut self, batch: &BatchRef<'_>) -> Result<UpdateStats, AgentError> {
        let b = self.params.batch_size;
        if batch.size != b {
            return Err(AgentError::BatchSize {
                got: batch.size,
                expected: b,
            });
        }
        batch.validate(self.params.obs_dim, self.params.action_dim)?;
        let alpha = self.temperature.alpha();
        let (critic_loss, mean_q) = self.critic_step(batch)?;
        self.n_updates += 1;
        let mut stats = UpdateStats {
            critic_loss,
            mean_q,
            alpha,
            n_updates: self.n_updates,
            ..self.last
        };
        stats.actor_updated = false;
        if self.n_updates.is_multiple_of(self.params.policy_delay) {
            let (actor_loss, entropy) = actor_step(
                &mut self.actor,
                &mut self.actor_opt,
                &mut self.critics,
                batch.obs,
                b,
                alpha,
                &mut self.rng,
                &mut self.actor_buf,
            )?;
            stats.alpha_loss = self.temperature.step(entropy);
            stats.actor_loss = actor_loss;
            stats.entropy = entropy;
            stats.actor_updated = true;
        }
        self.last = stats;
        Ok(stats)
    }

    fn policy_layout(&self) -> &PolicyLayout {
        self.actor.layout()
    }

    fn write_actor_params(&self, out: &mut [f32]) {
        self.actor.write_params(out);
    }

    fn visit_state(&mut self, v: &mut dyn StateVisitor) {
        self.actor.visit("actor.", v);
        self.critics.visit("critic", v);
        self.temperature.visit(v);
        v.counter("adam.critic.t", &mut self.critic_opt.t);
        v.counter("adam.actor.t", &mut self.actor_opt.t);
        v.counter("n_updates", &mut self.n_updates);
        visit_chacha("rng", &mut self.rng, v);
    }

    fn n_updates(&self) -> u64 {
        self.n_updates
    }

    /// Critic steps evaluate the actor in eval mode, which leaves its statistics alone.
    fn actor_changes_within(&self, updates: u64) -> bool {
        crate::agent::actor_steps_within(self.n_updates, updates, self.params.policy_delay)
    }
}
