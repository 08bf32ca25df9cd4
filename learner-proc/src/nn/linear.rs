//! The dense layer `z = x W + b` (optionally followed by ReLU) and its backward pass.
//!
//! `W` is stored row-major `[fan_in, fan_out]`, the layout of `shared::policy`, so that the forward product
//! is row-major times row-major and the actor's weights are published without a transpose.

use super::matmul::{MatMulConfig, MatRef, flops, matmul};
use super::param::Param;
use super::profile::{Phase, timed};
use super::relu::{bias_act_inplace, column_sums};
use crate::agent::StateVisitor;

pub struct Linear {
    pub fan_in: usize,
    pub fan_out: usize,
    pub weight: Param,
    pub bias: Param,
}

impl Linear {
    pub fn new<R: rand::Rng + ?Sized>(fan_in: usize, fan_out: usize, rng: &mut R) -> Self {
        let mut w = vec![0.0; fan_in * fan_out];
        super::init::lecun_truncated_normal(rng, fan_in, &mut w);
        Self { fan_in, fan_out, weight: Param::new(w), bias: Param::zeros(fan_out) }
    }

    /// `z = x W + b`, then ReLU when `relu`; `x` is `[rows, fan_in]`, `z` `[rows, fan_out]`.
    pub fn forward(&self, mm: &MatMulConfig, phase: Phase, x: &[f32], rows: usize, z: &mut [f32], relu: bool) {
        let z = &mut z[..rows * self.fan_out];
        timed(phase, flops(rows, self.fan_out, self.fan_in), || {
            matmul(
                mm,
                z,
                MatRef::row_major(x, rows, self.fan_in),
                MatRef::row_major(&self.weight.value, self.fan_in, self.fan_out),
                false,
            )
        });
        timed(Phase::Normalisation, 0, || bias_act_inplace(z, &self.bias.value, relu));
    }

    /// Given `dz = dL/dz` for the input `x` of the last forward: writes the parameter gradients (when
    /// `param_grads`) and `dx = dz W^T` (when given).
    pub fn backward(
        &mut self,
        mm: &MatMulConfig,
        phase: Phase,
        x: &[f32],
        dz: &[f32],
        rows: usize,
        param_grads: bool,
        dx: Option<&mut [f32]>,
    ) {
        let dz_m = MatRef::row_major(dz, rows, self.fan_out);
        if param_grads {
            timed(phase, flops(self.fan_in, self.fan_out, rows), || {
                matmul(mm, &mut self.weight.grad, MatRef::row_major(x, rows, self.fan_in).t(), dz_m, false)
            });
            timed(Phase::Normalisation, 0, || column_sums(&dz[..rows * self.fan_out], &mut self.bias.grad));
        }
        if let Some(dx) = dx {
            timed(phase, flops(rows, self.fan_in, self.fan_out), || {
                matmul(
                    mm,
                    &mut dx[..rows * self.fan_in],
                    dz_m,
                    MatRef::row_major(&self.weight.value, self.fan_in, self.fan_out).t(),
                    false,
                )
            });
        }
    }

    pub fn params_mut(&mut self) -> [&mut Param; 2] {
        [&mut self.weight, &mut self.bias]
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn StateVisitor) {
        self.weight.visit(&format!("{prefix}.weight"), v);
        self.bias.visit(&format!("{prefix}.bias"), v);
    }
}
