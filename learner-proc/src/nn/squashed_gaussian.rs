//! The tanh-squashed Gaussian policy head: sampling with the reparameterisation `u = mean + std * eps`,
//! `a = tanh(u)`, the exact log-probability and its backward pass.
//!
//! `log_prob(a) = sum_j [N(u_j; mean_j, std_j) log-density - 2 (ln 2 - u_j - softplus(-2 u_j))]`, the second
//! term being `log(1 - tanh(u)^2)` in a form that stays finite for large `|u|` (tfp's `Tanh` bijector; no
//! epsilon). `log_std` is clipped to `[log_std_min, log_std_max]` before use.

const HALF_LN_TAU: f32 = 0.918_938_5; // 0.5 * ln(2 pi)

/// `ln(1 + e^x)` without overflow.
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// `log(1 - tanh(u)^2)`, finite for every finite `u`.
#[inline(always)]
pub fn log_tanh_jacobian(u: f32) -> f32 {
    2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u))
}

/// Log-probability of the squashed action `tanh(u)` under the squashed Gaussian of `mean`, `log_std` (already
/// clipped), summed over the action dimensions.
pub fn log_prob(mean: &[f32], log_std: &[f32], u: &[f32]) -> f32 {
    let mut lp = 0.0;
    for j in 0..mean.len() {
        let z = (u[j] - mean[j]) / log_std[j].exp();
        lp += -0.5 * z * z - log_std[j] - HALF_LN_TAU - log_tanh_jacobian(u[j]);
    }
    lp
}

/// One row's sample: from the head's raw output `head = [mean..., raw_log_std...]` and standard normal `eps`,
/// writes `u`, `a = tanh(u)` and returns the log-probability. Log-density of the Gaussian at its own sample is
/// `-eps^2 / 2 - log_std - ln(2 pi) / 2`.
pub fn sample_row(
    head: &[f32],
    eps: &[f32],
    log_std_min: f32,
    log_std_max: f32,
    u: &mut [f32],
    a: &mut [f32],
) -> f32 {
    let k = eps.len();
    let mut lp = 0.0;
    for j in 0..k {
        let log_std = head[k + j].clamp(log_std_min, log_std_max);
        u[j] = head[j] + log_std.exp() * eps[j];
        a[j] = u[j].tanh();
        lp += -0.5 * eps[j] * eps[j] - log_std - HALF_LN_TAU - log_tanh_jacobian(u[j]);
    }
    lp
}

/// Backward of [`sample_row`]: given `dL/da` (per dimension) and `dL/dlog_prob` of the row, writes
/// `dL/dhead` (mean part, then the raw log_std part, zero where the clip was active).
#[allow(clippy::too_many_arguments)]
pub fn sample_row_backward(
    head: &[f32],
    eps: &[f32],
    a: &[f32],
    d_a: &[f32],
    d_log_prob: f32,
    log_std_min: f32,
    log_std_max: f32,
    d_head: &mut [f32],
) {
    let k = eps.len();
    for j in 0..k {
        // log_prob depends on u only through -log(1 - tanh(u)^2), whose derivative is 2 tanh(u); the Gaussian
        // density at its own reparameterised sample depends on mean and std only through -log_std.
        let d_u = d_a[j] * (1.0 - a[j] * a[j]) + d_log_prob * 2.0 * a[j];
        d_head[j] = d_u;
        let raw = head[k + j];
        d_head[k + j] = if raw > log_std_min && raw < log_std_max {
            let std = raw.exp();
            d_u * std * eps[j] - d_log_prob
        } else {
            0.0
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_prob_matches_the_golden_value() {
        let lp = log_prob(&[0.3, -1.0], &[-0.5, 0.2], &[0.9, -2.5]);
        assert!((lp - 1.565519).abs() < 1e-5, "{lp}");
        // The sampling path gives the same number for the eps that produces this u.
        let eps = [(0.9 - 0.3) / (-0.5f32).exp(), (-2.5 + 1.0) / 0.2f32.exp()];
        let (mut u, mut a) = ([0.0; 2], [0.0; 2]);
        let lp2 = sample_row(&[0.3, -1.0, -0.5, 0.2], &eps, -20.0, 2.0, &mut u, &mut a);
        assert!(
            (lp2 - lp).abs() < 1e-5
                && (u[1] + 2.5).abs() < 1e-5
                && (a[0] - 0.9f32.tanh()).abs() < 1e-6
        );
    }

    #[test]
    fn jacobian_term_is_finite_and_exact_far_out() {
        for u in [-30.0f32, -5.0, 0.0, 0.7, 12.0, 40.0] {
            let j = log_tanh_jacobian(u);
            assert!(j.is_finite());
            if u.abs() < 5.0 {
                assert!((j - (1.0 - u.tanh().powi(2)).ln()).abs() < 1e-4, "{u}");
            }
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        let head = [0.3f32, -1.0, -0.5, 2.5]; // second log_std clipped at 2
        let eps = [0.7f32, -1.2];
        let d_a = [0.4f32, -0.3];
        let d_lp = 0.6f32;
        let loss = |h: &[f32]| {
            let (mut u, mut a) = ([0.0; 2], [0.0; 2]);
            let lp = sample_row(h, &eps, -20.0, 2.0, &mut u, &mut a);
            f64::from(d_a[0] * a[0] + d_a[1] * a[1] + d_lp * lp)
        };
        let (mut u, mut a) = ([0.0; 2], [0.0; 2]);
        sample_row(&head, &eps, -20.0, 2.0, &mut u, &mut a);
        let mut d_head = [0.0; 4];
        sample_row_backward(&head, &eps, &a, &d_a, d_lp, -20.0, 2.0, &mut d_head);
        for i in 0..4 {
            let h = 1e-3;
            let (mut p, mut m) = (head, head);
            p[i] += h;
            m[i] -= h;
            let fd = (loss(&p) - loss(&m)) / (2.0 * f64::from(h));
            assert!(
                (fd - f64::from(d_head[i])).abs() < 2e-3,
                "{i}: fd {fd} vs {}",
                d_head[i]
            );
        }
    }
}
