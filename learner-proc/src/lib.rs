//! The learner: networks with explicit backpropagation, their optimiser, and the CrossQ and SAC agents that
//! train the RR100's policy, plus the throughput benchmark of one gradient step.
//!
//! - [`nn`]: layers with hand-written forward and backward passes over preallocated buffers, Adam, init.
//! - [`agent`]: the interface the training loop and checkpoints use, whatever the algorithm;
//!   [`any_agent`]: the algorithm a config names, behind its input features.
//! - [`crossq`]: CrossQ (batch-renormalised critics, joint forward pass, no target networks).
//! - [`sac`]: Soft Actor-Critic with Polyak-averaged target critics, the "standard DRL" baseline.
//! - [`bench`]: gradient steps per second on synthetic batches.
//! - [`replay`], [`her`]: the replay buffer and hindsight relabelling.
//! - [`tensorboard`]: the training curves as TensorBoard event files in the run directory.

pub mod agent;
pub mod any_agent;
pub mod bench;
pub mod checkpoint;
pub mod crossq;
pub mod export;
pub mod her;
pub mod nn;
pub mod replay;
pub mod sac;
pub mod serve;
pub mod tensorboard;
pub mod train_loop;
