//! Soft Actor-Critic (Haarnoja 2018) as SBX 0.20.0 runs it, the "standard DRL" baseline: critics without
//! normalisation and Polyak-averaged target critics.
//!
//! Only the critic step is SAC's own ([`SacCritics::update_critic`]); the actor and temperature steps are the
//! family's ([`super`]).

use super::critic_prelude::*;

/// What only SAC has: the Polyak rate of the target critics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SacOnly {
    pub tau: f32,
}

pub type SacParams = Hyperparams<SacOnly>;

/// SAC: the family's step around [`SacCritics`].
pub type Sac = SacFamily<SacCritics>;

impl AlgoParams for SacOnly {
    /// The parameters of a run's `learner` section (SBX defaults: the temperature's Adam has the same learning
    /// rate and the default betas 0.9 / 0.999).
    fn from_config(l: &LearnerConfig, obs_dim: usize, action_dim: usize) -> SacParams {
        let s = &l.sac;
        let section = Section {
            actor_width: s.actor_width,
            actor_layers: s.actor_layers,
            critic_width: s.critic_width,
            critic_layers: s.critic_layers,
            n_critics: s.n_critics,
            adam: AdamConfig::new(
                s.lr as f32,
                s.beta1 as f32,
                s.beta2 as f32,
                s.adam_eps as f32,
            ),
            alpha_adam: AdamConfig::new(s.lr as f32, 0.9, 0.999, s.adam_eps as f32),
            policy_delay: s.policy_delay,
        };
        Hyperparams::build(
            l,
            obs_dim,
            action_dim,
            section,
            SacOnly { tau: s.tau as f32 },
        )
    }
}

/// SAC's critics, their Polyak-averaged targets and the scratch space of their step.
pub struct SacCritics {
    pub critics: Critics,
    pub targets: Critics,
    y: Vec<f32>,
    /// Per critic: dL/dQ_k and its loss.
    d_q: Vec<(Vec<f32>, f32)>,
}

impl CriticUpdate for SacCritics {
    type Only = SacOnly;

    fn actor_batch_norm(_: &SacParams) -> Option<BatchRenormConfig> {
        None
    }

    fn new(p: &SacParams, rng: &mut ChaCha8Rng) -> Self {
        let b = p.batch_size;
        let critic_cfg = CriticConfig {
            obs_dim: p.obs_dim,
            action_dim: p.action_dim,
            hidden: p.critic_hidden.clone(),
            n_critics: p.n_critics,
            batch_norm: None,
            max_rows: b,
            parallel: p.parallel_critics,
        };
        let critics = Critics::new(critic_cfg.clone(), p.matmul, rng);
        let mut targets = Critics::new(critic_cfg, p.matmul, rng);
        targets.polyak_from(&critics, 1.0);
        Self {
            critics,
            targets,
            y: vec![0.0; b],
            d_q: vec![(vec![0.0; b], 0.0); p.n_critics],
        }
    }

    fn critics(&mut self) -> &mut Critics {
        &mut self.critics
    }

    /// `a' ~ pi(.|s')` from the actor in eval mode; `y = r + (1 - terminated) * gamma * (min_k
    /// Q_target_k(s', a') - alpha * log_prob(a'|s'))`; loss `sum_k 0.5 * mean((y - Q_k(s, a))^2)`; then the
    /// targets move by `tau` towards the critics.
    fn update_critic(
        &mut self,
        p: &SacParams,
        actor: &mut Actor,
        critic_opt: &mut Adam,
        batch: &BatchRef<'_>,
        alpha: f32,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f32, f32), AgentError> {
        let b = p.batch_size;
        actor.sample(batch.next_obs, b, Mode::Eval, rng);
        self.targets
            .forward(&[(batch.next_obs, actor.actions())], Mode::Eval);
        for r in 0..b {
            let q_next = min_over_critics(&self.targets, r) - alpha * actor.log_probs()[r];
            self.y[r] = batch.rewards[r] + (1.0 - batch.terminated[r]) * p.gamma * q_next;
        }
        self.critics
            .forward(&[(batch.obs, batch.actions)], Mode::Train);
        let y = &self.y;
        self.critics
            .for_each_member_with(&mut self.d_q, |_, net, (d_q, loss)| {
                *loss = half_mse(net.output(), y, d_q);
                if loss.is_finite() {
                    net.backward(d_q, true, false);
                }
            });
        let critic_loss = total_critic_loss(&self.d_q)?;
        let mean_q = self.critics.q(0).iter().sum::<f32>() / b as f32;
        critic_adam_step(&mut self.critics, critic_opt);
        self.targets.polyak_from(&self.critics, p.algo.tau);
        Ok((critic_loss, mean_q))
    }

    fn visit(&mut self, v: &mut dyn StateVisitor) {
        self.critics.visit("critic", v);
        self.targets.visit("target_critic", v);
    }
}
