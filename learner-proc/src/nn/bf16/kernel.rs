//! Every `unsafe` line of the bf16 backend: the AVX512-BF16 packing routines and the micro-kernel.
//!
//! Invariants, checked where written down:
//! - The instructions are only reached through a [`Bf16Cpu`] token, and a token only exists after
//!   `is_x86_feature_detected!` confirmed `avx512f`, `avx512bw` and `avx512bf16` ([`Bf16Cpu::detect`]).
//! - Every raw-pointer access stays inside a slice whose length the safe wrapper asserted just before the
//!   `unsafe` call; masked loads and stores never touch the masked-out lanes, so tails need no padding.
//!
//! Packed layout (what `vdpbf16ps` wants): a panel of `L` lanes (rows of A, or columns of B) over `kc` steps of
//! K is `ceil(kc / 2)` groups of `L` u32 words; word `(q, l)` holds the bf16 values of K steps `2q` (low half)
//! and `2q + 1` (high half) of lane `l`, zero where the lane or the step lies beyond the matrix.

use core::arch::x86_64::*;

/// Rows of A per micro-tile.
pub const MR: usize = 6;
/// 16-column vectors of B per micro-tile: `MR x NV` = 24 of the 32 zmm registers accumulate, enough
/// independent chains to hide the latency of `vdpbf16ps`.
pub const NV: usize = 4;
/// Columns of B per micro-tile.
pub const NR: usize = 16 * NV;

/// Proof that this CPU runs AVX512-BF16 code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Bf16Cpu(());

impl Bf16Cpu {
    pub fn detect() -> Option<Self> {
        let ok = is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512bw")
            && is_x86_feature_detected!("avx512bf16");
        ok.then_some(Self(()))
    }

    /// Packs `lanes_used` lanes (`<= lanes`) over `kc` K steps of `src` into `out` (layout in the module doc).
    /// Element (lane `l`, step `p`) is `src[l * lane_stride + p * k_stride]`.
    #[allow(clippy::too_many_arguments)]
    pub fn pack_panel(
        self,
        src: &[f32],
        lane_stride: usize,
        k_stride: usize,
        lanes_used: usize,
        kc: usize,
        lanes: usize,
        out: &mut [u32],
    ) {
        let groups = kc.div_ceil(2);
        assert!(
            lanes_used <= lanes,
            "{lanes_used} lanes in a panel of {lanes}"
        );
        assert!(out.len() >= groups * lanes, "panel buffer too short");
        if lanes_used == 0 || kc == 0 {
            out[..groups * lanes].fill(0);
            return;
        }
        assert!(
            (lanes_used - 1) * lane_stride + (kc - 1) * k_stride < src.len(),
            "panel reaches past its matrix"
        );
        if lane_stride == 1 {
            // SAFETY: token proves the CPU features; extents asserted above.
            unsafe { pack_lanes_contiguous(src, k_stride, lanes_used, kc, lanes, out) }
        } else if k_stride == 1 {
            // SAFETY: as above.
            unsafe { pack_k_contiguous(src, lane_stride, lanes_used, kc, lanes, out) }
        } else {
            pack_strided(src, lane_stride, k_stride, lanes_used, kc, lanes, out);
        }
    }

    /// `c[i * ldc + j] (+)= sum_q a[q][i] . b[q][j]` over a full `MR x NR` tile, `kp` packed K pairs.
    pub fn tile(
        self,
        kp: usize,
        a: &[u32],
        b: &[u32],
        c: &mut [f32],
        ldc: usize,
        accumulate: bool,
    ) {
        assert!(
            a.len() >= kp * MR && b.len() >= kp * NR,
            "micro-panels too short"
        );
        assert!(
            ldc >= NR && c.len() >= (MR - 1) * ldc + NR,
            "tile does not fit its destination"
        );
        // SAFETY: token proves the CPU features; the asserts bound every access.
        unsafe { tile_avx512(kp, a.as_ptr(), b.as_ptr(), c.as_mut_ptr(), ldc, accumulate) }
    }
}

