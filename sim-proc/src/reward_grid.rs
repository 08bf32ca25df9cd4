//! `sim-proc reward-grid`: a reward sampled over a grid of goal offsets, as CSV, to plot the shapes of the
//! paper's fig. 3 and check a reward by eye.
//!
//! The robot sits at the origin with heading 0; each row is a goal offset (dx, dy) in the robot frame and the
//! reward at that offset, with d_th from the configuration. FastRLap's velocity and stuck terms need motion, so
//! for it only the position-dependent part (the success bonus) is printed.

use std::io::Write;

use anyhow::{Context, Result, bail};
use shared::config::Config;
use shared::rewards::{Reward, RewardConfig, RewardKind};

/// Most grid points accepted, so that a tiny step is an error rather than a runaway output.
pub const MAX_POINTS: usize = 10_000_000;

#[derive(Debug, Clone, clap::Args)]
pub struct RewardGridArgs {
    /// The reward. For fastrlap only the position-dependent part (success bonus when d < d_th) is printed; its
    /// velocity and stuck terms need motion.
    #[arg(long, value_enum)]
    pub reward: RewardKind,
    /// The grid covers [-H, H]^2 (m).
    #[arg(long = "half-size", value_name = "H", allow_negative_numbers = true)]
    pub half_size: f64,
    /// Grid spacing (m), > 0.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub step: f64,
}

/// Number of grid points along one axis: -H, -H + S, ... up to H (with a tolerance for rounding).
fn points_per_axis(half_size: f64, step: f64) -> Result<usize> {
    if !(step > 0.0 && step.is_finite()) {
        bail!("--step must be finite and > 0, got {step}");
    }
    if !(half_size >= 0.0 && half_size.is_finite()) {
        bail!("--half-size must be finite and >= 0, got {half_size}");
    }
    let n = (2.0 * half_size / step + 1e-9).floor() + 1.0;
    if n * n > MAX_POINTS as f64 {
        bail!(
            "--half-size {half_size} with --step {step} gives {n}^2 points, more than {MAX_POINTS}"
        );
    }
    Ok(n as usize)
}

/// Writes the CSV (header `dx,dy,reward`) of the reward `args.reward` with the constants of `config`.
pub fn write_grid(config: &Config, args: &RewardGridArgs, out: &mut impl Write) -> Result<()> {
    let n = points_per_axis(args.half_size, args.step)?;
    let reward = Reward::new(&RewardConfig {
        name: args.reward,
        ..config.reward.clone()
    });
    let d_th = config.task.d_th;
    writeln!(out, "dx,dy,reward")?;
    for i in 0..n {
        let dx = -args.half_size + i as f64 * args.step;
        for j in 0..n {
            let dy = -args.half_size + j as f64 * args.step;
            writeln!(out, "{dx},{dy},{}", reward.position_part(dx, dy, d_th))?;
        }
    }
    out.flush().context("writing the grid")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(reward: &str, half_size: f64, step: f64) -> RewardGridArgs {
        RewardGridArgs {
            reward: RewardKind::from_name(reward).unwrap(),
            half_size,
            step,
        }
    }

    fn grid(a: &RewardGridArgs) -> Result<Vec<(f64, f64, f64)>> {
        let mut buf = Vec::new();
        write_grid(&Config::default(), a, &mut buf)?;
        let text = String::from_utf8(buf).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some("dx,dy,reward"));
        Ok(lines
            .map(|l| {
                let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
                (v[0], v[1], v[2])
            })
            .collect())
    }

    #[test]
    fn euclid_grid_has_the_right_points_and_values() {
        let rows = grid(&args("euclid", 1.0, 0.5)).unwrap();
        assert_eq!(rows.len(), 25);
        assert_eq!(rows[0], (-1.0, -1.0, -(2f64.sqrt())));
        assert!(rows.contains(&(0.0, 0.0, -0.0)) || rows.contains(&(0.0, 0.0, 0.0)));
        for (dx, dy, r) in rows {
            assert!((r + dx.hypot(dy)).abs() < 1e-12);
        }
    }

    #[test]
    fn fastrlap_prints_the_success_bonus_only() {
        let rows = grid(&args("fastrlap", 0.2, 0.1)).unwrap();
        for (dx, dy, r) in rows {
            let want = if dx.hypot(dy) < 0.15 { 100.0 } else { 0.0 };
            assert_eq!(r, want, "({dx}, {dy})");
        }
    }

    #[test]
    fn bad_arguments_are_errors_naming_them() {
        let e = grid(&args("euclid", 1.0, 0.0)).unwrap_err().to_string();
        assert!(e.contains("--step"), "{e}");
        let e = grid(&args("euclid", 1.0, -0.1)).unwrap_err().to_string();
        assert!(e.contains("--step"), "{e}");
        let e = grid(&args("euclid", f64::NAN, 0.1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("--half-size"), "{e}");
        let e = grid(&args("euclid", 100.0, 1e-4)).unwrap_err().to_string();
        assert!(e.contains("more than"), "{e}");
        #[derive(Debug, clap::Parser)]
        struct Cli {
            #[command(flatten)]
            grid: RewardGridArgs,
        }
        let e = <Cli as clap::Parser>::try_parse_from([
            "reward-grid",
            "--reward",
            "hourglass",
            "--half-size",
            "1",
            "--step",
            "0.5",
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains("hourglass") && e.contains("hs, es"), "{e}");
    }
}
