//! Shortest Reeds-Shepp paths: the kinematically honest "shortest path" of SPL_RS.
//!
//! A port of OMPL's `ReedsSheppStateSpace` (Reeds & Shepp 1990, formulas 8.1-8.11 with OMPL's corrections of the
//! paper's typos): 18 path types, each formula tried as is, time-flipped, reflected and both, which covers the
//! 48 words of Reeds and Shepp. Lengths are in units of the turning radius inside this module and in metres
//! outside it.
//!
//! The robot must reach a goal *position* with any heading, so [`shortest_length_to_point`] minimises the
//! length over the final heading: a grid of [`HEADING_GRID`] headings, then golden-section refinement around
//! the best few grid points. The length as a function of the final heading is continuous but not smooth, so
//! this is a numerical minimum; its tolerance against a 20x finer grid is tested (1 mm on a 0.691 m radius).

use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Below this, a segment length counts as zero (OMPL's ZERO).
const ZERO: f64 = 10.0 * f64::EPSILON;

/// Headings tried by the free-heading search before refinement.
pub const HEADING_GRID: usize = 180;
/// Grid minima refined by golden-section search.
const REFINED_CANDIDATES: usize = 4;
/// Golden-section iterations per candidate (shrinks the bracket by 0.618^n).
const GOLDEN_ITERATIONS: usize = 40;

/// The kind of one path segment, in units of the turning radius.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Segment {
    Left,
    Straight,
    Right,
    None,
}

use Segment::{Left as L, None as N, Right as R, Straight as S};

/// OMPL's `reedsSheppPathType`: the 18 segment patterns.
const PATH_TYPES: [[Segment; 5]; 18] = [
    [L, R, L, N, N],
    [R, L, R, N, N],
    [L, R, L, R, N],
    [R, L, R, L, N],
    [L, R, S, L, N],
    [R, L, S, R, N],
    [L, S, R, L, N],
    [R, S, L, R, N],
    [L, R, S, R, N],
    [R, L, S, L, N],
    [R, S, R, L, N],
    [L, S, L, R, N],
    [L, S, R, N, N],
    [R, S, L, N, N],
    [L, S, L, N, N],
    [R, S, R, N, N],
    [L, R, S, L, R],
    [R, L, S, R, L],
];

/// A Reeds-Shepp path: segment kinds and signed lengths (negative = reverse), in units of the turning radius.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RsPath {
    pub kinds: [Segment; 5],
    pub lengths: [f64; 5],
}

impl RsPath {
    const NONE: RsPath = RsPath {
        kinds: [N; 5],
        lengths: [f64::INFINITY, 0.0, 0.0, 0.0, 0.0],
    };

    fn new(type_index: usize, lengths: &[f64]) -> Self {
        let mut l = [0.0; 5];
        l[..lengths.len()].copy_from_slice(lengths);
        RsPath {
            kinds: PATH_TYPES[type_index],
            lengths: l,
        }
    }

    /// Total length, forward and reverse alike (turning radius units).
    pub fn length(&self) -> f64 {
        self.lengths.iter().map(|l| l.abs()).sum()
    }

    /// Where the path ends when it starts at the origin with heading 0, unit turning radius.
    pub fn end_pose(&self) -> [f64; 3] {
        let (mut x, mut y, mut phi) = (0.0f64, 0.0f64, 0.0f64);
        for (kind, &t) in self.kinds.iter().zip(self.lengths.iter()) {
            match kind {
                Segment::Left => {
                    x += (phi + t).sin() - phi.sin();
                    y += -(phi + t).cos() + phi.cos();
                    phi += t;
                }
                Segment::Right => {
                    x += -(phi - t).sin() + phi.sin();
                    y += (phi - t).cos() - phi.cos();
                    phi -= t;
                }
                Segment::Straight => {
                    x += t * phi.cos();
                    y += t * phi.sin();
                }
                Segment::None => {}
            }
        }
        [x, y, phi]
    }
}

fn mod2pi(x: f64) -> f64 {
    let v = x % TAU;
    if v < -PI {
        v + TAU
    } else if v > PI {
        v - TAU
    } else {
        v
    }
}

fn polar(x: f64, y: f64) -> (f64, f64) {
    (x.hypot(y), y.atan2(x))
}

