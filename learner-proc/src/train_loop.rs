//! The in-process training loop: one env, one agent, one replay buffer, stepped serially like SBX's
//! `learn()`. It exists for tests and quick experiments on the kinematic env (`Env<KinematicPlant>`); the
//! multi-process pipeline follows the same order of operations, so a behaviour seen here carries over.
//!
//! Each step, in SB3's order: act (uniform random actions while fewer than `learning_starts` steps were
//! taken, then the agent's stochastic policy), step the env, store the transition (the next observation of a
//! finished episode is its terminal observation, not the next episode's first), reset when the episode ended,
//! then, once more than `learning_starts` steps were taken, `utd` gradient steps on sampled batches. With HER
//! updates wait for the first finished episode (SB3 raises instead; HER samples only finished episodes).
//!
//! Episodes are logged (return, success, length, final distance) and summarised over a sliding window.
//! [`TrainLoop::save_checkpoint`] writes, between episodes, everything the loop needs to continue bit for bit:
//! the agent's state, the replay buffer (optional), the RNG streams, counters, the log window and the current
//! goal; [`TrainLoop::resume`] rebuilds the env's goal sequence by replaying its resets (the env's generator is
//! private to it, and a reset costs microseconds).

use std::path::Path;

use rand_chacha::ChaCha8Rng;
use shared::config::{Config, MeanActionEpisodes, Schedules};
use shared::env::Env;
use shared::robot::Plant;
use shared::task::{EpisodeMode, unit_interval};

use crate::agent::{Agent, UpdateStats};
use crate::checkpoint::{self, Checkpoint};
pub use crate::core::TrainError;
pub use crate::core::WindowFigures;
use crate::core::{Episode, EpisodeSummary, EpisodeWindow, LearnerCore, load_window, stream};
use crate::her::HerConfig;
use crate::replay::{ReplayBuffer, ReplayError, Transition};
use shared::robot::ACTION_DIM;

/// RNG streams of the loop, all keyed by the learner seed: distinct streams, so adding draws to one never
/// shifts another (the batches' is the core's, [`crate::core::SAMPLE_STREAM`]).
const ACTION_STREAM: u64 = 1;
const GOAL_STREAM: u64 = 3;

/// Where the goal of each episode comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum GoalSource {
    /// The env's own sampler (the paper's task: uniform in the goal square, seeded by the env seed).
    Env,
    /// Uniform in the box `x in [x_min, x_max]`, `y in [y_min, y_max]` of the robot's frame at reset, drawn
    /// from the loop's goal stream: an easier curriculum for tests.
    Box { x: [f64; 2], y: [f64; 2] },
}

/// One finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeRecord {
    /// Index of the episode, from 0.
    pub episode: u64,
    /// Env steps of the run when it ended.
    pub end_step: u64,
    pub length: u32,
    pub episode_return: f64,
    pub success: bool,
    pub final_distance: f64,
}

impl Episode for EpisodeRecord {
    fn summary(&self) -> EpisodeSummary {
        let (episode_return, success) = (self.episode_return, self.success);
        let (steps, final_distance) = (u64::from(self.length), self.final_distance);
        EpisodeSummary { episode_return, success, steps, final_distance }
    }
}

/// The loop's settings, resolved from the run config.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopSettings {
    pub learning_starts: u64,
    pub utd: u32,
    pub schedules: Schedules,
    pub batch_size: usize,
    pub buffer_size: usize,
    pub seed: u64,
    /// The episodes acted with the mean action (`learner.deterministic_episodes`).
    pub mean_action_episodes: MeanActionEpisodes,
    pub her: Option<HerConfig>,
    pub log_interval_episodes: u32,
    pub log_window_episodes: u32,
}

