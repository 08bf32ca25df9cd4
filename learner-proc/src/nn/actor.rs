//! The policy network of the learner: an [`Mlp`] whose output is the squashed Gaussian's mean and raw
//! log_std, with sampling, log-probabilities and the backward pass of the reparameterised sample.
//!
//! Its parameters are laid out exactly as `shared::policy` reads them, so the actor process runs the same
//! network from one published slice.

use rand::Rng;
use shared::policy::{PolicyArch, PolicyLayout, fill_standard_normal};

use super::Mode;
use super::batch_renorm::BatchRenormConfig;
use super::matmul::MatMulConfig;
use super::mlp::{Mlp, MlpConfig};
use super::profile::Phase;
use super::squashed_gaussian::{sample_row, sample_row_backward};
use super::state::StateVisitor;

#[derive(Clone, Debug, PartialEq)]
pub struct ActorConfig {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub hidden: Vec<usize>,
    pub batch_norm: Option<BatchRenormConfig>,
    pub log_std_min: f32,
    pub log_std_max: f32,
    pub max_rows: usize,
}

pub struct Actor {
    pub cfg: ActorConfig,
    pub net: Mlp,
    layout: PolicyLayout,
    eps: Vec<f32>,
    u: Vec<f32>,
    a: Vec<f32>,
    log_prob: Vec<f32>,
    d_head: Vec<f32>,
    rows: usize,
}

impl Actor {
    pub fn new<R: Rng + ?Sized>(cfg: ActorConfig, mm: MatMulConfig, rng: &mut R) -> Self {
        let layout = PolicyLayout::new(PolicyArch {
            obs_dim: cfg.obs_dim,
            // The inner network over its input width; the agent names the observation and its features.
            observation: None,
            features: shared::features::InputFeatures::Raw,
            action_dim: cfg.action_dim,
            hidden: cfg.hidden.clone(),
            batch_norm: cfg.batch_norm.is_some(),
            // Without normalisation the value is unused by inference but still part of the layout's hash.
            bn_eps: cfg
                .batch_norm
                .map_or(shared::policy::UNUSED_BN_EPS, |b| b.eps),
            log_std_min: cfg.log_std_min,
            log_std_max: cfg.log_std_max,
        })
        .expect("actor architecture validated by the agent's config");
        let net = Mlp::new(
            MlpConfig {
                input: cfg.obs_dim,
                hidden: cfg.hidden.clone(),
                output: 2 * cfg.action_dim,
                batch_norm: cfg.batch_norm,
                max_rows: cfg.max_rows,
            },
            mm,
            Phase::ActorGemm,
            rng,
        );
        let na = cfg.max_rows * cfg.action_dim;
        Self {
            net,
            layout,
            eps: vec![0.0; na],
            u: vec![0.0; na],
            a: vec![0.0; na],
            log_prob: vec![0.0; cfg.max_rows],
            d_head: vec![0.0; 2 * na],
            rows: 0,
            cfg,
        }
    }

    pub fn layout(&self) -> &PolicyLayout {
        &self.layout
    }

    /// Samples actions for `rows` observations with fresh standard normal noise from `rng`.
    pub fn sample<R: Rng + ?Sized>(&mut self, obs: &[f32], rows: usize, mode: Mode, rng: &mut R) {
        fill_standard_normal(rng, &mut self.eps[..rows * self.cfg.action_dim]);
        self.sample_with_current_noise(obs, rows, mode);
    }

    fn sample_with_current_noise(&mut self, obs: &[f32], rows: usize, mode: Mode) {
        let k = self.cfg.action_dim;
        self.rows = rows;
        self.net
            .input_mut(rows)
            .copy_from_slice(&obs[..rows * self.cfg.obs_dim]);
        let head = self.net.forward(rows, mode);
        for r in 0..rows {
            self.log_prob[r] = sample_row(
                &head[r * 2 * k..(r + 1) * 2 * k],
                &self.eps[r * k..(r + 1) * k],
                self.cfg.log_std_min,
                self.cfg.log_std_max,
                &mut self.u[r * k..(r + 1) * k],
                &mut self.a[r * k..(r + 1) * k],
            );
        }
    }

    /// tanh(mean) for `rows` observations, the actor in eval mode.
    pub fn deterministic(&mut self, obs: &[f32], rows: usize) -> &[f32] {
        let k = self.cfg.action_dim;
        self.rows = rows;
        self.net
            .input_mut(rows)
            .copy_from_slice(&obs[..rows * self.cfg.obs_dim]);
        let head = self.net.forward(rows, Mode::Eval);
        for r in 0..rows {
            for j in 0..k {
                self.a[r * k + j] = head[r * 2 * k + j].tanh();
            }
        }
        &self.a[..rows * k]
    }

    /// Actions of the last sample (or deterministic pass), `[rows, action_dim]`.
    pub fn actions(&self) -> &[f32] {
        &self.a[..self.rows * self.cfg.action_dim]
    }

    /// Log-probabilities of the last sample, one per row.
    pub fn log_probs(&self) -> &[f32] {
        &self.log_prob[..self.rows]
    }

    /// Parameter gradients of `L` given `dL/da` (`[rows, action_dim]`) and `dL/dlog_prob` (per row) of the
    /// last sample.
    pub fn backward(&mut self, d_a: &[f32], d_log_prob: &[f32]) {
        let k = self.cfg.action_dim;
        let head = self.net.output();
        for r in 0..self.rows {
            sample_row_backward(
                &head[r * 2 * k..(r + 1) * 2 * k],
                &self.eps[r * k..(r + 1) * k],
                &self.a[r * k..(r + 1) * k],
                &d_a[r * k..(r + 1) * k],
                d_log_prob[r],
                self.cfg.log_std_min,
                self.cfg.log_std_max,
                &mut self.d_head[r * 2 * k..(r + 1) * 2 * k],
            );
        }
        self.net
            .backward(&self.d_head[..self.rows * 2 * k], true, false);
    }

    /// Writes the parameters and eval-mode statistics into `out` in [`Actor::layout`]'s order.
    pub fn write_params(&self, out: &mut [f32]) {
        assert_eq!(out.len(), self.layout.len, "actor parameter vector length");
        let mut offset = 0;
        let mut put = |src: &[f32]| {
            out[offset..offset + src.len()].copy_from_slice(src);
            offset += src.len();
        };
        let net = &self.net;
        if let Some(bn) = &net.input_bn {
            for s in [
                &bn.scale.value[..],
                &bn.bias.value,
                &bn.running_mean,
                &bn.running_var,
            ] {
                put(s);
            }
        }
        for b in &net.blocks {
            put(&b.linear.weight.value);
            put(&b.linear.bias.value);
            if let Some(bn) = &b.bn {
                for s in [
                    &bn.scale.value[..],
                    &bn.bias.value,
                    &bn.running_mean,
                    &bn.running_var,
                ] {
                    put(s);
                }
            }
        }
        put(&net.out.weight.value);
        put(&net.out.bias.value);
        debug_assert_eq!(offset, self.layout.len);
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn StateVisitor) {
        self.net.visit(prefix, "head", v);
    }
}