fn tau_omega(u: f64, v: f64, xi: f64, eta: f64, phi: f64) -> (f64, f64) {
    let delta = mod2pi(u - v);
    let a = u.sin() - delta.sin();
    let b = u.cos() - delta.cos() - 1.0;
    let t1 = (eta * a - xi * b).atan2(xi * a + eta * b);
    let t2 = 2.0 * (delta.cos() - v.cos() - u.cos()) + 3.0;
    let tau = if t2 < 0.0 {
        mod2pi(t1 + PI)
    } else {
        mod2pi(t1)
    };
    (tau, mod2pi(tau - u + v - phi))
}

/// Formula 8.1.
fn lp_sp_lp(x: f64, y: f64, phi: f64) -> Option<(f64, f64, f64)> {
    let (u, t) = polar(x - phi.sin(), y - 1.0 + phi.cos());
    if t >= -ZERO {
        let v = mod2pi(phi - t);
        if v >= -ZERO {
            return Some((t, u, v));
        }
    }
    None
}

/// Formula 8.2.
fn lp_sp_rp(x: f64, y: f64, phi: f64) -> Option<(f64, f64, f64)> {
    let (u1, t1) = polar(x + phi.sin(), y - 1.0 - phi.cos());
    let u1 = u1 * u1;
    if u1 >= 4.0 {
        let u = (u1 - 4.0).sqrt();
        let theta = 2.0f64.atan2(u);
        let t = mod2pi(t1 + theta);
        let v = mod2pi(t - phi);
        if t >= -ZERO && v >= -ZERO {
            return Some((t, u, v));
        }
    }
    None
}

/// Formula 8.3/8.4 (typo in the paper, corrected by OMPL).
fn lp_rm_l(x: f64, y: f64, phi: f64) -> Option<(f64, f64, f64)> {
    let (u1, theta) = polar(x - phi.sin(), y - 1.0 + phi.cos());
    if u1 <= 4.0 {
        let u = -2.0 * (0.25 * u1).asin();
        let t = mod2pi(theta + 0.5 * u + PI);
        let v = mod2pi(phi - t + u);
        if t >= -ZERO && u <= ZERO {
            return Some((t, u, v));
        }
    }
    None
}

/// Formula 8.7.
fn lp_rup_lum_rm(x: f64, y: f64, phi: f64) -> Option<(f64, f64, f64)> {
    let xi = x + phi.sin();
    let eta = y - 1.0 - phi.cos();
    let rho = 0.25 * (2.0 + xi.hypot(eta));
    if rho <= 1.0 {
        let u = rho.acos();
        let (t, v) = tau_omega(u, -u, xi, eta, phi);
        if t >= -ZERO && v <= ZERO {
            return Some((t, u, v));
        }
    }
    None
}

/// Formula 8.8.
fn lp_rum_lum_rp(x: f64, y: f64, phi: f64) -> Option<(f64, f64, f64)> {
    let xi = x + phi.sin();
    let eta = y - 1.0 - phi.cos();
    let rho = (20.0 - xi * xi - eta * eta) / 16.0;
    if (0.0..=1.0).contains(&rho) {
        let u = -rho.acos();
        if u >= -0.5 * PI {
            let (t, v) = tau_omega(u, u, xi, eta, phi);
            if t >= -ZERO && v >= -ZERO {
                return Some((t, u, v));
            }
        }
    }
    None
}

/// Formula 8.9.
fn lp_rm_sm_lm(x: f64, y: f64, phi: f64) -> Option<(f64, f64, f64)> {
    let (rho, theta) = polar(x - phi.sin(), y - 1.0 + phi.cos());
    if rho >= 2.0 {
        let r = (rho * rho - 4.0).sqrt();
        let u = 2.0 - r;
        let t = mod2pi(theta + r.atan2(-2.0));
        let v = mod2pi(phi - FRAC_PI_2 - t);
        if t >= -ZERO && u <= ZERO && v <= ZERO {
            return Some((t, u, v));
        }
    }
    None
}

/// Formula 8.10.
fn lp_rm_sm_rm(x: f64, y: f64, phi: f64) -> Option<(f64, f64, f64)> {
    let xi = x + phi.sin();
    let eta = y - 1.0 - phi.cos();
    let (rho, theta) = polar(-eta, xi);
    if rho >= 2.0 {
        let t = theta;
        let u = 2.0 - rho;
        let v = mod2pi(t + FRAC_PI_2 - phi);
        if t >= -ZERO && u <= ZERO && v <= ZERO {
            return Some((t, u, v));
        }
    }
    None
}

