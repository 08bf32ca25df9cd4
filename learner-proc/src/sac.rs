//! Soft Actor-Critic (Haarnoja 2018) as SBX 0.20.0 runs it, and the two pieces CrossQ shares with it: the
//! actor update against the critics and the temperature update.
//!
//! SAC proper: critics without normalisation, Polyak-averaged target critics (`tau` after every critic step)
//! give `y = r + (1 - terminated) * gamma * (min_k Q_target_k(s', a') - alpha * log_prob(a'|s'))`; then, every
//! `policy_delay` updates (SBX: update `n` when `n % policy_delay == 0`, counting from 1), the actor minimises
//! `mean(alpha * log_prob - min_k Q_k(s, a))` and the temperature `log_alpha * (H - H_target)` with
//! `H = -mean(log_prob)`.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shared::config::LearnerConfig;
use shared::policy::PolicyLayout;

use crate::agent::{Agent, AgentError, BatchRef, StateVisitor, UpdateStats, visit_chacha};
use crate::nn::Mode;
use crate::nn::actor::{Actor, ActorConfig};
use crate::nn::adam::{Adam, AdamConfig};
use crate::nn::critic::{CriticConfig, Critics};
use crate::nn::matmul::MatMulConfig;
use crate::nn::mse::half_mse;
use crate::nn::param::Param;
use crate::nn::profile::{Phase, timed};

/// The entropy temperature alpha = exp(log_alpha) with its own optimiser.
pub struct Temperature {
    pub log_alpha: Param,
    pub opt: Adam,
    pub target_entropy: f32,
}

impl Temperature {
    pub fn new(alpha_init: f32, target_entropy: f32, adam: AdamConfig) -> Self {
        Self {
            log_alpha: Param::new(vec![alpha_init.ln()]),
            opt: Adam::new(adam),
            target_entropy,
        }
    }

    pub fn alpha(&self) -> f32 {
        self.log_alpha.value[0].exp()
    }

    /// One step on `log_alpha * (entropy - target_entropy)`, `entropy` a constant; returns the loss.
    pub fn step(&mut self, entropy: f32) -> f32 {
        let gap = entropy - self.target_entropy;
        let loss = self.log_alpha.value[0] * gap;
        self.log_alpha.grad[0] = gap;
        self.opt.next_step().apply(&mut self.log_alpha);
        loss
    }

    pub fn visit(&mut self, v: &mut dyn StateVisitor) {
        self.log_alpha.visit("log_alpha", v);
        v.counter("adam.alpha.t", &mut self.opt.t);
    }
}

/// Scratch space of [`actor_step`], allocated once.
pub struct ActorStepBuffers {
    /// Per critic: dL/dQ_k.
    d_q: Vec<Vec<f32>>,
    d_a: Vec<f32>,
    d_log_prob: Vec<f32>,
    min_q: Vec<f32>,
    argmin: Vec<usize>,
}

impl ActorStepBuffers {
    pub fn new(rows: usize, action_dim: usize, n_critics: usize) -> Self {
        Self {
            d_q: vec![vec![0.0; rows]; n_critics],
            d_a: vec![0.0; rows * action_dim],
            d_log_prob: vec![0.0; rows],
            min_q: vec![0.0; rows],
            argmin: vec![0; rows],
        }
    }
}

/// One actor update on observations `obs` (`rows` of them): actor in train mode, critics in eval mode with
/// their current parameters, loss `mean(alpha * log_prob - min_k Q_k(s, a))`. Returns (loss, entropy).
#[allow(clippy::too_many_arguments)]
pub fn actor_step(
    actor: &mut Actor,
    actor_opt: &mut Adam,
    critics: &mut Critics,
    obs: &[f32],
    rows: usize,
    alpha: f32,
    rng: &mut ChaCha8Rng,
    buf: &mut ActorStepBuffers,
) -> Result<(f32, f32), AgentError> {
    let out = actor_loss_grad(actor, critics, obs, rows, alpha, rng, buf)?;
    let step = actor_opt.next_step();
    timed(Phase::Optimiser, 0, || {
        actor.net.for_each_param(&mut |p| step.apply(p))
    });
    Ok(out)
}

