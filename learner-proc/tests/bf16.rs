//! The bf16 matrix backend against f32: every product shape of the learner's layers, odd shapes that hit every
//! edge of the blocking, every storage layout, accumulation and threading; and the backend switch, including the
//! f32 fallback on CPUs without AVX512-BF16 (where the kernel tests have nothing to run and say so).
#![cfg(target_arch = "x86_64")]

use learner_proc::nn::bf16::kernel::{Bf16Cpu, bf16_bits, bf16_to_f32};
use learner_proc::nn::bf16::{self, KC, MC};
use learner_proc::nn::matmul::{
    MatMulBackend, MatMulConfig, MatRef, bf16_cpu, matmul, matmul_faer, uses_bf16,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn cpu_or_skip(test: &str) -> Option<Bf16Cpu> {
    let cpu = bf16_cpu();
    if cpu.is_none() {
        eprintln!("{test}: this CPU has no AVX512-BF16, only the f32 fallback is tested");
    }
    cpu
}

fn normal(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    let mut v = vec![0.0; n];
    shared::policy::fill_standard_normal(rng, &mut v);
    v
}

fn get(v: &MatRef<'_>, i: usize, j: usize) -> f32 {
    v.data[(i as isize * v.row_stride + j as isize * v.col_stride) as usize]
}

/// `a * b` in f64 after rounding the inputs with `round`.
fn reference(a: MatRef<'_>, b: MatRef<'_>, round: impl Fn(f32) -> f32) -> Vec<f64> {
    let mut out = vec![0.0; a.rows * b.cols];
    for i in 0..a.rows {
        for p in 0..a.cols {
            let x = round(get(&a, i, p)) as f64;
            for j in 0..b.cols {
                out[i * b.cols + j] += x * round(get(&b, p, j)) as f64;
            }
        }
    }
    out
}

fn to_bf16(x: f32) -> f32 {
    bf16_to_f32(bf16_bits(x))
}

fn bf16_config(backend: MatMulBackend, threads: usize) -> MatMulConfig {
    MatMulConfig {
        threads,
        backend,
        bf16_min_flops: 0.0,
        ..MatMulConfig::default()
    }
}

/// The views of a `rows x cols` operand stored row-major (`false`) or as the transpose of a row-major
/// `cols x rows` matrix (`true`).
fn view(data: &[f32], rows: usize, cols: usize, transposed: bool) -> MatRef<'_> {
    if transposed {
        MatRef::row_major(data, cols, rows).t()
    } else {
        MatRef::row_major(data, rows, cols)
    }
}

#[test]
fn bf16_rounding_is_to_nearest_even() {
    assert_eq!(bf16_bits(1.0), 0x3f80);
    // 1 + 2^-8 lies halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1).
    assert_eq!(bf16_bits(1.0 + 1.0 / 256.0), 0x3f80);
    // 1 + 3 * 2^-8 is halfway between 1 + 2^-7 (odd) and 1 + 2^-6: rounds up to even.
    assert_eq!(bf16_bits(1.0 + 3.0 / 256.0), 0x3f82);
    assert_eq!(bf16_bits(-2.0), 0xc000);
    assert!(bf16_to_f32(bf16_bits(f32::NAN)).is_nan());
    assert_eq!(bf16_to_f32(bf16_bits(f32::MAX)), f32::INFINITY);
}

/// The kernel computes exactly the product of the bf16-rounded inputs (up to f32 summation), for shapes that
/// leave partial tiles in M and N, odd K, several K and M blocks, and every layout of both operands.
#[test]
fn odd_shapes_in_every_layout_match_the_product_of_rounded_inputs() {
    let Some(cpu) = cpu_or_skip("odd shapes") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let shapes = [
        (13, 7, 5),
        (1, 1, 1),
        (7, 65, 33),
        (6, 64, 2 * KC),
        (MC + 5, 130, KC + 3),
        (2 * MC + 1, 17, 3 * KC - 1),
    ];
    for &(m, n, k) in &shapes {
        let a_data = normal(&mut rng, m * k);
        let b_data = normal(&mut rng, k * n);
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let (a, b) = (view(&a_data, m, k, ta), view(&b_data, k, n, tb));
            let want = reference(a, b, to_bf16);
            let start = normal(&mut rng, m * n);
            for accumulate in [false, true] {
                let mut got = start.clone();
                bf16::matmul(cpu, 1, &mut got, a, b, accumulate);
                for (idx, (&g, &w)) in got.iter().zip(&want).enumerate() {
                    let w = w + if accumulate { start[idx] as f64 } else { 0.0 };
                    let scale = (k as f64).sqrt() + w.abs();
                    assert!(
                        ((g as f64) - w).abs() <= 1e-5 * scale,
                        "{m}x{n}x{k} a^T {ta} b^T {tb} accumulate {accumulate}: element {idx} is {g}, want {w}"
                    );
                }
            }
        }
    }
}

