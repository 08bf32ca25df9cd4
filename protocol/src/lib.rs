//! The IPC protocol of maneuvernet: every iceoryx2 service of a run, its quality of service, its payloads, the
//! version checks, and the rules of who waits for what.
//!
//! iceoryx2 fixes a service's QoS when the first process creates it, so every process opens its services
//! through this crate and therefore asks for exactly the same QoS, whoever comes first. Each data stream is a
//! publish-subscribe service plus an event service of the same name: a sender loans a sample, writes it in place,
//! sends it and notifies; a receiver sleeps in a `WaitSet` on the event until data (or a deadline) arrives.
//!
//! A run is isolated twice: its services live under `maneuver/<run>/...` and all its shared-memory files carry
//! the prefix `mnv_<run>_`, so several runs (and the tests) share a machine, and dead-node cleanup stays inside
//! the run. Every service carries the attribute `maneuvernet.protocol_version`; a process of another protocol
//! version is refused on attach with a message naming both versions, and every sample's user header repeats the
//! version so a stray sample is refused too.
//!
//! The observation's length is a value of the run ([`ProtocolConfig::observation_len`], from the run's
//! observation layout), not of the build: the observation and transition streams carry slices of 32-bit words,
//! each record its metadata words and then its floats as their bits, laid out by [`RecordShape`] and read and
//! written in place through its views. Their services carry the attribute `maneuvernet.observation_len` too, so
//! processes of a run with different observation lengths are refused on attach with a message naming both.
//!
//! A process that has the run's config names its node `<role>-<pid>-<config hash>`
//! ([`ProtocolConfig::config_hash`]); the learner and the simulator refuse a live peer whose hash differs
//! ([`RunNode::refuse_other_configs`], naming both hashes), and a learner refuses to join a run namespace that
//! already has a live learner ([`RunNode::refuse_second_learner`]), so one run has one config and one learner.
//!
//! Several simulators may feed one run (free-running only): each has a sim id (`0..pipeline.num_sims`), stamped
//! in the header of every batch it sends. Observations, transitions and episodes of all sims share one service
//! each (the receiver tells them apart by the header's sim id); the actions have one service per sim
//! (`.../actions/<sim id>`), so a sim only ever holds its own answers and a killed sim's full queue cannot block
//! the actor's answers to the others. Control samples carry one record per sim.
//!
//! The modules, one concern each:
//! - [`error`]: what can go wrong, each error naming the offending value;
//! - [`qos`]: the sizes of a run's services ([`ProtocolConfig`]), its streams and their QoS;
//! - [`payload`]: the headers and records that travel (the observation and transition records through the
//!   views of [`RecordShape`]), and the weights' integrity check;
//! - [`naming`]: run names, service names and the shared-memory prefix;
//! - [`node`]: a process's membership in a run, the version check on attach, dead peers, leftover files;
//! - [`port`]: the sending and receiving ends of a stream, and the ports each process opens;
//! - [`remote`]: what crosses hosts through a gateway: the streams, their network keys, frames and host status;
//! - [`sequence`]: checks that samples arrive once, in order, and notices receivers that were replaced;
//! - [`process`]: the operating-system plumbing of a pipeline process (real-time scheduling, the terminal).
//!
//! What follows is the protocol's behaviour; `learner-proc train`, `sim-proc train` and `actor-proc serve`
//! implement it.
//!
//! # Counting
//! A *pool step* `k` is one batch of `pipeline.num_envs` observations, actions and transitions; transition
//! `k * num_envs + i` is env `i`'s at pool step `k`, and its sequence number says so. Weights carry version
//! `n_updates + 1` (0 means "no weights yet": the actor acts uniformly at random), so a version names the
//! exact parameters. A control record `StepBudget { step_budget: B, learner_step: R }` lets the simulator
//! take pool steps `k < B`; `R` is the number of pool steps the learner has received, where a simulator that
//! attaches (restart, resume) continues. `Stop` ends the run.
//!
//! # Lockstep (the default: SB3's serial loop spread over three processes)
//! With `P = ceil(learning_starts / num_envs)` random pool steps:
//! - learner: at start (having received `R` pool steps, 0 or the checkpoint's), if `R < P` it grants `B = P`
//!   and publishes nothing (the actor acts at random); otherwise it publishes the current weights and grants
//!   `R + 1`. On receiving pool step `k` (`c = k + 1` received) it stores the transitions; if
//!   `c * num_envs > learning_starts` and the buffer can be sampled (HER: a finished episode exists) it runs
//!   `utd * num_envs` updates; if `c >= P` it publishes the weights (version `n_updates + 1`) and only then
//!   grants `c + 1`. Except where none of these updates changes the actor (CrossQ and SAC step it only on
//!   every `policy_delay`-th update) and weights are out: then it grants `c + 1` before the updates and
//!   publishes nothing after them. The actions of pool step `c` come from the same parameters either way, and
//!   the sim and the actor no longer wait for the critics: with policy delay 3, two steps in three hide the
//!   four hand-offs between the processes behind the update.
//! - simulator: before pool step `k` it waits until `B > k`, reads the newest weights header on the weights
//!   stream (version `V`, 0 if none), publishes the observations, waits for the actions, and refuses actions
//!   whose `weights_version` is not `V`; then it steps, publishes the transitions and finished episodes.
//! - actor: on each observation batch it takes the newest weights, then answers. The learner published `V`
//!   before the budget that let the simulator send these observations, so the newest weights are `V`.
//!
//! The action at step `t` therefore comes from the weights after every update owed at `t`, the learner samples
//! its batches from the same ChaCha8 stream as `train_loop` (seed `learner.seed`, stream 2), and the same
//! seeds give the same run as the serial loop (the pipeline tests compare the agents, bit for bit).
//!
//! # Free-running
//! The learner stores transitions as they come and owes `utd * num_envs` updates per pool step past
//! `learning_starts`; between two updates it drains new transitions without waiting. It publishes weights
//! after every `policy_delay` updates, and grants `B = trained + max_lead_steps / num_envs`, with `trained`
//! the pool steps whose updates are all done (Reverb-style rate limiter): the simulator runs ahead with
//! slightly stale weights by at most `pipeline.max_lead_steps` env steps.
//!
//! # Several simulators (free-running)
//! With `S = pipeline.num_sims`, sim `s` stamps its batches with its sim id and process id, and its envs are
//! the replay buffer's `s * num_envs ..`. Pool steps and sequence numbers count per sim; `R` above is the
//! total over the sims, which the updates owed and the rate limiter use. Each control sample holds one record
//! per sim: its own budget and the pool steps received from it (where its successor continues). The room
//! the limiter leaves, `trained + max_lead_steps / num_envs - R`, is shared evenly: sim `s` may run to
//! `R_s + ceil(room / S)`, so the envs in flight stay within `max_lead_steps` (plus fewer than `S` pool
//! steps from the rounding), and a dead sim's share waits for its successor.
//!
//! # Peers
//! The learner looks for dead nodes every `REAP_INTERVAL` (its own constant) and cleans them up (a dead sim's
//! control queue would otherwise fill and stall the learner while the other sims run), and reports; it keeps its
//! state, republishes the newest budget and weights, and a restarted simulator continues at its pool step `R_s`.
//! A batch from a new process of a sim id (a new `incarnation` in its header) may repeat pool steps already
//! received: those are skipped and counted; any other repeat or gap of sequence numbers is an error naming
//! the numbers. SIGINT / SIGTERM stop the learner with a checkpoint and the exported policy, like the end of
//! the run; after its `Stop` it reads what the sims had sent until they are gone (at most
//! `STOP_DRAIN_TIMEOUT`). What it received from each sim and each of its processes is kept in
//! `learner_stats.json` in the run directory.
//!
//! # Across hosts
//! A gateway per host (`gateway-proc`, [`remote`]) carries transitions, episodes, weights and control between
//! hosts; the batches it publishes on the learner's host carry [`BatchHeader::FORWARDED`]. Two repeats and gaps
//! are then expected rather than errors: a forwarded pool step below the learner's count (a restarted gateway
//! bringing again what its predecessor delivered) is skipped and counted; and the pool steps before a batch
//! marked [`BatchHeader::FIRST_FROM_GATEWAY`] that the learner lacks died with a sim host's gateway and are
//! counted as lost. Every other repeat or gap stays an error.

pub mod error;
pub mod naming;
pub mod node;
pub mod payload;
pub mod port;
pub mod process;
pub mod qos;
pub mod remote;
pub mod sequence;
pub mod signals;

pub use error::ProtocolError;
pub use naming::{DEFAULT_SERVICE_ROOT, MAX_RUN_NAME_LEN, RunName, SHM_PREFIX};
pub use node::{
    DeadPeers, OBSERVATION_LEN_KEY, PROTOCOL_VERSION_KEY, Role, RunNode, iceoryx_config,
    leftover_shm_files,
};
pub use payload::*;
pub use port::*;
pub use qos::{ProtocolConfig, Stream, StreamQos, event_ids};
pub use sequence::{ReceiverWatch, SequenceCheck};

/// The version of the wire format. Bump it whenever a payload, a header, a service name or a QoS changes.
pub const PROTOCOL_VERSION: u32 = 6;
