//! Weight initialisation as flax's default `Dense` (LeCun normal): a normal truncated at +-2 sigma, scaled
//! so that the truncated distribution's standard deviation is `sqrt(1 / fan_in)`; biases start at 0.

use rand::Rng;

/// Standard deviation of a unit normal truncated to [-2, 2] (JAX's correction constant).
const TRUNCATED_UNIT_STD: f64 = 0.879_625_661_034_239_8;

/// Fills `out` with truncated normal samples of standard deviation `sqrt(1 / fan_in)`.
pub fn lecun_truncated_normal<R: Rng + ?Sized>(rng: &mut R, fan_in: usize, out: &mut [f32]) {
    let sigma = (1.0 / fan_in as f64).sqrt() / TRUNCATED_UNIT_STD;
    let mut pair = [0.0f32; 2];
    let mut filled = 0;
    while filled < out.len() {
        shared::policy::fill_standard_normal(rng, &mut pair);
        for &z in &pair {
            if z.abs() <= 2.0 && filled < out.len() {
                out[filled] = (z as f64 * sigma) as f32;
                filled += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn samples_are_bounded_with_the_requested_std() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let fan_in = 64;
        let mut w = vec![0.0f32; 40_000];
        lecun_truncated_normal(&mut rng, fan_in, &mut w);
        let target = (1.0 / fan_in as f64).sqrt();
        let bound = 2.0 * target / TRUNCATED_UNIT_STD;
        assert!(w.iter().all(|&x| (x as f64).abs() <= bound + 1e-6));
        let var = w.iter().map(|&x| (x as f64).powi(2)).sum::<f64>() / w.len() as f64;
        assert!(
            (var.sqrt() / target - 1.0).abs() < 0.02,
            "std {} vs {target}",
            var.sqrt()
        );
    }
}
