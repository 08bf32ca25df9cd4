//! What chooses the actions: seeded uniform random actions until weights arrive, then the squashed-Gaussian
//! policy of `shared::policy` on the newest weights (stochastic in training, tanh(mean) when deterministic).
//!
//! The weights are checked (protocol version, layout hash, length, finiteness) before they replace the current
//! ones, so a learner with another network is refused by name and never half-used.

use anyhow::{Context, Result, bail};
use protocol::{ACTION_LEN, ActionRecord, ObservationBatch, WeightsHeader};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::policy::{Policy, PolicyLayout, fill_standard_normal};

/// Where the current parameters came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamsOrigin {
    /// No weights yet: random actions (before learning starts).
    None,
    /// Published by the learner with this version.
    Learner { version: u64, learner_step: u64 },
    /// Loaded from a policy file.
    File,
}

pub struct Brain {
    policy: Policy,
    max_rows: usize,
    params: Vec<f32>,
    origin: ParamsOrigin,
    rng: ChaCha8Rng,
    /// Always act with tanh(mean), whatever the observations ask.
    deterministic: bool,
    obs: Vec<f32>,
    noise: Vec<f32>,
    actions: Vec<f32>,
}

impl Brain {
    /// `max_rows`: the most envs one batch may hold; `observation_len`: the run's (`ProtocolConfig`).
    pub fn new(
        layout: PolicyLayout,
        max_rows: usize,
        observation_len: usize,
        seed: u64,
        deterministic: bool,
    ) -> Result<Self> {
        if layout.input_len() != observation_len || layout.arch.action_dim != ACTION_LEN {
            bail!(
                "policy takes {} observation values and gives {} actions, the run's observations have {} and the \
                 protocol carries {} actions",
                layout.input_len(),
                layout.arch.action_dim,
                observation_len,
                ACTION_LEN
            );
        }
        Ok(Self {
            policy: Policy::new(layout, max_rows),
            max_rows,
            params: Vec::new(),
            origin: ParamsOrigin::None,
            rng: ChaCha8Rng::seed_from_u64(seed),
            deterministic,
            obs: Vec::with_capacity(max_rows * observation_len),
            noise: Vec::with_capacity(max_rows * ACTION_LEN),
            actions: Vec::with_capacity(max_rows * ACTION_LEN),
        })
    }

    pub fn layout(&self) -> &PolicyLayout {
        self.policy.layout()
    }

    pub fn origin(&self) -> ParamsOrigin {
        self.origin
    }

    /// Whether it has a policy to act with: a deterministic brain has none before its first weights (its random
    /// actions then are exploration, which a deterministic actor was not asked for).
    pub fn has_policy_for_deterministic(&self) -> bool {
        !self.deterministic || self.origin != ParamsOrigin::None
    }

    /// The weights version stamped on action batches (0: random actions).
    pub fn weights_version(&self) -> u64 {
        match self.origin {
            ParamsOrigin::Learner { version, .. } => version,
            ParamsOrigin::File | ParamsOrigin::None => 0,
        }
    }

    /// Takes the learner's weights after checking them; on error the current weights stay.
    pub fn load_weights(&mut self, header: &WeightsHeader, params: &[f32]) -> Result<()> {
        let layout = self.policy.layout();
        header.check(layout.hash, layout.len, params.len())?;
        header.verify(params)?;
        layout.check_params(params).context("weights refused")?;
        self.params.clear();
        self.params.extend_from_slice(params);
        self.origin = ParamsOrigin::Learner {
            version: header.version,
            learner_step: header.learner_step,
        };
        Ok(())
    }

    /// Takes a policy file's parameters (already checked against the layout by the loader).
    pub fn load_file_params(&mut self, params: Vec<f32>) -> Result<()> {
        self.policy
            .layout()
            .check_params(&params)
            .context("policy file refused")?;
        self.params = params;
        self.origin = ParamsOrigin::File;
        Ok(())
    }

