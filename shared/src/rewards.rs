//! The nine reward functions of the paper and its baselines (SPEC section 3), chosen by name.
//!
//! Each is a pure function of the goal offset in the robot's current frame (dx, dy = goal minus robot centre,
//! d = |(dx, dy)|, theta = atan2(dy, dx)) and its constants, except FastRLap, which also needs the velocity and a
//! short history of positions: [`FastRlapState`] holds that history. [`Reward`] binds a chosen function to its
//! constants and state for an env.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::Error;

/// Which reward function an env computes: `reward.name` of the config, and a command-line value (by the same
/// names, in configs, policy files and on the command line alike).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RewardKind {
    Hs,
    Es,
    Ch,
    Cl,
    Euclid,
    Exp,
    Car,
    #[value(name = "fastrlap")]
    FastRlap,
    Sparse,
}

impl RewardKind {
    /// Every valid name, in the order of SPEC section 3.
    pub const NAMES: [&'static str; 9] = [
        "hs", "es", "ch", "cl", "euclid", "exp", "car", "fastrlap", "sparse",
    ];
    const ALL: [RewardKind; 9] = [
        RewardKind::Hs,
        RewardKind::Es,
        RewardKind::Ch,
        RewardKind::Cl,
        RewardKind::Euclid,
        RewardKind::Exp,
        RewardKind::Car,
        RewardKind::FastRlap,
        RewardKind::Sparse,
    ];

    /// The reward of a name; an unknown name is an error listing the valid ones.
    pub fn from_name(name: &str) -> Result<Self, Error> {
        Self::NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| Self::ALL[i])
            .ok_or_else(|| Error::UnknownReward {
                name: name.to_string(),
                valid: Self::NAMES.join(", "),
            })
    }

    pub fn name(self) -> &'static str {
        Self::NAMES[Self::ALL
            .iter()
            .position(|k| *k == self)
            .expect("every kind is listed")]
    }
}

// By name, and through [`RewardKind::from_name`] so that a config with an unknown name gets its error (with
// the valid names) rather than serde's.
impl Serialize for RewardKind {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for RewardKind {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        Self::from_name(&name).map_err(serde::de::Error::custom)
    }
}

/// Constants of the rewards (SPEC section 3), with the name of the one in use.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Which of the nine (by one of [`RewardKind::NAMES`] in TOML).
    pub name: RewardKind,
    /// c of HS (fig. 3 of the paper; the authors' code ran 1).
    pub hs_c: f64,
    /// c of ES.
    pub es_c: f64,
    /// c of Cl.
    pub cl_c: f64,
    /// K of Exp.
    pub exp_k: f64,
    /// lambda_d of Exp.
    pub exp_lambda_d: f64,
    /// lambda_t of Exp.
    pub exp_lambda_t: f64,
    /// c1 of Car.
    pub car_c1: f64,
    /// c2 of Car.
    pub car_c2: f64,
    /// Overall factor of Car, as the authors ported it.
    pub car_scale: f64,
    /// FastRLap's bonus on success.
    pub fastrlap_success_bonus: f64,
    /// FastRLap's penalty when stuck.
    pub fastrlap_stuck_penalty: f64,
    /// Number of past positions FastRLap's stuck rule looks at.
    pub fastrlap_stuck_window: usize,
    /// Stuck when the Frobenius norm of (p - past positions) is below this (m).
    pub fastrlap_stuck_norm: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            name: RewardKind::Hs,
            hs_c: 2.0,
            es_c: 4.0,
            cl_c: 3.0,
            exp_k: 0.5,
            exp_lambda_d: 0.8,
            exp_lambda_t: 0.2,
            car_c1: 0.01,
            car_c2: 1.5,
            car_scale: 0.01,
            fastrlap_success_bonus: 100.0,
            fastrlap_stuck_penalty: 100.0,
            fastrlap_stuck_window: 100,
            fastrlap_stuck_norm: 1.0,
        }
    }
}

