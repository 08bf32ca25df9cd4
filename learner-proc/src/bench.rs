//! `learner-proc bench`: CrossQ gradient steps per second on synthetic batches of the real shapes, with the
//! time split into critic GEMMs, actor GEMMs, normalisation (BatchRenorm, ReLU, bias) and the optimiser, and
//! the GFLOP/s the matrix products reached, each against the machine's matrix-product peak measured in the same
//! run on the step's widest product and kernels (a roofline: how far the step is from what the CPU can do, on
//! whichever CPU it runs). The last line is machine-readable. `--matmul` (or the environment variable
//! [`crate::nn::matmul::BACKEND_ENV`]) picks the matrix backend; the report names the one that ran, its kernels
//! and the CPU.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::agent::{Agent, BatchRef};
use crate::sac::{CrossQ, CrossQParams};
use crate::nn::matmul::MatMulBackend;
use crate::nn::profile::{self, PHASES, Phase};

#[derive(Clone, Debug, clap::Args)]
pub struct BenchArgs {
    /// Width of both hidden layers of each critic.
    #[arg(long, default_value_t = 1024)]
    pub critic_width: usize,
    /// Minibatch size B (the critic's joint pass has 2B rows).
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Timed gradient steps (after a few untimed ones).
    #[arg(long, default_value_t = 60)]
    pub updates: usize,
    /// Threads of the wide matrix products (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Instead of the gradient step, time the three products of one wide critic layer in every storage
    /// layout (forward `X W`, weight gradient `X^T dZ`, input gradient `dZ W^T`).
    #[arg(long)]
    pub gemm_layouts: bool,
    /// Run the critics one after the other with threaded products, instead of one critic per core.
    #[arg(long)]
    pub serial_critics: bool,
    /// Matrix backend of the gradient steps: auto, f32 or bf16 (default: the environment variable
    /// MANEUVERNET_MATMUL, else auto). `--gemm-layouts` times f32 and bf16 side by side whatever this says.
    #[arg(long)]
    pub matmul: Option<MatMulBackend>,
}

impl BenchArgs {
    /// `--matmul`, else the environment's choice, else `auto`.
    pub fn backend(&self) -> anyhow::Result<MatMulBackend> {
        match self.matmul {
            Some(b) => Ok(b),
            None => Ok(crate::nn::matmul::backend_from_env()
                .map_err(anyhow::Error::msg)?
                .unwrap_or_default()),
        }
    }
}

/// GFLOP/s of `reps` products `f`, and per CPU-second when the process's CPU time is readable.
fn time_product(work_gflop: f64, reps: usize, mut f: impl FnMut()) -> (f64, Option<f64>) {
    f();
    let cpu0 = process_cpu_seconds();
    let start = Instant::now();
    for _ in 0..reps {
        f();
    }
    let s = start.elapsed().as_secs_f64();
    let work = work_gflop * reps as f64;
    let per_cpu = match (cpu0, process_cpu_seconds()) {
        (Some(c0), Some(c1)) if c1 > c0 => Some(work / (c1 - c0)),
        _ => None,
    };
    (work / s, per_cpu)
}

fn gflops_text((wall, per_cpu): (f64, Option<f64>)) -> String {
    match per_cpu {
        Some(c) => format!("{wall:>6.1} GFLOP/s ({c:>6.1}/CPU-s)"),
        None => format!("{wall:>6.1} GFLOP/s"),
    }
}

