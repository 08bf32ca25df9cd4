//! The learner's core: what both drivers, the in-process loop ([`crate::train_loop`]) and the pipeline's
//! learner ([`crate::serve`]), do the same way. They differ only in where transitions come from (an env
//! stepped in the loop, or the simulator's stream) and in what they report; keeping the replay buffer, HER,
//! the sampling stream, the gradient step and the learner's part of a checkpoint here makes "the same seeds
//! give the same agent" hold by construction rather than by two copies kept alike.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::agent::{Agent, AgentError, UpdateStats};
use shared::config::ScheduleAt;
use crate::checkpoint::{self, Checkpoint, CheckpointError};
use crate::her::{HerConfig, HerSampler};
use crate::replay::{Batch, ReplayBuffer, ReplayError};

/// The batch-sampling stream (seed `learner.seed`) of both drivers: the same stream, so the same batches.
pub const SAMPLE_STREAM: u64 = 2;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error("env: {0}")]
    Env(#[from] shared::error::Error),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{0}")]
    State(String),
}

/// Stream `stream` of the ChaCha8 generator seeded with `seed`.
pub fn stream(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// The agent, what it learns from, and how long learning took.
pub struct LearnerCore<A: Agent> {
    pub agent: A,
    pub replay: ReplayBuffer,
    her: Option<HerSampler>,
    batch: Batch,
    sample_rng: ChaCha8Rng,
    /// Time spent sampling and updating (what the pipeline costs is the rest).
    update_time: Duration,
    /// When the first update of this process was made, and the update count then: the rate's origin.
    first_update: Option<(Instant, u64)>,
}

impl<A: Agent> LearnerCore<A> {
    /// `agent` learning from `replay` in batches of `batch_size`, relabelled by HER when `her` is given.
    pub fn new(
        agent: A,
        replay: ReplayBuffer,
        her: Option<HerConfig>,
        batch_size: usize,
        seed: u64,
    ) -> Result<Self, TrainError> {
        Ok(Self {
            agent,
            her: her.map(HerSampler::new).transpose()?,
            batch: Batch::new(batch_size, replay.obs_dim()),
            replay,
            sample_rng: stream(seed, SAMPLE_STREAM),
            update_time: Duration::ZERO,
            first_update: None,
        })
    }

    /// Whether a batch can be drawn: any transition, or with HER a finished episode (HER relabels only those).
    pub fn can_sample(&self) -> bool {
        if self.her.is_some() {
            self.replay.valid_len() > 0
        } else {
            !self.replay.is_empty()
        }
    }

    /// One gradient step on a freshly sampled batch, with the learning rates and target entropy of `at` (the
    /// run's schedules at this env step, `shared::config::Schedules`).
    pub fn update(&mut self, at: ScheduleAt) -> Result<UpdateStats, TrainError> {
        let started = Instant::now();
        self.agent.set_schedule(at);
        match &mut self.her {
            Some(her) => her.sample(&self.replay, &mut self.sample_rng, &mut self.batch)?,
            None => self
                .replay
                .sample_uniform(&mut self.sample_rng, &mut self.batch)?,
        }
        let stats = self.agent.update(&self.batch.view())?;
        self.update_time += started.elapsed();
        if self.first_update.is_none() {
            self.first_update = Some((Instant::now(), self.agent.n_updates()));
        }
        Ok(stats)
    }

    /// The batch of the last update.
    pub fn last_batch(&self) -> &Batch {
        &self.batch
    }

    /// Time spent in sampling and updates so far.
    pub fn update_time(&self) -> Duration {
        self.update_time
    }

    /// Updates per second since this process's first update.
    pub fn updates_per_s(&self) -> f64 {
        self.first_update.map_or(0.0, |(t, u0)| {
            (self.agent.n_updates() - u0) as f64 / t.elapsed().as_secs_f64().max(1e-9)
        })
    }

    /// Puts the agent, the replay buffer (when `with_replay`) and the sampling stream (as `rng_key`) into `ck`.
    pub fn save(&mut self, ck: &mut Checkpoint, rng_key: &str, with_replay: bool) {
        checkpoint::save_agent(ck, &mut self.agent);
        if with_replay {
            checkpoint::save_replay(ck, &self.replay);
        }
        checkpoint::put_rng(ck, rng_key, &self.sample_rng);
    }

    /// Restores what [`LearnerCore::save`] put: the replay buffer when `ck` has one, or always when
    /// `replay_required` (a checkpoint without it is then refused). An episode in flight at the checkpoint is
    /// closed as truncated ([`ReplayBuffer::truncate_open_episodes`]): what comes after a resume is a new
    /// episode (the in-process loop checkpoints only between episodes, where there is none in flight).
    pub fn restore(
        &mut self,
        ck: &Checkpoint,
        rng_key: &str,
        replay_required: bool,
    ) -> Result<(), CheckpointError> {
        checkpoint::restore_agent(ck, &mut self.agent)?;
        if replay_required || checkpoint::has_replay(ck) {
            checkpoint::restore_replay(ck, &mut self.replay)?;
            self.replay.truncate_open_episodes();
        }
        self.sample_rng = checkpoint::get_rng(ck, rng_key)?;
        Ok(())
    }
}

/// What both drivers' windows keep of a finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeSummary {
    pub episode_return: f64,
    pub success: bool,
    /// Env steps of the episode.
    pub steps: u64,
    /// Distance to the goal at its end (m).
    pub final_distance: f64,
}

