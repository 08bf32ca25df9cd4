//! The SAC family: what CrossQ and SAC share, written once, with the two algorithms in [`crossq`] and [`sac`]
//! holding only how their critics learn.
//!
//! Both follow SBX 0.20.0. One gradient step is `update_critic` (the algorithm's own), then, on every
//! `policy_delay`-th step (SBX: update `n`, counted from 1, when `n % policy_delay == 0`), [`update_actor`] on
//! `mean(alpha * log_prob - min_k Q_k(s, a))` and [`Temperature::update`] on `log_alpha * (H - H_target)`
//! with `H = -mean(log_prob)`. [`SacFamily`] is that step for any [`CriticUpdate`]; its hyper-parameters
//! ([`Hyperparams`]) are built once from the run's `learner` section, which `Config::validate` checks under the
//! config's names.

pub mod crossq;
#[allow(clippy::module_inception)]
pub mod sac;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shared::config::LearnerConfig;
use shared::policy::PolicyLayout;

/// What a critic update of the family is written with: `use super::critic_prelude::*` in `crossq.rs` and
/// `sac.rs`, so each file starts with its own algorithm, not with a list of imports.
mod critic_prelude {
    pub(crate) use super::{
        AlgoParams, CriticUpdate, Hyperparams, SacFamily, Section, critic_adam_step, min_over_critics,
        total_critic_loss,
    };
    pub(crate) use crate::agent::{AgentError, BatchRef, StateVisitor};
    pub(crate) use crate::nn::Mode;
    pub(crate) use crate::nn::actor::Actor;
    pub(crate) use crate::nn::adam::{Adam, AdamConfig};
    pub(crate) use crate::nn::batch_renorm::BatchRenormConfig;
    pub(crate) use crate::nn::critic::{CriticConfig, Critics};
    pub(crate) use crate::nn::mse::half_mse;
    pub(crate) use rand_chacha::ChaCha8Rng;
    pub(crate) use shared::config::LearnerConfig;
}

pub use crossq::{CrossQ, CrossQCritics, CrossQOnly, CrossQParams};
pub use sac::{Sac, SacCritics, SacOnly, SacParams};

use crate::agent::{Agent, AgentError, BatchRef, StateVisitor, UpdateStats, visit_chacha};
use crate::nn::Mode;
use crate::nn::actor::{Actor, ActorConfig};
use crate::nn::adam::{Adam, AdamConfig};
use crate::nn::batch_renorm::BatchRenormConfig;
use crate::nn::critic::Critics;
use crate::nn::matmul::MatMulConfig;
use crate::nn::param::Param;
use crate::nn::profile::{Phase, timed};

/// The hyper-parameters of an algorithm of the family; `algo` holds what only that algorithm has.
#[derive(Clone, Debug, PartialEq)]
pub struct Hyperparams<A> {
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
    pub log_std_min: f32,
    pub log_std_max: f32,
    pub seed: u64,
    pub matmul: MatMulConfig,
    /// Each critic on its own core (see `nn::critic`), rather than threaded matrix products.
    pub parallel_critics: bool,
    pub algo: A,
}

/// The networks' part of an algorithm's config section; the two sections name these fields alike.
pub(crate) struct Section {
    pub actor_width: usize,
    pub actor_layers: usize,
    pub critic_width: usize,
    pub critic_layers: usize,
    pub n_critics: usize,
    pub adam: AdamConfig,
    pub alpha_adam: AdamConfig,
    pub policy_delay: u32,
}

/// An algorithm's own hyper-parameters, which know how to read its config section.
pub trait AlgoParams: Sized {
    /// The parameters of a run's `learner` section.
    fn from_config(l: &LearnerConfig, obs_dim: usize, action_dim: usize) -> Hyperparams<Self>;
}

impl<A: AlgoParams> Hyperparams<A> {
    /// The parameters of a run's `learner` section.
    pub fn from_config(l: &LearnerConfig, obs_dim: usize, action_dim: usize) -> Self {
        A::from_config(l, obs_dim, action_dim)
    }
}

/// The parameters of the default config (the paper's observation, raw), for tests and the benchmark.
impl<A: AlgoParams> Default for Hyperparams<A> {
    fn default() -> Self {
        A::from_config(
            &LearnerConfig::default(),
            shared::observation::ObservationLayout::paper().len(),
            shared::robot::ACTION_DIM,
        )
    }
}