/// Times `dst = a * b` for the layouts a wide critic layer can use and prints GFLOP/s of each.
pub fn gemm_layouts(args: &BenchArgs) {
    use crate::nn::matmul::{MatMulConfig, MatRef, flops, matmul};
    let (n, w) = (2 * args.batch, args.critic_width);
    let cfg = MatMulConfig {
        threads: args.threads,
        ..MatMulConfig::default()
    };
    let x = vec![0.5f32; n * w];
    let wt = vec![0.25f32; w * w];
    let mut dst = vec![0.0f32; n.max(w) * w];
    let rm = |d: &'static [f32], r, c| MatRef::row_major(d, r, c);
    let (x, wt): (&'static [f32], &'static [f32]) = (x.leak(), wt.leak());
    let cases: [(&str, MatRef<'_>, MatRef<'_>); 6] = [
        ("forward  X W      (W [in,out])", rm(x, n, w), rm(wt, w, w)),
        (
            "forward  X Wt^T   (W [out,in])",
            rm(x, n, w),
            rm(wt, w, w).t(),
        ),
        (
            "weight   X^T dZ   (dW [in,out])",
            rm(x, n, w).t(),
            rm(x, n, w),
        ),
        (
            "weight   dZ^T X   (dW [out,in])",
            rm(x, n, w).t(),
            rm(x, n, w),
        ),
        (
            "input    dZ W^T   (W [in,out])",
            rm(x, n, w),
            rm(wt, w, w).t(),
        ),
        ("input    dZ Wt    (W [out,in])", rm(x, n, w), rm(wt, w, w)),
    ];
    let bf16_cfg = MatMulConfig {
        backend: MatMulBackend::Bf16,
        bf16_min_flops: 0.0,
        ..cfg
    };
    let f32_cfg = MatMulConfig {
        backend: MatMulBackend::F32,
        ..cfg
    };
    println!(
        "{:<34} {:>14}  {:<30} {:<30} (second column computed in {} on this CPU)",
        "product",
        "m x n x k",
        "f32 (gemm crate)",
        "bf16 products, f32 sums",
        crate::nn::matmul::effective_name(MatMulBackend::Bf16)
    );
    for (name, a, b) in cases {
        let reps = 40;
        let work = flops(a.rows, b.cols, a.cols) as f64 * 1e-9;
        let f32_speed = time_product(work, reps, || matmul(&f32_cfg, &mut dst, a, b, false));
        let bf16_speed = time_product(work, reps, || matmul(&bf16_cfg, &mut dst, a, b, false));
        println!(
            "{name:<34} {:>14}  {:<30} {:<30}",
            format!("{}x{}x{}", a.rows, b.cols, a.cols),
            gflops_text(f32_speed),
            gflops_text(bf16_speed),
        );
    }
    {
        let reps = 40;
        let start = Instant::now();
        for _ in 0..reps {
            transpose(wt, w, w, &mut dst[..w * w]);
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / reps as f64;
        println!("transpose of W {w}x{w} (the rejected copy for the input gradient): {ms:.3} ms");
    }
    // The same shapes through faer's own x86 kernels, for comparison.
    use faer::linalg::matmul::matmul as faer_matmul;
    use faer::{Accum, MatMut, MatRef as FaerRef, Par};
    let par = if cfg.threads == 1 {
        Par::Seq
    } else {
        Par::rayon(cfg.threads)
    };
    let faer_cases: [(&str, bool, bool); 3] = [
        ("faer forward  X W (row-major)", false, false),
        ("faer weight   X^T dZ", true, false),
        ("faer input    dZ W^T (view)", false, true),
    ];
    for (name, t_lhs, t_rhs) in faer_cases {
        let reps = 40;
        let a = FaerRef::from_row_major_slice(x, n, w);
        let a = if t_lhs { a.transpose() } else { a };
        let bm =
            FaerRef::from_row_major_slice(if t_lhs { x } else { wt }, if t_lhs { n } else { w }, w);
        let bm = if t_rhs { bm.transpose() } else { bm };
        let (m, k) = (a.nrows(), a.ncols());
        let ncol = bm.ncols();
        let mut d = MatMut::from_row_major_slice_mut(&mut dst[..m * ncol], m, ncol);
        faer_matmul(d.as_mut(), Accum::Replace, a, bm, 1.0f32, par);
        let cpu0 = process_cpu_seconds();
        let start = Instant::now();
        for _ in 0..reps {
            faer_matmul(d.as_mut(), Accum::Replace, a, bm, 1.0f32, par);
        }
        let s = start.elapsed().as_secs_f64();
        let work = flops(m, ncol, k) as f64 * reps as f64 * 1e-9;
        let per_cpu = match (cpu0, process_cpu_seconds()) {
            (Some(c0), Some(c1)) if c1 > c0 => format!(", {:.1} per CPU-second", work / (c1 - c0)),
            _ => String::new(),
        };
        println!(
            "{name:<34} {m}x{ncol}x{k}: {:.1} GFLOP/s{per_cpu}",
            work / s
        );
    }
}

/// What one benchmark run measured.
#[derive(Clone, Debug)]
pub struct BenchReport {
    pub critic_width: usize,
    pub batch: usize,
    pub updates: usize,
    pub seconds: f64,
    /// (phase, seconds, flops) over the timed steps; with parallel critics the seconds of both cores add up.
    pub phases: Vec<(Phase, f64, u64)>,
    /// CPU seconds the process used over the timed steps (Linux), to judge a run on a shared machine.
    pub cpu_seconds: Option<f64>,
    /// The 1-minute load average before the run (Linux).
    pub load_before: Option<f64>,
    /// The matrix backend asked for, and what the wide products ran on (`"f32"` or `"bf16"`).
    pub backend: MatMulBackend,
    pub backend_used: &'static str,
    /// One critic per thread (the phases' thread times then overlap), or one after the other.
    pub parallel_critics: bool,
    /// The kernels the wide products ran on, and the CPU.
    pub kernel: &'static str,
    pub cpu: String,
    /// The ceiling the step is measured against.
    pub peak: Peak,
}

/// The machine's matrix-product peak, measured in the run on the step's widest product (the critic's hidden
/// layer, `2B x W x W`) with the step's kernels: the roofline ceiling of its phases.
#[derive(Clone, Copy, Debug)]
pub struct Peak {
    /// Threads that ran the product at once (rayon's pool, as the step's).
    pub threads: usize,
    /// GFLOP/s of one thread alone.
    pub one_thread: f64,
    /// GFLOP/s summed over `threads` threads, each running its own product at the same time (as the critics
    /// run, one per core): what the cores deliver together, shared caches and all.
    pub all_threads: f64,
}

impl Peak {
    /// Each thread's share of the all-thread peak: the ceiling of a phase's GFLOP per thread-second.
    pub fn per_thread(&self) -> f64 {
        self.all_threads / self.threads as f64
    }
}

/// Times the product `X W` of shape `rows x width x width` on one thread, then on each of `threads` threads at
/// once; the best of a few rounds of about 2 GFLOP each (a peak, not a mean: the machine is shared).
pub fn measure_peak(backend: MatMulBackend, rows: usize, width: usize, threads: usize) -> Peak {
    use crate::nn::matmul::{MatMulConfig, MatRef, flops, matmul};
    let cfg = MatMulConfig {
        threads: 1,
        backend,
        ..MatMulConfig::default()
    };
    let work = flops(rows, width, width) as f64;
    let reps = ((2e9 / work).ceil() as usize).clamp(3, 10_000);
    let x = vec![0.5f32; rows * width];
    let w = vec![0.25f32; width * width];
    let run = |dst: &mut Vec<f32>| {
        for _ in 0..reps {
            let (a, b) = (MatRef::row_major(&x, rows, width), MatRef::row_major(&w, width, width));
            matmul(&cfg, dst, a, b, false);
        }
    };
    let best = |f: &dyn Fn() -> f64| (0..3).map(|_| f()).fold(0.0, f64::max);
    let one_thread = best(&|| {
        let mut dst = vec![0.0f32; rows * width];
        time_product(work * reps as f64 * 1e-9, 1, || run(&mut dst)).0
    });
    let all_threads = best(&|| {
        let mut dsts = vec![vec![0.0f32; rows * width]; threads];
        let start = Instant::now();
        rayon::scope(|s| {
            for dst in dsts.iter_mut() {
                s.spawn(|_| run(dst));
            }
        });
        work * (reps * threads) as f64 / start.elapsed().as_secs_f64() * 1e-9
    });
    Peak {
        threads,
        one_thread,
        all_threads,
    }
}

/// User + system CPU seconds of this process, from `/proc/self/stat` (clock ticks of 1/100 s).
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15 of the line.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

impl BenchReport {
    pub fn updates_per_s(&self) -> f64 {
        self.updates as f64 / self.seconds
    }
}

struct SyntheticBatch {
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
}

impl SyntheticBatch {
    fn new(b: usize, obs_dim: usize, action_dim: usize, rng: &mut ChaCha8Rng) -> Self {
        let mut normal = |n: usize| {
            let mut v = vec![0.0; n];
            shared::policy::fill_standard_normal(rng, &mut v);
            v
        };
        let actions = normal(b * action_dim).into_iter().map(f32::tanh).collect();
        Self {
            obs: normal(b * obs_dim),
            actions,
            rewards: normal(b),
            next_obs: normal(b * obs_dim),
            terminated: (0..b)
                .map(|i| if i % 50 == 0 { 1.0 } else { 0.0 })
                .collect(),
        }
    }

    fn view(&self) -> BatchRef<'_> {
        BatchRef {
            size: self.rewards.len(),
            obs: &self.obs,
            actions: &self.actions,
            rewards: &self.rewards,
            next_obs: &self.next_obs,
            terminated: &self.terminated,
        }
    }
}

