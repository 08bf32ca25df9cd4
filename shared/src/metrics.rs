//! Evaluation metrics of the paper: per-goal records and their aggregates SR, AE (mean and
//! standard deviation), SPL with the straight-line shortest path (what the authors logged) and SPL_RS with the
//! Reeds-Shepp shortest path to the goal position (free final heading, turning radius R_min), or to the goal pose
//! for pose goals. Pose goals also report the final heading error and the share of successes that ended stopped.

use serde::{Deserialize, Serialize};

use crate::env::StepOutcome;
use crate::error::Error;
use crate::reeds_shepp::{shortest_length, shortest_length_to_point};

/// A robot slower than this (m/s) at the end of a goal counts as stopped (`docs/pose.md`).
pub const STOPPED_SPEED: f64 = 0.05;

/// What one goal of an evaluation produced. Positions are in the episode frame, where the robot starts at the
/// origin with heading 0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub success: bool,
    /// Distance from the centre to the goal when the episode ended (m).
    pub final_distance: f64,
    /// Path length p_i driven, forward and reverse (m).
    pub path_length: f64,
    /// Straight-line start-goal distance l_i (m).
    pub straight_distance: f64,
    /// Shortest Reeds-Shepp path from the start pose to the goal position, any final heading (m); to the goal
    /// pose for a pose goal.
    pub reeds_shepp_distance: f64,
    pub steps: u32,
    pub goal: [f64; 2],
    /// A pose goal's heading (episode frame) and the heading error when the episode ended (rad).
    #[serde(default)]
    pub goal_heading: Option<f64>,
    #[serde(default)]
    pub final_heading_error: Option<f64>,
    /// The centre's speed when the episode ended (m/s).
    #[serde(default)]
    pub final_speed: f64,
    /// A step of the episode collided with an obstacle or a wall.
    #[serde(default)]
    pub collided: bool,
    /// Steps of the episode whose command the shield changed (`[shield]`).
    #[serde(default)]
    pub shielded_steps: u32,
}

impl EpisodeRecord {
    /// The record of a goal from the facts of its episode; `turning_radius` is R_min of the robot (m).
    pub fn new(
        success: bool,
        final_distance: f64,
        path_length: f64,
        goal: [f64; 2],
        steps: u32,
        turning_radius: f64,
    ) -> Self {
        Self {
            success,
            final_distance,
            path_length,
            straight_distance: goal[0].hypot(goal[1]),
            reeds_shepp_distance: shortest_length_to_point(goal[0], goal[1], turning_radius),
            steps,
            goal,
            goal_heading: None,
            final_heading_error: None,
            final_speed: 0.0,
            collided: false,
            shielded_steps: 0,
        }
    }

    /// This record for a pose goal of `heading` that ended `heading_error` off: the Reeds-Shepp length becomes
    /// the pose-to-pose one.
    pub fn with_pose(self, heading: f64, heading_error: f64, turning_radius: f64) -> Self {
        Self {
            reeds_shepp_distance: shortest_length(self.goal[0], self.goal[1], heading, turning_radius),
            goal_heading: Some(heading),
            final_heading_error: Some(heading_error),
            ..self
        }
    }

    /// The record of the step that ended an episode.
    pub fn from_final_step(last: &StepOutcome, turning_radius: f64) -> Self {
        let record = Self {
            final_speed: last.speed,
            collided: last.episode.collision_steps > 0,
            shielded_steps: last.episode.shielded_steps,
            ..Self::new(
                last.success,
                last.distance,
                last.episode.path_length,
                last.episode.goal,
                last.episode.steps,
                turning_radius,
            )
        };
        match last.episode.goal_heading {
            Some(heading) => record.with_pose(heading, last.heading_error, turning_radius),
            None => record,
        }
    }
}

/// One goal's contribution to SPL: `S * l / max(p, l)`. A successful goal with l = p = 0 counts 1.
pub fn spl_term(success: bool, shortest: f64, path_length: f64) -> f64 {
    if !success {
        return 0.0;
    }
    let longest = path_length.max(shortest);
    if longest > 0.0 {
        shortest / longest
    } else {
        1.0
    }
}

/// Aggregates over the goals of an evaluation setting.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub goals: usize,
    /// SR as a fraction in [0, 1] (the paper prints percent).
    pub success_rate: f64,
    /// AE: mean final distance to the goal over all goals (m).
    pub ae_mean: f64,
    /// Population standard deviation (numpy's default, ddof = 0) of the final distance (m).
    pub ae_std: f64,
    /// SPL with l_i the straight-line distance.
    pub spl: f64,
    /// SPL with l_i the Reeds-Shepp distance.
    pub spl_rs: f64,
    /// Pose goals: the mean absolute final heading error over all goals (rad).
    #[serde(default)]
    pub heading_error_mean: Option<f64>,
    /// The share of successes that ended with the robot stopped (|v| < [`STOPPED_SPEED`]); none without a
    /// success.
    #[serde(default)]
    pub stopped_share: Option<f64>,
    /// The share of goals whose episode collided at least once.
    #[serde(default)]
    pub collision_rate: f64,
    /// The share of all steps whose command the shield changed (0 without `[shield]`).
    #[serde(default)]
    pub shielded_share: f64,
}

