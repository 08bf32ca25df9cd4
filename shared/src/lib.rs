//! The domain of maneuvernet, shared by every process.
//!
//! Everything that is not physics or learning lives here, so that the simulator, the actor, the learner and the
//! robot bridge cannot disagree about what an action means, what the robot observes or how a goal is scored:
//!
//! - [`robot`]: the RR100's parameters, the action pipeline (clip, scale, rate limit, double-Ackermann mapping)
//!   and the kinematic model of the robot.
//! - [`task`]: goals, frames, success, termination and truncation.
//! - [`observation`]: the observation as data: the layout a run's task names (the paper's 14 values first).
//! - [`features`]: what the networks see of an observation (the paper's values, or egocentric features).
//! - [`actuation`]: the actuators between the action pipeline and the plant, ideal or with a real robot's faults.
//! - [`env`](mod@env): a plant wrapped with the action pipeline, the task and a reward: what learners and sims step.
//! - [`rewards`]: the nine reward functions of the paper and its baselines, and three for pose goals.
//! - [`metrics`]: SR, AE, SPL and SPL with Reeds-Shepp path lengths.
//! - [`reeds_shepp`]: shortest Reeds-Shepp paths (OMPL's 48 words), also to a point with free final heading.
//! - [`evaluation`]: the paper's evaluation protocol, its runner over any controller and env, its reports.
//! - [`classical`]: the classical reference controller (Reeds-Shepp path, pure-pursuit tracking).
//! - [`hybrid_astar`]: the classical planner among obstacles (Hybrid A* with Reeds-Shepp analytic expansions).
//! - [`scan_map`]: the scan returns a controller has seen, the map its planner searches.
//! - [`shield`]: the collision monitor that slows a command whose motion would bring the footprint to a return
//!   of the scan.
//! - [`atomic_file`]: files written whole or not at all (a unique temporary name, fsync, rename).
//! - [`config`]: the run's TOML configuration with every constant of the paper as a default.
//! - [`error`]: the domain's error type; every variant names the offending value or key.
//! - [`console`]: the progress a process shows: its `progress:` lines, or a bar redrawn in place on a terminal.
//! - [`run_stats`]: the counters the pipeline's processes write for reports (the IPC protocol itself is the
//!   `protocol` crate).

pub mod actuation;
pub mod atomic_file;
pub mod classical;
pub mod config;
pub mod console;
pub mod env;
pub mod error;
pub mod evaluation;
pub mod features;
pub mod geometry;
pub mod hybrid_astar;
pub mod metrics;
pub mod observation;
pub mod reeds_shepp;
pub mod rewards;
pub mod scan_map;
pub mod scene;
pub mod shield;
pub mod robot;
pub mod run_stats;
pub mod task;

pub use error::Error;
pub mod policy;
pub mod policy_file;