impl<A> Hyperparams<A> {
    /// The parameters of a run's `learner` section with the algorithm's own `section`.
    pub(crate) fn build(
        l: &LearnerConfig,
        obs_dim: usize,
        action_dim: usize,
        section: Section,
        algo: A,
    ) -> Self {
        Self {
            obs_dim,
            action_dim,
            batch_size: l.batch_size,
            actor_hidden: vec![section.actor_width; section.actor_layers],
            critic_hidden: vec![section.critic_width; section.critic_layers],
            n_critics: section.n_critics,
            gamma: l.gamma as f32,
            critic_adam: section.adam,
            actor_adam: section.adam,
            alpha_adam: section.alpha_adam,
            policy_delay: u64::from(section.policy_delay),
            alpha_init: l.initial_alpha as f32,
            target_entropy: l.target_entropy as f32,
            log_std_min: l.log_std_min as f32,
            log_std_max: l.log_std_max as f32,
            seed: l.seed,
            matmul: MatMulConfig {
                backend: l.matmul,
                ..MatMulConfig::default()
            },
            parallel_critics: section.n_critics > 1,
            algo,
        }
    }
}

/// What an algorithm of the family does its own way: its critics and how they learn.
pub trait CriticUpdate: Sized {
    /// The algorithm's own hyper-parameters.
    type Only;
    /// The actor's normalisation (CrossQ's BatchRenorm), if any.
    fn actor_batch_norm(p: &Hyperparams<Self::Only>) -> Option<BatchRenormConfig>;
    /// The critics, initialised from `rng` after the actor.
    fn new(p: &Hyperparams<Self::Only>, rng: &mut ChaCha8Rng) -> Self;
    /// The critics the actor learns against.
    fn critics(&mut self) -> &mut Critics;
    /// One critic step on `batch` (no counting): returns (critic loss, mean Q(s, a) of the first critic).
    #[allow(clippy::too_many_arguments)]
    fn update_critic(
        &mut self,
        p: &Hyperparams<Self::Only>,
        actor: &mut Actor,
        critic_opt: &mut Adam,
        batch: &BatchRef<'_>,
        alpha: f32,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f32, f32), AgentError>;
    /// Visits the critics' networks (not their optimiser's step counter, which the family visits).
    fn visit(&mut self, v: &mut dyn StateVisitor);
}

/// An algorithm of the family: its critics `C`, and the actor, temperature and optimisers every one has.
pub struct SacFamily<C: CriticUpdate> {
    pub params: Hyperparams<C::Only>,
    pub actor: Actor,
    pub critic: C,
    pub temperature: Temperature,
    critic_opt: Adam,
    actor_opt: Adam,
    rng: ChaCha8Rng,
    n_updates: u64,
    actor_buf: ActorStepBuffers,
    last: UpdateStats,
}

impl<C: CriticUpdate> SacFamily<C> {
    /// The networks initialised from `params.seed`: the actor first, then the critics.
    pub fn new(params: Hyperparams<C::Only>) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let actor = Actor::new(
            ActorConfig {
                obs_dim: params.obs_dim,
                action_dim: params.action_dim,
                hidden: params.actor_hidden.clone(),
                batch_norm: C::actor_batch_norm(&params),
                log_std_min: params.log_std_min,
                log_std_max: params.log_std_max,
                max_rows: params.batch_size,
            },
            params.matmul,
            &mut rng,
        );
        let critic = C::new(&params, &mut rng);
        Self {
            actor,
            critic,
            temperature: Temperature::new(
                params.alpha_init,
                params.target_entropy,
                params.alpha_adam,
            ),
            critic_opt: Adam::new(params.critic_adam),
            actor_opt: Adam::new(params.actor_adam),
            rng,
            n_updates: 0,
            actor_buf: ActorStepBuffers::new(
                params.batch_size,
                params.action_dim,
                params.n_critics,
            ),
            last: UpdateStats::default(),
            params,
        }
    }
}