impl LoopSettings {
    pub fn from_config(config: &Config) -> Self {
        let l = &config.learner;
        Self {
            learning_starts: l.learning_starts,
            utd: l.utd,
            schedules: l.schedules(),
            batch_size: l.batch_size,
            buffer_size: l.buffer_size,
            seed: l.seed,
            mean_action_episodes: l.mean_action_episodes(),
            her: l.her.enabled.then(|| HerConfig::from_config(config)),
            log_interval_episodes: config.pipeline.log_interval_episodes,
            log_window_episodes: config.pipeline.log_window_episodes,
        }
    }
}

/// What one env step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    pub episode_finished: Option<EpisodeRecord>,
    /// Stats of the last gradient step made during this env step.
    pub update: Option<UpdateStats>,
}

pub struct TrainLoop<P: Plant, A: Agent> {
    env: Env<P>,
    core: LearnerCore<A>,
    settings: LoopSettings,
    goal_source: GoalSource,
    action_rng: ChaCha8Rng,
    goal_rng: ChaCha8Rng,
    obs: Vec<f32>,
    goal: [f64; 2],
    steps: u64,
    episodes: u64,
    episode_return: f64,
    episode_length: u32,
    window: EpisodeWindow<EpisodeRecord>,
    /// Print a window summary to stderr every `log_interval_episodes` episodes.
    pub verbose: bool,
    /// Seconds of training before this process (from the checkpoint it resumed), saved with every checkpoint
    /// by whoever keeps the clock, so that a resumed run's training clock goes on where it stopped.
    pub training_seconds: f64,
}

impl<P: Plant, A: Agent> TrainLoop<P, A> {
    /// A loop over `env` (fresh: not yet reset) training `agent`, and starts the first episode.
    pub fn new(
        env: Env<P>,
        agent: A,
        settings: LoopSettings,
        goal_source: GoalSource,
    ) -> Result<Self, TrainError> {
        if settings.batch_size == 0 {
            return Err(ReplayError::EmptyBatch(0).into());
        }
        if let GoalSource::Box { x, y } = goal_source
            && !(x[0] <= x[1] && y[0] <= y[1] && x.iter().chain(&y).all(|v| v.is_finite()))
        {
            return Err(TrainError::State(format!(
                "goal box x {x:?}, y {y:?} must be finite with min <= max"
            )));
        }
        let core = LearnerCore::new(
            agent,
            ReplayBuffer::new(settings.buffer_size, env.layout().len())?,
            settings.her.clone(),
            settings.batch_size,
            settings.seed,
        )?;
        let mut this = Self {
            env,
            core,
            goal_source,
            action_rng: stream(settings.seed, ACTION_STREAM),
            goal_rng: stream(settings.seed, GOAL_STREAM),
            window: EpisodeWindow::new(settings.log_window_episodes as usize),
            settings,
            obs: Vec::new(),
            goal: [0.0; 2],
            steps: 0,
            episodes: 0,
            episode_return: 0.0,
            episode_length: 0,
            verbose: false,
            training_seconds: 0.0,
        };
        this.start_episode()?;
        Ok(this)
    }

    fn start_episode(&mut self) -> Result<(), TrainError> {
        self.obs = match self.goal_source {
            GoalSource::Env => self.env.reset(),
            GoalSource::Box { x, y } => {
                let gx =
                    x[0] + (x[1] - x[0]) * unit_interval(rand::Rng::next_u64(&mut self.goal_rng));
                let gy =
                    y[0] + (y[1] - y[0]) * unit_interval(rand::Rng::next_u64(&mut self.goal_rng));
                self.env.reset_with_goal([gx, gy])?
            }
        };
        self.goal = self.env.episode().goal;
        self.episode_return = 0.0;
        self.episode_length = 0;
        Ok(())
    }

    pub fn agent(&self) -> &A {
        &self.core.agent
    }

    pub fn agent_mut(&mut self) -> &mut A {
        &mut self.core.agent
    }

    pub fn replay(&self) -> &ReplayBuffer {
        &self.core.replay
    }

