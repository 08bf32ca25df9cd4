//! The critics' regression loss: `0.5 * mean((y - q)^2)` against a fixed target `y`, and its gradient.

/// Returns `0.5 * mean((y - q)^2)` and writes `dL/dq = (q - y) / n` into `dq`.
pub fn half_mse(q: &[f32], y: &[f32], dq: &mut [f32]) -> f32 {
    assert!(
        q.len() == y.len() && dq.len() == q.len(),
        "half_mse: lengths {} {} {}",
        q.len(),
        y.len(),
        dq.len()
    );
    let n = q.len() as f32;
    let mut sum = 0.0f64;
    for ((d, &qv), &yv) in dq.iter_mut().zip(q).zip(y) {
        let e = qv - yv;
        sum += f64::from(e) * f64::from(e);
        *d = e / n;
    }
    (0.5 * sum / f64::from(n)) as f32
}

#[cfg(test)]
mod tests {
    #[test]
    fn loss_and_gradient() {
        let mut dq = [0.0; 2];
        let l = super::half_mse(&[1.0, 3.0], &[0.0, 1.0], &mut dq);
        assert!((l - 1.25).abs() < 1e-7);
        assert_eq!(dq, [0.5, 1.0]);
    }
}
