//! Batch Renormalization (Ioffe 2017) exactly as SBX 0.20.0's flax `BatchRenorm` computes it.
//!
//! Train mode normalises with the batch statistics (mean and biased variance over the rows) corrected
//! towards the running statistics: with `r = clip(sqrt(var + eps) / sqrt(ra_var + eps), 1/r_max, r_max)` and
//! `d = clip((mean - ra_mean) / sqrt(ra_var + eps), -d_max, d_max)`, both constants for the gradient,
//! `y = (x - m_c) / sqrt(v_c + eps) * scale + bias` where `m_c = mean - d * sqrt(var) / r`, `v_c = var / r^2`.
//! For the first `warmup_steps` train-mode calls of the layer `r = 1, d = 0` (plain BatchNorm, a hard switch).
//! Every train-mode call then moves the running statistics by `momentum` and counts one step. The gradient
//! flows through the batch mean and variance, so rows influence each other's gradients. Eval mode uses the
//! running statistics alone. The running statistics start at mean 0, variance 1.

use super::Mode;
use super::param::Param;
use super::simd::vectorized;
use super::state::StateVisitor;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatchRenormConfig {
    pub momentum: f32,
    pub eps: f32,
    pub r_max: f32,
    pub d_max: f32,
    /// Train-mode calls done as plain BatchNorm before renormalisation starts.
    pub warmup_steps: u64,
}

impl Default for BatchRenormConfig {
    fn default() -> Self {
        Self {
            momentum: 0.99,
            eps: 1e-3,
            r_max: 3.0,
            d_max: 5.0,
            warmup_steps: 100_000,
        }
    }
}

pub struct BatchRenorm {
    pub width: usize,
    pub cfg: BatchRenormConfig,
    pub scale: Param,
    pub bias: Param,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
    /// Train-mode calls so far.
    pub steps: u64,
    // What the last forward pass used, for its backward pass.
    last_mode: Mode,
    batch_mean: Vec<f32>,
    batch_var: Vec<f32>,
    used_mean: Vec<f32>,
    inv_std: Vec<f32>,
    r: Vec<f32>,
    d: Vec<f32>,
    sum_g: Vec<f32>,
    sum_gx: Vec<f32>,
    coef_a: Vec<f32>,
    coef_b: Vec<f32>,
    coef_c: Vec<f32>,
}

impl BatchRenorm {
    pub fn new(width: usize, cfg: BatchRenormConfig) -> Self {
        let z = || vec![0.0f32; width];
        Self {
            width,
            cfg,
            scale: Param::filled(width, 1.0),
            bias: Param::zeros(width),
            running_mean: z(),
            running_var: vec![1.0; width],
            steps: 0,
            last_mode: Mode::Eval,
            batch_mean: z(),
            batch_var: z(),
            used_mean: z(),
            inv_std: z(),
            r: vec![1.0; width],
            d: z(),
            sum_g: z(),
            sum_gx: z(),
            coef_a: z(),
            coef_b: z(),
            coef_c: z(),
        }
    }

    pub fn is_warmed_up(&self) -> bool {
        self.steps >= self.cfg.warmup_steps
    }

    /// Normalises `x` (`[rows, width]`) into `y`.
    pub fn forward(&mut self, x: &[f32], rows: usize, y: &mut [f32], mode: Mode) {
        let w = self.width;
        let (x, y) = (&x[..rows * w], &mut y[..rows * w]);
        self.last_mode = mode;
        match mode {
            Mode::Eval => {
                for j in 0..w {
                    self.used_mean[j] = self.running_mean[j];
                    self.inv_std[j] = 1.0 / (self.running_var[j] + self.cfg.eps).sqrt();
                }
            }
            Mode::Train => {
                column_mean_var(
                    x,
                    w,
                    &mut self.batch_mean,
                    &mut self.batch_var,
                    &mut self.sum_g,
                );
                let warmed_up = self.is_warmed_up();
                let c = self.cfg;
                for j in 0..w {
                    let (mean, var) = (self.batch_mean[j], self.batch_var[j]);
                    let (r, d) = if warmed_up {
                        let ra_std = (self.running_var[j] + c.eps).sqrt();
                        let r = ((var + c.eps).sqrt() / ra_std).clamp(1.0 / c.r_max, c.r_max);
                        let d = ((mean - self.running_mean[j]) / ra_std).clamp(-c.d_max, c.d_max);
                        (r, d)
                    } else {
                        (1.0, 0.0)
                    };
                    self.r[j] = r;
                    self.d[j] = d;
                    self.used_mean[j] = mean - d * var.sqrt() / r;
                    self.inv_std[j] = 1.0 / (var / (r * r) + c.eps).sqrt();
                    self.running_mean[j] =
                        c.momentum * self.running_mean[j] + (1.0 - c.momentum) * mean;
                    self.running_var[j] =
                        c.momentum * self.running_var[j] + (1.0 - c.momentum) * var;
                }
                self.steps += 1;
            }
        }
        // y = x * mul + add with mul = inv_std * scale, add = bias - used_mean * mul.
        for j in 0..w {
            self.coef_a[j] = self.inv_std[j] * self.scale.value[j];
            self.coef_b[j] = self.bias.value[j] - self.used_mean[j] * self.coef_a[j];
        }
        let (mul, add) = (&self.coef_a, &self.coef_b);
        vectorized(
            #[inline(always)]
            || {
                for (xr, yr) in x.chunks_exact(w).zip(y.chunks_exact_mut(w)) {
                    for ((yv, &xv), (&m, &a)) in yr.iter_mut().zip(xr).zip(mul.iter().zip(add)) {
                        *yv = xv * m + a;
                    }
                }
            },
        );
    }

