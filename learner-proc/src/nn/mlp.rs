//! The network shape of SBX's CrossQ and SAC actors and critics: optional BatchRenorm on the input, then
//! `Dense -> ReLU -> (BatchRenorm)` blocks, then a linear output layer, with every activation buffer allocated
//! for the largest batch at construction.

use super::Mode;
use super::batch_renorm::{BatchRenorm, BatchRenormConfig};
use super::linear::Linear;
use super::matmul::MatMulConfig;
use super::param::Param;
use super::profile::{Phase, timed};
use super::state::StateVisitor;

#[derive(Clone, Debug, PartialEq)]
pub struct MlpConfig {
    pub input: usize,
    pub hidden: Vec<usize>,
    pub output: usize,
    /// BatchRenorm on the input and after every ReLU when set.
    pub batch_norm: Option<BatchRenormConfig>,
    pub max_rows: usize,
}

pub struct Block {
    pub linear: Linear,
    pub bn: Option<BatchRenorm>,
    /// ReLU output `[rows, width]` (the BatchRenorm's input).
    h: Vec<f32>,
    /// BatchRenorm output (unused without normalisation: `h` is the block's output then).
    y: Vec<f32>,
}

pub struct Mlp {
    pub cfg: MlpConfig,
    pub input_bn: Option<BatchRenorm>,
    pub blocks: Vec<Block>,
    pub out: Linear,
    /// Which profile phase this network's matrix products are charged to.
    pub gemm_phase: Phase,
    pub mm: MatMulConfig,
    x: Vec<f32>,
    x_norm: Vec<f32>,
    output: Vec<f32>,
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
    grad_input: Vec<f32>,
    rows: usize,
}

impl Mlp {
    pub fn new<R: rand::Rng + ?Sized>(
        cfg: MlpConfig,
        mm: MatMulConfig,
        gemm_phase: Phase,
        rng: &mut R,
    ) -> Self {
        let n = cfg.max_rows;
        let widest = cfg
            .hidden
            .iter()
            .copied()
            .chain([cfg.input, cfg.output])
            .max()
            .unwrap_or(0);
        let mut fan_in = cfg.input;
        let blocks = cfg
            .hidden
            .iter()
            .map(|&w| {
                let b = Block {
                    linear: Linear::new(fan_in, w, rng),
                    bn: cfg.batch_norm.map(|c| BatchRenorm::new(w, c)),
                    h: vec![0.0; n * w],
                    y: if cfg.batch_norm.is_some() {
                        vec![0.0; n * w]
                    } else {
                        Vec::new()
                    },
                };
                fan_in = w;
                b
            })
            .collect();
        Self {
            input_bn: cfg.batch_norm.map(|c| BatchRenorm::new(cfg.input, c)),
            blocks,
            out: Linear::new(fan_in, cfg.output, rng),
            gemm_phase,
            mm,
            x: vec![0.0; n * cfg.input],
            x_norm: if cfg.batch_norm.is_some() {
                vec![0.0; n * cfg.input]
            } else {
                Vec::new()
            },
            output: vec![0.0; n * cfg.output],
            grad_a: vec![0.0; n * widest],
            grad_b: vec![0.0; n * widest],
            grad_input: vec![0.0; n * cfg.input],
            rows: 0,
            cfg,
        }
    }

    /// The input buffer for the next forward pass of `rows` rows, to be filled by the caller.
    pub fn input_mut(&mut self, rows: usize) -> &mut [f32] {
        assert!(
            rows <= self.cfg.max_rows,
            "{rows} rows exceed the preallocated {}",
            self.cfg.max_rows
        );
        &mut self.x[..rows * self.cfg.input]
    }

    /// Forward pass over the `rows` rows of the input buffer; returns the output `[rows, output]`.
    pub fn forward(&mut self, rows: usize, mode: Mode) -> &[f32] {
        assert!(
            rows <= self.cfg.max_rows,
            "{rows} rows exceed the preallocated {}",
            self.cfg.max_rows
        );
        self.rows = rows;
        let mut input: &[f32] = &self.x;
        if let Some(bn) = &mut self.input_bn {
            timed(Phase::Normalisation, 0, || {
                bn.forward(&self.x, rows, &mut self.x_norm, mode)
            });
            input = &self.x_norm;
        }
        for b in &mut self.blocks {
            b.linear
                .forward(&self.mm, self.gemm_phase, input, rows, &mut b.h, true);
            if let Some(bn) = &mut b.bn {
                timed(Phase::Normalisation, 0, || {
                    bn.forward(&b.h, rows, &mut b.y, mode)
                });
                input = &b.y;
            } else {
                input = &b.h;
            }
        }
        self.out.forward(
            &self.mm,
            self.gemm_phase,
            input,
            rows,
            &mut self.output,
            false,
        );
        &self.output[..rows * self.cfg.output]
    }

