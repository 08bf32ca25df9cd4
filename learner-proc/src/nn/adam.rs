//! Adam as optax's `adam` computes it: `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`, then
//! `p -= lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)` with `t` counted from 1.
//!
//! Each parameter group (critics, actor, temperature) has its own [`Adam`] with its own betas and step count;
//! the moments live in each [`Param`].

use super::param::Param;
use super::simd::vectorized;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl AdamConfig {
    pub fn new(lr: f32, beta1: f32, beta2: f32, eps: f32) -> Self {
        Self {
            lr,
            beta1,
            beta2,
            eps,
        }
    }
}

pub struct Adam {
    pub cfg: AdamConfig,
    /// Steps taken so far.
    pub t: u64,
}

impl Adam {
    pub fn new(cfg: AdamConfig) -> Self {
        Self { cfg, t: 0 }
    }

    /// Starts the next step of the group: counts it and fixes its bias corrections. Apply the returned step to
    /// every parameter of the group.
    pub fn next_step(&mut self) -> AdamStep {
        self.t += 1;
        let t = self.t as i32;
        AdamStep {
            cfg: self.cfg,
            bias1: (1.0 - f64::from(self.cfg.beta1).powi(t)) as f32,
            bias2: (1.0 - f64::from(self.cfg.beta2).powi(t)) as f32,
        }
    }
}

/// One Adam step of a parameter group, with its bias corrections.
#[derive(Clone, Copy, Debug)]
pub struct AdamStep {
    cfg: AdamConfig,
    bias1: f32,
    bias2: f32,
}

impl AdamStep {
    /// Moves `p` by its `grad`, updating its moments.
    pub fn apply(&self, p: &mut Param) {
        let Param {
            value,
            grad,
            adam_m,
            adam_v,
        } = p;
        let (c, bias1, bias2) = (self.cfg, self.bias1, self.bias2);
        vectorized(
            #[inline(always)]
            || {
                for (((w, &g), m), v) in value
                    .iter_mut()
                    .zip(grad.iter())
                    .zip(adam_m.iter_mut())
                    .zip(adam_v.iter_mut())
                {
                    *m = c.beta1 * *m + (1.0 - c.beta1) * g;
                    *v = c.beta2 * *v + (1.0 - c.beta2) * g * g;
                    *w -= c.lr * (*m / bias1) / ((*v / bias2).sqrt() + c.eps);
                }
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_steps_match_a_hand_computation() {
        let mut p = Param::new(vec![1.0, -2.0]);
        let mut adam = Adam::new(AdamConfig::new(0.1, 0.5, 0.999, 1e-8));
        p.grad.copy_from_slice(&[0.2, -4.0]);
        adam.next_step().apply(&mut p);
        // Step 1: m_hat = g, v_hat = g^2, so each weight moves by lr * sign(g) (up to eps).
        assert!(
            (p.value[0] - 0.9).abs() < 1e-6 && (p.value[1] + 1.9).abs() < 1e-6,
            "{:?}",
            p.value
        );
        p.grad.copy_from_slice(&[0.4, 0.0]);
        adam.next_step().apply(&mut p);
        // Step 2, weight 0: m = 0.5*0.1 + 0.5*0.4 = 0.25, m_hat = 0.25 / 0.75; v = 0.999*4e-5 + 0.001*0.16,
        // v_hat = v / (1 - 0.999^2).
        let m_hat = 0.25f64 / 0.75;
        let v_hat = (0.999 * 0.00004 + 0.001 * 0.16) / (1.0 - 0.999f64 * 0.999);
        let want = 0.9 - 0.1 * m_hat / (v_hat.sqrt() + 1e-8);
        assert!(
            (f64::from(p.value[0]) - want).abs() < 1e-6,
            "{} vs {want}",
            p.value[0]
        );
        assert_eq!(adam.t, 2);
    }
}