impl<C: CriticUpdate> Agent for SacFamily<C> {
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
        if batch.size != p.batch_size {
            return Err(AgentError::BatchSize {
                got: batch.size,
                expected: p.batch_size,
            });
        }
        batch.validate(p.obs_dim, p.action_dim)?;
        let alpha = self.temperature.alpha();
        let (critic_loss, mean_q) = self.critic.update_critic(
            p,
            &mut self.actor,
            &mut self.critic_opt,
            batch,
            alpha,
            &mut self.rng,
        )?;
        self.n_updates += 1;
        let mut stats = UpdateStats {
            critic_loss,
            mean_q,
            learning_rate: self.critic_opt.cfg.lr,
            target_entropy: self.temperature.target_entropy,
            alpha,
            n_updates: self.n_updates,
            actor_updated: false,
            ..self.last
        };
        if policy_delay_due(self.n_updates, p.policy_delay) {
            let (actor_loss, entropy) = update_actor(
                &mut self.actor,
                &mut self.actor_opt,
                self.critic.critics(),
                batch.obs,
                p.batch_size,
                alpha,
                &mut self.rng,
                &mut self.actor_buf,
            )?;
            stats.alpha_loss = self.temperature.update(entropy);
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
        self.critic.visit(v);
        self.temperature.visit(v);
        v.counter("adam.critic.t", &mut self.critic_opt.t);
        v.counter("adam.actor.t", &mut self.actor_opt.t);
        v.counter("n_updates", &mut self.n_updates);
        visit_chacha("rng", &mut self.rng, v);
    }

    fn n_updates(&self) -> u64 {
        self.n_updates
    }

    fn set_schedule(&mut self, at: shared::config::ScheduleAt) {
        let scale = at.lr_scale as f32;
        self.critic_opt.cfg.lr = self.params.critic_adam.lr * scale;
        self.actor_opt.cfg.lr = self.params.actor_adam.lr * scale;
        self.temperature.target_entropy = at.target_entropy as f32;
    }

    /// Critic steps evaluate the actor in eval mode, which leaves its statistics alone: only actor steps change
    /// what is published.
    fn actor_changes_within(&self, updates: u64) -> bool {
        actor_steps_within(self.n_updates, updates, self.params.policy_delay)
    }
}

/// The policy-delay schedule: update `n` (counted from 1) steps the actor when `n % policy_delay == 0`.
pub fn policy_delay_due(n: u64, policy_delay: u64) -> bool {
    n.is_multiple_of(policy_delay)
}

/// Whether one of the `updates` after the first `done` steps the actor under [`policy_delay_due`].
pub fn actor_steps_within(done: u64, updates: u64, policy_delay: u64) -> bool {
    let delay = policy_delay.max(1);
    (done + updates) / delay > done / delay
}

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

    /// SBX's `update_temperature`: one step on `log_alpha * (entropy - target_entropy)`, `entropy` a
    /// constant; returns the loss.
    pub fn update(&mut self, entropy: f32) -> f32 {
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

/// Scratch space of [`update_actor`], allocated once.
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

/// SBX's `update_actor` on observations `obs` (`rows` of them): actor in train mode, critics in eval mode with
/// their just-updated parameters, loss `mean(alpha * log_prob - min_k Q_k(s, a))`. Returns (loss, entropy).
#[allow(clippy::too_many_arguments)]
pub fn update_actor(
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
        let log_prob = actor.log_probs()[r];
        loss += f64::from(alpha * log_prob - best);
        sum_log_prob += f64::from(log_prob);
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

/// The sum of the critics' losses (`(dL/dQ_k, loss_k)` per critic), refused when not finite: the step is then
/// skipped, every parameter as before it.
pub fn total_critic_loss(d_q: &[(Vec<f32>, f32)]) -> Result<f32, AgentError> {
    let critic_loss: f32 = d_q.iter().map(|(_, l)| l).sum();
    if !critic_loss.is_finite() {
        return Err(AgentError::Diverged {
            what: "critic loss",
        });
    }
    Ok(critic_loss)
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

/// The actor's action for one observation (eval mode): tanh(mean) when `deterministic`, else a sample.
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

#[cfg(test)]
mod tests {
    use super::{actor_steps_within, policy_delay_due};

    #[test]
    fn the_policy_delay_schedule_counts_updates_from_one() {
        // Delay 3: updates 3, 6, 9, ... step the actor.
        let steps: Vec<bool> = (0..7).map(|done| actor_steps_within(done, 1, 3)).collect();
        assert_eq!(steps, [false, false, true, false, false, true, false]);
        let due: Vec<bool> = (1..=7).map(|n| policy_delay_due(n, 3)).collect();
        assert_eq!(due, steps);
        assert!(actor_steps_within(0, 3, 3));
        assert!(!actor_steps_within(3, 2, 3));
        assert!(!actor_steps_within(5, 0, 3));
        // Delay 1 (SAC): every update; 0 is read as 1.
        assert!(actor_steps_within(7, 1, 1));
        assert!(actor_steps_within(7, 1, 0));
    }
}