/// An episode as a driver records it, whatever else it keeps with the summary.
pub trait Episode {
    fn summary(&self) -> EpisodeSummary;
}

impl Episode for EpisodeSummary {
    fn summary(&self) -> EpisodeSummary {
        *self
    }
}

/// Figures over a window of episodes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WindowFigures {
    pub episodes: usize,
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    pub mean_final_distance: f64,
}

/// The last `len` finished episodes, oldest first: the window the success rate and mean return are taken
/// over.
#[derive(Clone, Debug)]
pub struct EpisodeWindow<T> {
    episodes: VecDeque<T>,
    len: usize,
}

impl<T: Episode> EpisodeWindow<T> {
    pub fn new(len: usize) -> Self {
        Self {
            episodes: VecDeque::new(),
            len,
        }
    }

    /// Adds a finished episode, dropping the oldest beyond the window's length.
    pub fn push(&mut self, episode: T) {
        self.episodes.push_back(episode);
        while self.episodes.len() > self.len {
            self.episodes.pop_front();
        }
    }

    /// Puts back a saved window (resume).
    pub fn restore(&mut self, episodes: impl IntoIterator<Item = T>) {
        self.episodes.clear();
        for e in episodes {
            self.push(e);
        }
    }

    pub fn iter(&self) -> impl Iterator<Item = &T> {
        self.episodes.iter()
    }

    pub fn figures(&self) -> WindowFigures {
        let mut f = WindowFigures::default();
        for e in self.episodes.iter().map(Episode::summary) {
            f.episodes += 1;
            f.success_rate += e.success as u8 as f64;
            f.mean_return += e.episode_return;
            f.mean_length += e.steps as f64;
            f.mean_final_distance += e.final_distance;
        }
        if f.episodes > 0 {
            let n = f.episodes as f64;
            f.success_rate /= n;
            f.mean_return /= n;
            f.mean_length /= n;
            f.mean_final_distance /= n;
        }
        f
    }

    /// Puts the window's columns into `ck` as `<prefix>return`, `<prefix>success`, `<prefix><steps_key>` and
    /// `<prefix>final_distance` (f64 as their bits).
    pub fn save(&self, ck: &mut Checkpoint, prefix: &str, steps_key: &str) {
        let w: Vec<EpisodeSummary> = self.episodes.iter().map(Episode::summary).collect();
        let column = |f: fn(&EpisodeSummary) -> u64| w.iter().map(f).collect::<Vec<_>>();
        ck.put_u64(
            &format!("{prefix}return"),
            &column(|e| e.episode_return.to_bits()),
        );
        ck.put_u8(
            &format!("{prefix}success"),
            &w.iter().map(|e| e.success as u8).collect::<Vec<_>>(),
        );
        ck.put_u64(&format!("{prefix}{steps_key}"), &column(|e| e.steps));
        ck.put_u64(
            &format!("{prefix}final_distance"),
            &column(|e| e.final_distance.to_bits()),
        );
    }
}

/// The window's columns of a checkpoint, as [`EpisodeWindow::save`] wrote them (none when it has no window).
pub fn load_window(
    ck: &Checkpoint,
    prefix: &str,
    steps_key: &str,
) -> Result<Vec<EpisodeSummary>, CheckpointError> {
    let n = ck.len_of(&format!("{prefix}return")).unwrap_or(0);
    let (mut ret, mut success, mut steps, mut dist) =
        (vec![0u64; n], vec![0u8; n], vec![0u64; n], vec![0u64; n]);
    ck.get_u64_into(&format!("{prefix}return"), &mut ret)?;
    ck.get_u8_into(&format!("{prefix}success"), &mut success)?;
    ck.get_u64_into(&format!("{prefix}{steps_key}"), &mut steps)?;
    ck.get_u64_into(&format!("{prefix}final_distance"), &mut dist)?;
    Ok((0..n)
        .map(|i| EpisodeSummary {
            episode_return: f64::from_bits(ret[i]),
            success: success[i] != 0,
            steps: steps[i],
            final_distance: f64::from_bits(dist[i]),
        })
        .collect())
}
