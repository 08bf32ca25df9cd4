//! Hindsight Experience Replay over the replay buffer, for the sparse reward: a share of every minibatch is
//! relabelled at sampling time with goals the robot actually reached later in the same episode.
//!
//! The semantics and index arithmetic are those of Stable-Baselines3 2.x `HerReplayBuffer`
//! (`stable_baselines3/her/her_replay_buffer.py`, methods `sample`, `_get_virtual_samples`, `_sample_goals`),
//! which the paper's SBX training used:
//! - transitions are drawn uniformly with replacement among the finished, intact episodes only;
//! - the first `floor(batch * n_sampled_goal / (n_sampled_goal + 1))` rows are virtual (80 % for 4 goals), the
//!   rest are real (SB3 splits `batch_indices` at `int(her_ratio * batch_size)`);
//! - strategy "future", inclusive: with `i = (slot - ep_start) mod capacity` the index in the episode and `L` the
//!   episode length, the goal step `j` is uniform in `[i, L)` and the goal slot is `(ep_start + j) mod capacity`;
//! - the new goal is the achieved position after step `j`, i.e. `next_obs[j][0..2]`, written into both `obs` and
//!   `next_obs` at the desired-goal place `[2..4]`;
//! - the reward is recomputed with the sparse reward from `next_obs`'s achieved position and the new goal;
//! - the termination flag is kept as stored (SB3 keeps `dones`), even when the new goal was reached.
//!
//! `learner.her.relabel = "task"` is this project's variant for the dense rewards: the relabelled row gets the
//! run's own reward for the new goal, computed from the robot pose after the step exactly as the env computes
//! it, and is terminated when the new goal was reached, because the env would have ended the episode there.
//! Every relabelled success then teaches the critics what the end of an episode is worth, which a dense
//! reward alone rarely shows early in training.
//!
//! Pose goals relabel the achieved pose: the robot's position and yaw after step `j` become the goal position
//! and goal heading. A relabelled row is terminated only where the env would have ended the episode from the
//! pose alone, so not when the task also asks for a stop or a hold (`terminates_at_goal`).

use rand_chacha::ChaCha8Rng;

use crate::replay::{Batch, ReplayBuffer, ReplayError, check_batch, uniform_below};

use shared::config::HerRelabel;
use shared::rewards::{GoalContext, Reward, RewardConfig, sparse as sparse_reward, sparse_pose};
use shared::task::{GoalError, GoalKind, Pose2};

/// How a relabelled row's reward and termination are recomputed.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Relabel {
    /// SB3: the sparse reward, the stored done flag.
    Sparse,
    /// The run's reward (its constants and task here), terminated at a reached goal.
    Task(RewardConfig, GoalContext),
}

/// HER settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HerConfig {
    /// Virtual transitions per real one: 4 relabels 80 % of a batch.
    pub n_sampled_goal: usize,
    /// Success distance of the sparse reward (m): training d_th.
    pub d_th: f64,
    /// Pose goals: the heading threshold of the sparse reward (rad), `None` for position goals.
    pub heading_th: Option<f64>,
    /// Whether reaching the relabelled goal ends the episode (no stop or hold asked).
    pub terminates_at_goal: bool,
    pub relabel: Relabel,
    /// Where the goals sit in an observation.
    pub goals: GoalLayout,
}

/// Where HER reads the achieved goal and writes the desired one in an observation, and the robot's yaw the
/// task reward needs: values, so that an observation layout chosen at run time needs no change here.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GoalLayout {
    pub achieved: std::ops::Range<usize>,
    pub desired: std::ops::Range<usize>,
    pub yaw: usize,
    /// The goal heading, for pose goals.
    pub goal_heading: Option<usize>,
}

impl GoalLayout {
    /// The goals' places in observations of `layout` (the run's `task.observation`).
    pub fn of(layout: &shared::observation::ObservationLayout) -> Self {
        Self {
            achieved: layout.achieved_goal(),
            desired: layout.desired_goal(),
            yaw: layout.yaw(),
            goal_heading: layout.goal_heading(),
        }
    }

    /// The paper's observation.
    pub fn paper() -> Self {
        Self::of(&shared::observation::ObservationLayout::paper())
    }
}