/// HS, hourglass (paper table I, the ManeuverNet reward):
/// `-sqrt(dx^2 + (c*(dy + sign(dy)*max(0, |dy| - |dx|)))^2)`.
///
/// Lateral error counts double once it exceeds the longitudinal one. The paper's "±" is sign(dy) (SPEC). At
/// dy = 0 the max term is 0, so the value of sign(0) does not matter; it is taken as 0.
pub fn hourglass(dx: f64, dy: f64, c: f64) -> f64 {
    let sign_dy = if dy > 0.0 {
        1.0
    } else if dy < 0.0 {
        -1.0
    } else {
        0.0
    };
    let lateral = dy + sign_dy * (dy.abs() - dx.abs()).max(0.0);
    -(dx * dx + (c * lateral).powi(2)).sqrt()
}

/// ES, ellipse (paper table I): `-sqrt(dx^2 + (c*dy)^2)`.
pub fn ellipse(dx: f64, dy: f64, c: f64) -> f64 {
    -(dx * dx + (c * dy).powi(2)).sqrt()
}

/// Ch, Chebyshev (paper table I): `-max(|dx|, |dy|)`.
pub fn chebyshev(dx: f64, dy: f64) -> f64 {
    -dx.abs().max(dy.abs())
}

/// Cl, clover (paper table I, literal): `atan(dy/dx) * c * exp(d_th - d)` if `dy > d_th`, else `-d`.
///
/// atan(dy/dx) is the one-argument arctangent, in (-pi/2, pi/2). At dx = 0 (of either sign) the branch has
/// dy > d_th > 0, so dy/dx is taken as +infinity and atan as +pi/2, independent of the sign of zero.
pub fn clover(dx: f64, dy: f64, d_th: f64, c: f64) -> f64 {
    let d = dx.hypot(dy);
    if dy > d_th {
        let angle = if dx == 0.0 {
            std::f64::consts::FRAC_PI_2
        } else {
            (dy / dx).atan()
        };
        angle * c * (d_th - d).exp()
    } else {
        -d
    }
}

/// Euclid, the standard DRL reward: `-d`.
pub fn euclid(dx: f64, dy: f64) -> f64 {
    -dx.hypot(dy)
}

/// Exp (Soualhi et al. 2025): `lambda_d*exp(-K*d) + lambda_t*exp(-K*|theta|)`, theta = atan2(dy, dx).
pub fn exponential(dx: f64, dy: f64, k: f64, lambda_d: f64, lambda_t: f64) -> f64 {
    let d = dx.hypot(dy);
    let theta = dy.atan2(dx);
    lambda_d * (-k * d).exp() + lambda_t * (-k * theta.abs()).exp()
}

/// Car (Lazzaroni et al. 2022, as the authors ported it, no collision term):
/// `scale*(-c1*D^2 - c2*(1 - cos(theta)/(D + 1)))`, D = |dx| + |dy|, theta = atan2(dy, dx).
pub fn car(dx: f64, dy: f64, c1: f64, c2: f64, scale: f64) -> f64 {
    let manhattan = dx.abs() + dy.abs();
    let theta = dy.atan2(dx);
    scale * (-c1 * manhattan * manhattan - c2 * (1.0 - theta.cos() / (manhattan + 1.0)))
}

/// Sparse (for HER): `-[d > d_th]`. Recomputable from an (achieved, desired) pair alone, which HER needs.
/// At exactly d = d_th it is 0 although success needs d < d_th (the boundary has measure zero).
pub fn sparse(achieved: [f32; 2], desired: [f32; 2], d_th: f64) -> f32 {
    let d = ((achieved[0] - desired[0]) as f64).hypot((achieved[1] - desired[1]) as f64);
    if d > d_th { -1.0 } else { 0.0 }
}

/// FastRLap's velocity term (Stachowicz et al. 2023, as ported): `v . unit(goal - p)`, in one common frame.
/// Zero when the robot is on the goal.
pub fn fastrlap_progress(velocity: [f64; 2], position: [f64; 2], goal: [f64; 2]) -> f64 {
    let to_goal = [goal[0] - position[0], goal[1] - position[1]];
    let n = to_goal[0].hypot(to_goal[1]);
    if n == 0.0 {
        0.0
    } else {
        (velocity[0] * to_goal[0] + velocity[1] * to_goal[1]) / n
    }
}