    /// Turns `g = dL/dy` into `dL/dx` in place for the `x` of the last forward pass, writing the gradients of
    /// scale and bias when `param_grads`. With `relu_mask`, `x` is a ReLU's output and the result is already
    /// multiplied by the ReLU's derivative (`x > 0`). With `result_column_sums`, the column sums of the
    /// result are written there too (the preceding layer's bias gradient, without another pass).
    pub fn backward(
        &mut self,
        x: &[f32],
        g: &mut [f32],
        rows: usize,
        param_grads: bool,
        relu_mask: bool,
        result_column_sums: Option<&mut [f32]>,
    ) {
        let w = self.width;
        let (x, g) = (&x[..rows * w], &mut g[..rows * w]);
        // Sums of g and g * (x - centre) per feature; centre = batch mean in train mode, running mean in eval.
        let centre = match self.last_mode {
            Mode::Train => &self.batch_mean,
            Mode::Eval => &self.used_mean,
        };
        let (sum_g, sum_gx) = (&mut self.sum_g, &mut self.sum_gx);
        sum_g.fill(0.0);
        sum_gx.fill(0.0);
        vectorized(
            #[inline(always)]
            || {
                for (xr, gr) in x.chunks_exact(w).zip(g.chunks_exact(w)) {
                    for (((sg, sgx), (&gv, &xv)), &c) in sum_g
                        .iter_mut()
                        .zip(sum_gx.iter_mut())
                        .zip(gr.iter().zip(xr))
                        .zip(centre.iter())
                    {
                        *sg += gv;
                        *sgx += gv * (xv - c);
                    }
                }
            },
        );
        let n = rows as f32;
        for j in 0..w {
            let (inv, scale) = (self.inv_std[j], self.scale.value[j]);
            // sum of g * (x - used_mean): equal to sum_gx in eval mode, shifted in train mode.
            let sum_gxc = sum_gx[j] + (centre[j] - self.used_mean[j]) * sum_g[j];
            if param_grads {
                self.scale.grad[j] = inv * sum_gxc;
                self.bias.grad[j] = sum_g[j];
            }
            self.coef_a[j] = scale * inv;
            match self.last_mode {
                Mode::Eval => {
                    self.coef_b[j] = 0.0;
                    self.coef_c[j] = 0.0;
                }
                Mode::Train => {
                    let (r, d, var, mean) =
                        (self.r[j], self.d[j], self.batch_var[j], self.batch_mean[j]);
                    let d_used_mean = -scale * inv * sum_g[j];
                    let d_used_var = -0.5 * scale * inv * inv * inv * sum_gxc;
                    let mut d_var = d_used_var / (r * r);
                    // m_c = mean - d * sqrt(var) / r; the term vanishes where d = 0 (always during warmup) and
                    // is skipped at var = 0, where every x - mean is 0 and it would multiply nothing.
                    if d != 0.0 && var > 0.0 {
                        d_var += d_used_mean * (-(d / r) * 0.5 / var.sqrt());
                    }
                    let c = 2.0 * d_var / n;
                    self.coef_c[j] = c;
                    self.coef_b[j] = d_used_mean / n - c * mean;
                }
            }
        }
        let (a, b, c) = (&self.coef_a, &self.coef_b, &self.coef_c);
        // The column sums go to the caller's buffer, or to scratch no longer needed.
        let col = result_column_sums.unwrap_or(&mut self.sum_g[..]);
        col.fill(0.0);
        vectorized(
            #[inline(always)]
            || {
                for (xr, gr) in x.chunks_exact(w).zip(g.chunks_exact_mut(w)) {
                    let lanes = gr
                        .iter_mut()
                        .zip(xr)
                        .zip(col.iter_mut())
                        .zip(a.iter().zip(b).zip(c));
                    if relu_mask {
                        for (((gv, &xv), cs), ((&av, &bv), &cv)) in lanes {
                            let v = av * *gv + bv + cv * xv;
                            *gv = if xv > 0.0 { v } else { 0.0 };
                            *cs += *gv;
                        }
                    } else {
                        for (((gv, &xv), cs), ((&av, &bv), &cv)) in lanes {
                            *gv = av * *gv + bv + cv * xv;
                            *cs += *gv;
                        }
                    }
                }
            },
        );
    }