    /// Backward pass of the last forward, from `d_out = dL/doutput` (`[rows, output]`). Writes every
    /// parameter's `grad` when `param_grads`; computes `dL/dinput` (see [`Mlp::input_grad`]) when `input_grad`.
    pub fn backward(&mut self, d_out: &[f32], param_grads: bool, input_grad: bool) {
        let rows = self.rows;
        let (mm, phase) = (self.mm, self.gemm_phase);
        let nb = self.blocks.len();
        let last_out: &[f32] = match self.blocks.last() {
            Some(b) if b.bn.is_some() => &b.y,
            Some(b) => &b.h,
            None => unreachable!("an Mlp has at least one hidden block"),
        };
        // g holds dL/d(output of block i) in grad_a, ping-ponging with grad_b.
        let (mut g, mut spare) = (&mut self.grad_a, &mut self.grad_b);
        self.out.backward(
            &mm,
            phase,
            last_out,
            d_out,
            rows,
            param_grads,
            false,
            Some(&mut g[..]),
        );
        for i in (0..nb).rev() {
            let (before, rest) = self.blocks.split_at_mut(i);
            let b = &mut rest[0];
            // Through BatchRenorm (and the ReLU mask, and the bias gradient in the same pass), or the ReLU
            // mask alone.
            let bias_grad_ready = param_grads && b.bn.is_some();
            timed(Phase::Normalisation, 0, || match &mut b.bn {
                Some(bn) => {
                    let bias_grad = param_grads.then_some(&mut b.linear.bias.grad[..]);
                    bn.backward(&b.h, g, rows, param_grads, true, bias_grad)
                }
                None => super::relu::relu_backward_inplace(
                    &mut g[..rows * b.linear.fan_out],
                    &b.h[..rows * b.linear.fan_out],
                ),
            });
            let block_input: &[f32] = if i == 0 {
                if self.input_bn.is_some() {
                    &self.x_norm
                } else {
                    &self.x
                }
            } else {
                let p = &before[i - 1];
                if p.bn.is_some() { &p.y } else { &p.h }
            };
            // The first layer's dx feeds the input normalisation's parameter gradients too.
            let need_dx = i > 0 || input_grad || (param_grads && self.input_bn.is_some());
            let dx = if i == 0 {
                &mut self.grad_input[..]
            } else {
                &mut spare[..]
            };
            b.linear.backward(
                &mm,
                phase,
                block_input,
                g,
                rows,
                param_grads,
                bias_grad_ready,
                need_dx.then_some(dx),
            );
            if i > 0 {
                std::mem::swap(&mut g, &mut spare);
            }
        }
        if (input_grad || param_grads)
            && let Some(bn) = &mut self.input_bn
        {
            timed(Phase::Normalisation, 0, || {
                bn.backward(
                    &self.x,
                    &mut self.grad_input,
                    rows,
                    param_grads,
                    false,
                    None,
                )
            });
        }
    }

    /// `dL/dinput` of the last backward pass with `input_grad`, `[rows, input]`.
    pub fn input_grad(&self) -> &[f32] {
        &self.grad_input[..self.rows * self.cfg.input]
    }

    pub fn output(&self) -> &[f32] {
        &self.output[..self.rows * self.cfg.output]
    }

    /// Calls `f` on every trainable parameter, in a fixed order.
    pub fn for_each_param(&mut self, f: &mut dyn FnMut(&mut Param)) {
        if let Some(bn) = &mut self.input_bn {
            bn.params_mut().into_iter().for_each(&mut *f);
        }
        for b in &mut self.blocks {
            b.linear.params_mut().into_iter().for_each(&mut *f);
            if let Some(bn) = &mut b.bn {
                bn.params_mut().into_iter().for_each(&mut *f);
            }
        }
        self.out.params_mut().into_iter().for_each(&mut *f);
    }

    /// State under the names of `shared::policy` (`bn0`, `fc{k}`, `bn{k}`, then `out_name` for the output).
    pub fn visit(&mut self, prefix: &str, out_name: &str, v: &mut dyn StateVisitor) {
        if let Some(bn) = &mut self.input_bn {
            bn.visit(&format!("{prefix}bn0"), v);
        }
        for (i, b) in self.blocks.iter_mut().enumerate() {
            b.linear.visit(&format!("{prefix}fc{}", i + 1), v);
            if let Some(bn) = &mut b.bn {
                bn.visit(&format!("{prefix}bn{}", i + 1), v);
            }
        }
        self.out.visit(&format!("{prefix}{out_name}"), v);
    }

    /// `self = tau * source + (1 - tau) * self` for every parameter and running statistic (target networks);
    /// `source` must have the same configuration.
    pub fn polyak_from(&mut self, source: &Mlp, tau: f32) {
        assert_eq!(
            self.cfg, source.cfg,
            "Polyak averaging between networks of different shapes"
        );
        let mix = |dst: &mut [f32], src: &[f32]| {
            for (d, &s) in dst.iter_mut().zip(src) {
                *d = tau * s + (1.0 - tau) * *d;
            }
        };
        let mix_bn = |dst: &mut BatchRenorm, src: &BatchRenorm| {
            mix(&mut dst.scale.value, &src.scale.value);
            mix(&mut dst.bias.value, &src.bias.value);
            mix(&mut dst.running_mean, &src.running_mean);
            mix(&mut dst.running_var, &src.running_var);
        };
        if let (Some(d), Some(s)) = (&mut self.input_bn, &source.input_bn) {
            mix_bn(d, s);
        }
        for (d, s) in self.blocks.iter_mut().zip(&source.blocks) {
            mix(&mut d.linear.weight.value, &s.linear.weight.value);
            mix(&mut d.linear.bias.value, &s.linear.bias.value);
            if let (Some(d), Some(s)) = (&mut d.bn, &s.bn) {
                mix_bn(d, s);
            }
        }
        mix(&mut self.out.weight.value, &source.out.weight.value);
        mix(&mut self.out.bias.value, &source.out.bias.value);
    }
}