/// The actor's loss, entropy and parameter gradients (in each parameter's `grad`), without a step.
pub fn actor_loss_grad(
    actor: &mut Actor,
    critics: &mut Critics,
    obs: &[f32],
    rows: usize,
    alpha: f32,
    rng: &mut ChaCha8Rng,
    buf: &mut ActorStepBuffers,
) -> Result<(f32, f32), AgentError> {
    let k_dim = actor.cfg.action_dim;
    actor.sample(obs, rows, Mode::Train, rng);
    critics.forward(&[(obs, actor.actions())], Mode::Eval);
    let n = rows as f32;
    let mut loss = 0.0f64;
    let mut sum_log_prob = 0.0f64;
    for r in 0..rows {
        let (mut best, mut best_k) = (f32::INFINITY, 0);
        for k in 0..critics.nets.len() {
            let q = critics.q(k)[r];
            if q < best {
                best = q;
                best_k = k;
            }
        }
        buf.min_q[r] = best;
        buf.argmin[r] = best_k;
        let lp = actor.log_probs()[r];
        loss += f64::from(alpha * lp - best);
        sum_log_prob += f64::from(lp);
    }
    let loss = (loss / f64::from(n)) as f32;
    let entropy = (-sum_log_prob / f64::from(n)) as f32;
    if !loss.is_finite() {
        return Err(AgentError::Diverged { what: "actor loss" });
    }
    // dL/da = -(1/n) dQ_argmin/da: the gradient of the minimum flows to the critic that attains it.
    buf.d_a[..rows * k_dim].fill(0.0);
    let argmin = &buf.argmin;
    critics.for_each_member_with(&mut buf.d_q, |k, net, d_q| {
        for r in 0..rows {
            d_q[r] = if argmin[r] == k { -1.0 / n } else { 0.0 };
        }
        net.backward(&d_q[..rows], false, true);
    });
    for k in 0..critics.nets.len() {
        for r in 0..rows {
            if buf.argmin[r] == k {
                for (d, &g) in buf.d_a[r * k_dim..(r + 1) * k_dim]
                    .iter_mut()
                    .zip(critics.action_grad(k, r))
                {
                    *d += g;
                }
            }
        }
    }
    buf.d_log_prob[..rows].fill(alpha / n);
    actor.backward(&buf.d_a[..rows * k_dim], &buf.d_log_prob[..rows]);
    Ok((loss, entropy))
}

/// Applies one Adam step to every parameter of the critics (one member per core when they run in parallel).
pub fn critic_adam_step(critics: &mut Critics, opt: &mut Adam) {
    let step = opt.next_step();
    critics.for_each_member(|_, net| {
        timed(Phase::Optimiser, 0, || {
            net.for_each_param(&mut |p| step.apply(p))
        })
    });
}

/// The minimum over the critics of `Q_k` at `row` of the last forward pass.
pub fn min_over_critics(critics: &Critics, row: usize) -> f32 {
    (0..critics.nets.len())
        .map(|k| critics.q(k)[row])
        .fold(f32::INFINITY, f32::min)
}

/// SAC's hyperparameters (SPEC §4, SBX defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct SacParams {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub batch_size: usize,
    pub actor_hidden: Vec<usize>,
    pub critic_hidden: Vec<usize>,
    pub n_critics: usize,
    pub gamma: f32,
    pub adam: AdamConfig,
    /// The temperature's Adam (SBX: the same learning rate, default betas 0.9 / 0.999).
    pub alpha_adam: AdamConfig,
    pub tau: f32,
    pub policy_delay: u64,
    pub alpha_init: f32,
    pub target_entropy: f32,
    pub log_std_min: f32,
    pub log_std_max: f32,
    pub seed: u64,
    pub matmul: MatMulConfig,
    /// Each critic on its own core (see `nn::critic`), rather than threaded matrix products.
    pub parallel_critics: bool,
}

impl Default for SacParams {
    fn default() -> Self {
        Self::from_config(
            &LearnerConfig::default(),
            shared::task::OBS_DIM,
            crate::replay::ACTION_DIM,
        )
    }
}

