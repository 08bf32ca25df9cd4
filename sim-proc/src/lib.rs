//! The simulator process: the RR100 in rapier3d physics or in `shared`'s kinematic model, N envs stepped
//! together, open-loop replay with episode recording, and the throughput benchmark.
//!
//! - [`physics_params`]: the physical description the rapier world is built from.
//! - [`rapier_plant`]: the rapier3d model of the robot, a [`shared::robot::Plant`].

pub mod physics_params;
pub mod rapier_plant;
