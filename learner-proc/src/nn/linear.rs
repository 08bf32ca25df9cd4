//! The dense layer `z = x W + b` (optionally followed by ReLU) and its backward pass.
//!
//! `W` is stored row-major `[fan_in, fan_out]`, the layout of `shared::policy`, so that the forward product
//! is row-major times row-major and the actor's weights are published without a transpose. The input
//! gradient `dZ W^T` then multiplies by a transposed view: the `gemm` crate runs that slower than row-major
//! and a transposed copy of `W` costs more than it saves (the strided writes of a wide transpose alias in the
//! cache), while faer's kernels run the view at full speed (`learner-proc bench --gemm-layouts` measures the
//! three), so wide layers compute the input gradient with faer.

use super::matmul::{MatMulConfig, MatRef, flops, matmul, matmul_faer};
use super::param::Param;
use super::profile::{Phase, timed};
use super::relu::{bias_act_inplace, column_sums};
use super::state::StateVisitor;

pub struct Linear {
    pub fan_in: usize,
    pub fan_out: usize,
    pub weight: Param,
    pub bias: Param,
}

/// Layers with at least this many weights compute the input gradient with faer.
const FAER_INPUT_GRAD_MIN_WEIGHTS: usize = 1 << 16;

impl Linear {
    pub fn new<R: rand::Rng + ?Sized>(fan_in: usize, fan_out: usize, rng: &mut R) -> Self {
        let mut w = vec![0.0; fan_in * fan_out];
        super::init::lecun_truncated_normal(rng, fan_in, &mut w);
        Self {
            fan_in,
            fan_out,
            weight: Param::new(w),
            bias: Param::zeros(fan_out),
        }
    }

    /// `z = x W + b`, then ReLU when `relu`; `x` is `[rows, fan_in]`, `z` `[rows, fan_out]`.
    pub fn forward(
        &self,
        mm: &MatMulConfig,
        phase: Phase,
        x: &[f32],
        rows: usize,
        z: &mut [f32],
        relu: bool,
    ) {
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
        timed(Phase::Normalisation, 0, || {
            bias_act_inplace(z, &self.bias.value, relu)
        });
    }

    /// Given `dz = dL/dz` for the input `x` of the last forward: writes the parameter gradients (when
    /// `param_grads`; the bias gradient only unless `bias_grad_ready`, i.e. already written by a fused
    /// kernel) and `dx = dz W^T` (when given).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &mut self,
        mm: &MatMulConfig,
        phase: Phase,
        x: &[f32],
        dz: &[f32],
        rows: usize,
        param_grads: bool,
        bias_grad_ready: bool,
        dx: Option<&mut [f32]>,
    ) {
        let dz_m = MatRef::row_major(dz, rows, self.fan_out);
        if param_grads {
            timed(phase, flops(self.fan_in, self.fan_out, rows), || {
                matmul(
                    mm,
                    &mut self.weight.grad,
                    MatRef::row_major(x, rows, self.fan_in).t(),
                    dz_m,
                    false,
                )
            });
            if !bias_grad_ready {
                timed(Phase::Normalisation, 0, || {
                    column_sums(&dz[..rows * self.fan_out], &mut self.bias.grad)
                });
            }
        }
        if let Some(dx) = dx {
            let w_t = MatRef::row_major(&self.weight.value, self.fan_in, self.fan_out).t();
            let dx = &mut dx[..rows * self.fan_in];
            timed(phase, flops(rows, self.fan_in, self.fan_out), || {
                if self.fan_in * self.fan_out >= FAER_INPUT_GRAD_MIN_WEIGHTS {
                    matmul_faer(mm, dx, dz_m, w_t)
                } else {
                    matmul(mm, dx, dz_m, w_t, false)
                }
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn wide_and_narrow_layers_give_the_same_input_gradient() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (fan_in, fan_out, rows) = (300, 256, 3); // 76 800 weights: the faer path
        let mut wide = Linear::new(fan_in, fan_out, &mut rng);
        assert!(fan_in * fan_out >= FAER_INPUT_GRAD_MIN_WEIGHTS);
        let x: Vec<f32> = (0..rows * fan_in)
            .map(|i| (i as f32 * 0.01).sin())
            .collect();
        let dz: Vec<f32> = (0..rows * fan_out)
            .map(|i| (i as f32 * 0.03).cos())
            .collect();
        let mm = MatMulConfig::default();
        let mut dx = vec![0.0; rows * fan_in];
        wide.backward(
            &mm,
            Phase::CriticGemm,
            &x,
            &dz,
            rows,
            true,
            false,
            Some(&mut dx),
        );
        for r in 0..rows {
            for i in (0..fan_in).step_by(37) {
                let want: f32 = (0..fan_out)
                    .map(|o| dz[r * fan_out + o] * wide.weight.value[i * fan_out + o])
                    .sum();
                assert!((dx[r * fan_in + i] - want).abs() < 1e-4, "{r} {i}");
            }
        }
        let i = 7;
        let want: f32 = (0..rows)
            .map(|r| x[r * fan_in + i] * dz[r * fan_out + 5])
            .sum();
        assert!((wide.weight.grad[i * fan_out + 5] - want).abs() < 1e-4);
    }
}
