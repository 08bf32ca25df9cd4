//! Several envs in one process, stepped together with one slice of actions.
//!
//! Env `i` draws its goals from seed `task.seed + i`, so a pool of one reproduces the single env of the paper
//! and every env of a larger pool has its own goal sequence. An env whose episode ends is reset at once (the
//! vectorised-env convention): the step's outcome keeps the final observation, and the first observation of
//! the next episode comes beside it.

use shared::Error;
use shared::config::Backend;
use shared::env::{Env, StepOutcome};
use shared::robot::{Plant, RobotState};

use crate::backend::AnyPlant;
use crate::sim_config::SimConfig;

/// What one env did in one pool step.
#[derive(Clone, Debug, PartialEq)]
pub struct PoolStep {
    pub outcome: StepOutcome,
    /// The full robot state after the step, in the episode's frame (before any automatic reset), for records.
    pub state: RobotState,
    /// The first observation of the next episode, when this step ended one.
    pub next_obs: Option<Vec<f32>>,
    /// Why the given action was replaced by a zero action, when it was.
    pub rejected: Option<Error>,
}

/// A failure of one env in a pool step, naming the env.
#[derive(Debug, thiserror::Error)]
#[error("env {env}: {source}")]
pub struct PoolError {
    pub env: usize,
    #[source]
    pub source: Error,
}

/// N envs on the same backend and configuration.
pub struct EnvPool {
    envs: Vec<Env<AnyPlant>>,
}

impl EnvPool {
    /// Builds `num_envs` envs of `backend`; env `i` has goal seed `task.seed + i`.
    pub fn new(sim: &SimConfig, backend: Backend, num_envs: usize) -> Result<Self, Error> {
        if num_envs == 0 {
            return Err(Error::Config {
                key: "pipeline.num_envs".into(),
                message: "0 must be at least 1".into(),
            });
        }
        let mut envs = Vec::with_capacity(num_envs);
        for i in 0..num_envs {
            let plant = AnyPlant::new(backend, sim).map_err(|e| Error::Config {
                key: e.key.into(),
                message: format!("{} {}", e.value, e.reason),
            })?;
            envs.push(Env::new(
                plant,
                &sim.config,
                sim.config.task.seed.wrapping_add(i as u64),
            )?);
        }
        Ok(Self { envs })
    }

    /// The pool a run's configuration asks for: `pipeline.num_envs` envs of `physics.backend`.
    pub fn from_config(sim: &SimConfig) -> Result<Self, Error> {
        Self::new(sim, sim.backend, sim.config.pipeline.num_envs)
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Tells every env how many env steps the run has taken, for `actuation.randomise_from`.
    pub fn set_run_env_steps(&mut self, steps: u64) {
        for env in &mut self.envs {
            env.set_run_env_steps(steps);
        }
    }

    /// Starts an episode in every env and writes the first observations into `obs` (one per env, in the task's
    /// layout).
    pub fn reset(&mut self, obs: &mut [Vec<f32>]) {
        assert_eq!(obs.len(), self.envs.len(), "one observation slot per env");
        for (env, o) in self.envs.iter_mut().zip(obs) {
            *o = env.reset();
        }
    }

    /// Applies `actions[i]` to env `i` and writes what happened into `out[i]`. A non-finite action is replaced by
    /// a zero action and reported in [`PoolStep::rejected`]; a plant that diverged is an error naming the env,
    /// and that env is reset so the pool stays usable.
    pub fn step(&mut self, actions: &[[f32; 2]], out: &mut Vec<PoolStep>) -> Result<(), PoolError> {
        assert_eq!(actions.len(), self.envs.len(), "one action per env");
        out.clear();
        for (i, (env, action)) in self.envs.iter_mut().zip(actions).enumerate() {
            match env.step_or_zero(*action) {
                Ok((outcome, rejected)) => {
                    let state = env
                        .episode()
                        .start_pose
                        .state_to_local(&env.plant().state());
                    let over = outcome.terminated || outcome.truncated;
                    let next_obs = over.then(|| env.reset());
                    out.push(PoolStep {
                        outcome,
                        state,
                        next_obs,
                        rejected,
                    });
                }
                Err(source) => {
                    env.reset();
                    return Err(PoolError { env: i, source });
                }
            }
        }
        Ok(())
    }

    pub fn envs(&self) -> &[Env<AnyPlant>] {
        &self.envs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envs_have_their_own_goals_and_step_together() {
        let sim = SimConfig::default();
        let mut pool = EnvPool::new(&sim, Backend::Kinematic, 3).unwrap();
        let mut obs = vec![Vec::new(); 3];
        pool.reset(&mut obs);
        assert_ne!(
            obs[0][2..4],
            obs[1][2..4],
            "different seeds, different goals"
        );
        assert_ne!(obs[1][2..4], obs[2][2..4]);
        let mut out = Vec::new();
        pool.step(&[[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]], &mut out)
            .unwrap();
        assert_eq!(out.len(), 3);
        assert!(
            out[0].outcome.obs[0] > 0.0
                && out[1].outcome.obs[0] < 0.0
                && out[2].outcome.obs[0] == 0.0
        );
    }

    #[test]
    fn a_pool_of_one_is_the_single_env() {
        let sim = SimConfig::default();
        let mut pool = EnvPool::new(&sim, Backend::Kinematic, 1).unwrap();
        let mut single = Env::new(
            AnyPlant::new(Backend::Kinematic, &sim).unwrap(),
            &sim.config,
            sim.config.task.seed,
        )
        .unwrap();
        let mut obs = vec![Vec::new(); 1];
        pool.reset(&mut obs);
        assert_eq!(obs[0], single.reset());
        let mut out = Vec::new();
        for _ in 0..20 {
            pool.step(&[[0.8, 0.3]], &mut out).unwrap();
            assert_eq!(out[0].outcome, single.step([0.8, 0.3]).unwrap());
        }
    }

    #[test]
    fn a_non_finite_action_is_rejected_and_replaced_by_zero() {
        let sim = SimConfig::default();
        let mut pool = EnvPool::new(&sim, Backend::Rapier, 2).unwrap();
        let mut obs = vec![Vec::new(); 2];
        pool.reset(&mut obs);
        let mut out = Vec::new();
        for _ in 0..10 {
            pool.step(&[[1.0, 0.0], [1.0, 0.0]], &mut out).unwrap();
        }
        let before = out[1].outcome.command;
        pool.step(&[[1.0, 0.0], [f32::NAN, 0.0]], &mut out).unwrap();
        assert!(out[0].rejected.is_none());
        let rejected = out[1]
            .rejected
            .as_ref()
            .expect("the NaN action is reported")
            .to_string();
        assert!(
            rejected.contains("a0") && rejected.contains("NaN"),
            "{rejected}"
        );
        // A zero action: the rate limiter takes the speed command one step down from where it was.
        assert!(out[1].outcome.command.omega_c < before.omega_c);
        assert!(out[1].outcome.obs.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn the_config_chooses_backend_and_size() {
        let sim = SimConfig::from_toml_str(
            "[physics]\nbackend = \"kinematic\"\n[pipeline]\nnum_envs = 3\n",
            &[],
        )
        .unwrap();
        let pool = EnvPool::from_config(&sim).unwrap();
        assert_eq!(pool.len(), 3);
        assert!(
            pool.envs()
                .iter()
                .all(|e| e.plant().backend() == Backend::Kinematic)
        );
    }

    #[test]
    fn an_empty_pool_is_refused() {
        let err = EnvPool::new(&SimConfig::default(), Backend::Kinematic, 0)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("num_envs"), "{err}");
    }
}
