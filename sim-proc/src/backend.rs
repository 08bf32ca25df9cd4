//! The plant a run selects with `physics.backend`: rapier3d physics or `shared`'s kinematic model, behind one
//! concrete type so that envs, replay and the benchmark are written once for both.

use shared::config::Backend;
use shared::robot::{CentreCommand, KinematicPlant, Plant, RobotState, WheelTargets};
use shared::scene::Obstacle;

use crate::physics_params::BadParam;
use crate::rapier_plant::RapierPlant;
use crate::sim_config::SimConfig;

/// Either backend. An enum rather than a trait object: the step is dispatched by a match the compiler can
/// see through. The physics plant (two whole rapier worlds: live and reset template) sits behind a box; the
/// kinematic one is a few hundred bytes and stays inline.
#[allow(clippy::large_enum_variant)]
pub enum AnyPlant {
    Rapier(Box<RapierPlant>),
    Kinematic(KinematicPlant),
}

impl AnyPlant {
    /// Builds the plant of `backend` from the configuration.
    pub fn new(backend: Backend, sim: &SimConfig) -> Result<Self, BadParam> {
        Ok(match backend {
            Backend::Rapier => AnyPlant::Rapier(Box::new(RapierPlant::new(
                sim.config.robot,
                sim.physics_params(),
            )?)),
            Backend::Kinematic => AnyPlant::Kinematic(KinematicPlant::new(sim.config.robot)),
        })
    }

    pub fn backend(&self) -> Backend {
        match self {
            AnyPlant::Rapier(_) => Backend::Rapier,
            AnyPlant::Kinematic(_) => Backend::Kinematic,
        }
    }
}

impl Plant for AnyPlant {
    fn reset(&mut self) {
        match self {
            AnyPlant::Rapier(plant) => plant.reset(),
            AnyPlant::Kinematic(plant) => plant.reset(),
        }
    }

    fn step(&mut self, cmd: &CentreCommand, targets: &WheelTargets) {
        match self {
            AnyPlant::Rapier(plant) => plant.step(cmd, targets),
            AnyPlant::Kinematic(plant) => plant.step(cmd, targets),
        }
    }

    fn state(&self) -> RobotState {
        match self {
            AnyPlant::Rapier(plant) => plant.state(),
            AnyPlant::Kinematic(plant) => plant.state(),
        }
    }

    fn set_episode_obstacles(&mut self, obstacles: &[Obstacle]) {
        match self {
            AnyPlant::Rapier(plant) => plant.set_episode_obstacles(obstacles),
            AnyPlant::Kinematic(plant) => plant.set_episode_obstacles(obstacles),
        }
    }
}