impl HerConfig {
    /// The run's HER settings: `learner.her.n_sampled_goal` and the training `task.d_th`.
    pub fn from_config(config: &shared::config::Config) -> Self {
        Self {
            n_sampled_goal: config.learner.her.n_sampled_goal as usize,
            d_th: config.task.d_th,
            heading_th: (config.task.goal == GoalKind::Pose).then_some(config.task.heading_th),
            terminates_at_goal: config.task.hold_steps == 1 && !config.task.require_stop,
            relabel: match config.learner.her.relabel {
                HerRelabel::Sparse => Relabel::Sparse,
                HerRelabel::Task => Relabel::Task(config.reward.clone(), GoalContext::of(config)),
            },
            goals: GoalLayout::of(&config.task.observation),
        }
    }

    /// Rows of a batch of `batch_size` that are relabelled (SB3: `int(her_ratio * batch_size)`, with
    /// `her_ratio = 1 - 1 / (n_sampled_goal + 1)`, computed here in integers to avoid float rounding).
    pub fn virtual_rows(&self, batch_size: usize) -> usize {
        batch_size * self.n_sampled_goal / (self.n_sampled_goal + 1)
    }
}

/// Draws HER minibatches; holds the slot scratch so that sampling does not allocate.
#[derive(Clone, Debug)]
pub struct HerSampler {
    config: HerConfig,
    /// The run's reward when relabelling with it.
    task_reward: Option<Reward>,
    slots: Vec<usize>,
}

impl HerSampler {
    pub fn new(config: HerConfig) -> Result<Self, ReplayError> {
        if !(config.d_th.is_finite() && config.d_th > 0.0) {
            return Err(ReplayError::BadHerConfig(format!(
                "d_th must be a positive distance, got {}",
                config.d_th
            )));
        }
        let task_reward = match &config.relabel {
            Relabel::Sparse => None,
            Relabel::Task(reward, context) => Some(Reward::with_context(reward, *context)),
        };
        Ok(Self {
            config,
            task_reward,
            slots: Vec::new(),
        })
    }

    pub fn config(&self) -> &HerConfig {
        &self.config
    }

    /// Fills `batch` in place: rows `0..virtual_rows` relabelled, the rest as stored.
    pub fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        rng: &mut ChaCha8Rng,
        batch: &mut Batch,
    ) -> Result<(), ReplayError> {
        check_batch(batch)?;
        self.slots.clear();
        for _ in 0..batch.size {
            self.slots.push(buffer.sample_valid_slot(rng)?);
        }
        let n_virtual = self.config.virtual_rows(batch.size);
        for (row, &slot) in self.slots.iter().enumerate() {
            buffer.copy_into(slot, batch, row);
            if row < n_virtual {
                let goal_slot = future_goal_slot(buffer, slot, rng);
                relabel(
                    buffer,
                    slot,
                    goal_slot,
                    batch,
                    row,
                    &self.config,
                    self.task_reward.as_ref(),
                );
            }
        }
        Ok(())
    }
}

/// SB3 `_sample_goals`, strategy "future": a slot of the same episode at or after `slot`. Index arithmetic is
/// modulo the env's ring (its partition of the buffer), in which the episode is contiguous.
pub fn future_goal_slot(buffer: &ReplayBuffer, slot: usize, rng: &mut ChaCha8Rng) -> usize {
    let part = buffer.partition();
    let base = slot / part * part;
    let (ep_start, ep_length) = buffer.episode_at(slot);
    debug_assert!(ep_length > 0, "HER relabels only finished episodes");
    let current = (slot + part - ep_start) % part;
    let future = current + uniform_below(rng, (ep_length - current) as u64) as usize;
    base + (ep_start - base + future) % part
}

