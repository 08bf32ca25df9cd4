//! Matrix products of row-major `f32` matrices on the `gemm` crate (AVX-512 kernels via its `x86-v4`
//! feature), with the thread count chosen per product.
//!
//! Splitting a product over threads only pays once it is wide: products under
//! [`MatMulConfig::parallel_min_flops`] (the critic's 16-wide input layer, the 1-wide output) run on the calling
//! thread, where two threads were measured slower.
//!
//! [`MatMulConfig::backend`] selects, at run time, bf16 products with f32 accumulation ([`super::bf16`]) for
//! the wide products (at least [`MatMulConfig::bf16_min_flops`]) on CPUs with AVX512-BF16; everything else,
//! and every product on other CPUs, stays on the f32 kernels.

pub use super::mat_ref::MatRef;

/// Which kernels compute the wide products: the config's own choice, so the two cannot drift apart.
pub use shared::config::MatMul as MatMulBackend;

/// Environment variable overriding the backend of the benchmark (`auto`, `f32` or `bf16`).
pub const BACKEND_ENV: &str = "MANEUVERNET_MATMUL";

/// The backend named by [`BACKEND_ENV`], if set.
pub fn backend_from_env() -> Result<Option<MatMulBackend>, String> {
    match std::env::var(BACKEND_ENV) {
        Ok(v) => v.parse().map(Some),
        Err(std::env::VarError::NotPresent) => Ok(None),
        Err(e) => Err(format!("{BACKEND_ENV}: {e}")),
    }
}

/// Whether wide products run in bf16 under `backend` on a CPU that has (`Some`) or lacks (`None`)
/// AVX512-BF16.
pub fn uses_bf16(backend: MatMulBackend, cpu: Option<Bf16Cpu>) -> Option<Bf16Cpu> {
    match backend {
        MatMulBackend::F32 => None,
        MatMulBackend::Auto | MatMulBackend::Bf16 => cpu,
    }
}

/// What wide products actually use on this CPU under `backend`, for reports: `"f32"` or `"bf16"`.
pub fn effective_name(backend: MatMulBackend) -> &'static str {
    if uses_bf16(backend, bf16_cpu()).is_some() {
        "bf16"
    } else {
        "f32"
    }
}

/// What the learner's products use, for its log and the benchmarks that quote it: [`effective_name`], unless
/// even its widest product (`widest_flops`) is under the default [`MatMulConfig::bf16_min_flops`], when every
/// product stays f32 and the name says so.
pub fn effective_name_at(backend: MatMulBackend, widest_flops: u64) -> &'static str {
    let under_minimum = (widest_flops as f64) < MatMulConfig::default().bf16_min_flops;
    match uses_bf16(backend, bf16_cpu()) {
        Some(_) if under_minimum => "f32 (every product under bf16's minimum)",
        _ => effective_name(backend),
    }
}

/// The kernels that wide products run on under `backend` on this CPU, for reports: the bf16 micro-kernel, or
/// the `gemm` crate's f32 kernel of the widest instruction set the CPU has (it dispatches at run time).
pub fn kernel_description(backend: MatMulBackend) -> &'static str {
    if uses_bf16(backend, bf16_cpu()).is_some() {
        return "bf16 products with f32 sums (AVX512-BF16 micro-kernel)";
    }
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") {
            return "f32 (gemm crate, AVX-512 kernels)";
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return "f32 (gemm crate, AVX2 + FMA kernels)";
        }
    }
    "f32 (gemm crate, portable kernels)"
}

/// The CPU's model name (Linux `/proc/cpuinfo`), for reports that name the machine beside their figures.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, name)| name.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// This CPU's AVX512-BF16 support (detected once; the check is a cached load).
#[cfg(target_arch = "x86_64")]
pub fn bf16_cpu() -> Option<Bf16Cpu> {
    Bf16Cpu::detect()
}

#[cfg(target_arch = "x86_64")]
pub use super::bf16::kernel::Bf16Cpu;

/// Stand-in on CPUs without the instructions: never constructed.
#[cfg(not(target_arch = "x86_64"))]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bf16Cpu {}

