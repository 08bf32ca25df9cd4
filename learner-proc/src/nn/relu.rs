//! ReLU fused with the bias add that precedes it, and its backward mask.
//!
//! Fusing saves one pass over the widest activations: the GEMM writes `x W`, one pass adds the bias and clips.

use super::simd::vectorized;

/// `z = max(z + b, 0)` row by row (`relu = false`: only the bias add).
pub fn bias_act_inplace(z: &mut [f32], bias: &[f32], relu: bool) {
    let width = bias.len();
    vectorized(
        #[inline(always)]
        || {
            for row in z.chunks_exact_mut(width) {
                if relu {
                    for (v, &b) in row.iter_mut().zip(bias) {
                        *v = (*v + b).max(0.0);
                    }
                } else {
                    for (v, &b) in row.iter_mut().zip(bias) {
                        *v += b;
                    }
                }
            }
        },
    )
}

/// Backward of ReLU given its output `h`: `g = 0` where `h <= 0` (JAX's convention at 0).
pub fn relu_backward_inplace(g: &mut [f32], h: &[f32]) {
    vectorized(
        #[inline(always)]
        || {
            for (gv, &hv) in g.iter_mut().zip(h) {
                *gv = if hv > 0.0 { *gv } else { 0.0 };
            }
        },
    )
}

/// Column sums of a row-major matrix into `out` (the bias gradient), overwriting it.
pub fn column_sums(m: &[f32], out: &mut [f32]) {
    let width = out.len();
    out.fill(0.0);
    vectorized(
        #[inline(always)]
        || {
            for row in m.chunks_exact(width) {
                for (o, &v) in out.iter_mut().zip(row) {
                    *o += v;
                }
            }
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bias_relu_and_its_mask() {
        let mut z = vec![1.0, -2.0, 0.5, -0.1];
        bias_act_inplace(&mut z, &[-1.5, 3.0], true);
        assert_eq!(z, vec![0.0, 1.0, 0.0, 2.9]);
        let mut g = vec![5.0, 6.0, 7.0, 8.0];
        relu_backward_inplace(&mut g, &z);
        assert_eq!(g, vec![0.0, 6.0, 0.0, 8.0]);
        let mut s = vec![0.0; 2];
        column_sums(&g, &mut s);
        assert_eq!(s, vec![0.0, 14.0]);
    }
}
