//! The training log of a pipeline run: finished episodes as the simulator reports them, summarised over a
//! sliding window and appended to the run directory's CSV every `pipeline.log_interval_episodes` episodes
//! (the paper's log: mean return and success rate over the last 100 episodes, every 10 episodes).
//!
//! A resumed run continues the file where its checkpoint stood: the rows written after the checkpoint (by a
//! run killed before its next one) are cut off first, because the resumed run writes those episode numbers
//! again, with other values. A row belongs to the checkpoint when its episode count is at most the count the
//! checkpoint saved (`learner/counters`): rows are written in episode order, at the moment that count is
//! reached, so exactly those rows existed when the checkpoint was taken. A torn last line (a kill during the
//! write) goes too.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use protocol::FinishedEpisodeRecord;

use crate::core::EpisodeWindow;
pub use crate::core::{EpisodeSummary, WindowFigures};

/// File name of the training log in the run directory.
pub const CSV_NAME: &str = "training.csv";

impl From<&FinishedEpisodeRecord> for EpisodeSummary {
    fn from(r: &FinishedEpisodeRecord) -> Self {
        Self {
            episode_return: r.episode_return,
            success: r.is_success(),
            steps: r.steps,
            final_distance: r.final_distance,
        }
    }
}

/// The sliding window and the CSV it feeds.
pub struct TrainingLog {
    path: PathBuf,
    window: EpisodeWindow<EpisodeSummary>,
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
            window: EpisodeWindow::new(window_len.max(1) as usize),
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
        self.window.push(episode);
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
        self.window.figures()
    }

    /// The window, oldest first (for checkpoints).
    pub fn window(&self) -> &EpisodeWindow<EpisodeSummary> {
        &self.window
    }

    /// Puts back a saved window and episode count (resume), and cuts the CSV back to the rows of the first
    /// `episodes` episodes (see the module doc).
    pub fn restore(&mut self, episodes: u64, window: Vec<EpisodeSummary>) -> Result<()> {
        let dropped = cut_back(&self.path, episodes)?;
        if dropped > 0 {
            shared::console::message(&format!(
                "learner-proc: {} cut back to episode {episodes}, the checkpoint's: {dropped} row(s) written after \
                 it removed (the resumed run writes them again)",
                self.path.display()
            ));
        }
        self.episodes = episodes;
        self.window.restore(window);
        Ok(())
    }
}

/// Truncates the CSV at `path` after its last complete row of episode `episodes` or earlier; returns the rows
/// (or torn line) removed.
fn cut_back(path: &Path, episodes: u64) -> Result<usize> {
    let text = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let header_end = text.iter().position(|&b| b == b'\n').map_or(text.len(), |i| i + 1);
    let mut keep = header_end;
    let mut dropped = 0;
    for line in text[header_end..].split_inclusive(|&b| b == b'\n') {
        let complete = line.ends_with(b"\n");
        let episode = std::str::from_utf8(line)
            .ok()
            .and_then(|l| l.split(',').next())
            .and_then(|e| e.trim().parse::<u64>().ok());
        match episode {
            Some(e) if complete && e <= episodes && dropped == 0 => keep += line.len(),
            _ => dropped += 1,
        }
    }
    if keep < text.len() {
        let file = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .and_then(|f| f.set_len(keep as u64).and_then(|()| f.sync_all()));
        file.with_context(|| format!("cannot cut {} back to the checkpoint", path.display()))?;
    }
    Ok(dropped)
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

    #[test]
    fn a_resume_cuts_the_rows_after_its_checkpoint_and_a_torn_line() {
        let dir = std::env::temp_dir().join(format!("mnv-trainlog-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(CSV_NAME);
        let header = "episode,env_steps,x\n";
        std::fs::write(&path, format!("{header}10,100,a\n20,200,b\n30,300,c\n40,4")).unwrap();
        let mut log = TrainingLog::open(&dir, 100, 10).unwrap();
        log.restore(25, Vec::new()).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), format!("{header}10,100,a\n20,200,b\n"));
        // The resumed run's next row follows the checkpoint's.
        for _ in 0..5 {
            log.record(EpisodeSummary { episode_return: 0.0, success: false, steps: 1, final_distance: 0.0 }, 7, 0, 0.0)
                .unwrap();
        }
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("20,200,b\n30,7,0.0000,") && text.ends_with('\n'), "{text}");
        // Nothing to cut: the file stays as it is.
        assert_eq!(cut_back(&path, 30).unwrap(), 0);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
