//! The agent a run trains: CrossQ or SAC as `learner.algo` says, seeing each observation through
//! `learner.input_features`.
//!
//! The replay buffer, HER and the wire keep the env's observations; the networks take their features
//! (`shared::features`). Transforming here, at the agent's boundary, keeps both sides simple: a relabelled goal
//! is just a changed observation, and the exported policy names the transform so the deployed actor applies the
//! same one. With raw features the batches pass through untouched, so a raw run is bit for bit what it was.

use rand_chacha::ChaCha8Rng;
use shared::config::{Algo, Config};
use shared::features::InputFeatures;
use shared::observation::ObservationLayout;
use shared::policy::{PolicyArch, PolicyLayout};

use crate::agent::{Agent, AgentError, BatchRef, StateVisitor, UpdateStats};
use crate::sac::{CrossQ, CrossQParams, Sac, SacParams};
use shared::robot::ACTION_DIM;

enum Algorithm {
    CrossQ(Box<CrossQ>),
    Sac(Box<Sac>),
}

/// CrossQ or SAC behind its input features.
pub struct AnyAgent {
    algorithm: Algorithm,
    features: InputFeatures,
    /// What the env observes: the run's `task.observation`.
    observation: ObservationLayout,
    /// The inner agent's layout with the observation and the features named (a different hash when they are
    /// not the paper's and raw).
    layout: PolicyLayout,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    act_obs: Vec<f32>,
}

impl AnyAgent {
    /// The agent of a config, which is checked first: the hyper-parameters are trusted from then on.
    pub fn from_config(config: &Config) -> Result<Self, AgentError> {
        config.validate()?;
        let features = config.learner.input_features;
        let observation = config.task.observation.clone();
        let input = features.dim(&observation);
        let algorithm = match config.learner.algo {
            Algo::CrossQ => Algorithm::CrossQ(Box::new(CrossQ::new(CrossQParams::from_config(
                &config.learner,
                input,
                ACTION_DIM,
            )))),
            Algo::Sac => Algorithm::Sac(Box::new(Sac::new(SacParams::from_config(
                &config.learner,
                input,
                ACTION_DIM,
            )))),
        };
        let inner = match &algorithm {
            Algorithm::CrossQ(a) => a.policy_layout(),
            Algorithm::Sac(a) => a.policy_layout(),
        };
        let arch = PolicyArch::from_config(config);
        // The inner actor is the same network over its input width: one architecture, derived once.
        assert_eq!(
            PolicyArch {
                observation: None,
                features: InputFeatures::Raw,
                ..arch.clone()
            },
            inner.arch,
            "the learner's actor is the config's policy"
        );
        let layout =
            PolicyLayout::new(arch).expect("the networks' input width is the features' by construction");
        let batch = config.learner.batch_size;
        Ok(Self {
            algorithm,
            features,
            observation,
            layout,
            obs: vec![0.0; batch * input],
            next_obs: vec![0.0; batch * input],
            act_obs: vec![0.0; input],
        })
    }

    pub fn features(&self) -> InputFeatures {
        self.features
    }

    fn get(&self) -> &dyn Agent {
        self.algorithm.get()
    }

    fn get_mut(&mut self) -> &mut dyn Agent {
        self.algorithm.get_mut()
    }
}

impl Algorithm {
    fn get(&self) -> &dyn Agent {
        match self {
            Algorithm::CrossQ(a) => a.as_ref(),
            Algorithm::Sac(a) => a.as_ref(),
        }
    }

    fn get_mut(&mut self) -> &mut dyn Agent {
        match self {
            Algorithm::CrossQ(a) => a.as_mut(),
            Algorithm::Sac(a) => a.as_mut(),
        }
    }
}

/// Checks that `data` holds `size` observations of `len` values before they are transformed.
fn check_obs(field: &'static str, data: &[f32], size: usize, len: usize) -> Result<(), AgentError> {
    if data.len() != size * len {
        return Err(AgentError::BatchShape {
            field,
            got: data.len(),
            expected: size * len,
            size,
        });
    }
    Ok(())
}