    /// The learner's core, for the updates-per-second figure and timing.
    pub fn core(&self) -> &LearnerCore<A> {
        &self.core
    }

    /// Env steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Episodes finished.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// True between episodes (the current one has not taken a step yet): where checkpoints can be taken.
    pub fn at_episode_start(&self) -> bool {
        self.episode_length == 0
    }

    /// The last `log_window_episodes` finished episodes, oldest first.
    pub fn window(&self) -> impl Iterator<Item = &EpisodeRecord> {
        self.window.iter()
    }

    pub fn summary(&self) -> WindowFigures {
        self.window.figures()
    }

    /// One env step, then the updates owed.
    pub fn step(&mut self) -> Result<StepReport, TrainError> {
        let mut action = [0.0f32; ACTION_DIM];
        if self.steps < self.settings.learning_starts {
            for a in &mut action {
                *a = (2.0 * unit_interval(rand::Rng::next_u64(&mut self.action_rng)) - 1.0) as f32;
            }
        } else {
            // The one env of the serial loop is env 0, as in a sim of one env.
            let deterministic = self.settings.mean_action_episodes.acts_with_mean(self.steps, 0, self.episodes);
            self.core
                .agent
                .act(&self.obs, &mut action, deterministic, &mut self.action_rng)?;
        }
        self.env.set_run_env_steps(self.steps);
        let outcome = self.env.step(action)?;
        self.core.replay.push(&Transition {
            obs: self.obs.clone(),
            action,
            reward: outcome.reward,
            goal_free_reward: outcome.goal_free_reward,
            next_obs: outcome.obs.clone(),
            terminated: outcome.terminated,
            truncated: outcome.truncated,
        })?;
        self.steps += 1;
        self.episode_return += outcome.reward as f64;
        self.episode_length += 1;

        let mut finished = None;
        if outcome.terminated || outcome.truncated {
            let record = EpisodeRecord {
                episode: self.episodes,
                end_step: self.steps,
                length: self.episode_length,
                episode_return: self.episode_return,
                success: outcome.success,
                final_distance: outcome.distance,
            };
            self.record(record);
            finished = Some(record);
            self.start_episode()?;
        } else {
            self.obs = outcome.obs;
        }

        let mut update = None;
        if self.steps > self.settings.learning_starts && self.core.can_sample() {
            for _ in 0..self.settings.utd {
                update = Some(self.core.update(self.settings.schedules.at(self.steps))?);
            }
        }
        Ok(StepReport {
            episode_finished: finished,
            update,
        })
    }

    fn record(&mut self, record: EpisodeRecord) {
        self.episodes += 1;
        self.window.push(record);
        let interval = self.settings.log_interval_episodes.max(1) as u64;
        if self.verbose && self.episodes.is_multiple_of(interval) {
            let s = self.summary();
            eprintln!(
                "step {} episode {} | last {}: success {:.2} return {:.2} length {:.1}",
                self.steps, self.episodes, s.episodes, s.success_rate, s.mean_return, s.mean_length
            );
        }
    }

    /// Steps until `n` more episodes have finished (so the loop ends between episodes).
    pub fn run_episodes(&mut self, n: u64) -> Result<(), TrainError> {
        let target = self.episodes + n;
        while self.episodes < target {
            self.step()?;
        }
        Ok(())
    }

    /// Steps until `steps` env steps have been taken in total.
    pub fn run_until(&mut self, steps: u64) -> Result<(), TrainError> {
        while self.steps < steps {
            self.step()?;
        }
        Ok(())
    }