/// FastRLap's memory: the positions of the last `window` steps of the episode.
#[derive(Clone, Debug)]
pub struct FastRlapState {
    past: VecDeque<[f64; 2]>,
    window: usize,
    stuck_norm: f64,
}

impl FastRlapState {
    pub fn new(window: usize, stuck_norm: f64) -> Self {
        Self {
            past: VecDeque::with_capacity(window + 1),
            window,
            stuck_norm,
        }
    }

    pub fn reset(&mut self) {
        self.past.clear();
    }

    /// Stuck rule: once `window` past positions exist, stuck when the Frobenius norm of the matrix of rows
    /// (p - p_k) over those past positions is below `stuck_norm`. Then `position` joins the history.
    pub fn observe(&mut self, position: [f64; 2]) -> bool {
        let stuck = self.past.len() == self.window && {
            let squared: f64 = self
                .past
                .iter()
                .map(|q| (position[0] - q[0]).powi(2) + (position[1] - q[1]).powi(2))
                .sum();
            squared.sqrt() < self.stuck_norm
        };
        if self.window > 0 {
            if self.past.len() == self.window {
                self.past.pop_front();
            }
            self.past.push_back(position);
        }
        stuck
    }
}

/// Everything a reward may look at after a step. `position`, `velocity` and `goal` share one frame (the
/// episode frame in [`crate::env::Env`]); dx, dy are in the robot frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardInput {
    pub dx: f64,
    pub dy: f64,
    pub d_th: f64,
    pub position: [f64; 2],
    pub velocity: [f64; 2],
    pub goal: [f64; 2],
    pub success: bool,
}

/// What a reward says about a step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardOutcome {
    pub reward: f64,
    /// FastRLap's stuck rule fired: the episode is truncated.
    pub stuck: bool,
}

/// A chosen reward with its constants and state.
#[derive(Clone, Debug)]
pub struct Reward {
    kind: RewardKind,
    config: RewardConfig,
    fastrlap: FastRlapState,
}

impl Reward {
    pub fn new(config: &RewardConfig) -> Self {
        let fastrlap = FastRlapState::new(config.fastrlap_stuck_window, config.fastrlap_stuck_norm);
        Self {
            kind: config.name,
            config: config.clone(),
            fastrlap,
        }
    }

    pub fn kind(&self) -> RewardKind {
        self.kind
    }

    /// Forgets the state of the episode.
    pub fn reset(&mut self) {
        self.fastrlap.reset();
    }

    /// The reward of a step; FastRLap also updates its history.
    pub fn evaluate(&mut self, input: &RewardInput) -> RewardOutcome {
        if self.kind == RewardKind::FastRlap {
            let c = &self.config;
            let stuck = self.fastrlap.observe(input.position);
            let reward = fastrlap_progress(input.velocity, input.position, input.goal)
                + if input.success {
                    c.fastrlap_success_bonus
                } else {
                    0.0
                }
                - if stuck { c.fastrlap_stuck_penalty } else { 0.0 };
            return RewardOutcome { reward, stuck };
        }
        if self.kind == RewardKind::Sparse {
            // From the f32 position and goal, as an observation holds them, so that HER's recomputation from
            // the stored observation is bit-identical.
            let achieved = input.position.map(|v| v as f32);
            let desired = input.goal.map(|v| v as f32);
            return RewardOutcome {
                reward: sparse(achieved, desired, input.d_th) as f64,
                stuck: false,
            };
        }
        RewardOutcome {
            reward: self.position_part(input.dx, input.dy, input.d_th),
            stuck: false,
        }
    }