pub fn run(args: &BenchArgs) -> anyhow::Result<BenchReport> {
    anyhow::ensure!(
        args.updates >= 1,
        "--updates {} must be at least 1",
        args.updates
    );
    anyhow::ensure!(args.batch >= 1, "--batch {} must be at least 1", args.batch);
    anyhow::ensure!(
        args.critic_width >= 1,
        "--critic-width {} must be at least 1",
        args.critic_width
    );
    let mut params = CrossQParams {
        batch_size: args.batch,
        critic_hidden: vec![args.critic_width; 2],
        ..CrossQParams::default()
    };
    params.matmul.threads = args.threads;
    params.matmul.backend = args.backend()?;
    params.parallel_critics = !args.serial_critics;
    let (obs_dim, action_dim) = (params.obs_dim, params.action_dim);
    let params_backend = params.matmul.backend;
    let mut agent = CrossQ::new(params);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let batches: Vec<SyntheticBatch> = (0..4)
        .map(|_| SyntheticBatch::new(args.batch, obs_dim, action_dim, &mut rng))
        .collect();
    // Untimed steps: page in every buffer and start rayon's threads. A multiple of the policy delay, so the
    // timed steps contain the usual share of actor updates.
    for i in 0..6 {
        agent.update(&batches[i % batches.len()].view())?;
    }
    let threads = if args.threads == 0 {
        rayon::current_num_threads()
    } else {
        args.threads
    };
    let peak = measure_peak(params_backend, 2 * args.batch, args.critic_width, threads);
    profile::reset();
    let load_before = protocol::process::load_average();
    let cpu_start = process_cpu_seconds();
    let start = Instant::now();
    for i in 0..args.updates {
        agent.update(&batches[i % batches.len()].view())?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let cpu_seconds = match (cpu_start, process_cpu_seconds()) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    let phases = PHASES
        .iter()
        .map(|&p| {
            let (s, f) = profile::totals(p);
            (p, s, f)
        })
        .collect();
    Ok(BenchReport {
        critic_width: args.critic_width,
        batch: args.batch,
        updates: args.updates,
        seconds,
        phases,
        cpu_seconds,
        load_before,
        backend: params_backend,
        backend_used: crate::nn::matmul::effective_name(params_backend),
        parallel_critics: !args.serial_critics,
        kernel: crate::nn::matmul::kernel_description(params_backend),
        cpu: crate::nn::matmul::cpu_model(),
        peak,
    })
}

/// Prints the report; the last line is
/// `crossq critic_width=<W> batch=<B> updates_per_s=<float> matmul=<f32|bf16>`.
pub fn print(r: &BenchReport) {
    let per_update_ms = |s: f64| 1e3 * s / r.updates as f64;
    println!(
        "CrossQ gradient steps: critics 2 x {w} (x2), actor 2 x 256, batch {b} (joint critic pass {jb} rows), {n} timed steps",
        w = r.critic_width,
        b = r.batch,
        jb = 2 * r.batch,
        n = r.updates
    );
    println!(
        "matrix backend: {} (asked: {}; products under {:.0e} FLOP stay f32)",
        r.backend_used,
        r.backend.name(),
        crate::nn::matmul::MatMulConfig::default().bf16_min_flops
    );
    println!("CPU: {}, {} threads; wide products: {}", r.cpu, r.peak.threads, r.kernel);
    println!(
        "matrix-product peak, {rows}x{w}x{w} in this run: {:.1} GFLOP/s on one thread alone, {:.1} on {} threads \
         at once (shared: {:.1} each)",
        r.peak.one_thread,
        r.peak.all_threads,
        r.peak.threads,
        r.peak.per_thread(),
        rows = 2 * r.batch,
        w = r.critic_width,
    );
    // A phase's GFLOP per thread-second against both ceilings: the critics' products run on every thread at
    // once (the shared peak), the actor's on one while the other waits (the one-thread peak).
    println!(
        "{:<30} {:>10} {:>7} {:>10} {:>14} {:>13}",
        "phase (thread time)", "ms/step", "share", "GFLOP/s", "of 1-thread pk", "of shared pk"
    );
    let mut accounted = 0.0;
    let mut total_flops = 0u64;
    for &(p, s, f) in &r.phases {
        accounted += s;
        total_flops += f;
        let (gflops, of_one, of_shared) = if f > 0 && s > 0.0 {
            let g = f as f64 / s * 1e-9;
            let pct = |peak: f64| format!("{:.0}%", 100.0 * g / peak);
            (format!("{g:.1}"), pct(r.peak.one_thread), pct(r.peak.per_thread()))
        } else {
            ("-".into(), "-".into(), "-".into())
        };
        println!(
            "{:<30} {:>10.3} {:>6.1}% {:>10} {:>14} {:>13}",
            p.name(),
            per_update_ms(s),
            100.0 * s / r.seconds,
            gflops,
            of_one,
            of_shared
        );
    }
    if r.parallel_critics {
        // The phases' thread times of both critics overlap in wall time, so the rest is not their difference.
        println!("{:<30} {:>10}", "other (sampling, loss, copies)", "(overlaps: --serial-critics to see it)");
    } else {
        let other = (r.seconds - accounted).max(0.0);
        println!(
            "{:<30} {:>10.3} {:>6.1}% {:>10}",
            "other (sampling, loss, copies)",
            per_update_ms(other),
            100.0 * other / r.seconds,
            "-"
        );
    }
    println!(
        "total: {:.3} ms/step, {:.2} GFLOP of matrix products per step, {:.1} GFLOP/s over the whole step",
        per_update_ms(r.seconds),
        total_flops as f64 / r.updates as f64 * 1e-9,
        total_flops as f64 / r.seconds * 1e-9
    );
    let ceiling_ms = total_flops as f64 / r.updates as f64 / (r.peak.all_threads * 1e9) * 1e3;
    println!(
        "roofline: the step's matrix products alone take {ceiling_ms:.3} ms at the {}-thread peak; the step takes \
         {:.3} ms: {:.0}% of peak over the whole step",
        r.peak.threads,
        per_update_ms(r.seconds),
        100.0 * ceiling_ms / per_update_ms(r.seconds)
    );
    if let (Some(cpu), Some(load)) = (r.cpu_seconds, r.load_before) {
        println!(
            "process CPU: {:.1} ms/step ({:.2} cores busy on average); load average before the run {load:.2}",
            per_update_ms(cpu),
            cpu / r.seconds
        );
    }
    println!(
        "crossq critic_width={} batch={} updates_per_s={:.3} matmul={}",
        r.critic_width,
        r.batch,
        r.updates_per_s(),
        r.backend_used
    );
}

/// `dst = src^T` for row-major `src` `[rows, cols]`, in 32 x 32 tiles: the copy a transposed-weight layout
/// would need before each input gradient, timed by `--gemm-layouts`.
fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    const TILE: usize = 32;
    for r0 in (0..rows).step_by(TILE) {
        for c0 in (0..cols).step_by(TILE) {
            for r in r0..(r0 + TILE).min(rows) {
                let src_row = &src[r * cols..(r + 1) * cols];
                for c in c0..(c0 + TILE).min(cols) {
                    dst[c * rows + r] = src_row[c];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_bench_measures_its_peak_and_every_matrix_phase_against_it() {
        let args = BenchArgs {
            critic_width: 16,
            batch: 8,
            updates: 3,
            threads: 1,
            gemm_layouts: false,
            serial_critics: false,
            matmul: Some(MatMulBackend::F32),
        };
        let r = run(&args).unwrap();
        assert_eq!(r.peak.threads, 1);
        assert!(r.peak.one_thread.is_finite() && r.peak.one_thread > 0.0, "{:?}", r.peak);
        assert!(r.peak.all_threads.is_finite() && r.peak.all_threads > 0.0, "{:?}", r.peak);
        assert_eq!(r.backend_used, "f32");
        assert!(r.kernel.starts_with("f32"), "{}", r.kernel);
        for (phase, seconds, flops) in &r.phases {
            if matches!(phase, Phase::CriticGemm | Phase::ActorGemm) {
                assert!(*flops > 0 && *seconds > 0.0, "{phase:?}: {seconds} s, {flops} FLOP");
            }
        }
    }
}