/// Replaces the desired goal of row `row` (copied from `slot`) by the achieved position (and, for pose goals,
/// heading) after `goal_slot`, and its reward (and, with the task reward, its termination). The reward is the
/// new goal's plus the stored goal-free part (a collision penalty), which no goal changes.
fn relabel(
    buffer: &ReplayBuffer,
    slot: usize,
    goal_slot: usize,
    batch: &mut Batch,
    row: usize,
    config: &HerConfig,
    task_reward: Option<&Reward>,
) {
    let goals = &config.goals;
    let d = buffer.obs_dim();
    let reached = &buffer.next_obs[goal_slot * d..(goal_slot + 1) * d];
    let goal = [reached[goals.achieved.start], reached[goals.achieved.start + 1], reached[goals.yaw]];
    for row_obs in [
        &mut batch.obs[row * d..(row + 1) * d],
        &mut batch.next_obs[row * d..(row + 1) * d],
    ] {
        row_obs[goals.desired.clone()].copy_from_slice(&goal[..2]);
        if let Some(heading) = goals.goal_heading {
            row_obs[heading] = goal[2];
        }
    }
    let pose_of = |obs: &[f32]| [obs[goals.achieved.start], obs[goals.achieved.start + 1], obs[goals.yaw]];
    let before = pose_of(&batch.obs[row * d..(row + 1) * d]);
    let after = pose_of(&batch.next_obs[row * d..(row + 1) * d]);
    let goal_free = buffer.goal_free_rewards[slot];
    match task_reward {
        None => {
            let sparse = match config.heading_th {
                None => sparse_reward([after[0], after[1]], [goal[0], goal[1]], config.d_th),
                Some(heading_th) => sparse_pose(after, goal, config.d_th, heading_th),
            };
            batch.rewards[row] = sparse + goal_free;
        }
        Some(reward) => {
            let pose = |p: [f32; 3]| Pose2 { x: p[0] as f64, y: p[1] as f64, yaw: p[2] as f64 };
            let goal_pose = match config.heading_th {
                None => Pose2::at([goal[0] as f64, goal[1] as f64]),
                Some(_) => pose(goal),
            };
            batch.rewards[row] = reward.goal_part(pose(before), pose(after), goal_pose) as f32 + goal_free;
            let context = reward.context();
            let error = GoalError::between(pose(after), goal_pose, context.kind);
            if config.terminates_at_goal && context.at_goal(&error) {
                batch.terminated[row] = 1.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{ACTION_DIM, Transition};
    const OBS_DIM: usize = 14;
    use rand::SeedableRng;

    /// An episode of `len` steps along x at 0.1 m per step, goal far away at (10, 10), ending with truncation;
    /// obs[4] carries the step index so a batch row can be traced back to its transition.
    fn push_episode(buffer: &mut ReplayBuffer, len: usize, episode: f32) {
        push_steps(buffer, 0..len, episode, len);
    }

    /// SB3's HER on the sparse reward with success distance `d_th`, 4 goals per real transition.
    fn sparse_sampler(d_th: f64) -> HerSampler {
        HerSampler::new(HerConfig {
            n_sampled_goal: 4,
            d_th,
            heading_th: None,
            terminates_at_goal: true,
            relabel: Relabel::Sparse,
            goals: GoalLayout::paper(),
        })
        .unwrap()
    }

    #[test]
    fn virtual_share_follows_sb3() {
        let her = HerConfig::from_config(&shared::config::Config::default());
        assert_eq!(her.virtual_rows(256), 204);
        assert_eq!(her.virtual_rows(5), 4);
        assert_eq!(
            HerConfig {
                n_sampled_goal: 0,
                d_th: 0.15,
                heading_th: None,
                terminates_at_goal: true,
                relabel: Relabel::Sparse,
                goals: GoalLayout::paper(),
            }
            .virtual_rows(256),
            0
        );
    }

    #[test]
    fn future_goals_are_inclusive_and_never_before_the_current_step() {
        let mut buffer = ReplayBuffer::new(100, OBS_DIM).unwrap();
        push_episode(&mut buffer, 5, 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for slot in 0..5 {
            let mut seen = [0usize; 5];
            for _ in 0..2000 {
                seen[future_goal_slot(&buffer, slot, &mut rng)] += 1;
            }
            for (goal, &count) in seen.iter().enumerate() {
                if goal < slot {
                    assert_eq!(count, 0, "slot {slot} drew earlier step {goal}");
                } else {
                    // Uniform over the 5 - slot candidates.
                    let expected = 2000.0 / (5 - slot) as f64;
                    assert!(
                        (count as f64 - expected).abs() < 0.15 * expected,
                        "slot {slot}: {seen:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn future_goals_wrap_around_the_ring() {
        let mut buffer = ReplayBuffer::new(10, OBS_DIM).unwrap();
        push_episode(&mut buffer, 7, 0.0);
        // Second episode occupies slots 7, 8, 9, 0, 1 (first episode invalidated when slot 0 is rewritten).
        push_episode(&mut buffer, 5, 1.0);
        assert_eq!(buffer.episode_at(0), (7, 5));
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..200 {
            let goal = future_goal_slot(&buffer, 9, &mut rng);
            assert!([9, 0, 1].contains(&goal), "goal slot {goal}");
            let goal = future_goal_slot(&buffer, 0, &mut rng);
            assert!([0, 1].contains(&goal), "goal slot {goal}");
        }
    }

    #[test]
    fn future_goals_stay_in_the_env_and_episode_of_the_transition() {
        let mut buffer = ReplayBuffer::with_envs(40, 2, OBS_DIM).unwrap();
        for step in 0..12 {
            let t = |env: f32, len: usize| {
                let mut obs = [0.0; OBS_DIM];
                obs[1] = env;
                Transition {
                    obs: obs.to_vec(),
                    action: [0.0; ACTION_DIM],
                    reward: -1.0,
                    goal_free_reward: 0.0,
                    next_obs: obs.to_vec(),
                    terminated: false,
                    truncated: (step + 1) % len == 0,
                }
            };
            buffer.push_env(0, &t(0.0, 4)).unwrap();
            buffer.push_env(1, &t(1.0, 6)).unwrap();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..500 {
            // Env 1 (slots 20..40): episodes at slots 20..26 and 26..32.
            let goal = future_goal_slot(&buffer, 23, &mut rng);
            assert!((23..26).contains(&goal), "goal slot {goal}");
            let goal = future_goal_slot(&buffer, 4, &mut rng);
            assert!((4..8).contains(&goal), "goal slot {goal}");
        }
    }

    #[test]
    fn task_relabel_recomputes_the_reward_in_the_robot_frame_and_terminates_at_the_goal() {
        // The robot drives along world x while facing +y (yaw pi/2): a goal ahead in the world is to its right,
        // dy = -(j - i) * 0.1 in its own frame, where the hourglass (c = 2) gives -4 |dy|.
        let mut buffer = ReplayBuffer::new(1000, OBS_DIM).unwrap();
        push_drive(&mut buffer, 0..20, 20, |_, row| {
            row[3] = 10.0;
            row[GoalLayout::paper().yaw] = std::f32::consts::FRAC_PI_2;
        });
        let reward = RewardConfig {
            name: shared::rewards::RewardKind::Hs,
            ..RewardConfig::default()
        };
        assert_eq!(reward.hs_c, 2.0);
        let mut sampler = HerSampler::new(HerConfig {
            n_sampled_goal: 4,
            d_th: 0.05,
            heading_th: None,
            terminates_at_goal: true,
            relabel: Relabel::Task(
                reward,
                GoalContext {
                    d_th: 0.05,
                    ..GoalContext::default()
                },
            ),
            goals: GoalLayout::paper(),
        })
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut batch = crate::replay::Batch::new(250, OBS_DIM);
        sampler.sample(&buffer, &mut rng, &mut batch).unwrap();
        let (mut reached, mut not_reached) = (0, 0);
        for row in 0..200 {
            let obs = &batch.obs[row * OBS_DIM..(row + 1) * OBS_DIM];
            let ahead = (obs[2] / 0.1).round() - 1.0 - obs[4];
            let expected = -4.0 * 0.1 * ahead;
            assert!(
                (batch.rewards[row] - expected).abs() < 1e-5,
                "row {row}: reward {} for a goal {ahead} steps ahead",
                batch.rewards[row]
            );
            if ahead == 0.0 {
                assert_eq!(batch.terminated[row], 1.0, "row {row} reached its goal");
                reached += 1;
            } else {
                assert_eq!(batch.terminated[row], 0.0, "row {row}");
                not_reached += 1;
            }
        }
        assert!(reached > 0 && not_reached > 0);
        for row in 200..250 {
            assert_eq!(batch.rewards[row], -1.0);
            assert_eq!(batch.terminated[row], 0.0);
        }
    }

    #[test]
    fn relabelled_rows_get_a_reached_goal_and_the_sparse_reward() {
        let mut buffer = ReplayBuffer::new(1000, OBS_DIM).unwrap();
        push_episode(&mut buffer, 20, 0.0);
        push_episode(&mut buffer, 20, 1.0);
        // d_th below the 0.1 m step length: only the current step's own goal (j == i) counts as reached.
        let mut sampler = sparse_sampler(0.05);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut batch = crate::replay::Batch::new(250, OBS_DIM);
        sampler.sample(&buffer, &mut rng, &mut batch).unwrap();
        let n_virtual = 200;
        let mut reached = 0;
        for row in 0..batch.size {
            let obs = &batch.obs[row * OBS_DIM..(row + 1) * OBS_DIM];
            let next_obs = &batch.next_obs[row * OBS_DIM..(row + 1) * OBS_DIM];
            let step = obs[4];
            if row < n_virtual {
                // Goal = position after a step j >= step of the same episode (same y), on both observations.
                assert_eq!(obs[2..4], next_obs[2..4]);
                assert_eq!(obs[3], obs[1]);
                let goal_step = (obs[2] / 0.1).round() - 1.0;
                assert!(
                    goal_step >= step && goal_step < 20.0,
                    "row {row}: goal step {goal_step} at {step}"
                );
                let expected = if goal_step == step { 0.0 } else { -1.0 };
                assert_eq!(batch.rewards[row], expected, "row {row}");
                reached += (expected == 0.0) as usize;
            } else {
                assert_eq!(obs[2..4], [10.0, 10.0]);
                assert_eq!(batch.rewards[row], -1.0);
            }
            assert_eq!(batch.terminated[row], 0.0);
        }
        // j == i has probability 1 / (20 - i): some rows, not all.
        assert!(reached > 0 && reached < n_virtual, "reached {reached}");
    }

    #[test]
    fn a_relabelled_row_keeps_its_collision_penalty() {
        // Steps 10-19 of each episode collide (goal-free reward -5 on top of the sparse -1).
        let mut buffer = ReplayBuffer::new(1000, OBS_DIM).unwrap();
        for episode in [0.0, 1.0] {
            for step in 0..20 {
                let row = |k: usize| {
                    let mut row = vec![0.0; OBS_DIM];
                    (row[0], row[1], row[2], row[3], row[4]) = (k as f32 * 0.1, episode, 10.0, 10.0, step as f32);
                    row
                };
                let goal_free_reward = if step >= 10 { -5.0 } else { 0.0 };
                buffer
                    .push(&Transition {
                        obs: row(step),
                        action: [0.0; ACTION_DIM],
                        reward: -1.0 + goal_free_reward,
                        goal_free_reward,
                        next_obs: row(step + 1),
                        terminated: false,
                        truncated: step == 19,
                    })
                    .unwrap();
            }
        }
        let mut sampler = sparse_sampler(0.05);
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let mut batch = crate::replay::Batch::new(250, OBS_DIM);
        sampler.sample(&buffer, &mut rng, &mut batch).unwrap();
        let mut kept = 0;
        for row in 0..200 {
            let obs = &batch.obs[row * OBS_DIM..(row + 1) * OBS_DIM];
            let goal_step = (obs[2] / 0.1).round() - 1.0;
            let sparse = if goal_step == obs[4] { 0.0 } else { -1.0 };
            let penalty = if obs[4] >= 10.0 { -5.0 } else { 0.0 };
            assert_eq!(batch.rewards[row], sparse + penalty, "row {row} (step {})", obs[4]);
            kept += (penalty != 0.0 && sparse == 0.0) as usize;
        }
        assert!(kept > 0, "some reached relabelled goals still pay for the collision");
    }

    #[test]
    fn pose_goals_relabel_the_achieved_heading_too() {
        // The pose layout: yaw at 12, goal heading at 14. The robot drives along x and turns 0.1 rad per step.
        let layout = shared::observation::ObservationLayout::pose();
        let goals = GoalLayout::of(&layout);
        assert_eq!((goals.yaw, goals.goal_heading), (12, Some(14)));
        let d = layout.len();
        let mut buffer = ReplayBuffer::new(1000, d).unwrap();
        push_drive(&mut buffer, 0..20, 20, |k, row| {
            row[12] = k as f32 * 0.1;
            row[14] = 3.0;
        });
        let mut sampler = HerSampler::new(HerConfig {
            n_sampled_goal: 4,
            d_th: 0.15,
            heading_th: Some(0.05),
            terminates_at_goal: true,
            relabel: Relabel::Sparse,
            goals,
        })
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut batch = crate::replay::Batch::new(250, d);
        sampler.sample(&buffer, &mut rng, &mut batch).unwrap();
        let mut reached = 0;
        for row in 0..200 {
            let (obs, next_obs) = (&batch.obs[row * d..(row + 1) * d], &batch.next_obs[row * d..(row + 1) * d]);
            let goal_step = (obs[2] / 0.1).round() - 1.0;
            assert!((obs[14] - (goal_step + 1.0) * 0.1).abs() < 1e-5, "row {row}: heading {}", obs[14]);
            assert_eq!(obs[14], next_obs[14]);
            // Within 0.15 m of the goal a step later is not enough: the heading differs by 0.1 rad > 0.05.
            let expected = if goal_step == obs[4] { 0.0 } else { -1.0 };
            assert_eq!(batch.rewards[row], expected, "row {row}");
            reached += (expected == 0.0) as usize;
        }
        assert!(reached > 0 && reached < 200, "{reached}");
        for row in 200..250 {
            assert_eq!(batch.obs[row * d + 14], 3.0, "real rows keep their goal");
        }
    }

    /// Steps `steps` of an episode of `last` steps tagged `episode` (obs[1], so the achieved goal's y), as
    /// [`push_episode`] lays them out.
    fn push_steps(buffer: &mut ReplayBuffer, steps: std::ops::Range<usize>, episode: f32, last: usize) {
        push_drive(buffer, steps, last, |_, row| {
            row[1] = episode;
            row[3] = 10.0;
        });
    }

    /// Steps `steps` of an episode of `last` steps driving along x at 0.1 m per step towards a goal at x = 10,
    /// with obs[4] the step index; `pose(k, row)` sets the rest of a row whose robot has made `k` steps (k for
    /// obs, k + 1 for next_obs).
    fn push_drive(
        buffer: &mut ReplayBuffer,
        steps: std::ops::Range<usize>,
        last: usize,
        pose: impl Fn(usize, &mut [f32]),
    ) {
        let dim = buffer.obs_dim();
        let row = |k: usize, step: usize| {
            let mut row = vec![0.0; dim];
            row[0] = k as f32 * 0.1;
            row[2] = 10.0;
            row[4] = step as f32;
            pose(k, &mut row);
            row
        };
        for step in steps {
            let t = Transition {
                obs: row(step, step),
                action: [0.0; ACTION_DIM],
                reward: -1.0,
                goal_free_reward: 0.0,
                next_obs: row(step + 1, step),
                terminated: false,
                truncated: step + 1 == last,
            };
            buffer.push(&t).unwrap();
        }
    }

    #[test]
    fn no_episode_and_no_relabelling_spans_a_resume() {
        // Episodes of at most 40 steps (task.max_episode_steps); the checkpoint is taken 30 steps into the
        // second one, and the resumed simulator starts a new episode, as sim-proc does when it joins.
        let max_episode_steps = 40;
        let mut buffer = ReplayBuffer::new(1000, OBS_DIM).unwrap();
        push_steps(&mut buffer, 0..40, 1.0, 40);
        push_steps(&mut buffer, 0..30, 2.0, 40);
        let mut ck = crate::checkpoint::Checkpoint::new(&()).unwrap();
        crate::checkpoint::save_replay(&mut ck, &buffer);
        let mut resumed = ReplayBuffer::new(1000, OBS_DIM).unwrap();
        // What `LearnerCore::restore` does.
        crate::checkpoint::restore_replay(&ck, &mut resumed).unwrap();
        assert_eq!(resumed.truncate_open_episodes(), 1);
        push_steps(&mut resumed, 0..40, 3.0, 40);

        assert_eq!(resumed.episode_at(45), (40, 30), "the episode in flight, closed at the checkpoint");
        assert_eq!(resumed.episode_at(75), (70, 40), "the resumed run's first episode");
        assert!(
            (0..resumed.len()).all(|slot| resumed.episode_at(slot).1 <= max_episode_steps),
            "an episode longer than the time limit"
        );
        let mut sampler = sparse_sampler(0.05);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut batch = crate::replay::Batch::new(500, OBS_DIM);
        let mut from_the_cut_episode = 0;
        for _ in 0..20 {
            sampler.sample(&resumed, &mut rng, &mut batch).unwrap();
            for row in 0..400 {
                let obs = &batch.obs[row * OBS_DIM..(row + 1) * OBS_DIM];
                // The goal's y is the episode tag of the transition it was taken from.
                assert_eq!(obs[3], obs[1], "row {row} relabelled with another episode's goal");
                from_the_cut_episode += (obs[1] == 2.0) as usize;
            }
        }
        assert!(from_the_cut_episode > 0, "the cut episode is sampled (it is finished, as truncated)");
    }

    #[test]
    fn sparse_reward_counts_goals_within_d_th_as_reached() {
        assert_eq!(sparse_reward([0.0, 0.0], [0.1, 0.0], 0.15), 0.0);
        assert_eq!(sparse_reward([0.0, 0.0], [0.1, 0.12], 0.15), -1.0);
    }

    #[test]
    fn eighty_percent_of_rows_carry_a_hindsight_goal() {
        // Over many batches, the share of rows whose goal differs from the stored one is 4/5.
        let mut buffer = ReplayBuffer::new(10_000, OBS_DIM).unwrap();
        for e in 0..30 {
            push_episode(&mut buffer, 40, e as f32);
        }
        let mut sampler =
            HerSampler::new(HerConfig::from_config(&shared::config::Config::default())).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut batch = crate::replay::Batch::new(256, OBS_DIM);
        let mut relabelled = 0usize;
        let rounds = 50;
        for _ in 0..rounds {
            sampler.sample(&buffer, &mut rng, &mut batch).unwrap();
            relabelled += (0..batch.size)
                .filter(|&r| batch.obs[r * OBS_DIM + 2] != 10.0)
                .count();
        }
        let share = relabelled as f64 / (rounds * 256) as f64;
        assert!((share - 204.0 / 256.0).abs() < 1e-9, "share {share}");
    }

    #[test]
    fn unfinished_episodes_are_never_sampled() {
        let mut buffer = ReplayBuffer::new(1000, OBS_DIM).unwrap();
        push_episode(&mut buffer, 10, 0.0);
        // An episode under way: 30 steps, not finished.
        for step in 0..30 {
            let mut obs = [0.0; OBS_DIM];
            obs[1] = 7.0;
            obs[4] = step as f32;
            buffer
                .push(&Transition {
                    obs: obs.to_vec(),
                    action: [0.0; 2],
                    reward: -1.0,
                    goal_free_reward: 0.0,
                    next_obs: obs.to_vec(),
                    terminated: false,
                    truncated: false,
                })
                .unwrap();
        }
        let mut sampler =
            HerSampler::new(HerConfig::from_config(&shared::config::Config::default())).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut batch = crate::replay::Batch::new(512, OBS_DIM);
        sampler.sample(&buffer, &mut rng, &mut batch).unwrap();
        assert!((0..512).all(|r| batch.obs[r * OBS_DIM + 1] == 0.0));
    }

    #[test]
    fn sampling_before_any_finished_episode_is_a_clear_error() {
        let buffer = ReplayBuffer::new(10, OBS_DIM).unwrap();
        let mut sampler =
            HerSampler::new(HerConfig::from_config(&shared::config::Config::default())).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut batch = crate::replay::Batch::new(4, OBS_DIM);
        assert_eq!(
            sampler.sample(&buffer, &mut rng, &mut batch).unwrap_err(),
            ReplayError::NoFinishedEpisode
        );
        assert!(
            HerSampler::new(HerConfig {
                n_sampled_goal: 4,
                d_th: f64::NAN,
                heading_th: None,
                terminates_at_goal: true,
                relabel: Relabel::Sparse,
                goals: GoalLayout::paper(),
            })
            .is_err()
        );
    }
}