#[cfg(not(target_arch = "x86_64"))]
pub fn bf16_cpu() -> Option<Bf16Cpu> {
    None
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatMulConfig {
    /// Threads for wide products (0: all of rayon's pool).
    pub threads: usize,
    /// Products with fewer floating-point operations than this run single-threaded.
    pub parallel_min_flops: f64,
    /// Kernels of the wide products.
    pub backend: MatMulBackend,
    /// Products with fewer floating-point operations than this stay f32 whatever the backend. It keeps the
    /// actor's products (at most 256 x 256 x 256, 34 MFLOP) and the critics' input and output layers exact,
    /// and puts the critics' hidden layers in bf16 from width 256 on (512 x 256 x 256, 67 MFLOP: 201-208
    /// GFLOP/s against 105-114 in f32 on one Zen 4 thread, `learner-proc bench --gemm-layouts --critic-width
    /// 256 --threads 1`).
    pub bf16_min_flops: f64,
}

impl Default for MatMulConfig {
    fn default() -> Self {
        Self {
            threads: 0,
            parallel_min_flops: 4.0e6,
            backend: MatMulBackend::default(),
            bf16_min_flops: 5.0e7,
        }
    }
}

impl MatMulConfig {
    /// The bf16 kernels when they compute an `m x k` by `k x n` product.
    fn bf16_for(&self, m: usize, n: usize, k: usize) -> Option<Bf16Cpu> {
        if (flops(m, n, k) as f64) < self.bf16_min_flops {
            return None;
        }
        uses_bf16(self.backend, bf16_cpu())
    }

    /// Threads a product of `flops` operations runs on.
    fn threads_for(&self, flops: u64) -> usize {
        if (flops as f64) < self.parallel_min_flops || self.threads == 1 {
            1
        } else if self.threads == 0 {
            rayon::current_num_threads()
        } else {
            self.threads
        }
    }
}

/// Floating-point operations of an `m x k` by `k x n` product.
pub fn flops(m: usize, n: usize, k: usize) -> u64 {
    2 * (m * n * k) as u64
}

/// `dst = a * b` (or `dst += a * b` when `accumulate`), `dst` row-major `[a.rows, b.cols]`.
pub fn matmul(cfg: &MatMulConfig, dst: &mut [f32], a: MatRef<'_>, b: MatRef<'_>, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(
        k, b.rows,
        "inner dimensions differ: {m}x{k} times {}x{n}",
        b.rows
    );
    assert!(
        dst.len() >= m * n,
        "destination holds {} values, product needs {}",
        dst.len(),
        m * n
    );
    check_extent(&a);
    check_extent(&b);
    if let Some(cpu) = cfg.bf16_for(m, n, k) {
        bf16_product(cfg, cpu, dst, a, b, accumulate);
        return;
    }
    let parallelism = if (flops(m, n, k) as f64) < cfg.parallel_min_flops || cfg.threads == 1 {
        gemm::Parallelism::None
    } else {
        gemm::Parallelism::Rayon(cfg.threads)
    };
    // SAFETY: the extents of `a`, `b` and `dst` were checked against their strides above, and `dst` is a
    // unique borrow that overlaps neither input.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.col_stride,
            a.row_stride,
            b.data.as_ptr(),
            b.col_stride,
            b.row_stride,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// `dst = a * b` through faer's own x86 kernels, which keep full speed on a transposed right-hand side
/// (`dZ W^T` with row-major `W`), where the `gemm` crate's kernels lose about a fifth.
pub fn matmul_faer(cfg: &MatMulConfig, dst: &mut [f32], a: MatRef<'_>, b: MatRef<'_>) {
    use faer::{Accum, MatMut, Par};
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(
        k, b.rows,
        "inner dimensions differ: {m}x{k} times {}x{n}",
        b.rows
    );
    assert!(
        dst.len() >= m * n,
        "destination holds {} values, product needs {}",
        dst.len(),
        m * n
    );
    check_extent(&a);
    check_extent(&b);
    if let Some(cpu) = cfg.bf16_for(m, n, k) {
        bf16_product(cfg, cpu, dst, a, b, false);
        return;
    }
    let par = if (flops(m, n, k) as f64) < cfg.parallel_min_flops || cfg.threads == 1 {
        Par::Seq
    } else if cfg.threads == 0 {
        Par::rayon(0)
    } else {
        Par::rayon(cfg.threads)
    };
    // SAFETY: the extents of both views were checked against their strides and slices above.
    let (fa, fb) = unsafe {
        (
            faer::MatRef::from_raw_parts(a.data.as_ptr(), m, k, a.row_stride, a.col_stride),
            faer::MatRef::from_raw_parts(b.data.as_ptr(), k, n, b.row_stride, b.col_stride),
        )
    };
    let d = MatMut::from_row_major_slice_mut(&mut dst[..m * n], m, n);
    faer::linalg::matmul::matmul(d, Accum::Replace, fa, fb, 1.0f32, par);
}

#[cfg(target_arch = "x86_64")]
fn bf16_product(
    cfg: &MatMulConfig,
    cpu: Bf16Cpu,
    dst: &mut [f32],
    a: MatRef<'_>,
    b: MatRef<'_>,
    accumulate: bool,
) {
    let threads = cfg.threads_for(flops(a.rows, b.cols, a.cols));
    super::bf16::matmul(cpu, threads, dst, a, b, accumulate);
}

#[cfg(not(target_arch = "x86_64"))]
fn bf16_product(
    _: &MatMulConfig,
    cpu: Bf16Cpu,
    _: &mut [f32],
    _: MatRef<'_>,
    _: MatRef<'_>,
    _: bool,
) {
    match cpu {}
}

fn check_extent(m: &MatRef<'_>) {
    if m.rows == 0 || m.cols == 0 {
        return;
    }
    let last = (m.rows - 1) as isize * m.row_stride + (m.cols - 1) as isize * m.col_stride;
    assert!(
        m.row_stride >= 0 && m.col_stride >= 0 && (last as usize) < m.data.len(),
        "matrix view out of bounds"
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: MatRef<'_>, b: MatRef<'_>) -> Vec<f32> {
        let mut out = vec![0.0; a.rows * b.cols];
        for i in 0..a.rows {
            for j in 0..b.cols {
                for p in 0..a.cols {
                    let av =
                        a.data[(i as isize * a.row_stride + p as isize * a.col_stride) as usize];
                    let bv =
                        b.data[(p as isize * b.row_stride + j as isize * b.col_stride) as usize];
                    out[i * b.cols + j] += av * bv;
                }
            }
        }
        out
    }

    #[test]
    fn products_with_transposed_views_match_the_naive_triple_loop() {
        let a: Vec<f32> = (0..35).map(|i| (i as f32 * 0.37).sin()).collect(); // 5 x 7
        let b: Vec<f32> = (0..21).map(|i| (i as f32 * 0.11).cos()).collect(); // 7 x 3
        let c: Vec<f32> = (0..15).map(|i| i as f32 * 0.1 - 0.5).collect(); // 5 x 3
        let cfg = MatMulConfig::default();
        let (am, bm, cm) = (
            MatRef::row_major(&a, 5, 7),
            MatRef::row_major(&b, 7, 3),
            MatRef::row_major(&c, 5, 3),
        );
        for (x, y) in [(am, bm), (am.t().t(), bm)] {
            let mut out = vec![9.0; 15];
            matmul(&cfg, &mut out, x, y, false);
            for (o, e) in out.iter().zip(naive(x, y)) {
                assert!((o - e).abs() < 1e-5);
            }
        }
        // a^T c: [7, 3]; c b^T: [5, 7]; accumulate adds to what is there.
        let mut out = vec![1.0; 21];
        matmul(&cfg, &mut out, am.t(), cm, true);
        for (o, e) in out.iter().zip(naive(am.t(), cm)) {
            assert!((o - (e + 1.0)).abs() < 1e-5);
        }
        let mut out = vec![0.0; 35];
        matmul(&cfg, &mut out, cm, bm.t(), false);
        for (o, e) in out.iter().zip(naive(cm, bm.t())) {
            assert!((o - e).abs() < 1e-5);
        }
        let mut out = vec![7.0; 35];
        matmul_faer(&cfg, &mut out, cm, bm.t());
        for (o, e) in out.iter().zip(naive(cm, bm.t())) {
            assert!((o - e).abs() < 1e-5);
        }
    }
}
