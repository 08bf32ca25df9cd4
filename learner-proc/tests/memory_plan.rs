//! The memory plan (`learner_proc::memory`) against what the learner really allocates, counted by a global
//! allocator in this test binary (one test, so nothing else allocates meanwhile): the plan never counts less
//! than the networks and the per-row buffers of a gradient step take, and not far more, for both algorithms and
//! both input features.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use learner_proc::any_agent::AnyAgent;
use learner_proc::batch::Batch;
use learner_proc::memory::MemoryPlan;
use shared::config::{Algo, Config};
use shared::features::InputFeatures;

struct Counting;
static LIVE: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE.fetch_add(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Live bytes of the agent and the batch a run of `c` builds.
fn measured(c: &Config) -> usize {
    let before = LIVE.load(Ordering::Relaxed);
    let agent = AnyAgent::from_config(c).unwrap();
    let batch = Batch::new(c.learner.batch_size, c.task.observation.len());
    let bytes = LIVE.load(Ordering::Relaxed) - before;
    drop((agent, batch));
    bytes
}

#[test]
fn the_plan_covers_what_the_networks_and_a_gradient_step_allocate() {
    for algo in [Algo::CrossQ, Algo::Sac] {
        for features in [InputFeatures::Raw, InputFeatures::Egocentric] {
            let mut c = Config::default();
            c.learner.algo = algo;
            c.learner.input_features = features;
            let (b1, b2) = (256usize, 1024usize);
            c.learner.batch_size = b1;
            let m1 = measured(&c);
            let plan1 = MemoryPlan::of(&c);
            c.learner.batch_size = b2;
            let m2 = measured(&c);
            let per_row = (m2 - m1) as f64 / (b2 - b1) as f64;
            let networks = m1 as f64 - per_row * b1 as f64;
            let planned_row = plan1.batch as f64 / b1 as f64;
            let planned_networks = plan1.networks as f64;
            println!(
                "{algo:?} {features:?}: per row measured {per_row:.0} B, planned {planned_row:.0} B; networks \
                 measured {networks:.0} B, planned {planned_networks:.0} B"
            );
            assert!(
                planned_row >= per_row && planned_row <= 1.5 * per_row,
                "{algo:?} {features:?}: {planned_row} B planned per row, {per_row} allocated"
            );
            assert!(
                planned_networks >= networks && planned_networks <= 1.5 * networks,
                "{algo:?} {features:?}: {planned_networks} B planned for the networks, {networks} allocated"
            );
        }
    }
}