/// bf16 bits of `x`, rounded to nearest even (the rounding of `vcvtne2ps2bf16`), NaN kept quiet.
pub fn bf16_bits(x: f32) -> u16 {
    let bits = x.to_bits();
    if x.is_nan() {
        return ((bits >> 16) as u16) | 0x0040;
    }
    ((bits + 0x7fff + ((bits >> 16) & 1)) >> 16) as u16
}

/// The f32 value of bf16 bits.
pub fn bf16_to_f32(bits: u16) -> f32 {
    f32::from_bits((bits as u32) << 16)
}

fn pack_strided(
    src: &[f32],
    lane_stride: usize,
    k_stride: usize,
    lanes_used: usize,
    kc: usize,
    lanes: usize,
    out: &mut [u32],
) {
    for q in 0..kc.div_ceil(2) {
        let row = &mut out[q * lanes..(q + 1) * lanes];
        for (l, word) in row.iter_mut().enumerate() {
            *word = if l < lanes_used {
                let lo = bf16_bits(src[l * lane_stride + 2 * q * k_stride]) as u32;
                let hi = if 2 * q + 1 < kc {
                    bf16_bits(src[l * lane_stride + (2 * q + 1) * k_stride]) as u32
                } else {
                    0
                };
                lo | (hi << 16)
            } else {
                0
            };
        }
    }
}

fn mask16(n: usize) -> __mmask16 {
    if n >= 16 { 0xffff } else { (1u16 << n) - 1 }
}

/// Lanes adjacent in memory (A transposed, B row-major): two K rows of 16 lanes convert and interleave into
/// 16 words at once.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_lanes_contiguous(
    src: &[f32],
    k_stride: usize,
    lanes_used: usize,
    kc: usize,
    lanes: usize,
    out: &mut [u32],
) {
    // Word i of the result takes bf16 element i (K step 2q) and element 16 + i (step 2q + 1).
    let interleave = _mm512_set_epi16(
        31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6, 21, 5, 20, 4,
        19, 3, 18, 2, 17, 1, 16, 0,
    );
    let s = src.as_ptr();
    for q in 0..kc.div_ceil(2) {
        let dst = unsafe { out.as_mut_ptr().add(q * lanes) };
        let has_hi = 2 * q + 1 < kc;
        let mut l = 0;
        while l < lanes_used {
            let m = mask16(lanes_used - l);
            unsafe {
                let lo = _mm512_maskz_loadu_ps(m, s.add(2 * q * k_stride + l));
                let hi = if has_hi {
                    _mm512_maskz_loadu_ps(m, s.add((2 * q + 1) * k_stride + l))
                } else {
                    _mm512_setzero_ps()
                };
                let bf: __m512i = core::mem::transmute(_mm512_cvtne2ps_pbh(hi, lo));
                let words = _mm512_permutexvar_epi16(interleave, bf);
                _mm512_mask_storeu_epi32(dst.add(l) as *mut i32, m, words);
            }
            l += 16;
        }
        for p in lanes_used..lanes {
            unsafe { *dst.add(p) = 0 };
        }
    }
}

/// K steps adjacent in memory (A row-major, B transposed): 32 steps of each of 16 lanes convert into 16 words
/// per lane in K order, and a 16 x 16 transpose in registers turns them into 16 groups of 16 lanes.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_k_contiguous(
    src: &[f32],
    lane_stride: usize,
    lanes_used: usize,
    kc: usize,
    lanes: usize,
    out: &mut [u32],
) {
    let groups = kc.div_ceil(2);
    let s = src.as_ptr();
    let o = out.as_mut_ptr();
    let mut l0 = 0;
    while l0 < lanes_used {
        let rows = (lanes_used - l0).min(16);
        let store_mask = mask16(lanes - l0);
        let mut p = 0;
        while p < kc {
            let mut words = [_mm512_setzero_si512(); 16];
            for (r, w) in words.iter_mut().enumerate().take(rows) {
                unsafe {
                    let run = s.add((l0 + r) * lane_stride + p);
                    let lo = _mm512_maskz_loadu_ps(mask16(kc - p), run);
                    let hi = if p + 16 < kc {
                        _mm512_maskz_loadu_ps(mask16(kc - p - 16), run.add(16))
                    } else {
                        _mm512_setzero_ps()
                    };
                    *w = core::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo));
                }
            }
            let columns = transpose16(words);
            let q0 = p / 2;
            for (q, c) in columns.iter().enumerate().take((groups - q0).min(16)) {
                unsafe {
                    _mm512_mask_storeu_epi32(
                        o.add((q0 + q) * lanes + l0) as *mut i32,
                        store_mask,
                        *c,
                    )
                };
            }
            p += 32;
        }
        l0 += 16;
    }
    for q in 0..groups {
        for l in l0.min(lanes)..lanes {
            unsafe { *o.add(q * lanes + l) = 0 };
        }
    }
}

