//! The classical controller (`shared::classical`: Reeds-Shepp path, pure pursuit) as the actor's answerer, for
//! `actor-proc serve --classical`: the baseline then runs on the same observation / action services as a
//! policy, against the evaluating simulator or the robot bridge alike.
//!
//! It works from the observation alone (robot x, y, goal x, y, steering angles, yaw, in the run's layout). Nobody tells
//! it that a goal ended, so each env's controller replans from scratch when the goal in its observation changes
//! ([`ResetOnNewGoal`]), as the in-process runner's reset at every new goal does. One controller per env id, so
//! a batch of several envs keeps each env's plan apart.

use anyhow::{Context, Result, bail};
use protocol::{ActionRecord, ObservationBatch};
use shared::classical::{ClassicalController, SearchCounts};
use shared::config::Config;
use shared::evaluation::ResetOnNewGoal;

pub struct ClassicalDriver {
    envs: Vec<ResetOnNewGoal<ClassicalController>>,
    /// One observation of the run's layout, read out of a record.
    observation: Vec<f32>,
}

impl ClassicalDriver {
    /// `envs` controllers with the robot and `[classical]` settings of `config`.
    pub fn new(config: &Config, envs: usize) -> Result<Self> {
        let controller = ClassicalController::from_config(config)
            .context("the classical controller's config")?;
        Ok(Self {
            envs: (0..envs)
                .map(|_| ResetOnNewGoal::new(controller.clone(), &config.task.observation))
                .collect(),
            observation: vec![0.0; config.task.observation.len()],
        })
    }

    /// The turning radius the controller plans with (m), for the start-up line.
    pub fn turning_radius(&self) -> f64 {
        self.envs
            .first()
            .map_or(0.0, |c| c.inner().turning_radius())
    }

    /// Goals seen over all envs.
    pub fn goals(&self) -> u64 {
        self.envs.iter().map(ResetOnNewGoal::goals).sum()
    }

    /// The obstacle searches of all envs: how many, how many found no path, and their mean and longest wall time.
    pub fn searches(&self) -> SearchCounts {
        self.envs.iter().map(|c| c.inner().searches()).fold(SearchCounts::default(), SearchCounts::merged)
    }

    /// Fills `out` (loaned for exactly these observations) with each observation's action, echoing env id and
    /// step.
    pub fn act(
        &mut self,
        observations: ObservationBatch<'_>,
        out: &mut [ActionRecord],
    ) -> Result<()> {
        debug_assert_eq!(
            out.len(),
            observations.len(),
            "one action slot per observation"
        );
        let observation_len = observations.shape().observation_len();
        if observation_len != self.observation.len() {
            bail!(
                "the classical controller reads the config's {}-value observation (task.observation), the \
                 run's has {observation_len} values",
                self.observation.len()
            );
        }
        let envs = self.envs.len();
        let observation = &mut self.observation;
        for (slot, record) in out.iter_mut().zip(observations.iter()) {
            let (env_id, step) = (record.env_id(), record.step());
            let Some(controller) = self.envs.get_mut(env_id as usize) else {
                bail!(
                    "observation of env {env_id}, but the run has {envs} envs (pipeline.num_envs / --num-envs)"
                );
            };
            slot.env_id = env_id;
            slot.step = step;
            record.read_observation(observation);
            slot.action = controller
                .act(observation)
                .with_context(|| format!("env {env_id} step {step}"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{ObservationRecord, RecordShape};

    const OBS_DIM: usize = 14;

    const SHAPE: RecordShape = RecordShape::new(OBS_DIM);

    fn observation(env_id: u32, goal: [f32; 2]) -> ObservationRecord {
        let mut observation = vec![0f32; OBS_DIM];
        observation[2] = goal[0];
        observation[3] = goal[1];
        ObservationRecord {
            env_id,
            step: 3,
            observation,
        }
    }

    #[test]
    fn each_env_follows_its_own_goal() {
        let mut driver = ClassicalDriver::new(&Config::default(), 2).unwrap();
        let obs =
            SHAPE.encode_observations(&[observation(0, [1.0, 0.0]), observation(1, [-1.0, 0.0])]);
        let mut out = [ActionRecord::default(); 2];
        driver.act(SHAPE.observations(&obs), &mut out).unwrap();
        assert!(out[0].action[0] > 0.0, "goal ahead: forward {:?}", out[0]);
        assert!(out[1].action[0] < 0.0, "goal behind: reverse {:?}", out[1]);
        assert_eq!((out[1].env_id, out[1].step), (1, 3));
        assert_eq!(driver.goals(), 2);
    }

    #[test]
    fn an_env_outside_the_run_is_refused_by_name() {
        let mut driver = ClassicalDriver::new(&Config::default(), 1).unwrap();
        let mut out = [ActionRecord::default(); 1];
        let err = driver
            .act(
                SHAPE.observations(&SHAPE.encode_observations(&[observation(3, [1.0, 0.0])])),
                &mut out,
            )
            .unwrap_err()
            .to_string();
        assert!(err.contains("env 3") && err.contains("1 envs"), "{err}");
    }
}
