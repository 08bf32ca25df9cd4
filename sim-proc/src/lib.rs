//! The simulator process: the RR100 in rapier3d physics or in `shared`'s kinematic model, N envs stepped
//! together, open-loop replay with episode recording, and the throughput benchmark.
//!
//! - [`physics_params`]: the physical description the rapier world is built from.
//! - [`rapier_plant`]: the rapier3d model of the robot, a [`shared::robot::Plant`].
//! - [`sim_config`]: `shared`'s config plus the simulator's own keys (`physics.backend`, `[physics.rapier]`).
//! - [`backend`]: the plant a run selects, physics or kinematic.
//! - [`env_pool`]: N envs stepped together.
//! - [`action_file`]: open-loop action sequences from CSV.
//! - [`recorder`]: episodes as JSON Lines, for every run mode's `--record`.
//! - [`replay`]: an action sequence applied from reset, recorded.
//! - [`remote_controller`]: a controller in another process, behind the observation / action services, for
//!   the evaluation runner.
//! - [`figures`]: SVG figures: training curves, evaluation trajectories, reward heat maps.
//! - [`robustness`]: the conditions of the robustness table (other backend, perturbed physics) and its
//!   assembly from one evaluation per condition.
//! - [`study`]: the rows of the reward and baseline study (tables II and III) and their assembly.
//! - [`study_seeds`]: the same tables over several training seeds: spread, worst seed, established differences.
//! - [`spread`]: mean and spread over seeds, and the hierarchical bootstrap behind "established".
//! - [`bench`]: actions per second of each backend.

pub mod action_file;
pub mod backend;
pub mod bench;
pub mod env_pool;
pub mod figures;
pub mod physics_params;
pub mod rapier_plant;
pub mod recorder;
pub mod remote_controller;
pub mod replay;
pub mod robustness;
pub mod selection;
pub mod sim_config;
pub mod spread;
pub mod study;
pub mod study_seeds;