    pub fn params_mut(&mut self) -> [&mut Param; 2] {
        [&mut self.scale, &mut self.bias]
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn StateVisitor) {
        self.scale.visit(&format!("{prefix}.scale"), v);
        self.bias.visit(&format!("{prefix}.bias"), v);
        v.tensor(&format!("{prefix}.mean"), &mut self.running_mean);
        v.tensor(&format!("{prefix}.var"), &mut self.running_var);
        v.counter(&format!("{prefix}.steps"), &mut self.steps);
    }
}

/// Mean and biased variance of every column (two passes, for accuracy); `scratch` is `width` long.
fn column_mean_var(x: &[f32], w: usize, mean: &mut [f32], var: &mut [f32], scratch: &mut [f32]) {
    // One pass over x: sums of (x - shift) and its square, with the first row as the shift so that large
    // offsets do not cancel the variance away.
    let n = (x.len() / w) as f32;
    let shift = &x[..w];
    vectorized(
        #[inline(always)]
        || {
            scratch.fill(0.0);
            var.fill(0.0);
            for xr in x.chunks_exact(w) {
                for ((s, sq), (&xv, &c)) in scratch
                    .iter_mut()
                    .zip(var.iter_mut())
                    .zip(xr.iter().zip(shift))
                {
                    let dev = xv - c;
                    *s += dev;
                    *sq += dev * dev;
                }
            }
            for (((m, v), &s), &c) in mean
                .iter_mut()
                .zip(var.iter_mut())
                .zip(scratch.iter())
                .zip(shift)
            {
                let centred_mean = s / n;
                *m = c + centred_mean;
                *v = (*v / n - centred_mean * centred_mean).max(0.0);
            }
        },
    );
}

#[cfg(test)]
mod tests {
    //! Golden vectors produced by SBX's flax module itself.
    use super::*;

    const X: [f32; 12] = [
        0.5, -1.0, 2.0, 1.5, 0.0, -2.0, -0.5, 3.0, 1.0, 2.5, 1.0, 0.0,
    ];
    const G: [f32; 12] = [1.0, 2.0, 3.0, -1.0, 0.5, 0.0, 0.0, 0.0, 1.0, 2.0, -1.0, 0.5];

    fn layer(steps: u64) -> BatchRenorm {
        let mut l = BatchRenorm::new(3, BatchRenormConfig::default());
        l.scale.value.copy_from_slice(&[1.0, 0.5, 2.0]);
        l.bias.value.copy_from_slice(&[0.0, 0.1, -0.2]);
        l.running_mean.copy_from_slice(&[0.2, 0.3, -0.1]);
        l.running_var.copy_from_slice(&[0.5, 4.0, 1.0]);
        l.steps = steps;
        l
    }

    fn close(got: &[f32], want: &[f32], tol: f32) {
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g - w).abs() <= tol * (1.0 + w.abs()),
                "got {got:?}, want {want:?}"
            );
        }
    }

    #[test]
    fn warmup_matches_sbx() {
        let mut l = layer(0);
        let mut y = [0.0; 12];
        l.forward(&X, 4, &mut y, Mode::Train);
        close(&y[..3], &[-0.447035, -0.491473, 2.165891], 1e-5);
        close(&l.running_mean, &[0.208, 0.3045, -0.0965], 1e-6);
        close(&l.running_var, &[0.5075, 3.981875, 1.011875], 1e-6);
        assert_eq!(l.steps, 1);
        let mut g = G;
        l.backward(&X, &mut g, 4, true, false, None);
        close(&g[..3], &[0.625706, 0.270515, 0.947083], 1e-5);
        close(&l.scale.grad, &[1.788139, -2.788372, 3.971317], 1e-5);
        close(&l.bias.grad, &[2.0, 1.5, 4.5], 1e-6);
    }

    #[test]
    fn renorm_phase_matches_sbx() {
        let mut l = layer(100_000);
        let mut y = [0.0; 12];
        l.forward(&X, 4, &mut y, Mode::Train);
        close(&y[..3], &[0.423136, -0.225019, 3.996604], 1e-5);
        let mut g = G;
        l.backward(&X, &mut g, 4, true, false, None);
        close(&g[..3], &[0.987357, 0.200039, 1.401895], 1e-5);
        close(&l.scale.grad, &[5.082142, -1.72504, 7.443901], 1e-5);
    }

    #[test]
    fn eval_mode_matches_sbx_and_leaves_statistics_alone() {
        let mut l = layer(3);
        let mut y = [0.0; 12];
        l.forward(&X, 4, &mut y, Mode::Eval);
        close(&y[..3], &[0.42384, -0.224959, 3.997901], 1e-5);
        assert_eq!(l.steps, 3);
        assert_eq!(l.running_mean, vec![0.2, 0.3, -0.1]);
    }

    #[test]
    fn warmup_switch_is_hard_at_the_configured_step() {
        let mut l = layer(99_999);
        let mut y = [0.0; 12];
        l.forward(&X, 4, &mut y, Mode::Train);
        close(&y[..3], &[-0.447035, -0.491473, 2.165891], 1e-5);
        assert!(l.is_warmed_up());
    }
}
