//! The clocks of a pipeline run: its wall time across resumes, when the next checkpoint and progress line are
//! due, and the rates since the previous line. Kept apart so the driver's checkpoint stage asks whether
//! something is due without holding instants itself.

use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use shared::config::Config;
use shared::console;

use super::training_log::{TrainingLog, WindowFigures};

/// A run's training clock: the seconds of training before this process (from the checkpoint it resumed) plus
/// those since it started. The pipeline's learner and the in-process loop keep their runs' time with it.
#[derive(Clone, Copy, Debug)]
pub struct TrainingClock {
    started: Instant,
    before_s: f64,
}

impl TrainingClock {
    pub fn start() -> Self {
        Self {
            started: Instant::now(),
            before_s: 0.0,
        }
    }

    /// Goes on from a checkpoint's `before_s` seconds of training.
    pub fn carry_on_from(&mut self, before_s: f64) {
        self.before_s = before_s;
    }

    pub fn seconds(&self) -> f64 {
        self.before_s + self.started.elapsed().as_secs_f64()
    }
}

/// How long this process served its peers, from the first budget granted to its last update, and how much of
/// that it waited with no update owed (see `LearnerStats::waiting_s`).
#[derive(Clone, Copy, Debug, Default)]
pub struct ServingTime {
    started: Option<Instant>,
    last_update: Option<Instant>,
    waiting: Duration,
}

impl ServingTime {
    pub fn start(&mut self) {
        self.started = Some(Instant::now());
    }

    pub fn updated(&mut self) {
        self.last_update = Some(Instant::now());
    }

    pub fn waited(&mut self, wait: Duration) {
        if self.started.is_some() {
            self.waiting += wait;
        }
    }

    /// (serving, waiting) in seconds; zero before the first update.
    pub fn seconds(&self) -> (f64, f64) {
        match (self.started, self.last_update) {
            (Some(start), Some(last)) if last > start => {
                let serving = (last - start).as_secs_f64();
                (serving, self.waiting.as_secs_f64().min(serving))
            }
            _ => (0.0, 0.0),
        }
    }
}

pub struct Progress {
    clock: TrainingClock,
    total_steps: u64,
    window_episodes: u32,
    checkpoint_interval: u64,
    last_checkpoint_steps: u64,
    interval: Duration,
    last_line: Instant,
    /// When the previous line was shown, at which env steps and updates: the rates count from it.
    mark: (Instant, u64, u64),
    /// Env steps per second for the progress bar.
    bar_rate: console::Rate,
}

/// The figures of one progress line, and its rates for the TensorBoard point of the same moment.
pub struct ProgressLine {
    pub text: String,
    pub steps_per_s: f64,
    pub updates_per_s: f64,
}

impl Progress {
    pub fn new(config: &Config, interval_s: f64) -> Result<Self> {
        if !(interval_s.is_finite() && interval_s > 0.0) {
            bail!("--progress-interval-s {interval_s} must be a positive number of seconds");
        }
        let now = Instant::now();
        Ok(Self {
            clock: TrainingClock::start(),
            total_steps: config.learner.total_steps,
            window_episodes: config.pipeline.log_window_episodes,
            checkpoint_interval: config.pipeline.checkpoint_interval,
            last_checkpoint_steps: 0,
            interval: Duration::from_secs_f64(interval_s),
            last_line: now,
            mark: (now, 0, 0),
            bar_rate: console::Rate::new(),
        })
    }

    /// Continues a checkpoint's run: its wall time, and the first rates after it count from its
    /// figures, not from zero.
    pub fn resume(&mut self, wall_s: f64, steps: u64, updates: u64) {
        self.clock.carry_on_from(wall_s);
        self.last_checkpoint_steps = steps;
        self.mark = (Instant::now(), steps, updates);
    }

    pub fn wall_s(&self) -> f64 {
        self.clock.seconds()
    }

    pub fn checkpoint_due(&self, steps: u64) -> bool {
        steps >= self.last_checkpoint_steps + self.checkpoint_interval
    }

    pub fn checkpointed(&mut self, steps: u64) {
        self.last_checkpoint_steps = steps;
    }

    /// True once per progress interval (the interval counts from here).
    pub fn line_due(&mut self) -> bool {
        if self.last_line.elapsed() < self.interval {
            return false;
        }
        self.last_line = Instant::now();
        true
    }

    /// Redraws the bar when the terminal shows one and it is due.
    pub fn bar(&mut self, steps: u64, log: &TrainingLog) {
        if console::bar_due() {
            let f = log.figures();
            let success_rate = (f.episodes > 0).then_some(f.success_rate);
            console::training_bar(&mut self.bar_rate, steps, self.total_steps, success_rate);
        }
    }

    /// The progress line at `steps` and `updates`, with the rates since the previous one (counted from here).
    pub fn line(
        &mut self,
        steps: u64,
        updates: u64,
        episodes: u64,
        f: &WindowFigures,
    ) -> ProgressLine {
        let (t0, steps0, updates0) = self.mark;
        let dt = t0.elapsed().as_secs_f64().max(1e-9);
        let steps_per_s = (steps - steps0) as f64 / dt;
        let updates_per_s = (updates - updates0) as f64 / dt;
        self.mark = (Instant::now(), steps, updates);
        let total = self.total_steps;
        let eta = if steps_per_s > 0.0 {
            format_duration(total.saturating_sub(steps) as f64 / steps_per_s)
        } else {
            "?".into()
        };
        let text = format!(
            "progress: env_steps {steps}/{total} ({:.1}%) episodes {episodes} success_{w} {:.2} mean_return_{w} {:.1} \
             | {steps_per_s:.1} env steps/s {updates_per_s:.1} updates/s | elapsed {} ETA {eta}",
            100.0 * steps as f64 / total.max(1) as f64,
            f.success_rate,
            f.mean_return,
            format_duration(self.wall_s()),
            w = self.window_episodes,
        );
        ProgressLine {
            text,
            steps_per_s,
            updates_per_s,
        }
    }
}

/// `1h02m`, `3m05s`, `12s`.
pub fn format_duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match (s / 3600, (s % 3600) / 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, min, sec) => format!("{min}m{sec:02}s"),
        (h, min, _) => format!("{h}h{min:02}m"),
    }
}