    /// Runs the current policy deterministically for `episodes` episodes on a separate env (e.g. with the
    /// evaluation seed) and returns the success rate; the training state is not touched.
    pub fn evaluate<Q: Plant>(
        &mut self,
        env: &mut Env<Q>,
        goals: &GoalSource,
        episodes: u32,
        goal_seed: u64,
    ) -> Result<WindowFigures, TrainError> {
        let mut goal_rng = stream(goal_seed, GOAL_STREAM);
        let mut unused_rng = stream(goal_seed, ACTION_STREAM);
        let mut records = Vec::with_capacity(episodes as usize);
        for episode in 0..episodes as u64 {
            let mut obs = match goals {
                GoalSource::Env => env.reset(),
                GoalSource::Box { x, y } => {
                    let gx =
                        x[0] + (x[1] - x[0]) * unit_interval(rand::Rng::next_u64(&mut goal_rng));
                    let gy =
                        y[0] + (y[1] - y[0]) * unit_interval(rand::Rng::next_u64(&mut goal_rng));
                    env.reset_with_goal([gx, gy])?
                }
            };
            let (mut ret, mut length) = (0.0, 0u32);
            loop {
                let mut action = [0.0f32; ACTION_DIM];
                self.core
                    .agent
                    .act(&obs, &mut action, true, &mut unused_rng)?;
                let o = env.step(action)?;
                ret += o.reward as f64;
                length += 1;
                obs = o.obs;
                if o.terminated || o.truncated {
                    records.push(EpisodeRecord {
                        episode,
                        end_step: length as u64,
                        length,
                        episode_return: ret,
                        success: o.success,
                        final_distance: o.distance,
                    });
                    break;
                }
            }
        }
        let mut window = EpisodeWindow::new(records.len());
        window.restore(records);
        Ok(window.figures())
    }

    /// Writes a checkpoint between episodes. `config` is stored and compared on resume; `with_replay` adds the
    /// replay buffer (without it a resumed run starts from an empty buffer and is no longer the same run).
    pub fn save_checkpoint(
        &mut self,
        path: &Path,
        config: &Config,
        with_replay: bool,
    ) -> Result<(), TrainError> {
        if !self.at_episode_start() {
            return Err(TrainError::State(format!(
                "checkpoints are taken between episodes; the current one is at step {}",
                self.episode_length
            )));
        }
        if self.env.task().mode == EpisodeMode::Continual {
            return Err(TrainError::State(
                "task.mode = continual keeps the robot moving between episodes: the loop cannot checkpoint it".into(),
            ));
        }
        let mut ck = Checkpoint::new(config)?;
        self.core.save(&mut ck, "loop/sample_rng", with_replay);
        checkpoint::put_rng(&mut ck, "loop/action_rng", &self.action_rng);
        checkpoint::put_rng(&mut ck, "loop/goal_rng", &self.goal_rng);
        ck.put_u64("loop/counters", &[self.steps, self.episodes]);
        ck.put_u64("loop/training_seconds", &[self.training_seconds.to_bits()]);
        ck.put_u64(
            "loop/goal",
            &[self.goal[0].to_bits(), self.goal[1].to_bits()],
        );
        ck.put_f32("loop/obs", &self.obs);
        let w = &self.window;
        ck.put_u64(
            "loop/window/episode",
            &w.iter().map(|r| r.episode).collect::<Vec<_>>(),
        );
        ck.put_u64(
            "loop/window/end_step",
            &w.iter().map(|r| r.end_step).collect::<Vec<_>>(),
        );
        w.save(&mut ck, "loop/window/", "length");
        ck.set_meta("steps", self.steps.to_string());
        ck.set_meta("episodes", self.episodes.to_string());
        ck.write_atomic(path)?;
        Ok(())
    }