impl Agent for AnyAgent {
    fn act(
        &mut self,
        obs: &[f32],
        out: &mut [f32],
        deterministic: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<(), AgentError> {
        if self.features == InputFeatures::Raw {
            return self.get_mut().act(obs, out, deterministic, rng);
        }
        if obs.len() != self.observation.len() {
            return Err(AgentError::ObsShape {
                got: obs.len(),
                expected: self.observation.len(),
            });
        }
        self.features.row(&self.observation, obs, &mut self.act_obs);
        self.algorithm
            .get_mut()
            .act(&self.act_obs, out, deterministic, rng)
    }

    fn update(&mut self, batch: &BatchRef<'_>) -> Result<UpdateStats, AgentError> {
        if self.features == InputFeatures::Raw {
            return self.get_mut().update(batch);
        }
        let len = self.observation.len();
        check_obs("obs", batch.obs, batch.size, len)?;
        check_obs("next_obs", batch.next_obs, batch.size, len)?;
        let dim = self.features.dim(&self.observation);
        self.obs.resize(batch.size * dim, 0.0);
        self.next_obs.resize(batch.size * dim, 0.0);
        self.features.rows(&self.observation, batch.obs, &mut self.obs);
        self.features.rows(&self.observation, batch.next_obs, &mut self.next_obs);
        self.algorithm.get_mut().update(&BatchRef {
            obs: &self.obs,
            next_obs: &self.next_obs,
            ..*batch
        })
    }

    fn policy_layout(&self) -> &PolicyLayout {
        &self.layout
    }

    fn write_actor_params(&self, out: &mut [f32]) {
        self.get().write_actor_params(out)
    }

    fn visit_state(&mut self, visitor: &mut dyn StateVisitor) {
        self.get_mut().visit_state(visitor)
    }

    fn n_updates(&self) -> u64 {
        self.get().n_updates()
    }

    fn set_schedule(&mut self, at: shared::config::ScheduleAt) {
        self.get_mut().set_schedule(at)
    }

    fn actor_changes_within(&self, updates: u64) -> bool {
        self.get().actor_changes_within(updates)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    const OBS_DIM: usize = 14;

    fn config(features: &str) -> Config {
        Config::from_toml_str(&format!(
            "[learner]\ninput_features = \"{features}\"\nbatch_size = 4\n\
             [learner.crossq]\nactor_width = 8\ncritic_width = 256\n"
        ))
        .unwrap()
    }

    #[test]
    fn egocentric_layout_names_its_features_and_takes_raw_observations() {
        let raw = AnyAgent::from_config(&config("raw")).unwrap();
        let ego = AnyAgent::from_config(&config("egocentric")).unwrap();
        assert_eq!(raw.policy_layout().arch.obs_dim, OBS_DIM);
        assert_eq!(
            ego.policy_layout().arch.obs_dim,
            InputFeatures::Egocentric.dim(&ObservationLayout::paper())
        );
        assert_eq!(ego.policy_layout().input_len(), OBS_DIM);
        assert_ne!(raw.policy_layout().hash, ego.policy_layout().hash);
    }

    #[test]
    fn the_deployed_policy_acts_like_the_learner_on_raw_observations() {
        let mut agent = AnyAgent::from_config(&config("egocentric")).unwrap();
        let layout = agent.policy_layout().clone();
        let mut params = vec![0.0; layout.len];
        agent.write_actor_params(&mut params);
        let mut policy = shared::policy::Policy::new(layout, 1);
        let obs: Vec<f32> = (0..OBS_DIM).map(|i| 0.3 * i as f32 - 1.0).collect();
        let head = policy.forward(&params, &obs, 1).unwrap().to_vec();
        let mut action = [0f32; 2];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        agent.act(&obs, &mut action, true, &mut rng).unwrap();
        for k in 0..2 {
            assert!(
                (action[k] - head[k].tanh()).abs() < 1e-5,
                "{action:?} vs tanh({head:?})"
            );
        }
    }

    #[test]
    fn a_batch_of_the_wrong_shape_is_refused_before_the_transform() {
        let mut agent = AnyAgent::from_config(&config("egocentric")).unwrap();
        let zeros = vec![0f32; 4 * OBS_DIM];
        let short = vec![0f32; 4 * OBS_DIM - 1];
        let a = vec![0f32; 8];
        let r = vec![0f32; 4];
        let batch = BatchRef {
            size: 4,
            obs: &short,
            actions: &a,
            rewards: &r,
            next_obs: &zeros,
            terminated: &r,
        };
        let e = agent.update(&batch).unwrap_err().to_string();
        assert!(e.contains("`obs`"), "{e}");
    }
}
