//! Where a gradient step spends its time: accumulated wall time per phase, for the benchmark's split.
//!
//! Timing is a pair of `Instant::now()` calls per kernel (tens per step), negligible next to the step itself,
//! so it is always on; the benchmark reads and resets the totals.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    CriticGemm,
    ActorGemm,
    Normalisation,
    Optimiser,
}

pub const PHASES: [Phase; 4] = [
    Phase::CriticGemm,
    Phase::ActorGemm,
    Phase::Normalisation,
    Phase::Optimiser,
];

static NANOS: [AtomicU64; 4] = [
    AtomicU64::new(0),
    AtomicU64::new(0),
    AtomicU64::new(0),
    AtomicU64::new(0),
];
static FLOPS: [AtomicU64; 4] = [
    AtomicU64::new(0),
    AtomicU64::new(0),
    AtomicU64::new(0),
    AtomicU64::new(0),
];

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::CriticGemm => "critic GEMMs",
            Phase::ActorGemm => "actor GEMMs",
            Phase::Normalisation => "normalisation + activations",
            Phase::Optimiser => "optimiser",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Runs `f`, charging its wall time (and `flops` floating-point operations) to `phase`.
#[inline]
pub fn timed<R>(phase: Phase, flops: u64, f: impl FnOnce() -> R) -> R {
    let start = Instant::now();
    let r = f();
    NANOS[phase.index()].fetch_add(start.elapsed().as_nanos() as u64, Ordering::Relaxed);
    FLOPS[phase.index()].fetch_add(flops, Ordering::Relaxed);
    r
}

/// (seconds, flops) accumulated in `phase` since the last reset.
pub fn totals(phase: Phase) -> (f64, u64) {
    let i = phase.index();
    (
        NANOS[i].load(Ordering::Relaxed) as f64 * 1e-9,
        FLOPS[i].load(Ordering::Relaxed),
    )
}

pub fn reset() {
    for i in 0..4 {
        NANOS[i].store(0, Ordering::Relaxed);
        FLOPS[i].store(0, Ordering::Relaxed);
    }
}