    /// The part of the reward that depends on the goal offset alone (the whole reward, except for FastRLap,
    /// whose velocity and stuck terms need motion: there it is the success bonus `bonus*[d < d_th]`).
    pub fn position_part(&self, dx: f64, dy: f64, d_th: f64) -> f64 {
        let c = &self.config;
        match self.kind {
            RewardKind::Hs => hourglass(dx, dy, c.hs_c),
            RewardKind::Es => ellipse(dx, dy, c.es_c),
            RewardKind::Ch => chebyshev(dx, dy),
            RewardKind::Cl => clover(dx, dy, d_th, c.cl_c),
            RewardKind::Euclid => euclid(dx, dy),
            RewardKind::Exp => exponential(dx, dy, c.exp_k, c.exp_lambda_d, c.exp_lambda_t),
            RewardKind::Car => car(dx, dy, c.car_c1, c.car_c2, c.car_scale),
            RewardKind::FastRlap => {
                if dx.hypot(dy) < d_th {
                    c.fastrlap_success_bonus
                } else {
                    0.0
                }
            }
            RewardKind::Sparse => sparse([0.0, 0.0], [dx as f32, dy as f32], d_th) as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn names_round_trip_and_unknown_name_lists_the_valid_ones() {
        for name in RewardKind::NAMES {
            assert_eq!(RewardKind::from_name(name).unwrap().name(), name);
        }
        let e = RewardKind::from_name("hourglass").unwrap_err().to_string();
        assert!(
            e.contains("hourglass")
                && e.contains("hs, es, ch, cl, euclid, exp, car, fastrlap, sparse"),
            "{e}"
        );
        assert!(
            RewardKind::from_name("HS").is_err(),
            "names are case-sensitive"
        );
    }

    #[test]
    fn hourglass_both_branches_and_boundaries() {
        // |dy| <= |dx|: plain ellipse with c on dy.
        assert!(close(hourglass(3.0, 1.0, 2.0), -(9.0f64 + 4.0).sqrt()));
        // |dy| > |dx|: lateral becomes sign(dy)*(2|dy| - |dx|) = 3 for (1, 2), -3 for (1, -2).
        assert!(close(hourglass(1.0, 2.0, 2.0), -(1.0f64 + 36.0).sqrt()));
        assert!(close(hourglass(-1.0, -2.0, 2.0), -(1.0f64 + 36.0).sqrt()));
        // |dy| = |dx| lies on both branches: the extra term is 0.
        assert!(close(hourglass(2.0, 2.0, 2.0), -(4.0f64 + 16.0).sqrt()));
        // dy = 0: sign(0) multiplies max(0, -|dx|) = 0.
        assert!(close(hourglass(-1.5, 0.0, 2.0), -1.5));
        assert!(close(hourglass(0.0, -0.0, 2.0), 0.0));
        // dx = 0: lateral = 2*dy.
        assert!(close(hourglass(0.0, 0.5, 2.0), -2.0));
    }

    #[test]
    fn ellipse_chebyshev_euclid_at_hand_points() {
        assert!(close(ellipse(3.0, 1.0, 4.0), -5.0));
        assert!(close(chebyshev(-3.0, 2.0), -3.0));
        assert!(close(chebyshev(1.0, -4.0), -4.0));
        assert!(close(euclid(3.0, -4.0), -5.0));
    }

    #[test]
    fn clover_branches_boundary_and_dx_zero() {
        let (d_th, c) = (0.15, 3.0);
        // dy > d_th: atan(dy/dx) * c * exp(d_th - d).
        let want = (1.0f64).atan() * c * (d_th - 2f64.sqrt()).exp();
        assert!(close(clover(1.0, 1.0, d_th, c), want));
        // dx < 0 keeps the one-argument atan: negative.
        assert!(close(
            clover(-1.0, 1.0, d_th, c),
            -FRAC_PI_4 * c * (d_th - 2f64.sqrt()).exp()
        ));
        // dx = 0, either sign of zero: +pi/2.
        assert!(close(
            clover(0.0, 1.0, d_th, c),
            FRAC_PI_2 * c * (d_th - 1.0f64).exp()
        ));
        assert!(close(
            clover(-0.0, 1.0, d_th, c),
            FRAC_PI_2 * c * (d_th - 1.0f64).exp()
        ));
        // dy = d_th exactly is the "otherwise" branch.
        assert!(close(
            clover(0.2, 0.15, d_th, c),
            -(0.04f64 + 0.0225).sqrt()
        ));
        assert!(close(clover(1.0, -2.0, d_th, c), -5f64.sqrt()));
    }

    #[test]
    fn exponential_and_car_at_hand_points() {
        // Straight ahead at 2 m: theta = 0.
        assert!(close(
            exponential(2.0, 0.0, 0.5, 0.8, 0.2),
            0.8 * (-1.0f64).exp() + 0.2
        ));
        // Directly left at 1 m: theta = pi/2.
        assert!(close(
            exponential(0.0, 1.0, 0.5, 0.8, 0.2),
            0.8 * (-0.5f64).exp() + 0.2 * (-0.25 * PI).exp()
        ));
        // D = 3, theta = atan2(2, 1).
        let theta = 2f64.atan2(1.0);
        assert!(close(
            car(1.0, 2.0, 0.01, 1.5, 0.01),
            0.01 * (-0.09 - 1.5 * (1.0 - theta.cos() / 4.0))
        ));
        // On the goal: D = 0, theta = 0: 0.01*(-1.5*(1 - 1)) = 0.
        assert!(close(car(0.0, 0.0, 0.01, 1.5, 0.01), 0.0));
    }
    use std::f64::consts::PI;

    #[test]
    fn sparse_is_zero_inside_and_at_the_threshold() {
        assert_eq!(sparse([0.0, 0.0], [0.1, 0.0], 0.15), 0.0);
        assert_eq!(sparse([1.0, 1.0], [1.0, 1.2], 0.15), -1.0);
        assert_eq!(sparse([0.0, 0.0], [0.5, 0.0], 0.5), 0.0);
    }

    #[test]
    fn fastrlap_progress_success_and_stuck_rule() {
        assert!(close(
            fastrlap_progress([0.5, 0.0], [0.0, 0.0], [2.0, 0.0]),
            0.5
        ));
        assert!(close(
            fastrlap_progress([0.0, 0.5], [0.0, 0.0], [2.0, 0.0]),
            0.0
        ));
        assert!(close(
            fastrlap_progress([-0.3, 0.4], [1.0, 1.0], [1.0, 1.0]),
            0.0
        ));
        let config = RewardConfig {
            name: RewardKind::FastRlap,
            ..Default::default()
        };
        let mut reward = Reward::new(&config);
        let input = |x: f64, success| RewardInput {
            position: [x, 0.0],
            velocity: [0.1, 0.0],
            goal: [3.0, 0.0],
            success,
            ..Default::default()
        };
        // 100 steps at one point: no stuck verdict before the history is full.
        for _ in 0..100 {
            let o = reward.evaluate(&input(0.0, false));
            assert!(!o.stuck);
            assert!(close(o.reward, 0.1));
        }
        // The 101st: norm of 100 zero rows = 0 < 1: stuck, -100.
        let o = reward.evaluate(&input(0.0, false));
        assert!(o.stuck);
        assert!(close(o.reward, 0.1 - 100.0));
        // Moving 0.2 m away from all 100 identical past points: norm = 0.2*sqrt(100) = 2 >= 1: not stuck.
        let o = reward.evaluate(&input(0.2, false));
        assert!(!o.stuck);
        assert!(close(o.reward, 0.1));
        // Success adds the bonus.
        let o = reward.evaluate(&input(0.2, true));
        assert!(close(o.reward, 100.1));
        reward.reset();
        assert!(
            !reward.evaluate(&input(0.0, false)).stuck,
            "reset forgets the history"
        );
    }

    #[test]
    fn fastrlap_stuck_threshold_is_strict() {
        let mut s = FastRlapState::new(4, 1.0);
        for _ in 0..4 {
            assert!(!s.observe([0.0, 0.0]));
        }
        // Four rows of 0.5: norm = 1.0, not < 1.0.
        assert!(!s.observe([0.5, 0.0]));
        // Now history [0, 0, 0, 0.5]; p = 0.45: rows 0.45 x3 and 0.05: norm^2 = 0.61: stuck.
        assert!(s.observe([0.45, 0.0]));
    }

    #[test]
    fn every_reward_is_finite_on_a_grid_including_the_goal() {
        for name in RewardKind::NAMES {
            let r = Reward::new(&RewardConfig {
                name: RewardKind::from_name(name).unwrap(),
                ..Default::default()
            });
            for i in -4..=4 {
                for j in -4..=4 {
                    let v = r.position_part(i as f64 * 0.5, j as f64 * 0.5, 0.15);
                    assert!(v.is_finite(), "{name} at ({i}, {j})");
                }
            }
        }
    }
}
