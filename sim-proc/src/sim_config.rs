//! The simulator's view of a run's configuration: `shared`'s [`Config`] plus the keys only the simulator reads,
//! `physics.backend` and the `[physics.rapier]` table, kept in the same TOML file and `--set` overrides.
//!
//! `shared`'s config refuses unknown keys, so the simulator's own keys are taken out of the file's table (and
//! out of the override list) before the rest goes to [`Config::from_toml_str`] and [`Config::apply_overrides`];
//! errors name the key path either way.

use std::path::Path;

use serde::{Deserialize, Serialize};
use shared::Error;
use shared::config::Config;

use crate::physics_params::{RapierParams, RapierTuning};

/// Which plant moves the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// rapier3d rigid-body physics.
    Rapier,
    /// `shared`'s ideal kinematic model.
    Kinematic,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Rapier => "rapier",
            Backend::Kinematic => "kinematic",
        }
    }
}

/// The simulator's resolved configuration.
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
        Self {
            config: Config::default(),
            backend: Backend::Rapier,
            rapier: RapierTuning::default(),
        }
    }
}

const BACKEND_KEY: &str = "backend";
const RAPIER_KEY: &str = "rapier";

impl SimConfig {
    /// Reads an optional TOML file and applies `section.key=value` overrides, as [`Config::load`] does.
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Self, Error> {
        let text = match path {
            Some(p) => std::fs::read_to_string(p).map_err(|e| Error::Invalid {
                what: "config file".into(),
                message: format!("{}: {e}", p.display()),
            })?,
            None => String::new(),
        };
        Self::from_toml_str(&text, overrides)
    }

    /// Parses TOML text and applies overrides.
    pub fn from_toml_str(text: &str, overrides: &[String]) -> Result<Self, Error> {
        let mut table: toml::Table =
            toml::from_str(text).map_err(|e| config_error("(toml syntax)", e.to_string()))?;
        let mut sim_table = toml::Table::new();
        if let Some(physics) = table.get_mut("physics").and_then(|p| p.as_table_mut()) {
            for key in [BACKEND_KEY, RAPIER_KEY] {
                if let Some(value) = physics.remove(key) {
                    sim_table.insert(key.to_string(), value);
                }
            }
        }
        let (own, shared_overrides): (Vec<&String>, Vec<&String>) = overrides
            .iter()
            .partition(|o| is_sim_key(o.split_once('=').map_or(o.as_str(), |(k, _)| k)));
        for assignment in own {
            apply_override(&mut sim_table, assignment)?;
        }
        let shared_text =
            toml::to_string(&table).map_err(|e| config_error("(config)", e.to_string()))?;
        let mut config = Config::from_toml_str(&shared_text)?;
        let shared_overrides: Vec<String> = shared_overrides.into_iter().cloned().collect();
        config.apply_overrides(&shared_overrides)?;

        let backend = match sim_table.remove(BACKEND_KEY) {
            None => Backend::Rapier,
            Some(value) => Backend::deserialize(value.clone()).map_err(|_| {
                config_error(
                    "physics.backend",
                    format!("{value} is not one of \"rapier\", \"kinematic\""),
                )
            })?,
        };
        let rapier = match sim_table.remove(RAPIER_KEY) {
            None => RapierTuning::default(),
            Some(value) => RapierTuning::deserialize(value).map_err(|e| {
                config_error(
                    "physics.rapier",
                    e.to_string().trim_end().replace('\n', " "),
                )
            })?,
        };
        let sim = Self {
            config,
            backend,
            rapier,
        };
        sim.physics_params()
            .validate()
            .map_err(|e| config_error(e.key, format!("{} {}", e.value, e.reason)))?;
        Ok(sim)
    }

    /// The rapier world's parameters this configuration resolves to.
    pub fn physics_params(&self) -> RapierParams {
        RapierParams::from_config(&self.config, &self.rapier)
    }

    /// The resolved configuration as TOML, simulator keys included; parsing it gives `self` back.
    pub fn to_toml(&self) -> String {
        let mut table: toml::Table =
            toml::from_str(&self.config.to_toml()).expect("shared's TOML parses");
        let physics = table
            .entry("physics")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("physics is a table");
        physics.insert(
            BACKEND_KEY.into(),
            toml::Value::String(self.backend.name().into()),
        );
        physics.insert(
            RAPIER_KEY.into(),
            toml::Value::try_from(&self.rapier)
                .expect("the rapier tuning is representable in TOML"),
        );
        toml::to_string_pretty(&table).expect("the config is representable in TOML")
    }
}

fn is_sim_key(path: &str) -> bool {
    let path = path.trim();
    path == "physics.backend" || path.starts_with("physics.rapier.")
}

fn config_error(key: impl Into<String>, message: impl Into<String>) -> Error {
    Error::Config {
        key: key.into(),
        message: message.into(),
    }
}

/// Sets `physics.backend=...` or `physics.rapier.key=...` in the simulator's own table (rooted at `physics`).
/// The value is read as a TOML value, or else as a bare string, as `shared`'s overrides are.
fn apply_override(sim_table: &mut toml::Table, assignment: &str) -> Result<(), Error> {
    let (path, raw) = assignment.split_once('=').ok_or_else(|| Error::Invalid {
        what: "override".into(),
        message: format!("{assignment:?} is not of the form section.key=value"),
    })?;
    let path = path.trim();
    let raw = raw.trim();
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").expect("the document defines v"),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let keys: Vec<&str> = path.split('.').skip(1).collect();
    let mut node = sim_table;
    for key in &keys[..keys.len() - 1] {
        node = node
            .entry(key.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| config_error(path, "is not a table"))?;
    }
    node.insert(keys[keys.len() - 1].to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics_params::WheelShape;

    #[test]
    fn defaults_select_rapier() {
        let sim = SimConfig::load(None, &[]).unwrap();
        assert_eq!(sim, SimConfig::default());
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