impl SacParams {
    /// The parameters of a run's `learner` section.
    pub fn from_config(l: &LearnerConfig, obs_dim: usize, action_dim: usize) -> Self {
        let s = &l.sac;
        let adam = AdamConfig::new(
            s.lr as f32,
            s.beta1 as f32,
            s.beta2 as f32,
            s.adam_eps as f32,
        );
        Self {
            obs_dim,
            action_dim,
            batch_size: l.batch_size,
            actor_hidden: vec![s.actor_width; s.actor_layers],
            critic_hidden: vec![s.critic_width; s.critic_layers],
            n_critics: s.n_critics,
            gamma: l.gamma as f32,
            adam,
            alpha_adam: AdamConfig::new(s.lr as f32, 0.9, 0.999, s.adam_eps as f32),
            tau: s.tau as f32,
            policy_delay: u64::from(s.policy_delay),
            alpha_init: l.initial_alpha as f32,
            target_entropy: l.target_entropy as f32,
            log_std_min: l.log_std_min as f32,
            log_std_max: l.log_std_max as f32,
            seed: l.seed,
            matmul: MatMulConfig {
                backend: l.matmul.into(),
                ..MatMulConfig::default()
            },
            parallel_critics: s.n_critics > 1,
        }
    }
}

/// Checks the parameters common to both agents, naming the offending one.
pub fn validate_common(
    batch_size: usize,
    n_critics: usize,
    policy_delay: u64,
    gamma: f32,
    alpha_init: f32,
    hidden: [&[usize]; 2],
) -> Result<(), AgentError> {
    let bad = |key: &'static str, value: String, why: &'static str| {
        Err(AgentError::Config { key, value, why })
    };
    if batch_size == 0 {
        return bad("batch_size", batch_size.to_string(), "must be at least 1");
    }
    if n_critics == 0 {
        return bad("n_critics", n_critics.to_string(), "must be at least 1");
    }
    if policy_delay == 0 {
        return bad(
            "policy_delay",
            policy_delay.to_string(),
            "must be at least 1",
        );
    }
    if !(0.0..1.0).contains(&gamma) {
        return bad("gamma", gamma.to_string(), "must be in [0, 1)");
    }
    if !(alpha_init > 0.0 && alpha_init.is_finite()) {
        return bad(
            "initial_alpha",
            alpha_init.to_string(),
            "must be positive and finite",
        );
    }
    for h in hidden {
        if h.is_empty() || h.contains(&0) {
            return bad(
                "hidden",
                format!("{h:?}"),
                "needs at least one layer, all widths > 0",
            );
        }
    }
    Ok(())
}

pub struct Sac {
    pub params: SacParams,
    pub actor: Actor,
    pub critics: Critics,
    pub targets: Critics,
    pub temperature: Temperature,
    critic_opt: Adam,
    actor_opt: Adam,
    rng: ChaCha8Rng,
    n_updates: u64,
    y: Vec<f32>,
    /// Per critic: dL/dQ_k and its loss.
    d_q: Vec<(Vec<f32>, f32)>,
    actor_buf: ActorStepBuffers,
    last: UpdateStats,
}