/// Views that are neither row- nor column-contiguous (every second column of a wider matrix) take the
/// generic packing path.
#[test]
fn strided_views_match_the_product_of_rounded_inputs() {
    let Some(cpu) = cpu_or_skip("strided views") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (m, n, k) = (11, 70, 19);
    let a_data = normal(&mut rng, m * 2 * k);
    let b_data = normal(&mut rng, k * 3 * n);
    let a = MatRef {
        data: &a_data,
        rows: m,
        cols: k,
        row_stride: 2 * k as isize,
        col_stride: 2,
    };
    let b = MatRef {
        data: &b_data,
        rows: k,
        cols: n,
        row_stride: 3 * n as isize,
        col_stride: 3,
    };
    for (x, y) in [(a, b), (b.t(), a.t())] {
        let want = reference(x, y, to_bf16);
        let mut got = vec![f32::NAN; x.rows * y.cols];
        bf16::matmul(cpu, 1, &mut got, x, y, false);
        for (g, w) in got.iter().zip(&want) {
            assert!(
                ((*g as f64) - w).abs() <= 1e-5 * (k as f64).sqrt(),
                "{g} vs {w}"
            );
        }
    }
}

/// Largest |bf16 - f32| over the element's `(|A| |B|)_ij`, and the same in Frobenius norms.
fn errors(got: &[f32], want: &[f32], scale: &[f32]) -> (f64, f64) {
    let (mut worst, mut err2, mut scale2) = (0.0f64, 0.0f64, 0.0f64);
    for ((&g, &w), &s) in got.iter().zip(want).zip(scale) {
        let e = (g as f64 - w as f64).abs();
        worst = worst.max(e / (s as f64).max(f32::MIN_POSITIVE as f64));
        err2 += e * e;
        scale2 += (s as f64) * (s as f64);
    }
    (worst, (err2 / scale2).sqrt())
}

/// Every product of a dense layer (forward `X W`, weight gradient `X^T dZ`, input gradient `dZ W^T`, the last
/// through faer's entry as the layers call it) at the learner's widths and batches, against the f32 backend.
#[test]
fn learner_products_stay_within_bf16_rounding_of_f32() {
    let cpu = cpu_or_skip("learner products");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let f32_cfg = bf16_config(MatMulBackend::F32, 0);
    let bf16_cfg = bf16_config(MatMulBackend::Bf16, 0);
    let input = 18; // observation and action of the critic's first layer
    for (fan_in, fan_out, rows) in [
        (1024, 1024, 512),
        (1024, 1024, 256),
        (256, 256, 512),
        (256, 256, 256),
        (input, 1024, 512),
        (1024, 1, 512),
        (input, 256, 256),
    ] {
        let x = normal(&mut rng, rows * fan_in);
        let w: Vec<f32> = normal(&mut rng, fan_in * fan_out)
            .into_iter()
            .map(|v| v / (fan_in as f32).sqrt())
            .collect();
        let dz = normal(&mut rng, rows * fan_out);
        let abs = |v: &[f32]| v.iter().map(|x| x.abs()).collect::<Vec<f32>>();
        let (ax, aw, adz) = (abs(&x), abs(&w), abs(&dz));
        let xm = MatRef::row_major(&x, rows, fan_in);
        let wm = MatRef::row_major(&w, fan_in, fan_out);
        let dzm = MatRef::row_major(&dz, rows, fan_out);
        let cases = [
            (
                "forward X W",
                xm,
                wm,
                MatRef::row_major(&ax, rows, fan_in),
                MatRef::row_major(&aw, fan_in, fan_out),
            ),
            (
                "weight X^T dZ",
                xm.t(),
                dzm,
                MatRef::row_major(&ax, rows, fan_in).t(),
                MatRef::row_major(&adz, rows, fan_out),
            ),
            (
                "input dZ W^T",
                dzm,
                wm.t(),
                MatRef::row_major(&adz, rows, fan_out),
                MatRef::row_major(&aw, fan_in, fan_out).t(),
            ),
        ];
        for (name, a, b, abs_a, abs_b) in cases {
            let len = a.rows * b.cols;
            let (mut want, mut got, mut scale) = (vec![0.0; len], vec![0.0; len], vec![0.0; len]);
            matmul(&f32_cfg, &mut scale, abs_a, abs_b, false);
            if name.starts_with("input") {
                matmul_faer(&f32_cfg, &mut want, a, b);
                matmul_faer(&bf16_cfg, &mut got, a, b);
            } else {
                matmul(&f32_cfg, &mut want, a, b, false);
                matmul(&bf16_cfg, &mut got, a, b, false);
            }
            let (worst, normwise) = errors(&got, &want, &scale);
            let shape = format!("{name} {}x{}x{}", a.rows, b.cols, a.cols);
            // bf16 keeps 8 significant bits: each factor is off by at most u = 2^-8 relative, each term by 2u.
            // Over the whole matrix the roundings are independent, RMS about 0.8u even when K = 1.
            assert!(
                worst <= 7.9e-3,
                "{shape}: error {worst:e} of |A||B| beyond bf16 rounding"
            );
            assert!(normwise <= 3.5e-3, "{shape}: normwise error {normwise:e}");
            eprintln!("{shape}: worst {worst:.2e}, normwise {normwise:.2e} of |A||B|");
            if cpu.is_some() {
                // Proof that the bf16 kernels ran: f32 products do not err by 1e-5 of |A||B|.
                assert!(worst > 1e-5, "{shape}: bf16 backend gave f32 results");
            } else {
                assert_eq!(got, want, "{shape}: the fallback is the f32 product");
            }
        }
    }
}

