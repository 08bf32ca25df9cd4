//! `sim-proc bench`: how many actions per second each backend steps, with one env and with N, through the full
//! env (action pipeline, plant, observation, reward), on the calling thread.
//!
//! Each case runs a few times and the median is printed, one machine-readable line per case:
//! `backend=<name> envs=<n> actions_per_s=<float> physics_steps_per_s=<float>` (physics steps only for rapier).
//! Actions are uniform in [-1, 1]^2 from a fixed seed, episodes reset as they end, so the figure includes resets.
//! A last line per backend gives the cost of a reset alone: `backend=<name> resets_per_s=<float>`.

use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::Error;
use shared::config::Backend;

use shared::robot::{CentreCommand, Plant, WheelTargets};

use crate::backend::AnyPlant;
use crate::env_pool::EnvPool;
use crate::sim_config::SimConfig;

/// What to measure.
#[derive(Clone, Debug)]
pub struct BenchPlan {
    pub backends: Vec<Backend>,
    /// Env counts to run, e.g. [1, 4].
    pub env_counts: Vec<usize>,
    /// Pool steps per run (each steps every env once).
    pub steps: usize,
    /// Runs per case; the median is reported.
    pub repeats: usize,
    /// Seed of the random actions.
    pub seed: u64,
}

/// The median of one case.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchResult {
    pub backend: Backend,
    pub envs: usize,
    pub actions_per_s: f64,
    /// Physics steps per second over all envs (rapier only).
    pub physics_steps_per_s: Option<f64>,
    /// Every run's figure, for the spread.
    pub runs: Vec<f64>,
}

impl BenchResult {
    /// The machine-readable line of this case.
    pub fn line(&self) -> String {
        let mut line = format!(
            "backend={} envs={} actions_per_s={:.1}",
            self.backend.name(),
            self.envs,
            self.actions_per_s
        );
        if let Some(physics) = self.physics_steps_per_s {
            line.push_str(&format!(" physics_steps_per_s={physics:.1}"));
        }
        let min = self.runs.iter().copied().fold(f64::MAX, f64::min);
        let max = self.runs.iter().copied().fold(f64::MIN, f64::max);
        line.push_str(&format!(
            " runs={} min={min:.1} max={max:.1}",
            self.runs.len()
        ));
        line
    }
}

/// Runs every case of the plan, calling `report` with each case's line as it finishes.
pub fn run(
    sim: &SimConfig,
    plan: &BenchPlan,
    mut report: impl FnMut(&str),
) -> Result<Vec<BenchResult>, Error> {
    if plan.steps == 0 || plan.repeats == 0 {
        return Err(Error::Invalid {
            what: "bench plan".into(),
            message: "--steps and --repeats must be >= 1".into(),
        });
    }
    let mut results = Vec::new();
    for &backend in &plan.backends {
        for &envs in &plan.env_counts {
            let result = run_case(sim, backend, envs, plan)?;
            report(&result.line());
            results.push(result);
        }
        let (_, resets_per_s) = measure_resets(sim, backend, plan)?;
        report(&format!(
            "backend={} resets_per_s={resets_per_s:.1}",
            backend.name()
        ));
    }
    Ok(results)
}

/// Resets per second of one plant (median of the plan's repeats), after a step so there is motion to undo.
pub fn measure_resets(
    sim: &SimConfig,
    backend: Backend,
    plan: &BenchPlan,
) -> Result<(Backend, f64), Error> {
    const RESETS: usize = 200;
    let mut plant = AnyPlant::new(backend, sim).map_err(|e| Error::Config {
        key: e.key.into(),
        message: format!("{} {}", e.value, e.reason),
    })?;
    let targets = WheelTargets {
        speed: [1.0; 4],
        steer: [0.1, 0.1, -0.1, -0.1],
    };
    let mut runs = Vec::with_capacity(plan.repeats);
    for _ in 0..plan.repeats {
        let mut elapsed = 0.0;
        for _ in 0..RESETS {
            plant.step(&CentreCommand::default(), &targets);
            let start = Instant::now();
            plant.reset();
            elapsed += start.elapsed().as_secs_f64();
        }
        runs.push(RESETS as f64 / elapsed);
    }
    Ok((backend, median(&runs)))
}

fn run_case(
    sim: &SimConfig,
    backend: Backend,
    envs: usize,
    plan: &BenchPlan,
) -> Result<BenchResult, Error> {
    let mut pool = EnvPool::new(sim, backend, envs)?;
    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed);
    let actions: Vec<[f32; 2]> = (0..plan.steps * envs)
        .map(|_| [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)])
        .collect();
    let mut obs = vec![Vec::new(); envs];
    let mut out = Vec::with_capacity(envs);
    let mut runs = Vec::with_capacity(plan.repeats);
    for _ in 0..plan.repeats {
        pool.reset(&mut obs);
        let start = Instant::now();
        for step in actions.chunks_exact(envs) {
            pool.step(step, &mut out).map_err(|e| e.source)?;
        }
        runs.push((plan.steps * envs) as f64 / start.elapsed().as_secs_f64());
    }
    let actions_per_s = median(&runs);
    let physics_steps_per_s = (backend == Backend::Rapier)
        .then_some(actions_per_s * sim.config.physics.steps_per_action as f64);
    Ok(BenchResult {
        backend,
        envs,
        actions_per_s,
        physics_steps_per_s,
        runs,
    })
}

/// Median of a non-empty list (mean of the middle two for an even count).
pub fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_lists() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
    }

    #[test]
    fn a_tiny_plan_prints_one_parsable_line_per_case() {
        let plan = BenchPlan {
            backends: vec![Backend::Kinematic, Backend::Rapier],
            env_counts: vec![1, 2],
            steps: 20,
            repeats: 3,
            seed: 1,
        };
        let mut lines = Vec::new();
        let results = run(&SimConfig::default(), &plan, |line| {
            lines.push(line.to_string())
        })
        .unwrap();
        assert_eq!(results.len(), 4);
        assert_eq!(lines.len(), 6, "{lines:?}");
        let (case_lines, reset_lines): (Vec<&String>, Vec<&String>) =
            lines.iter().partition(|l| l.contains(" envs="));
        assert_eq!(reset_lines.len(), 2);
        for line in reset_lines {
            let value: f64 = line.split_once("resets_per_s=").unwrap().1.parse().unwrap();
            assert!(value > 0.0, "{line}");
        }
        for (result, line) in results.iter().zip(case_lines) {
            assert!(result.actions_per_s > 0.0 && result.runs.len() == 3);
            let fields: Vec<&str> = line.split(' ').collect();
            assert_eq!(fields[0], format!("backend={}", result.backend.name()));
            assert_eq!(fields[1], format!("envs={}", result.envs));
            let value: f64 = fields[2]
                .strip_prefix("actions_per_s=")
                .unwrap()
                .parse()
                .unwrap();
            assert!(value > 0.0);
            assert_eq!(
                result.physics_steps_per_s.is_some(),
                result.backend == Backend::Rapier
            );
        }
    }
}