    /// Continues a run from a checkpoint, given a fresh env and agent built from the same `config` (the env
    /// with the same seed). Refuses a checkpoint of another config, naming the first differing key.
    pub fn resume(
        env: Env<P>,
        agent: A,
        config: &Config,
        goal_source: GoalSource,
        path: &Path,
    ) -> Result<Self, TrainError> {
        let ck = Checkpoint::read(path)?;
        ck.check_config(config)?;
        let settings = LoopSettings::from_config(config);
        let mut this = Self::new(env, agent, settings, goal_source)?;
        this.core.restore(&ck, "loop/sample_rng", false)?;
        this.action_rng = checkpoint::get_rng(&ck, "loop/action_rng")?;
        let mut counters = [0u64; 2];
        ck.get_u64_into("loop/counters", &mut counters)?;
        [this.steps, this.episodes] = counters;
        // Checkpoints written before the clock was saved resume it at zero.
        if ck.len_of("loop/training_seconds") == Some(1) {
            this.training_seconds = f64::from_bits(ck.get_u64("loop/training_seconds")?);
        }

        // `new` started episode 0; replay the env's resets up to the saved current episode.
        let mut goal_bits = [0u64; 2];
        ck.get_u64_into("loop/goal", &mut goal_bits)?;
        let saved_goal = goal_bits.map(f64::from_bits);
        match this.goal_source {
            GoalSource::Env => {
                for _ in 0..this.episodes {
                    this.start_episode()?;
                }
            }
            GoalSource::Box { .. } => {
                this.obs = this.env.reset_with_goal(saved_goal)?;
                this.goal = saved_goal;
            }
        }
        this.goal_rng = checkpoint::get_rng(&ck, "loop/goal_rng")?;
        let mut saved_obs = vec![0.0f32; this.env.layout().len()];
        ck.get_f32_into("loop/obs", &mut saved_obs)?;
        if this.goal != saved_goal || this.obs != saved_obs {
            return Err(TrainError::State(format!(
                "the env does not reproduce the checkpoint's episode {}: goal {:?} instead of {:?} \
                 (env seed or goal source differs from the saved run)",
                this.episodes, this.goal, saved_goal
            )));
        }

        let saved = load_window(&ck, "loop/window/", "length")?;
        let n = saved.len();
        let (mut episode, mut end_step) = (vec![0u64; n], vec![0u64; n]);
        ck.get_u64_into("loop/window/episode", &mut episode)?;
        ck.get_u64_into("loop/window/end_step", &mut end_step)?;
        this.window.restore(saved.iter().enumerate().map(|(i, e)| EpisodeRecord {
            episode: episode[i],
            end_step: end_step[i],
            length: e.steps as u32,
            episode_return: e.episode_return,
            success: e.success,
            final_distance: e.final_distance,
        }));
        Ok(this)
    }
}


#[cfg(test)]
mod tests {
    const OBS_DIM: usize = 14;
    use super::*;
    use crate::agent::{AgentError, BatchRef, StateVisitor};
    use shared::policy::{PolicyArch, PolicyLayout};
    use shared::robot::KinematicPlant;

    /// A deterministic stand-in agent: a linear policy with Gaussian-like noise and a linear critic fitted
    /// by SGD. Enough to check the loop's plumbing (what is stored, sampled, saved and restored), not learning.
    struct LinearAgent {
        policy: Vec<f32>,
        critic: Vec<f32>,
        n_updates: u64,
        layout: PolicyLayout,
    }

    impl LinearAgent {
        fn new() -> Self {
            let layout = PolicyLayout::new(PolicyArch {
                obs_dim: OBS_DIM,
                observation: Some(shared::observation::ObservationLayout::paper()),
                features: shared::features::InputFeatures::Raw,
                action_dim: ACTION_DIM,
                hidden: vec![1],
                batch_norm: false,
                bn_eps: 1e-3,
                log_std_min: -20.0,
                log_std_max: 2.0,
            })
            .unwrap();
            Self {
                policy: vec![0.01; ACTION_DIM * OBS_DIM],
                critic: vec![0.0; OBS_DIM + ACTION_DIM],
                n_updates: 0,
                layout,
            }
        }
    }

