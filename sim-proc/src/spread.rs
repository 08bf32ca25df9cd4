//! Spread over training seeds, and whether a difference between two rows of a study is established.
//!
//! A row trained with one seed is one draw; a reviewer asks how much a second draw would differ. Two sources of
//! chance sit in every success rate of the study: the training seed (which policy came out) and the evaluation
//! goals (which goals that policy met). [`bootstrap_replicates`] resamples both, hierarchically: training seeds
//! with replacement, then each drawn seed's goals with replacement (a binomial draw from its own success count,
//! which is the same thing for a success rate). A difference between two rows is established when the central
//! 95 % of the replicated differences excludes zero ([`compare`]). With three seeds a row has only ten distinct
//! resamples of its seeds, so the interval is coarse and a seed that fails shows up as a wide interval, not as a
//! narrow one around a lucky mean.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Mean, standard deviation (n - 1; zero for one value), worst and best over training seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub values: Vec<f64>,
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    pub fn of(values: &[f64]) -> Spread {
        assert!(!values.is_empty(), "a spread needs at least one value");
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let std = if values.len() > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Spread {
            values: values.to_vec(),
            mean,
            std,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// One evaluation run's outcome: goals and the successes among them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    pub goals: usize,
    pub successes: usize,
}

impl Outcome {
    /// From a run's summary; the success count is recovered from the rate it was computed from.
    pub fn of_rate(goals: usize, success_rate: f64) -> Outcome {
        Outcome {
            goals,
            successes: (success_rate * goals as f64).round() as usize,
        }
    }

    fn rate(self) -> f64 {
        if self.goals == 0 { 0.0 } else { self.successes as f64 / self.goals as f64 }
    }

    /// The same number of goals drawn again: each a success with the measured rate (a binomial draw).
    fn resampled(self, rng: &mut ChaCha8Rng) -> Outcome {
        let p = self.rate();
        Outcome {
            goals: self.goals,
            successes: (0..self.goals).filter(|_| unit(rng) < p).count(),
        }
    }
}

/// A row's metric: per training seed, the runs whose success rates it averages (e.g. the three columns of table
/// III at one radius). The metric of a seed is the mean of its runs' rates; the row's is the mean over seeds.
pub type RowOutcomes = Vec<Vec<Outcome>>;

/// The row's metric, as measured.
pub fn metric(row: &RowOutcomes) -> f64 {
    row.iter().map(|runs| seed_metric(runs.iter().map(|o| o.rate()))).sum::<f64>() / row.len() as f64
}

fn seed_metric(rates: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = rates.fold((0.0, 0usize), |(s, n), r| (s + r, n + 1));
    sum / n as f64
}

fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// `replicates` bootstrap replicates of the row's metric: seeds drawn with replacement, then each drawn seed's
/// goals (per run) drawn with replacement.
pub fn bootstrap_replicates(row: &RowOutcomes, replicates: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let seeds = row.len();
    (0..replicates)
        .map(|_| {
            let mut total = 0.0;
            for _ in 0..seeds {
                let runs = &row[(rng.next_u64() % seeds as u64) as usize];
                total += seed_metric(runs.iter().map(|o| o.resampled(rng).rate()));
            }
            total / seeds as f64
        })
        .collect()
}

/// The difference of two rows' metrics with its 95 % bootstrap interval.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Difference {
    /// metric(a) - metric(b), as measured.
    pub difference: f64,
    pub low: f64,
    pub high: f64,
}

impl Difference {
    /// The interval excludes zero.
    pub fn established(&self) -> bool {
        self.low > 0.0 || self.high < 0.0
    }
}

/// Compares two rows from their replicates (independent draws, as made by [`bootstrap_replicates`]).
pub fn compare(a: &RowOutcomes, a_replicates: &[f64], b: &RowOutcomes, b_replicates: &[f64]) -> Difference {
    assert_eq!(a_replicates.len(), b_replicates.len(), "replicate counts differ");
    let mut d: Vec<f64> = a_replicates.iter().zip(b_replicates).map(|(x, y)| x - y).collect();
    d.sort_by(f64::total_cmp);
    let at = |q: f64| d[((q * (d.len() - 1) as f64).round() as usize).min(d.len() - 1)];
    Difference {
        difference: metric(a) - metric(b),
        low: at(0.025),
        high: at(0.975),
    }
}

/// The generator every study table uses, so that its intervals are the same on every rerun.
pub fn study_rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(0x5eed_5eed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spread_is_the_sample_statistics() {
        let s = Spread::of(&[0.9, 0.95, 1.0]);
        assert!((s.mean - 0.95).abs() < 1e-12);
        assert!((s.std - 0.05).abs() < 1e-12);
        assert_eq!((s.min, s.max), (0.9, 1.0));
        assert_eq!(Spread::of(&[0.5]).std, 0.0);
    }

    fn row(rates: &[f64], goals: usize) -> RowOutcomes {
        rates.iter().map(|&r| vec![Outcome::of_rate(goals, r)]).collect()
    }

    #[test]
    fn the_replicates_centre_on_the_measured_metric() {
        let r = row(&[0.8, 0.9, 1.0], 500);
        let reps = bootstrap_replicates(&r, 2000, &mut study_rng());
        let mean = reps.iter().sum::<f64>() / reps.len() as f64;
        assert!((metric(&r) - 0.9).abs() < 1e-12);
        assert!((mean - 0.9).abs() < 0.01, "{mean}");
        // Seeds 0.8 / 1.0 drawn three times are the extremes a replicate can reach (plus goal noise).
        assert!(reps.iter().all(|&x| (0.75..=1.0).contains(&x)));
    }

    #[test]
    fn a_gap_far_beyond_both_spreads_is_established_and_a_small_one_is_not() {
        let mut rng = study_rng();
        let good = row(&[0.97, 0.98, 0.96], 600);
        let bad = row(&[0.60, 0.62, 0.58], 600);
        let close = row(&[0.96, 0.99, 0.95], 600);
        let (g, b, c) = (
            bootstrap_replicates(&good, 1000, &mut rng),
            bootstrap_replicates(&bad, 1000, &mut rng),
            bootstrap_replicates(&close, 1000, &mut rng),
        );
        let far = compare(&good, &g, &bad, &b);
        assert!(far.established() && far.low > 0.3, "{far:?}");
        let near = compare(&good, &g, &close, &c);
        assert!(!near.established(), "{near:?}");
        assert!(near.low < near.difference && near.difference < near.high);
        let reversed = compare(&bad, &b, &good, &g);
        assert!(reversed.established() && reversed.high < -0.3, "{reversed:?}");
    }

    #[test]
    fn one_failed_seed_widens_the_interval_so_that_a_gap_is_not_established() {
        let mut rng = study_rng();
        // Means 0.92 and 0.97, but one of the three seeds of the first row failed.
        let steady = row(&[0.97, 0.97, 0.97], 600);
        let one_failed = row(&[0.99, 0.99, 0.78], 600);
        let (s, f) = (
            bootstrap_replicates(&steady, 1000, &mut rng),
            bootstrap_replicates(&one_failed, 1000, &mut rng),
        );
        let d = compare(&steady, &s, &one_failed, &f);
        assert!(d.difference > 0.0 && !d.established(), "{d:?}");
    }
}