/// Formula 8.11 (typo in the paper, corrected by OMPL).
fn lp_rm_s_lm_rp(x: f64, y: f64, phi: f64) -> Option<(f64, f64, f64)> {
    let xi = x + phi.sin();
    let eta = y - 1.0 - phi.cos();
    let (rho, _) = polar(xi, eta);
    if rho >= 2.0 {
        let u = 4.0 - (rho * rho - 4.0).sqrt();
        if u <= ZERO {
            let t = mod2pi(((4.0 - u) * xi - 2.0 * eta).atan2(-2.0 * xi + (u - 4.0) * eta));
            let v = mod2pi(t - phi);
            if t >= -ZERO && v >= -ZERO {
                return Some((t, u, v));
            }
        }
    }
    None
}

/// Calls `visit` with every admissible candidate path from the origin (heading 0) to `(x, y, phi)`, unit radius.
/// The shortest of them is the Reeds-Shepp path.
pub fn for_each_candidate(x: f64, y: f64, phi: f64, mut visit: impl FnMut(RsPath)) {
    // The four symmetric variants of a base word: identity, time-flip, reflection, both.
    let variants = |x: f64, y: f64, phi: f64| {
        [
            (x, y, phi, 1.0, false),
            (-x, y, -phi, -1.0, false),
            (x, -y, -phi, 1.0, true),
            (-x, -y, phi, -1.0, true),
        ]
    };
    let xb = x * phi.cos() + y * phi.sin();
    let yb = x * phi.sin() - y * phi.cos();

    // CSC
    for (xx, yy, pp, sign, reflect) in variants(x, y, phi) {
        if let Some((t, u, v)) = lp_sp_lp(xx, yy, pp) {
            visit(RsPath::new(
                if reflect { 15 } else { 14 },
                &[sign * t, sign * u, sign * v],
            ));
        }
        if let Some((t, u, v)) = lp_sp_rp(xx, yy, pp) {
            visit(RsPath::new(
                if reflect { 13 } else { 12 },
                &[sign * t, sign * u, sign * v],
            ));
        }
    }
    // CCC, forward and backward
    for (xx, yy, pp, sign, reflect) in variants(x, y, phi) {
        if let Some((t, u, v)) = lp_rm_l(xx, yy, pp) {
            visit(RsPath::new(
                if reflect { 1 } else { 0 },
                &[sign * t, sign * u, sign * v],
            ));
        }
    }
    for (xx, yy, pp, sign, reflect) in variants(xb, yb, phi) {
        if let Some((t, u, v)) = lp_rm_l(xx, yy, pp) {
            visit(RsPath::new(
                if reflect { 1 } else { 0 },
                &[sign * v, sign * u, sign * t],
            ));
        }
    }
    // CCCC
    for (xx, yy, pp, sign, reflect) in variants(x, y, phi) {
        let ty = if reflect { 3 } else { 2 };
        if let Some((t, u, v)) = lp_rup_lum_rm(xx, yy, pp) {
            visit(RsPath::new(ty, &[sign * t, sign * u, -sign * u, sign * v]));
        }
        if let Some((t, u, v)) = lp_rum_lum_rp(xx, yy, pp) {
            visit(RsPath::new(ty, &[sign * t, sign * u, sign * u, sign * v]));
        }
    }
    // CCSC, forward
    for (xx, yy, pp, sign, reflect) in variants(x, y, phi) {
        if let Some((t, u, v)) = lp_rm_sm_lm(xx, yy, pp) {
            visit(RsPath::new(
                if reflect { 5 } else { 4 },
                &[sign * t, -sign * FRAC_PI_2, sign * u, sign * v],
            ));
        }
        if let Some((t, u, v)) = lp_rm_sm_rm(xx, yy, pp) {
            visit(RsPath::new(
                if reflect { 9 } else { 8 },
                &[sign * t, -sign * FRAC_PI_2, sign * u, sign * v],
            ));
        }
    }
    // CCSC, backward (CSCC)
    for (xx, yy, pp, sign, reflect) in variants(xb, yb, phi) {
        if let Some((t, u, v)) = lp_rm_sm_lm(xx, yy, pp) {
            visit(RsPath::new(
                if reflect { 7 } else { 6 },
                &[sign * v, sign * u, -sign * FRAC_PI_2, sign * t],
            ));
        }
        if let Some((t, u, v)) = lp_rm_sm_rm(xx, yy, pp) {
            visit(RsPath::new(
                if reflect { 11 } else { 10 },
                &[sign * v, sign * u, -sign * FRAC_PI_2, sign * t],
            ));
        }
    }
    // CCSCC
    for (xx, yy, pp, sign, reflect) in variants(x, y, phi) {
        if let Some((t, u, v)) = lp_rm_s_lm_rp(xx, yy, pp) {
            visit(RsPath::new(
                if reflect { 17 } else { 16 },
                &[
                    sign * t,
                    -sign * FRAC_PI_2,
                    sign * u,
                    -sign * FRAC_PI_2,
                    sign * v,
                ],
            ));
        }
    }
}