    impl Agent for LinearAgent {
        fn act(
            &mut self,
            obs: &[f32],
            out: &mut [f32],
            deterministic: bool,
            rng: &mut ChaCha8Rng,
        ) -> Result<(), AgentError> {
            for (k, o) in out.iter_mut().enumerate() {
                let z: f32 = self.policy[k * OBS_DIM..(k + 1) * OBS_DIM]
                    .iter()
                    .zip(obs)
                    .map(|(w, x)| w * x)
                    .sum();
                let noise = if deterministic {
                    0.0
                } else {
                    unit_interval(rand::Rng::next_u64(rng)) as f32 - 0.5
                };
                *o = (z + noise).tanh();
            }
            Ok(())
        }
        fn set_schedule(&mut self, _at: shared::config::ScheduleAt) {}
        fn update(&mut self, batch: &BatchRef<'_>) -> Result<UpdateStats, AgentError> {
            batch.validate(OBS_DIM, ACTION_DIM)?;
            let n = batch.size;
            let mut grad = vec![0.0f32; self.critic.len()];
            for i in 0..n {
                let x: Vec<f32> = batch.obs[i * OBS_DIM..(i + 1) * OBS_DIM]
                    .iter()
                    .chain(&batch.actions[i * ACTION_DIM..(i + 1) * ACTION_DIM])
                    .copied()
                    .collect();
                let q: f32 = self.critic.iter().zip(&x).map(|(w, v)| w * v).sum();
                let err = batch.rewards[i] * (1.0 - batch.terminated[i]) - q;
                for (g, v) in grad.iter_mut().zip(&x) {
                    *g += err * v / n as f32;
                }
            }
            for (w, g) in self.critic.iter_mut().zip(&grad) {
                *w += 1e-3 * g;
            }
            for (w, g) in self.policy.iter_mut().zip(grad.iter().cycle()) {
                *w += 1e-4 * g;
            }
            self.n_updates += 1;
            Ok(UpdateStats {
                n_updates: self.n_updates,
                ..Default::default()
            })
        }
        fn policy_layout(&self) -> &PolicyLayout {
            &self.layout
        }
        fn write_actor_params(&self, out: &mut [f32]) {
            out.fill(0.0);
        }
        fn visit_state(&mut self, visitor: &mut dyn StateVisitor) {
            visitor.tensor("policy", &mut self.policy);
            visitor.tensor("critic", &mut self.critic);
            visitor.counter("n_updates", &mut self.n_updates);
        }
        fn n_updates(&self) -> u64 {
            self.n_updates
        }
    }

    fn config() -> Config {
        let mut c = Config::default();
        c.task.max_episode_steps = 40;
        c.learner.learning_starts = 30;
        c.learner.batch_size = 16;
        c.learner.buffer_size = 500;
        c.pipeline.log_window_episodes = 3;
        c
    }

    fn train_loop(c: &Config, goals: GoalSource) -> TrainLoop<KinematicPlant, LinearAgent> {
        let env = Env::new(KinematicPlant::new(c.robot), c, c.learner.seed).unwrap();
        TrainLoop::new(env, LinearAgent::new(), LoopSettings::from_config(c), goals).unwrap()
    }

    fn state(agent: &LinearAgent) -> (Vec<u32>, Vec<u32>, u64) {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect();
        (bits(&agent.policy), bits(&agent.critic), agent.n_updates)
    }

    #[test]
    fn updates_start_after_learning_starts_at_utd_one() {
        let c = config();
        let mut l = train_loop(&c, GoalSource::Env);
        l.run_until(30).unwrap();
        assert_eq!(l.agent().n_updates(), 0);
        l.run_until(100).unwrap();
        assert_eq!(l.agent().n_updates(), 70);
        assert_eq!(l.replay().len(), 100);
        assert_eq!(
            l.episodes(),
            2,
            "40-step episodes, goals out of reach of this policy"
        );
    }

