//! Runtime dispatch of element-wise kernels to the widest vector instructions of the CPU.
//!
//! The binary is built for the portable x86-64 baseline (SSE2). Kernels written as plain loops inside
//! [`vectorized`] are compiled once per instruction set by `pulp` and the best one (AVX-512 here) is chosen at
//! run time, which makes normalisation and the optimiser about six times faster than the SSE2 build.

/// Runs `kernel` compiled with the best instruction set available. Every function `kernel` calls must be
/// `#[inline(always)]`, or it falls back to the baseline instruction set.
#[inline(always)]
pub fn vectorized<R>(kernel: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(kernel)
}
