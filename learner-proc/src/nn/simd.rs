//! Runtime dispatch of element-wise kernels to the widest vector instructions of the CPU.
//!
//! The binary is built for the portable x86-64 baseline (SSE2). Kernels written as plain loops inside
//! [`vectorized`] are compiled once per instruction set by `pulp` and the best one the CPU has (AVX-512 where
//! present, else AVX2) is chosen at run time, so normalisation and the optimiser run at the vector width of the
//! machine rather than SSE2's.

/// Runs `kernel` compiled with the best instruction set available. Every function `kernel` calls must be
/// `#[inline(always)]`, or it falls back to the baseline instruction set.
#[inline(always)]
pub fn vectorized<R>(kernel: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(kernel)
}