/// The aggregates of a non-empty list of records.
pub fn summarise(records: &[EpisodeRecord]) -> Result<Summary, Error> {
    if records.is_empty() {
        return Err(Error::invalid(
            "episode records",
            "cannot summarise zero goals",
        ));
    }
    let n = records.len() as f64;
    let mean = |f: &dyn Fn(&EpisodeRecord) -> f64| records.iter().map(f).sum::<f64>() / n;
    let ae_mean = mean(&|r| r.final_distance);
    let ae_var = mean(&|r| (r.final_distance - ae_mean).powi(2));
    Ok(Summary {
        goals: records.len(),
        success_rate: mean(&|r| if r.success { 1.0 } else { 0.0 }),
        ae_mean,
        ae_std: ae_var.sqrt(),
        spl: mean(&|r| spl_term(r.success, r.straight_distance, r.path_length)),
        spl_rs: mean(&|r| spl_term(r.success, r.reeds_shepp_distance, r.path_length)),
        heading_error_mean: records
            .iter()
            .map(|r| r.final_heading_error.map(f64::abs))
            .sum::<Option<f64>>()
            .map(|sum| sum / n),
        stopped_share: {
            let successes = records.iter().filter(|r| r.success);
            let (count, stopped) = successes.fold((0usize, 0usize), |(c, s), r| {
                (c + 1, s + (r.final_speed < STOPPED_SPEED) as usize)
            });
            (count > 0).then(|| stopped as f64 / count as f64)
        },
        collision_rate: mean(&|r| if r.collided { 1.0 } else { 0.0 }),
        shielded_share: {
            let steps: u64 = records.iter().map(|r| r.steps as u64).sum();
            let shielded: u64 = records.iter().map(|r| r.shielded_steps as u64).sum();
            if steps > 0 { shielded as f64 / steps as f64 } else { 0.0 }
        },
    })
}

/// How the missed goals of a run ended: where a policy fails, at a glance. A goal that ran into the time limit
/// "near" the goal ended within twice the success radius (and, for a pose, within twice the heading threshold);
/// such a miss with the robot stopped is a fixed point of the controller, one still moving a slow approach or a
/// rocking. "Ended early" is an episode that stopped before the limit without success: it left the workspace, or
/// a collision ended it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Misses {
    pub missed: usize,
    pub near_stopped: usize,
    pub near_moving: usize,
    pub far: usize,
    pub ended_early: usize,
}