impl Sac {
    pub fn new(params: SacParams) -> Result<Self, AgentError> {
        validate_common(
            params.batch_size,
            params.n_critics,
            params.policy_delay,
            params.gamma,
            params.alpha_init,
            [&params.actor_hidden, &params.critic_hidden],
        )?;
        if !(params.tau > 0.0 && params.tau <= 1.0) {
            return Err(AgentError::Config {
                key: "tau",
                value: params.tau.to_string(),
                why: "must be in (0, 1]",
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let b = params.batch_size;
        let actor = Actor::new(
            ActorConfig {
                obs_dim: params.obs_dim,
                action_dim: params.action_dim,
                hidden: params.actor_hidden.clone(),
                batch_norm: None,
                log_std_min: params.log_std_min,
                log_std_max: params.log_std_max,
                max_rows: b,
            },
            params.matmul,
            &mut rng,
        );
        let critic_cfg = CriticConfig {
            obs_dim: params.obs_dim,
            action_dim: params.action_dim,
            hidden: params.critic_hidden.clone(),
            n_critics: params.n_critics,
            batch_norm: None,
            max_rows: b,
            parallel: params.parallel_critics,
        };
        let critics = Critics::new(critic_cfg.clone(), params.matmul, &mut rng);
        let mut targets = Critics::new(critic_cfg, params.matmul, &mut rng);
        targets.polyak_from(&critics, 1.0);
        Ok(Self {
            actor,
            critics,
            targets,
            temperature: Temperature::new(
                params.alpha_init,
                params.target_entropy,
                params.alpha_adam,
            ),
            critic_opt: Adam::new(params.adam),
            actor_opt: Adam::new(params.adam),
            rng,
            n_updates: 0,
            y: vec![0.0; b],
            d_q: vec![(vec![0.0; b], 0.0); params.n_critics],
            actor_buf: ActorStepBuffers::new(b, params.action_dim, params.n_critics),
            last: UpdateStats::default(),
            params,
        })
    }
}

impl Agent for Sac {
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
        let p = &self.params;
        let b = p.batch_size;
        if batch.size != b {
            return Err(AgentError::BatchSize {
                got: batch.size,
                expected: b,
            });
        }
        batch.validate(p.obs_dim, p.action_dim)?;
        let alpha = self.temperature.alpha();
        self.actor
            .sample(batch.next_obs, b, Mode::Eval, &mut self.rng);
        self.targets
            .forward(&[(batch.next_obs, self.actor.actions())], Mode::Eval);
        for r in 0..b {
            let next_v = min_over_critics(&self.targets, r) - alpha * self.actor.log_probs()[r];
            self.y[r] = batch.rewards[r] + (1.0 - batch.terminated[r]) * p.gamma * next_v;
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
        let critic_loss: f32 = self.d_q.iter().map(|(_, l)| l).sum();
        if !critic_loss.is_finite() {
            return Err(AgentError::Diverged {
                what: "critic loss",
            });
        }
        let mean_q = self.critics.q(0).iter().sum::<f32>() / b as f32;
        critic_adam_step(&mut self.critics, &mut self.critic_opt);
        self.targets.polyak_from(&self.critics, p.tau);
        self.n_updates += 1;
        let mut stats = UpdateStats {
            critic_loss,
            mean_q,
            alpha,
            n_updates: self.n_updates,
            ..self.last
        };
        stats.actor_updated = false;
        if self.n_updates.is_multiple_of(p.policy_delay) {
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
        self.targets.visit("target_critic", v);
        self.temperature.visit(v);
        v.counter("adam.critic.t", &mut self.critic_opt.t);
        v.counter("adam.actor.t", &mut self.actor_opt.t);
        v.counter("n_updates", &mut self.n_updates);
        visit_chacha("rng", &mut self.rng, v);
    }

    fn n_updates(&self) -> u64 {
        self.n_updates
    }

    fn actor_changes_within(&self, updates: u64) -> bool {
        crate::agent::actor_steps_within(self.n_updates, updates, self.params.policy_delay)
    }
}

/// The actor's action for one observation (eval mode), shared by both agents.
pub fn act_with(
    actor: &mut Actor,
    obs: &[f32],
    out: &mut [f32],
    deterministic: bool,
    rng: &mut ChaCha8Rng,
) -> Result<(), AgentError> {
    let (od, ad) = (actor.cfg.obs_dim, actor.cfg.action_dim);
    if obs.len() != od {
        return Err(AgentError::ObsShape {
            got: obs.len(),
            expected: od,
        });
    }
    if let Some((index, &value)) = obs.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(AgentError::NonFinite {
            field: "obs",
            index,
            value,
        });
    }
    if out.len() != ad {
        return Err(AgentError::ObsShape {
            got: out.len(),
            expected: ad,
        });
    }
    if deterministic {
        out.copy_from_slice(actor.deterministic(obs, 1));
    } else {
        actor.sample(obs, 1, Mode::Eval, rng);
        out.copy_from_slice(actor.actions());
    }
    Ok(())
}
