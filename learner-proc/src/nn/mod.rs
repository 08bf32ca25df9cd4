//! Neural-network building blocks with explicit forward and backward passes.
//!
//! Everything works on row-major `f32` matrices `[rows, features]` in buffers allocated once for the largest
//! batch, so a gradient step allocates nothing. Matrix products go through [`matmul`] (the `gemm` crate's
//! AVX-512 kernels, or bf16 products with f32 accumulation on CPUs with AVX512-BF16, [`bf16`]); element-wise
//! kernels are compiled for the best instruction set at run time ([`simd`]).

pub mod actor;
pub mod adam;
pub mod batch_renorm;
#[cfg(target_arch = "x86_64")]
pub mod bf16;
pub mod critic;
pub mod init;
pub mod linear;
pub mod mat_ref;
pub mod matmul;
pub mod mlp;
pub mod mse;
pub mod param;
pub mod profile;
pub mod relu;
pub mod simd;
pub mod squashed_gaussian;
pub mod state;

/// Whether a network normalises with batch statistics (and updates its running statistics) or with the
/// running statistics alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Train,
    Eval,
}
