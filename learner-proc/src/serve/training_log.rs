//! The training log of a pipeline run: finished episodes as the simulator reports them, summarised over a
//! sliding window and appended to the run directory's CSV every `pipeline.log_interval_episodes` episodes
//! (SPEC §5: mean return and success rate over the last 100 episodes, every 10 episodes).

use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use shared::protocol::EpisodeRecord;

/// File name of the training log in the run directory.
pub const CSV_NAME: &str = "training.csv";

/// What the window keeps of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeSummary {
    pub episode_return: f64,
    pub success: bool,
    pub steps: u64,
    pub final_distance: f64,
}

impl From<&EpisodeRecord> for EpisodeSummary {
    fn from(r: &EpisodeRecord) -> Self {
        Self {
            episode_return: r.episode_return,
            success: r.is_success(),
            steps: r.steps,
            final_distance: r.final_distance,
        }
    }
}

/// Figures over the window.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WindowFigures {
    pub episodes: usize,
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    pub mean_final_distance: f64,
}

/// The sliding window and the CSV it feeds.
pub struct TrainingLog {
    path: PathBuf,
    window: VecDeque<EpisodeSummary>,
    window_len: usize,
    interval: u64,
    /// Episodes finished in the whole run.
    pub episodes: u64,
}

impl TrainingLog {
    /// Opens `<run_dir>/training.csv`, writing its header when the file is new (a resumed run appends).
    pub fn open(run_dir: &Path, window_len: u32, interval: u32) -> Result<Self> {
        let path = run_dir.join(CSV_NAME);
        if !path.exists() {
            let w = window_len;
            std::fs::write(
                &path,
                format!(
                    "episode,env_steps,success_rate_{w},mean_return_{w},mean_length_{w},\
                     mean_final_distance_{w},updates,wall_s\n"
                ),
            )
            .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(Self {
            path,
            window: VecDeque::new(),
            window_len: window_len.max(1) as usize,
            interval: interval.max(1) as u64,
            episodes: 0,
        })
    }

    /// Adds a finished episode; every `interval` episodes appends a CSV row.
    pub fn record(
        &mut self,
        episode: EpisodeSummary,
        env_steps: u64,
        updates: u64,
        wall_s: f64,
    ) -> Result<()> {
        self.episodes += 1;
        self.window.push_back(episode);
        while self.window.len() > self.window_len {
            self.window.pop_front();
        }
        if self.episodes.is_multiple_of(self.interval) {
            let f = self.figures();
            let mut file = std::fs::OpenOptions::new()
                .append(true)
                .open(&self.path)
                .with_context(|| format!("cannot append to {}", self.path.display()))?;
            writeln!(
                file,
                "{},{},{:.4},{:.4},{:.2},{:.4},{},{:.2}",
                self.episodes,
                env_steps,
                f.success_rate,
                f.mean_return,
                f.mean_length,
                f.mean_final_distance,
                updates,
                wall_s
            )
            .with_context(|| format!("cannot append to {}", self.path.display()))?;
        }
        Ok(())
    }

    pub fn figures(&self) -> WindowFigures {
        let mut f = WindowFigures::default();
        for e in &self.window {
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

    /// The window, oldest first (for checkpoints).
    pub fn window(&self) -> impl Iterator<Item = &EpisodeSummary> {
        self.window.iter()
    }

    /// Puts back a saved window and episode count (resume).
    pub fn restore(&mut self, episodes: u64, window: Vec<EpisodeSummary>) {
        self.episodes = episodes;
        self.window = window.into();
        while self.window.len() > self.window_len {
            self.window.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_every_interval_over_the_window() {
        let dir = std::env::temp_dir().join(format!("mnv-trainlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut log = TrainingLog::open(&dir, 3, 2).unwrap();
        for i in 0..5u64 {
            let e = EpisodeSummary {
                episode_return: -(i as f64),
                success: i % 2 == 0,
                steps: 10 * (i + 1),
                final_distance: 0.1,
            };
            log.record(e, 100 * (i + 1), 7 * i, 1.5).unwrap();
        }
        let text = std::fs::read_to_string(dir.join(CSV_NAME)).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(
            lines[0].starts_with("episode,env_steps,success_rate_3,mean_return_3,"),
            "{}",
            lines[0]
        );
        assert_eq!(lines.len(), 3, "{text}");
        // After 4 episodes the window holds episodes 1..=3: returns -1, -2, -3; successes 0, 1, 0.
        assert!(
            lines[2].starts_with("4,400,0.3333,-2.0000,"),
            "{}",
            lines[2]
        );
        let f = log.figures();
        assert_eq!(f.episodes, 3);
        assert!((f.mean_return + 3.0).abs() < 1e-12);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