impl Misses {
    /// The misses among `records`, of a run at success radius `d_th`, heading threshold `heading_th` (none for a
    /// position goal) and time limit `limit` (control steps).
    pub fn of<'a>(
        records: impl IntoIterator<Item = &'a EpisodeRecord>,
        d_th: f64,
        heading_th: Option<f64>,
        limit: u32,
    ) -> Self {
        let mut m = Misses::default();
        for r in records.into_iter().filter(|r| !r.success) {
            m.missed += 1;
            let near_heading = match (heading_th, r.final_heading_error) {
                (Some(th), Some(e)) => e.abs() < 2.0 * th,
                _ => true,
            };
            if r.steps < limit {
                m.ended_early += 1;
            } else if r.final_distance < 2.0 * d_th && near_heading {
                if r.final_speed < STOPPED_SPEED {
                    m.near_stopped += 1;
                } else {
                    m.near_moving += 1;
                }
            } else {
                m.far += 1;
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r_min() -> f64 {
        0.25 / 0.347f64.tan()
    }

    fn record(
        success: bool,
        final_distance: f64,
        path_length: f64,
        straight: f64,
        rs: f64,
    ) -> EpisodeRecord {
        EpisodeRecord {
            success,
            final_distance,
            path_length,
            straight_distance: straight,
            reeds_shepp_distance: rs,
            steps: 1,
            goal: [straight, 0.0],
            goal_heading: None,
            final_heading_error: None,
            final_speed: 0.0,
            collided: false,
            shielded_steps: 0,
        }
    }

    #[test]
    fn pose_records_measure_the_pose_path_and_summaries_the_heading_and_the_stops() {
        // A goal 1 m ahead, turned half a circle: the pose path is longer than the point path (1 m).
        let point = EpisodeRecord::new(true, 0.05, 3.0, [1.0, 0.0], 100, r_min());
        assert!((point.reeds_shepp_distance - 1.0).abs() < 1e-6);
        let pose = point.with_pose(std::f64::consts::PI, -0.1, r_min());
        assert!(pose.reeds_shepp_distance > 2.0, "{}", pose.reeds_shepp_distance);
        let stopped = EpisodeRecord { final_speed: 0.01, ..pose };
        let moving = EpisodeRecord { final_speed: 0.2, final_heading_error: Some(0.3), ..pose };
        let failed = EpisodeRecord { success: false, final_speed: 0.0, final_heading_error: Some(-1.1), ..pose };
        let s = summarise(&[stopped, moving, failed]).unwrap();
        assert!((s.heading_error_mean.unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(s.stopped_share, Some(0.5), "one of the two successes stopped");
        let hit = EpisodeRecord { collided: true, ..stopped };
        assert_eq!(summarise(&[hit, stopped, moving, failed]).unwrap().collision_rate, 0.25);
        let s = summarise(&[point]).unwrap();
        assert_eq!(s.heading_error_mean, None, "a position goal has no heading error");
        assert_eq!(summarise(&[failed]).unwrap().stopped_share, None);
    }

    #[test]
    fn spl_terms() {
        assert_eq!(spl_term(true, 1.0, 2.0), 0.5);
        assert_eq!(
            spl_term(true, 1.0, 0.8),
            1.0,
            "a path shorter than l (within d_th) counts 1"
        );
        assert_eq!(spl_term(false, 1.0, 1.0), 0.0);
        assert_eq!(spl_term(true, 0.0, 0.0), 1.0);
    }

    #[test]
    fn summary_of_hand_made_episodes() {
        let records = [
            record(true, 0.1, 2.0, 1.0, 1.6),  // SPL 0.5, SPL_RS 0.8
            record(true, 0.05, 1.0, 1.0, 1.0), // 1, 1
            record(false, 0.9, 5.0, 2.0, 3.0), // 0, 0
            record(true, 0.15, 4.0, 1.0, 2.0), // 0.25, 0.5
        ];
        let s = summarise(&records).unwrap();
        assert_eq!(s.goals, 4);
        assert!((s.success_rate - 0.75).abs() < 1e-12);
        assert!((s.ae_mean - 0.3).abs() < 1e-12);
        let var: f64 = [0.1f64, 0.05, 0.9, 0.15]
            .iter()
            .map(|d| (d - 0.3).powi(2))
            .sum::<f64>()
            / 4.0;
        assert!((s.ae_std - var.sqrt()).abs() < 1e-12);
        assert!((s.spl - 1.75 / 4.0).abs() < 1e-12);
        assert!((s.spl_rs - 2.3 / 4.0).abs() < 1e-12);
        assert!(summarise(&[]).is_err());
    }

    #[test]
    fn record_computes_both_shortest_paths() {
        let ahead = EpisodeRecord::new(true, 0.1, 1.2, [1.0, 0.0], 40, r_min());
        assert!((ahead.straight_distance - 1.0).abs() < 1e-12);
        assert!((ahead.reeds_shepp_distance - 1.0).abs() < 1e-9);
        let side = EpisodeRecord::new(true, 0.1, 3.0, [0.0, 1.0], 200, r_min());
        assert!(side.reeds_shepp_distance > 1.05);
        let s = summarise(&[side]).unwrap();
        assert!(
            s.spl_rs > s.spl,
            "the kinematic shortest path makes a maneuver count as more efficient"
        );
    }

    #[test]
    fn misses_are_told_apart_by_where_and_how_they_ended() {
        let miss = |d: f64, heading: f64, speed: f64, steps: u32| EpisodeRecord {
            final_heading_error: Some(heading),
            final_speed: speed,
            steps,
            ..EpisodeRecord::new(false, d, 3.0, [1.0, 0.0], steps, r_min())
        };
        let hit = EpisodeRecord::new(true, 0.05, 1.2, [1.0, 0.0], 90, r_min());
        let records = [
            hit,
            miss(0.15, 0.3, 0.0, 800),  // near, stopped
            miss(0.12, -0.1, 0.2, 800), // near, rocking
            miss(0.12, 0.5, 0.0, 800),  // position near, heading not
            miss(0.9, 0.1, 0.0, 800),   // far
            miss(0.15, 0.1, 0.0, 120),  // ended early
        ];
        let m = Misses::of(&records, 0.10, Some(0.2), 800);
        assert_eq!(m, Misses { missed: 5, near_stopped: 1, near_moving: 1, far: 2, ended_early: 1 });
        // A position goal ignores the heading.
        let m = Misses::of(&records, 0.10, None, 800);
        assert_eq!((m.near_stopped, m.near_moving, m.far), (2, 1, 1));
    }
}