    /// Fills `out` (same length as `observations`) with the action for each observation, echoing env id and step.
    pub fn act(
        &mut self,
        observations: ObservationBatch<'_>,
        deterministic_requested: bool,
        out: &mut [ActionRecord],
    ) -> Result<()> {
        if out.len() != observations.len() {
            bail!(
                "{} action slots for {} observations",
                out.len(),
                observations.len()
            );
        }
        let rows = observations.len();
        if rows > self.max_rows {
            bail!(
                "a batch of {rows} observations, more than the {} envs of the run (--num-envs)",
                self.max_rows
            );
        }
        self.actions.clear();
        self.actions.resize(rows * ACTION_LEN, 0.0);
        if self.origin == ParamsOrigin::None {
            for a in &mut self.actions {
                *a = self.rng.random_range(-1.0f32..=1.0);
            }
        } else {
            self.obs.clear();
            for record in observations.iter() {
                self.obs.extend(record.observation());
            }
            let noise = if self.deterministic || deterministic_requested {
                None
            } else {
                self.noise.clear();
                self.noise.resize(rows * ACTION_LEN, 0.0);
                fill_standard_normal(&mut self.rng, &mut self.noise);
                Some(self.noise.as_slice())
            };
            self.policy
                .act(&self.params, &self.obs, rows, noise, &mut self.actions)
                .with_context(|| format!("inference on a batch of {rows} observations"))?;
        }
        for ((slot, record), action) in out
            .iter_mut()
            .zip(observations.iter())
            .zip(self.actions.chunks_exact(ACTION_LEN))
        {
            slot.env_id = record.env_id();
            slot.step = record.step();
            slot.action.copy_from_slice(action);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{ObservationRecord, RecordShape};
    use shared::policy::PolicyArch;
    const OBS_DIM: usize = 14;

    const SHAPE: RecordShape = RecordShape::new(OBS_DIM);

    fn layout() -> PolicyLayout {
        PolicyLayout::new(PolicyArch {
            obs_dim: OBS_DIM,
            observation: Some(shared::observation::ObservationLayout::paper()),
            features: shared::features::InputFeatures::Raw,
            action_dim: ACTION_LEN,
            hidden: vec![8, 8],
            batch_norm: true,
            bn_eps: 1e-3,
            log_std_min: -20.0,
            log_std_max: 2.0,
        })
        .unwrap()
    }

    fn records(n: usize) -> Vec<ObservationRecord> {
        (0..n)
            .map(|i| ObservationRecord {
                env_id: i as u32,
                step: 10 + i as u64,
                observation: vec![0.1 * i as f32; OBS_DIM],
            })
            .collect()
    }

    /// The words of an observation batch of `n` envs, as a sim sends them.
    fn observations(n: usize) -> Vec<u32> {
        SHAPE.encode_observations(&records(n))
    }

    fn params(layout: &PolicyLayout) -> Vec<f32> {
        let mut p: Vec<f32> = (0..layout.len)
            .map(|i| ((i * 37 % 101) as f32 / 101.0 - 0.5) * 0.2)
            .collect();
        for t in &layout.tensors {
            if t.name.ends_with(".var") || t.name.ends_with(".scale") {
                p[t.offset..t.offset + t.len()].fill(1.0);
            }
        }
        p
    }

    /// A header as the learner's outlet sends it: with the parameters' checksum.
    fn sealed(hash: u64, version: u64, step: u64, params: &[f32]) -> WeightsHeader {
        let mut header = WeightsHeader::new(hash, version, step);
        protocol::Seal::seal(&mut header, params);
        header
    }

    #[test]
    fn torn_weights_are_refused_and_the_old_ones_kept() {
        let layout = layout();
        let params = params(&layout);
        let mut brain = Brain::new(layout.clone(), 4, OBS_DIM, 1, false).unwrap();
        brain
            .load_weights(&sealed(layout.hash, 1, 0, &params), &params)
            .unwrap();
        let header = sealed(layout.hash, 2, 0, &params);
        let mut torn = params.clone();
        torn[0] += 1.0;
        let err = brain.load_weights(&header, &torn).unwrap_err();
        assert!(
            matches!(
                err.downcast_ref::<protocol::ProtocolError>(),
                Some(protocol::ProtocolError::WeightsTorn { .. })
            ),
            "{err:#}"
        );
        assert_eq!(brain.weights_version(), 1);
    }

    #[test]
    fn a_deterministic_brain_has_no_policy_before_its_first_weights() {
        let layout = layout();
        let params = params(&layout);
        let exploring = Brain::new(layout.clone(), 4, OBS_DIM, 1, false).unwrap();
        assert!(exploring.has_policy_for_deterministic());
        let mut deterministic = Brain::new(layout.clone(), 4, OBS_DIM, 1, true).unwrap();
        assert!(!deterministic.has_policy_for_deterministic());
        deterministic
            .load_weights(&sealed(layout.hash, 1, 0, &params), &params)
            .unwrap();
        assert!(deterministic.has_policy_for_deterministic());
    }

    #[test]
    fn random_actions_are_seeded_in_range_and_echo_ids() {
        let obs = observations(3);
        let obs = SHAPE.observations(&obs);
        let mut a = Brain::new(layout(), 4, OBS_DIM, 7, false).unwrap();
        let mut b = Brain::new(layout(), 4, OBS_DIM, 7, false).unwrap();
        let mut out_a = vec![ActionRecord::default(); 3];
        let mut out_b = vec![ActionRecord::default(); 3];
        a.act(obs, false, &mut out_a).unwrap();
        b.act(obs, false, &mut out_b).unwrap();
        assert_eq!(out_a, out_b);
        for (o, r) in out_a.iter().zip(&records(3)) {
            assert_eq!((o.env_id, o.step), (r.env_id, r.step));
            assert!(o.action.iter().all(|v| (-1.0..=1.0).contains(v)));
        }
        a.act(obs, false, &mut out_b).unwrap();
        assert_ne!(out_a, out_b, "the random stream advances");
    }

    #[test]
    fn deterministic_actions_repeat_and_stochastic_ones_do_not() {
        let layout = layout();
        let params = params(&layout);
        let mut brain = Brain::new(layout.clone(), 4, OBS_DIM, 1, false).unwrap();
        brain
            .load_weights(&sealed(layout.hash, 5, 99, &params), &params)
            .unwrap();
        assert_eq!(brain.weights_version(), 5);
        let obs = observations(2);
        let obs = SHAPE.observations(&obs);
        let mut first = vec![ActionRecord::default(); 2];
        let mut second = vec![ActionRecord::default(); 2];
        brain.act(obs, true, &mut first).unwrap();
        brain.act(obs, true, &mut second).unwrap();
        assert_eq!(first, second);
        brain.act(obs, false, &mut second).unwrap();
        assert_ne!(first, second);
    }

    #[test]
    fn foreign_weights_are_refused_and_the_old_ones_kept() {
        let layout = layout();
        let mut brain = Brain::new(layout.clone(), 4, OBS_DIM, 1, false).unwrap();
        let err = brain
            .load_weights(
                &sealed(layout.hash ^ 1, 1, 0, &params(&layout)),
                &params(&layout),
            )
            .unwrap_err();
        assert!(err.to_string().contains("layout hash"), "{err}");
        let mut bad = params(&layout);
        bad[3] = f32::NAN;
        let err = brain
            .load_weights(&sealed(layout.hash, 1, 0, &bad), &bad)
            .unwrap_err();
        assert!(format!("{err:#}").contains("NaN"), "{err:#}");
        assert_eq!(brain.origin(), ParamsOrigin::None);
    }

    #[test]
    fn non_finite_observations_are_refused() {
        let layout = layout();
        let mut brain = Brain::new(layout.clone(), 4, OBS_DIM, 1, true).unwrap();
        brain
            .load_weights(
                &sealed(layout.hash, 1, 0, &params(&layout)),
                &params(&layout),
            )
            .unwrap();
        let mut obs = records(1);
        obs[0].observation[4] = f32::INFINITY;
        let obs = SHAPE.encode_observations(&obs);
        let mut out = vec![ActionRecord::default(); 1];
        let err = brain
            .act(SHAPE.observations(&obs), false, &mut out)
            .unwrap_err();
        assert!(format!("{err:#}").contains("index 4"), "{err:#}");
    }

    #[test]
    fn a_policy_of_another_observation_length_is_refused_naming_both() {
        let err = Brain::new(layout(), 1, 9, 1, false)
            .err()
            .expect("14 inputs against 9 values")
            .to_string();
        assert!(err.contains("takes 14") && err.contains("have 9"), "{err}");
    }

    #[test]
    fn a_batch_larger_than_the_run_is_refused() {
        let mut brain = Brain::new(layout(), 2, OBS_DIM, 1, false).unwrap();
        let mut out = vec![ActionRecord::default(); 3];
        let err = brain
            .act(SHAPE.observations(&observations(3)), false, &mut out)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("3 observations") && err.contains("2 envs"),
            "{err}"
        );
    }
}