    #[test]
    fn episodes_are_logged_and_windowed() {
        let c = config();
        let mut l = train_loop(&c, GoalSource::Env);
        l.run_episodes(5).unwrap();
        let w: Vec<_> = l.window().copied().collect();
        assert_eq!(w.len(), 3);
        assert_eq!(w.iter().map(|r| r.episode).collect::<Vec<_>>(), [2, 3, 4]);
        assert!(
            w.iter()
                .all(|r| r.length == 40 && r.episode_return < 0.0 && !r.success)
        );
        assert_eq!(l.summary().success_rate, 0.0);
    }

    #[test]
    fn resumed_run_is_bitwise_the_uninterrupted_one() {
        for goals in [
            GoalSource::Env,
            GoalSource::Box {
                x: [0.3, 0.6],
                y: [-0.2, 0.2],
            },
        ] {
            let c = config();
            let mut straight = train_loop(&c, goals.clone());
            straight.run_episodes(3).unwrap();
            let dir = std::env::temp_dir().join(format!(
                "maneuvernet-loop-{}-{:?}",
                std::process::id(),
                goals == GoalSource::Env
            ));
            let path = dir.join("ck.safetensors");
            straight.save_checkpoint(&path, &c, true).unwrap();
            straight.run_episodes(4).unwrap();

            let env = Env::new(KinematicPlant::new(c.robot), &c, c.learner.seed).unwrap();
            let mut resumed =
                TrainLoop::resume(env, LinearAgent::new(), &c, goals.clone(), &path).unwrap();
            assert_eq!(resumed.steps(), 120);
            resumed.run_episodes(4).unwrap();
            assert_eq!(resumed.steps(), straight.steps());
            assert_eq!(state(resumed.agent()), state(straight.agent()));
            assert_eq!(
                resumed.window().collect::<Vec<_>>(),
                straight.window().collect::<Vec<_>>()
            );
            std::fs::remove_dir_all(dir).unwrap();
        }
    }

    #[test]
    fn her_runs_on_the_sparse_reward_and_waits_for_a_finished_episode() {
        let mut c = config();
        c.reward.name = shared::rewards::RewardKind::Sparse;
        c.learner.her.enabled = true;
        c.learner.learning_starts = 10;
        let mut l = train_loop(&c, GoalSource::Env);
        l.run_until(39).unwrap();
        assert_eq!(
            l.agent().n_updates(),
            0,
            "no finished episode yet: nothing to relabel"
        );
        // The 40-step episode ends at step 40; its updates follow in the same step.
        l.run_until(40).unwrap();
        assert_eq!(l.agent().n_updates(), 1);
        l.run_until(120).unwrap();
        assert_eq!(l.agent().n_updates(), 81);
        // Relabelled rows carry reached goals: some rewards are 0 although no stored transition succeeded.
        let b = l.core().last_batch();
        assert!(b.rewards.iter().all(|&r| r == 0.0 || r == -1.0));
        assert!(b.rewards.contains(&0.0));
        assert!(l.window().all(|r| !r.success));
    }

    #[test]
    fn resume_refuses_another_config_and_mid_episode_saves() {
        let c = config();
        let mut l = train_loop(&c, GoalSource::Env);
        l.run_until(5).unwrap();
        let dir =
            std::env::temp_dir().join(format!("maneuvernet-loop-refuse-{}", std::process::id()));
        let path = dir.join("ck.safetensors");
        let err = l.save_checkpoint(&path, &c, false).unwrap_err();
        assert!(err.to_string().contains("between episodes"), "{err}");
        l.run_episodes(1).unwrap();
        l.save_checkpoint(&path, &c, false).unwrap();
        let mut other = c.clone();
        other.learner.batch_size = 32;
        let env = Env::new(KinematicPlant::new(other.robot), &other, other.learner.seed).unwrap();
        let err = TrainLoop::resume(env, LinearAgent::new(), &other, GoalSource::Env, &path)
            .err()
            .unwrap();
        assert!(err.to_string().contains("learner.batch_size"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