/// The shortest Reeds-Shepp path from the origin (heading 0) to `(x, y, phi)` with unit turning radius.
pub fn shortest_path_unit(x: f64, y: f64, phi: f64) -> RsPath {
    let mut best = RsPath::NONE;
    let mut best_length = f64::INFINITY;
    for_each_candidate(x, y, phi, |p| {
        let l = p.length();
        if l < best_length {
            best_length = l;
            best = p;
        }
    });
    best
}

/// Length (m) of the shortest Reeds-Shepp path from the origin, heading 0, to the pose `(x, y, yaw)` (m, rad)
/// for a turning radius `radius` (m).
pub fn shortest_length(x: f64, y: f64, yaw: f64, radius: f64) -> f64 {
    radius * shortest_path_unit(x / radius, y / radius, yaw).length()
}

/// Length (m) of the shortest Reeds-Shepp path from the origin, heading 0, to the position `(x, y)` with a free
/// final heading, for a turning radius `radius` (m). Numerical minimum over headings (see the module doc).
pub fn shortest_length_to_point(x: f64, y: f64, radius: f64) -> f64 {
    let length = |yaw: f64| shortest_length(x, y, yaw, radius);
    let step = TAU / HEADING_GRID as f64;
    let grid: Vec<(f64, f64)> = (0..HEADING_GRID)
        .map(|k| {
            let yaw = -PI + k as f64 * step;
            (yaw, length(yaw))
        })
        .collect();
    let mut order: Vec<usize> = (0..HEADING_GRID).collect();
    order.sort_by(|a, b| grid[*a].1.total_cmp(&grid[*b].1));
    let mut best = grid[order[0]].1;
    let inv_phi = (5f64.sqrt() - 1.0) / 2.0;
    for &k in order.iter().take(REFINED_CANDIDATES) {
        let centre = grid[k].0;
        let (mut lo, mut hi) = (centre - step, centre + step);
        let mut a = hi - inv_phi * (hi - lo);
        let mut b = lo + inv_phi * (hi - lo);
        let (mut fa, mut fb) = (length(a), length(b));
        for _ in 0..GOLDEN_ITERATIONS {
            if fa < fb {
                hi = b;
                b = a;
                fb = fa;
                a = hi - inv_phi * (hi - lo);
                fa = length(a);
            } else {
                lo = a;
                a = b;
                fa = fb;
                b = lo + inv_phi * (hi - lo);
                fb = length(b);
            }
        }
        best = best.min(fa).min(fb);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r_min() -> f64 {
        0.25 / 0.347f64.tan()
    }

    /// A tiny deterministic generator for test poses.
    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    fn pose_close(a: [f64; 3], b: [f64; 3]) -> bool {
        (a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6 && mod2pi(a[2] - b[2]).abs() < 1e-6
    }

    /// Lengths (m, R = l / tan(0.347)) from an independent C++ implementation of OMPL's algorithm (the
    /// `reeds_shepp` 1.0.7 package's core), which agreed with this port to 1e-11 on 20 000 random poses.
    const REFERENCE_LENGTHS: [[f64; 4]; 13] = [
        [
            0.983213559118,
            1.934295914086,
            1.854755873936,
            2.379109747401,
        ],
        [
            3.539602270216,
            1.919188597919,
            2.653546213903,
            4.730661428179,
        ],
        [
            -3.767958173731,
            -0.275018764975,
            2.785692410083,
            4.558680938212,
        ],
        [
            1.191796425095,
            3.207203934005,
            -2.430298599796,
            4.051036162448,
        ],
        [
            -0.247447617743,
            -2.027417339041,
            0.274957587781,
            2.863221870292,
        ],
        [
            0.591529503425,
            -3.895086483289,
            -1.779839155687,
            4.291541549601,
        ],
        [
            -1.764141071911,
            3.330762974468,
            1.669602253420,
            4.448254162091,
        ],
        [
            -2.723166301136,
            2.377175931450,
            -2.269691249191,
            4.074591343713,
        ],
        [
            0.939620163729,
            -2.986406139598,
            -3.130440865477,
            3.914501994841,
        ],
        [
            2.971237957794,
            -2.324348940039,
            -1.787684537143,
            3.969935754777,
        ],
        [0.0, 0.0, PI, 2.171813199457],
        [0.0, 1.0, 0.0, 2.159634555605],
        [0.0, 0.0, 0.001, 0.000691309612],
    ];

    #[test]
    fn agrees_with_an_independent_implementation() {
        for [x, y, yaw, want] in REFERENCE_LENGTHS {
            let got = shortest_length(x, y, yaw, r_min());
            assert!(
                (got - want).abs() < 1e-9,
                "({x}, {y}, {yaw}): {got} vs {want}"
            );
        }
    }

    #[test]
    fn every_candidate_reaches_its_target() {
        let mut s = 42u64;
        let mut seen_types = [false; 18];
        for _ in 0..3000 {
            let x = 8.0 * lcg(&mut s) - 4.0;
            let y = 8.0 * lcg(&mut s) - 4.0;
            let phi = TAU * lcg(&mut s) - PI;
            let mut any = false;
            for_each_candidate(x, y, phi, |p| {
                any = true;
                let end = p.end_pose();
                assert!(
                    pose_close(end, [x, y, phi]),
                    "{p:?} ends at {end:?}, not {:?}",
                    [x, y, phi]
                );
                let ty = PATH_TYPES.iter().position(|t| *t == p.kinds).unwrap();
                seen_types[ty] = true;
            });
            assert!(any, "no path to ({x}, {y}, {phi})");
        }
        assert!(
            seen_types.iter().all(|s| *s),
            "every path type is exercised: {seen_types:?}"
        );
    }

    #[test]
    fn straight_ahead_and_behind_equal_the_distance() {
        let r = r_min();
        assert!((shortest_length(1.5, 0.0, 0.0, r) - 1.5).abs() < 1e-9);
        assert!((shortest_length(-1.5, 0.0, 0.0, r) - 1.5).abs() < 1e-9);
        assert!((shortest_length_to_point(1.5, 0.0, r) - 1.5).abs() < 1e-9);
        assert!((shortest_length_to_point(-0.7, 0.0, r) - 0.7).abs() < 1e-9);
    }

    #[test]
    fn quarter_circle_has_length_pi_r_over_2() {
        let r = r_min();
        assert!((shortest_length(r, r, FRAC_PI_2, r) - FRAC_PI_2 * r).abs() < 1e-9);
    }

    #[test]
    fn sideways_is_longer_and_symmetric() {
        let r = r_min();
        for d in [0.3, 1.0, 2.0] {
            let side = shortest_length_to_point(0.0, d, r);
            assert!(side > d + 0.05, "sideways {d}: {side}");
            let other = shortest_length_to_point(0.0, -d, r);
            assert!((side - other).abs() < 1e-6, "{side} vs {other}");
            let behind_side = shortest_length_to_point(-0.5, d, r);
            let front_side = shortest_length_to_point(0.5, d, r);
            assert!(
                (behind_side - front_side).abs() < 1e-6,
                "forward and reverse are symmetric"
            );
        }
    }

    #[test]
    fn never_shorter_than_euclid_and_free_heading_never_longer_than_fixed() {
        let r = r_min();
        let mut s = 7u64;
        for _ in 0..50 {
            let x = 4.0 * lcg(&mut s) - 2.0;
            let y = 4.0 * lcg(&mut s) - 2.0;
            let free = shortest_length_to_point(x, y, r);
            assert!(free >= x.hypot(y) - 1e-9, "({x}, {y}): {free}");
            let yaw = TAU * lcg(&mut s) - PI;
            assert!(free <= shortest_length(x, y, yaw, r) + 1e-9);
        }
    }

    #[test]
    fn free_heading_minimum_is_within_a_millimetre_of_a_fine_grid() {
        let r = r_min();
        let mut s = 11u64;
        for _ in 0..6 {
            let x = 4.0 * lcg(&mut s) - 2.0;
            let y = 4.0 * lcg(&mut s) - 2.0;
            let fine = (0..HEADING_GRID * 20)
                .map(|k| {
                    shortest_length(x, y, -PI + k as f64 * TAU / (HEADING_GRID * 20) as f64, r)
                })
                .fold(f64::INFINITY, f64::min);
            let ours = shortest_length_to_point(x, y, r);
            assert!(
                (ours - fine).abs() < 1e-3,
                "({x}, {y}): {ours} vs fine grid {fine}"
            );
        }
    }
}