/// The transpose of a 16 x 16 matrix of u32, one row per register: 32-bit, 64-bit and two 128-bit
/// interleaving stages.
#[target_feature(enable = "avx512f")]
fn transpose16(r: [__m512i; 16]) -> [__m512i; 16] {
    let mut t = [_mm512_setzero_si512(); 16];
    for i in 0..8 {
        t[2 * i] = _mm512_unpacklo_epi32(r[2 * i], r[2 * i + 1]);
        t[2 * i + 1] = _mm512_unpackhi_epi32(r[2 * i], r[2 * i + 1]);
    }
    // u[4i + j], 128-bit lane k: rows 4i..4i+4 of column 4k + j.
    let mut u = [_mm512_setzero_si512(); 16];
    for i in 0..4 {
        u[4 * i] = _mm512_unpacklo_epi64(t[4 * i], t[4 * i + 2]);
        u[4 * i + 1] = _mm512_unpackhi_epi64(t[4 * i], t[4 * i + 2]);
        u[4 * i + 2] = _mm512_unpacklo_epi64(t[4 * i + 1], t[4 * i + 3]);
        u[4 * i + 3] = _mm512_unpackhi_epi64(t[4 * i + 1], t[4 * i + 3]);
    }
    let mut c = [_mm512_setzero_si512(); 16];
    for j in 0..4 {
        let x0 = _mm512_shuffle_i32x4::<0x88>(u[j], u[4 + j]);
        let x1 = _mm512_shuffle_i32x4::<0xdd>(u[j], u[4 + j]);
        let x2 = _mm512_shuffle_i32x4::<0x88>(u[8 + j], u[12 + j]);
        let x3 = _mm512_shuffle_i32x4::<0xdd>(u[8 + j], u[12 + j]);
        c[j] = _mm512_shuffle_i32x4::<0x88>(x0, x2);
        c[8 + j] = _mm512_shuffle_i32x4::<0xdd>(x0, x2);
        c[4 + j] = _mm512_shuffle_i32x4::<0x88>(x1, x3);
        c[12 + j] = _mm512_shuffle_i32x4::<0xdd>(x1, x3);
    }
    c
}

#[target_feature(enable = "avx512f,avx512bf16")]
unsafe fn tile_avx512(
    kp: usize,
    a: *const u32,
    b: *const u32,
    c: *mut f32,
    ldc: usize,
    accumulate: bool,
) {
    let mut acc = [[_mm512_setzero_ps(); NV]; MR];
    if accumulate {
        for (i, row) in acc.iter_mut().enumerate() {
            for (v, x) in row.iter_mut().enumerate() {
                *x = unsafe { _mm512_loadu_ps(c.add(i * ldc + 16 * v)) };
            }
        }
    }
    for q in 0..kp {
        let bq = unsafe { b.add(q * NR) };
        let bv: [__m512bh; NV] = core::array::from_fn(|v| unsafe {
            core::mem::transmute(_mm512_loadu_epi32(bq.add(16 * v) as *const i32))
        });
        for (i, row) in acc.iter_mut().enumerate() {
            let ai: __m512bh =
                unsafe { core::mem::transmute(_mm512_set1_epi32(*a.add(q * MR + i) as i32)) };
            for (x, &bw) in row.iter_mut().zip(&bv) {
                *x = _mm512_dpbf16_ps(*x, ai, bw);
            }
        }
    }
    for (i, row) in acc.iter().enumerate() {
        for (v, &x) in row.iter().enumerate() {
            unsafe { _mm512_storeu_ps(c.add(i * ldc + 16 * v), x) };
        }
    }
}
