//! What a pipeline run leaves in its run directory besides checkpoints and policies: the training CSV, the
//! receipt file `learner_stats.json` and the TensorBoard curves, with the update statistics gathered between
//! two points. One owner, so the stages that report (episodes, progress, stats) do not each hold a file.

use std::path::{Path, PathBuf};

use anyhow::Result;
use shared::config::Config;
use shared::run_stats::{LearnerStats, StatsFile};

use super::STATS_NAME;
use super::training_log::{TrainingLog, WindowFigures};
use crate::agent::UpdateStats;
use crate::tensorboard::{EventWriter, RunScalars};

pub struct RunOutputs {
    pub log: TrainingLog,
    stats_path: PathBuf,
    /// Created at the first write, so a run refused before it starts leaves none.
    stats_file: Option<StatsFile>,
    /// The TensorBoard event file (opened once the first env step of this process is known).
    events: Option<EventWriter>,
    scalars: RunScalars,
}

impl RunOutputs {
    pub fn open(config: &Config, run_dir: &Path) -> Result<Self> {
        Ok(Self {
            log: TrainingLog::open(
                run_dir,
                config.pipeline.log_window_episodes,
                config.pipeline.log_interval_episodes,
            )?,
            stats_path: run_dir.join(STATS_NAME),
            stats_file: None,
            events: None,
            scalars: RunScalars::default(),
        })
    }

    /// The curves continue at `first_step`, the first env step of this process (after a resume, the checkpoint's).
    pub fn open_events(&mut self, run_dir: &Path, first_step: u64) {
        self.events = Some(EventWriter::create(run_dir, first_step));
    }

    pub fn add_update(&mut self, stats: &UpdateStats) {
        self.scalars.add(stats);
    }

    /// One point of the TensorBoard curves at `steps`: the window's figures, the rates and the losses since
    /// the previous point.
    pub fn point(&mut self, steps: u64, f: &WindowFigures, steps_per_s: f64, updates_per_s: f64) {
        let point = self.scalars.take(f, steps_per_s, updates_per_s);
        if let Some(events) = &mut self.events {
            events.scalars(steps, &point);
        }
    }

    pub fn write_stats(&mut self, stats: &LearnerStats) -> Result<()> {
        if self.stats_file.is_none() {
            self.stats_file = Some(StatsFile::create(&self.stats_path)?);
        }
        self.stats_file
            .as_mut()
            .expect("created above")
            .write(stats)?;
        Ok(())
    }
}
