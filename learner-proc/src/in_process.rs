//! The serial in-process driver of `learner-proc train --in-process`: the loop of `train_loop` on the kinematic
//! env (env seed `task.seed`, the env's own goals), for the same configuration as the pipeline, which it is
//! measured against; also what the reward study trains its rows with. It logs and checkpoints as the pipeline's
//! learner does: `training.csv`, TensorBoard events, a checkpoint every `pipeline.checkpoint_interval` env steps
//! (at the next episode start) and at a stop signal, and `--resume` continues from it bit for bit. The policy
//! file is written only at the end, so its presence says the run is complete.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use protocol::signals::StopSignal;
use shared::config::Config;
use shared::console;
use shared::env::Env;
use shared::robot::KinematicPlant;

use crate::agent::Agent;
use crate::any_agent::AnyAgent;
use crate::checkpoint::Checkpoint;
use crate::core::{Episode, load_window};
use crate::serve::progress::{TrainingClock, format_duration};
use crate::serve::training_log::TrainingLog;
use crate::serve::{CHECKPOINT_NAME, POLICY_NAME};
use crate::tensorboard::{EventWriter, RunScalars};
use crate::train_loop::{GoalSource, LoopSettings, TrainLoop};

pub fn run(
    config: &Config,
    run_dir: &Path,
    resume: bool,
    progress_interval_s: f64,
) -> Result<Option<StopSignal>> {
    crate::memory::check(config)?;
    let env = Env::new(KinematicPlant::new(config.robot), config, config.task.seed)?;
    let agent = AnyAgent::from_config(config)?;
    let checkpoint_path = run_dir.join(CHECKPOINT_NAME);
    let mut log = TrainingLog::open(
        run_dir,
        config.pipeline.log_window_episodes,
        config.pipeline.log_interval_episodes,
    )?;
    let mut run = if resume {
        let run = TrainLoop::resume(env, agent, config, GoalSource::Env, &checkpoint_path)
            .with_context(|| format!("resuming from {}", checkpoint_path.display()))?;
        let ck = Checkpoint::read(&checkpoint_path)?;
        log.restore(run.episodes(), load_window(&ck, "loop/window/", "length")?)?;
        console::message(&format!(
            "learner-proc: resumed from {}: {} env steps, {} episodes, {} of training",
            checkpoint_path.display(),
            run.steps(),
            run.episodes(),
            format_duration(run.training_seconds)
        ));
        run
    } else {
        TrainLoop::new(env, agent, LoopSettings::from_config(config), GoalSource::Env)?
    };
    let total = config.learner.total_steps;
    let interval = config.pipeline.checkpoint_interval.max(1);
    let mut next_checkpoint = (run.steps() / interval + 1) * interval;
    let mut clock = TrainingClock::start();
    clock.carry_on_from(run.training_seconds);
    let progress_interval = Duration::from_secs_f64(progress_interval_s.max(0.1));
    let mut last_progress = (Instant::now(), run.steps(), run.agent().n_updates());
    let mut events = EventWriter::create(run_dir, 0);
    let mut scalars = RunScalars::default();
    let mut bar_rate = console::Rate::new();
    // One point of the TensorBoard curves at every progress line and at the end, with the rates since the
    // previous one.
    let point = |events: &mut EventWriter,
                 scalars: &mut RunScalars,
                 run: &TrainLoop<_, AnyAgent>,
                 log: &TrainingLog,
                 last: (Instant, u64, u64)| {
        let dt = last.0.elapsed().as_secs_f64().max(1e-9);
        let (steps, updates) = (run.steps(), run.agent().n_updates());
        let values = scalars.take(
            &log.figures(),
            (steps - last.1) as f64 / dt,
            (updates - last.2) as f64 / dt,
        );
        events.scalars(steps, &values);
    };
    while run.steps() < total {
        // Checkpoints are taken between episodes: at the first episode start after each interval, and after a
        // stop signal (within an episode's length; the policy file stays unwritten, as for a run not done).
        if run.at_episode_start() {
            if let Some(signal) = protocol::signals::stop_requested() {
                run.training_seconds = clock.seconds();
                run.save_checkpoint(&checkpoint_path, config, true)?;
                console::clear();
                console::message(&format!(
                    "learner-proc: stopped by {} at {} env steps; checkpoint written to {}; continue with \
                     --resume {}",
                    signal.name(),
                    run.steps(),
                    checkpoint_path.display(),
                    run_dir.display()
                ));
                return Ok(Some(signal));
            }
            if run.steps() >= next_checkpoint {
                run.training_seconds = clock.seconds();
                run.save_checkpoint(&checkpoint_path, config, true)?;
                next_checkpoint = (run.steps() / interval + 1) * interval;
            }
        }
        let report = run.step()?;
        // The loop reports the last gradient step of each env step: every one at `learner.utd = 1`.
        if let Some(stats) = &report.update {
            scalars.add(stats);
        }
        if let Some(e) = report.episode_finished {
            log.record(e.summary(), run.steps(), run.agent().n_updates(), clock.seconds())?;
        }
        if last_progress.0.elapsed() >= progress_interval {
            point(&mut events, &mut scalars, &run, &log, last_progress);
            let steps_per_s =
                (run.steps() - last_progress.1) as f64 / last_progress.0.elapsed().as_secs_f64();
            let f = log.figures();
            let eta =
                format_duration(total.saturating_sub(run.steps()) as f64 / steps_per_s.max(1e-9));
            console::line(&format!(
                "progress: env_steps {}/{total} ({:.1}%) episodes {} success_{w} {:.2} mean_return_{w} {:.1} \
                 | {steps_per_s:.1} env steps/s | elapsed {} ETA {eta}",
                run.steps(),
                100.0 * run.steps() as f64 / total.max(1) as f64,
                log.episodes,
                f.success_rate,
                f.mean_return,
                format_duration(clock.seconds()),
                w = config.pipeline.log_window_episodes,
            ));
            last_progress = (Instant::now(), run.steps(), run.agent().n_updates());
        }
        if console::bar_due() {
            let f = log.figures();
            let success_rate = (f.episodes > 0).then_some(f.success_rate);
            console::training_bar(&mut bar_rate, run.steps(), total, success_rate);
        }
    }
    console::clear();
    point(&mut events, &mut scalars, &run, &log, last_progress);
    // The run's training time, across resumes (as training.csv's wall_s), not this process's alone.
    let wall = clock.seconds();
    let updates = run.agent().n_updates();
    let updates_per_s = run.core().updates_per_s();
    crate::export::export_agent(&run_dir.join(POLICY_NAME), run.agent(), &config.robot)?;
    println!(
        "in-process loop: {} env steps, {updates} updates in {wall:.2} s; updates_per_s={updates_per_s:.2} \
         (from the first update on), {:.3} ms per update in sampling and the update itself; window success {:.2}",
        run.steps(),
        1e3 * run.core().update_time().as_secs_f64() / updates.max(1) as f64,
        run.summary().success_rate
    );
    Ok(None)
}
