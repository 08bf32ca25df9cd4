//! The learner: networks with explicit backpropagation, their optimiser, the SAC family (CrossQ and SAC) that
//! trains the RR100's policy, and the two drivers that feed it, plus the throughput benchmark of one gradient
//! step.
//!
//! Layers, each using only those above it in this list:
//! - [`nn`]: layers with hand-written forward and backward passes over preallocated buffers, Adam, init, and
//!   the [`nn::state::StateVisitor`] every piece of state is saved and restored through.
//! - [`batch`]: the minibatch replay sampling fills and every update reads.
//! - [`agent`]: the interface the drivers and checkpoints use, whatever the algorithm.
//! - [`sac`]: the SAC family: the shared step (actor, temperature, policy delay, hyper-parameters) in
//!   `sac/mod.rs`, CrossQ's critic update in `sac/crossq.rs`, SAC's (target critics) in `sac/sac.rs`;
//!   [`any_agent`]: the algorithm a config names, behind its input features.
//! - [`replay`], [`her`]: the replay buffer and hindsight relabelling; [`checkpoint`], [`export`]: the run's
//!   state and its policy file; [`run_dir`]: one run per run directory, its lock and its config.
//! - [`core`]: what both drivers share: replay, HER, sampling, the gradient step and the learner's part of a
//!   checkpoint.
//! - [`train_loop`]: the in-process loop (one env stepped serially) and [`in_process`], its driver
//!   (`learner-proc train --in-process`); [`serve`]: the pipeline's driver (`learner-proc train`), fed by the
//!   simulator process; [`tensorboard`]: the training curves.
//! - [`bench`]: gradient steps per second on synthetic batches.
//! - [`memory`]: what a run's buffer, networks and checkpoints need, checked against the machine's memory
//!   before anything large is allocated.

pub mod agent;
pub mod any_agent;
pub mod batch;
pub mod bench;
pub mod checkpoint;
pub mod core;
pub mod export;
pub mod her;
pub mod in_process;
pub mod memory;
pub mod nn;
pub mod replay;
pub mod run_dir;
pub mod sac;
pub mod serve;
pub mod tensorboard;
pub mod train_loop;
