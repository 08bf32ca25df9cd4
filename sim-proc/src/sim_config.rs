//! The simulator's view of a run's configuration: `shared`'s [`Config`], which holds the simulator's keys too
//! (`physics.backend`, `[physics.rapier]`), with the backend and the rapier tuning at hand and the resolved
//! rapier world's parameters checked once at load.

use std::path::Path;

use shared::Error;
use shared::config::{Backend, Config, ConfigArgs};

use crate::physics_params::{RapierParams, RapierTuning};

/// The simulator's resolved configuration. `backend` and `rapier` are `config.physics.backend` and
/// `config.physics.rapier`, copied out because every simulator module reads them.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    pub config: Config,
    /// `physics.backend`, default rapier.
    pub backend: Backend,
    /// `[physics.rapier]`.
    pub rapier: RapierTuning,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self::from_config(Config::default()).expect("the default config resolves")
    }
}

impl SimConfig {
    /// Reads an optional TOML file and applies `section.key=value` overrides ([`Config::load`]).
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Self, Error> {
        Self::from_config(Config::load(path, overrides)?)
    }

    /// The configuration the command line's `--config` and `--set` give.
    pub fn from_args(args: &ConfigArgs) -> Result<Self, Error> {
        Self::load(args.config.as_deref(), &args.set)
    }

    /// Parses TOML text and applies overrides.
    pub fn from_toml_str(text: &str, overrides: &[String]) -> Result<Self, Error> {
        let mut config = Config::from_toml_str(text)?;
        config.apply_overrides(overrides)?;
        Self::from_config(config)
    }

    /// Takes a validated config and checks the rapier world it resolves to.
    pub fn from_config(config: Config) -> Result<Self, Error> {
        let sim = Self {
            backend: config.physics.backend,
            rapier: config.physics.rapier.clone(),
            config,
        };
        sim.physics_params().validate().map_err(|e| Error::Config {
            key: e.key.into(),
            message: format!("{} {}", e.value, e.reason),
        })?;
        Ok(sim)
    }

    /// The rapier world's parameters this configuration resolves to.
    pub fn physics_params(&self) -> RapierParams {
        RapierParams::from_config(&self.config, &self.rapier)
    }

    /// The resolved configuration as TOML; parsing it gives `self` back.
    pub fn to_toml(&self) -> String {
        self.config.to_toml()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics_params::WheelShape;

    #[test]
    fn defaults_select_rapier() {
        let sim = SimConfig::load(None, &[]).unwrap();
        assert_eq!(sim, SimConfig::default());
        assert_eq!(sim.backend, Backend::Rapier);
    }

    #[test]
    fn file_keys_and_overrides_reach_both_parts() {
        let text = "[physics]\nbackend = \"kinematic\"\nchassis_mass = 110.0\n[physics.rapier]\nsolver_iterations = 3\n";
        let overrides = [
            "physics.rapier.wheel_shape=cylinder".to_string(),
            "task.d_th=0.1".to_string(),
        ];
        let sim = SimConfig::from_toml_str(text, &overrides).unwrap();
        assert_eq!(sim.backend, Backend::Kinematic);
        assert_eq!(sim.config.physics.chassis_mass, 110.0);
        assert_eq!(sim.config.task.d_th, 0.1);
        assert_eq!(sim.rapier.solver_iterations, 3);
        assert_eq!(sim.rapier.wheel_shape, WheelShape::Cylinder);
        let back = SimConfig::from_toml_str(&sim.to_toml(), &[]).unwrap();
        assert_eq!(back, sim);
        let sim = SimConfig::from_toml_str("", &["physics.backend=rapier".to_string()]).unwrap();
        assert_eq!(sim.backend, Backend::Rapier);
    }

    #[test]
    fn bad_keys_and_values_are_named() {
        let err = SimConfig::from_toml_str("[physics]\nbackend = \"bullet\"\n", &[])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("physics.backend") && err.contains("bullet"),
            "{err}"
        );
        let err = SimConfig::from_toml_str("[physics.rapier]\nsolver_iteration = 3\n", &[])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("physics.rapier") && err.contains("solver_iteration"),
            "{err}"
        );
        let err = SimConfig::from_toml_str("", &["physics.rapier.wheel_mass_share=2".to_string()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("physics.rapier.wheel_mass_share"), "{err}");
        let err = SimConfig::from_toml_str("", &["physics.chassis_mass=-1".to_string()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("physics.chassis_mass"), "{err}");
    }
}
