//! CrossQ (Bhatt et al. 2024) with SBX 0.20.0's semantics: SAC without target networks, BatchRenorm in actor
//! and critics, and ONE train-mode critic forward pass over the joint batch `[s; s']`, `[a; a']`.
//!
//! Only the critic step is CrossQ's own ([`CrossQCritics::update_critic`], SBX's `crossq.py`
//! `update_critic`); the actor and temperature steps that follow every `policy_delay`-th update are the
//! family's ([`super`]).

use super::critic_prelude::*;

/// What only CrossQ has: the BatchRenorm of actor and critics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrossQOnly {
    pub brn: BatchRenormConfig,
}

pub type CrossQParams = Hyperparams<CrossQOnly>;

/// CrossQ: the family's step around [`CrossQCritics`].
pub type CrossQ = SacFamily<CrossQCritics>;

impl AlgoParams for CrossQOnly {
    /// The parameters of a run's `learner` section.
    fn from_config(l: &LearnerConfig, obs_dim: usize, action_dim: usize) -> CrossQParams {
        let c = &l.crossq;
        let adam = AdamConfig::new(
            c.lr as f32,
            c.beta1 as f32,
            c.beta2 as f32,
            c.adam_eps as f32,
        );
        let section = Section {
            actor_width: c.actor_width,
            actor_layers: c.actor_layers,
            critic_width: c.critic_width,
            critic_layers: c.critic_layers,
            n_critics: c.n_critics,
            adam,
            alpha_adam: AdamConfig {
                beta1: c.alpha_beta1 as f32,
                ..adam
            },
            policy_delay: c.policy_delay,
        };
        let brn = BatchRenormConfig {
            momentum: c.brn_momentum as f32,
            eps: c.brn_eps as f32,
            r_max: c.brn_r_max as f32,
            d_max: c.brn_d_max as f32,
            warmup_steps: c.brn_warmup_steps,
        };
        Hyperparams::build(l, obs_dim, action_dim, section, CrossQOnly { brn })
    }
}

/// CrossQ's critics (batch-renormalised, no targets) and the scratch space of their step.
pub struct CrossQCritics {
    pub critics: Critics,
    y: Vec<f32>,
    /// Per critic: dL/dQ_k over the joint batch, and its loss.
    d_q: Vec<(Vec<f32>, f32)>,
    next_actions: Vec<f32>,
    next_log_prob: Vec<f32>,
}

impl CriticUpdate for CrossQCritics {
    type Only = CrossQOnly;

    fn actor_batch_norm(p: &CrossQParams) -> Option<BatchRenormConfig> {
        Some(p.algo.brn)
    }

    fn new(p: &CrossQParams, rng: &mut ChaCha8Rng) -> Self {
        let b = p.batch_size;
        let critics = Critics::new(
            CriticConfig {
                obs_dim: p.obs_dim,
                action_dim: p.action_dim,
                hidden: p.critic_hidden.clone(),
                n_critics: p.n_critics,
                batch_norm: Some(p.algo.brn),
                // The joint batch [s; s'].
                max_rows: 2 * b,
                parallel: p.parallel_critics,
            },
            p.matmul,
            rng,
        );
        Self {
            critics,
            y: vec![0.0; b],
            d_q: vec![(vec![0.0; 2 * b], 0.0); p.n_critics],
            next_actions: vec![0.0; b * p.action_dim],
            next_log_prob: vec![0.0; b],
        }
    }

    fn critics(&mut self) -> &mut Critics {
        &mut self.critics
    }

    /// `a' ~ pi(.|s')` from the actor in eval mode; `Q_k` over the `2B` rows `[s; s']` in train mode (the batch
    /// statistics of all rows, so the gradient also flows through them); `y = r + (1 - terminated) * gamma *
    /// (min_k Q_k(s', a') - alpha * log_prob(a'|s'))` from the second half, held constant; loss
    /// `sum_k 0.5 * mean((y - Q_k(s, a))^2)` on the first half.
    fn update_critic(
        &mut self,
        p: &CrossQParams,
        actor: &mut Actor,
        critic_opt: &mut Adam,
        batch: &BatchRef<'_>,
        alpha: f32,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f32, f32), AgentError> {
        let b = p.batch_size;
        actor.sample(batch.next_obs, b, Mode::Eval, rng);
        self.next_actions.copy_from_slice(actor.actions());
        self.next_log_prob.copy_from_slice(actor.log_probs());
        self.critics.forward(
            &[
                (batch.obs, batch.actions),
                (batch.next_obs, &self.next_actions),
            ],
            Mode::Train,
        );
        for r in 0..b {
            let q_next = min_over_critics(&self.critics, b + r) - alpha * self.next_log_prob[r];
            self.y[r] = batch.rewards[r] + (1.0 - batch.terminated[r]) * p.gamma * q_next;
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
        let critic_loss = total_critic_loss(&self.d_q)?;
        critic_adam_step(&mut self.critics, critic_opt);
        Ok((critic_loss, mean_q))
    }

    fn visit(&mut self, v: &mut dyn StateVisitor) {
        self.critics.visit("critic", v);
    }
}
