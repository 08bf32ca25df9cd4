//! Matrix products with bf16 inputs and f32 accumulation (`vdpbf16ps`, AVX512-BF16), for the wide critic layers.
//!
//! One `vdpbf16ps` does twice the multiply-adds of an f32 FMA, and the critic products were already near the
//! f32 peak of the CPU. Only the products are rounded: A and B are converted to bf16 while being packed, every
//! sum stays f32, and master weights, optimiser state and normalisation statistics never leave f32 (the TPU
//! recipe for f32 training). The result differs from the f32 product by the bf16 rounding of the inputs (8
//! significant bits): at most `2^-7 (|A| |B|)_ij` per element, about `2^-8` of `|A| |B|` in norm, less
//! where the roundings of a long sum cancel.
//!
//! Blocking follows the usual GEMM scheme: a K block of B ([`KC`] steps, all columns) is packed once into
//! [`kernel::NR`]-column panels, then for each block of [`MC`] rows of A, packed into [`kernel::MR`]-row panels,
//! every micro-tile runs over the whole K block with A's block and B's micro-panel in L2. Wide products
//! split their rows over threads (each thread packs B itself, which costs less than synchronising).

pub mod kernel;

use std::cell::RefCell;

use rayon::prelude::*;

use super::mat_ref::MatRef;
use kernel::{Bf16Cpu, MR, NR};

/// K steps per block: the whole K of a 1024-wide layer, so each tile of C is loaded and stored once. Measured
/// (`bench --gemm-layouts --threads 1`, 512 x 1024 x 1024) about 10 % faster than 128 or 256 steps: B's
/// micro-panel (`KC / 2 x NR` words, 128 KiB) then streams from L2, which keeps up with the kernel.
pub const KC: usize = 1024;
/// Rows of A per block: its packed block (`MC x KC` bf16, 192 KiB) stays in the 1 MiB L2 next to B's
/// micro-panel.
pub const MC: usize = 96;

thread_local! {
    /// Packed panels of A and B, grown to the largest product a thread has seen, so products allocate once.
    static PANELS: RefCell<(Vec<u32>, Vec<u32>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// `dst = a * b` (or `dst += a * b` when `accumulate`) with bf16 products, `dst` row-major `[a.rows, b.cols]`;
/// the rows are split over `threads` rayon tasks (1: the calling thread only). Views must have non-negative
/// strides (as [`super::matmul::matmul`] checks); each panel checks its own extent.
pub fn matmul(
    cpu: Bf16Cpu,
    threads: usize,
    dst: &mut [f32],
    a: MatRef<'_>,
    b: MatRef<'_>,
    accumulate: bool,
) {
    let (m, n) = (a.rows, b.cols);
    assert_eq!(
        a.cols, b.rows,
        "inner dimensions differ: {m}x{} times {}x{n}",
        a.cols, b.rows
    );
    assert!(
        a.row_stride >= 0 && a.col_stride >= 0 && b.row_stride >= 0 && b.col_stride >= 0,
        "bf16 products need non-negative strides"
    );
    assert!(
        dst.len() >= m * n,
        "destination holds {} values, product needs {}",
        dst.len(),
        m * n
    );
    let dst = &mut dst[..m * n];
    if m == 0 || n == 0 {
        return;
    }
    let chunk_rows = m.div_ceil(threads.max(1)).next_multiple_of(MR);
    if threads <= 1 || chunk_rows >= m {
        serial(cpu, dst, a, b, accumulate);
        return;
    }
    dst.par_chunks_mut(chunk_rows * n)
        .enumerate()
        .for_each(|(t, part)| {
            let rows = part.len() / n;
            serial(cpu, part, row_block(a, t * chunk_rows, rows), b, accumulate);
        });
}

/// Rows `first..first + rows` of `a`.
fn row_block(a: MatRef<'_>, first: usize, rows: usize) -> MatRef<'_> {
    MatRef {
        data: &a.data[first * a.row_stride as usize..],
        rows,
        ..a
    }
}

/// Offset of element (i, j) of a view with non-negative strides.
fn at(v: &MatRef<'_>, i: usize, j: usize) -> usize {
    i * v.row_stride as usize + j * v.col_stride as usize
}

fn serial(cpu: Bf16Cpu, dst: &mut [f32], a: MatRef<'_>, b: MatRef<'_>, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if k == 0 {
        if !accumulate {
            dst.fill(0.0);
        }
        return;
    }
    let n_panels = n.div_ceil(NR);
    PANELS.with(|cell| {
        let (pa, pb) = &mut *cell.borrow_mut();
        let mut edge = [0.0f32; MR * NR];
        for p0 in (0..k).step_by(KC) {
            let kc = KC.min(k - p0);
            let kp = kc.div_ceil(2);
            let (a_panel, b_panel) = (kp * MR, kp * NR);
            if pb.len() < n_panels * b_panel {
                pb.resize(n_panels * b_panel, 0);
            }
            for jp in 0..n_panels {
                let j0 = jp * NR;
                cpu.pack_panel(
                    &b.data[at(&b, p0, j0)..],
                    b.col_stride as usize,
                    b.row_stride as usize,
                    NR.min(n - j0),
                    kc,
                    NR,
                    &mut pb[jp * b_panel..(jp + 1) * b_panel],
                );
            }
            let add = accumulate || p0 > 0;
            for i0 in (0..m).step_by(MC) {
                let mc = MC.min(m - i0);
                let m_panels = mc.div_ceil(MR);
                if pa.len() < m_panels * a_panel {
                    pa.resize(m_panels * a_panel, 0);
                }
                for ip in 0..m_panels {
                    let r0 = i0 + ip * MR;
                    cpu.pack_panel(
                        &a.data[at(&a, r0, p0)..],
                        a.row_stride as usize,
                        a.col_stride as usize,
                        MR.min(m - r0),
                        kc,
                        MR,
                        &mut pa[ip * a_panel..(ip + 1) * a_panel],
                    );
                }
                for jp in 0..n_panels {
                    let j0 = jp * NR;
                    let nr = NR.min(n - j0);
                    let bp = &pb[jp * b_panel..(jp + 1) * b_panel];
                    for ip in 0..m_panels {
                        let r0 = i0 + ip * MR;
                        let mr = MR.min(m - r0);
                        let ap = &pa[ip * a_panel..(ip + 1) * a_panel];
                        if mr == MR && nr == NR {
                            cpu.tile(kp, ap, bp, &mut dst[r0 * n + j0..], n, add);
                        } else {
                            // Edge tiles run on a full-size copy so the kernel never needs masks.
                            for r in 0..mr {
                                let row = &dst[(r0 + r) * n + j0..(r0 + r) * n + j0 + nr];
                                edge[r * NR..r * NR + nr].copy_from_slice(row);
                            }
                            cpu.tile(kp, ap, bp, &mut edge, NR, add);
                            for r in 0..mr {
                                dst[(r0 + r) * n + j0..(r0 + r) * n + j0 + nr]
                                    .copy_from_slice(&edge[r * NR..r * NR + nr]);
                            }
                        }
                    }
                }
            }
        }
    });
}