#[test]
fn threaded_products_equal_the_single_threaded_one() {
    let Some(cpu) = cpu_or_skip("threads") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let (m, n, k) = (203, 150, 300);
    let a = normal(&mut rng, m * k);
    let b = normal(&mut rng, k * n);
    let (am, bm) = (MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n));
    let mut one = vec![0.0; m * n];
    bf16::matmul(cpu, 1, &mut one, am, bm, false);
    for threads in [2, 3, 7] {
        let mut many = vec![0.0; m * n];
        bf16::matmul(cpu, threads, &mut many, am, bm, false);
        assert_eq!(one, many, "{threads} threads");
    }
}

/// `f32` is honoured on any CPU, small products stay f32 under `auto`, and without AVX512-BF16 every backend
/// resolves to f32.
#[test]
fn backend_switch_and_fallback() {
    let cpu = bf16_cpu();
    assert_eq!(uses_bf16(MatMulBackend::F32, cpu), None);
    assert_eq!(uses_bf16(MatMulBackend::Auto, None), None);
    assert_eq!(uses_bf16(MatMulBackend::Bf16, None), None);
    assert_eq!(uses_bf16(MatMulBackend::Bf16, cpu), cpu);
    assert_eq!(uses_bf16(MatMulBackend::Auto, cpu), cpu);
    assert_eq!(MatMulConfig::default().backend, MatMulBackend::Auto);

    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (m, n, k) = (256, 256, 256); // the actor's hidden layer: under the default bf16_min_flops
    let a = normal(&mut rng, m * k);
    let b = normal(&mut rng, k * n);
    let (am, bm) = (MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n));
    let run = |cfg: &MatMulConfig| {
        let mut out = vec![0.0; m * n];
        matmul(cfg, &mut out, am, bm, false);
        out
    };
    let f32_forced = run(&bf16_config(MatMulBackend::F32, 0));
    let exact = reference(am, bm, |x| x);
    for (g, w) in f32_forced.iter().zip(&exact) {
        assert!(((*g as f64) - w).abs() < 1e-4, "f32 backend: {g} vs {w}");
    }
    assert_eq!(
        run(&MatMulConfig::default()),
        f32_forced,
        "small products stay f32"
    );
    let bf16_forced = run(&bf16_config(MatMulBackend::Bf16, 0));
    assert_eq!(bf16_forced != f32_forced, cpu.is_some());

    // The critic's joint pass at width 256 (512 x 256 x 256) is past the minimum: bf16 under `auto` wherever
    // the CPU has it.
    let m = 2 * m;
    let a = normal(&mut rng, m * k);
    let am = MatRef::row_major(&a, m, k);
    let run = |cfg: &MatMulConfig| {
        let mut out = vec![0.0; m * n];
        matmul(cfg, &mut out, am, bm, false);
        out
    };
    let auto = run(&MatMulConfig::default());
    assert!(auto == run(&bf16_config(MatMulBackend::Bf16, 0)), "the joint pass under auto is bf16's");
    assert_eq!(auto != run(&bf16_config(MatMulBackend::F32, 0)), cpu.is_some(), "and differs from f32's with bf16");
}

#[test]
fn backend_names_parse_and_bad_names_are_refused_by_name() {
    for b in [MatMulBackend::Auto, MatMulBackend::F32, MatMulBackend::Bf16] {
        assert_eq!(b.name().parse::<MatMulBackend>(), Ok(b));
    }
    let err = "bf17".parse::<MatMulBackend>().unwrap_err();
    assert!(err.contains("\"bf17\""), "{err}");
}
