//! Hybrid A*: the classical planner among obstacles, as ROS 2 Nav2's Smac Hybrid-A* planner works.
//!
//! Why it exists: a Reeds-Shepp path is the shortest path of a car that may reverse, but only in free space. Among
//! obstacles the baseline needs a search: states are continuous poses binned on an (x, y, heading) lattice, each
//! expanded by short arcs at a few curvatures up to the planning turning radius, forward and in reverse (a
//! direction change costs `cusp_penalty`, as in the free-space planner), checked against the obstacles on the
//! robot's outline. The cost to go is the larger of two lower bounds: the Reeds-Shepp length to the goal without
//! obstacles (pose goals; it knows the turning radius) and the shortest grid path of the robot's centre around
//! the obstacles (it knows the walls). Every few expansions the search tries the Reeds-Shepp path from the pose
//! it expands straight to the goal ("analytic expansion") and stops at the first one free of obstacles, so a
//! plan ends exactly at the goal.
//!
//! The obstacles are points (the scan returns of [`ScanMap`]); the outline is one rectangle around the chassis
//! and the wheels turned as far as they turn, grown by `inflation` for the collision margin and the tracker's
//! error. The search first asks for more room (`preferred_inflation`) away from the path's ends, then for the
//! outline's; a start or goal beside an obstacle eases the growth to what leaves it clear. A goal pose without
//! room around it (a bay) is docked at from a staging pose out along its heading, straight in: the tracker then
//! enters along a line, not at the end of a curve.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap, HashSet};

use serde::{Deserialize, Serialize};

use std::f64::consts::{PI, TAU};

use crate::classical::{Leg, PointPlan, plan_to_pose, sample_legs};
use crate::error::Error;
use crate::geometry::Point;
use crate::reeds_shepp::{shortest_length, shortest_path_unit};
use crate::scan_map::ScanMap;
use crate::scene::Footprint;
use crate::task::{Pose2, wrap_angle};

/// `[classical.search]`: the Hybrid A* search the classical controller runs when obstacles block the
/// free-space path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SearchConfig {
    /// Side of the lattice's (x, y) cells and of the centre-path heuristic's grid (m).
    pub cell: f64,
    /// Heading bins of the lattice.
    pub heading_bins: usize,
    /// Arc length of one expansion (m): a little over a cell's diagonal, so each expansion leaves its cell.
    pub step: f64,
    /// Curvatures tried per direction, evenly from the sharpest right turn to the sharpest left (odd: straight
    /// included).
    pub curvatures: usize,
    /// The outline's growth around the chassis and wheels (m): no path comes closer to an obstacle.
    pub inflation: f64,
    /// The growth searched first (m), so that the tracker's error has room; near the ends of the path (within
    /// `tight_within`) and when no such path exists, `inflation` alone holds.
    pub preferred_inflation: f64,
    /// Distance from the start and from the goal within which only `inflation` holds (m): a goal may lie close
    /// to an obstacle, and the robot may start or stop beside one.
    pub tight_within: f64,
    /// Arc length in reverse costs this many times its length forwards.
    pub reverse_factor: f64,
    /// Cost of changing the curvature from one expansion to the next, per full swing (m), against zigzags
    /// that pure pursuit cannot follow.
    pub curvature_change_cost: f64,
    /// The cost to go is multiplied by this: above 1 the search finds a path sooner, at most this much longer.
    pub heuristic_weight: f64,
    /// Expansions between two tries of the Reeds-Shepp path to the goal.
    pub analytic_interval: usize,
    /// The search gives up after this many expansions.
    pub max_expansions: usize,
    /// The searched window reaches this far beyond the start and the goal (m).
    pub window_margin: f64,
    /// A goal pose without the preferred room around it (a bay) is docked at from a staging pose this far out
    /// along its heading (m), aligned with it, in a straight line: the way in is then straight for the tracker,
    /// not the end of a curve. 0 plans to the goal directly.
    pub staging_distance: f64,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            cell: 0.1,
            heading_bins: 72,
            step: 0.15,
            curvatures: 5,
            inflation: 0.07,
            preferred_inflation: 0.2,
            tight_within: 0.5,
            reverse_factor: 1.0,
            curvature_change_cost: 0.1,
            heuristic_weight: 1.5,
            analytic_interval: 4,
            max_expansions: 10_000,
            window_margin: 2.0,
            staging_distance: 1.4,
        }
    }
}

impl SearchConfig {
    /// Checks every value, naming its key.
    pub fn validate(&self) -> Result<(), Error> {
        let key = |name: &str| format!("classical.search.{name}");
        for (name, value) in [("cell", self.cell), ("step", self.step), ("window_margin", self.window_margin)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(Error::config(key(name), format!("must be a positive number of metres, got {value}")));
            }
        }
        let non_negative = [
            ("inflation", self.inflation),
            ("preferred_inflation", self.preferred_inflation),
            ("tight_within", self.tight_within),
            ("staging_distance", self.staging_distance),
            ("curvature_change_cost", self.curvature_change_cost),
        ];
        for (name, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(Error::config(key(name), format!("must be a finite number >= 0, got {value}")));
            }
        }
        for (name, value) in [("reverse_factor", self.reverse_factor), ("heuristic_weight", self.heuristic_weight)] {
            if !(value.is_finite() && value >= 1.0) {
                return Err(Error::config(key(name), format!("must be a finite number >= 1, got {value}")));
            }
        }
        if self.preferred_inflation < self.inflation {
            return Err(Error::config(
                key("preferred_inflation"),
                format!("{} must be at least classical.search.inflation = {}", self.preferred_inflation, self.inflation),
            ));
        }
        if self.step < self.cell * std::f64::consts::SQRT_2 {
            return Err(Error::config(
                key("step"),
                format!("{} must be at least a cell's diagonal ({:.3} m) to leave the cell", self.step, self.cell * 2f64.sqrt()),
            ));
        }
        if !(4..=720).contains(&self.heading_bins) {
            return Err(Error::config(key("heading_bins"), format!("must be 4..=720, got {}", self.heading_bins)));
        }
        if self.curvatures < 3 || self.curvatures % 2 == 0 {
            return Err(Error::config(key("curvatures"), format!("must be odd and >= 3, got {}", self.curvatures)));
        }
        for (name, value) in [("analytic_interval", self.analytic_interval), ("max_expansions", self.max_expansions)] {
            if value == 0 {
                return Err(Error::config(key(name), "must be >= 1, got 0"));
            }
        }
        Ok(())
    }
}

/// The robot's outline for planning: one rectangle about the chassis and the wheels turned as far as they turn,
/// in the robot's frame, grown by `inflation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outline {
    /// Reach ahead of and behind the robot's centre (m; `rear` < 0).
    pub front: f64,
    pub rear: f64,
    pub half_width: f64,
    pub inflation: f64,
}

impl Outline {
    /// The rectangle around `footprint`'s chassis and its wheels, each turned by up to `max_wheel_steer` (rad):
    /// a 0.42 m wheel at full lock reaches 7 cm further out than straight, as much as the collision margin.
    pub fn of(footprint: &Footprint, max_wheel_steer: f64, inflation: f64) -> Self {
        let [diameter, width] = footprint.wheel;
        // A wheel's reach along and across the robot over every angle it can take (16 are within a millimetre).
        let (along, across) = (0..=16).fold((0.0f64, 0.0f64), |(along, across), k| {
            let (sin, cos) = (max_wheel_steer.abs() * k as f64 / 16.0).sin_cos();
            (along.max((diameter * cos + width * sin) / 2.0), across.max((diameter * sin + width * cos) / 2.0))
        });
        Self {
            front: (footprint.chassis_ahead + footprint.chassis[0] / 2.0).max(footprint.axles[0] + along),
            rear: (footprint.chassis_ahead - footprint.chassis[0] / 2.0).min(footprint.axles[1] - along),
            half_width: (footprint.chassis[1] / 2.0).max(footprint.track / 2.0 + across),
            inflation,
        }
    }

    /// The outline of the robot of `config` (its `[physics]` footprint, its wheels' largest steering angle, which
    /// the inner wheel reaches at full lock) grown by `inflation`.
    pub fn of_config(config: &crate::config::Config, inflation: f64) -> Self {
        let full_lock = crate::robot::CentreCommand { omega_c: 1.0, phi_c: config.robot.max_phi_c };
        let targets = crate::robot::double_ackermann(&config.robot, &full_lock);
        let max_wheel_steer = targets.steer.iter().fold(0.0f64, |m, s| m.max(s.abs()));
        Self::of(&Footprint::of(config), max_wheel_steer, inflation)
    }

    /// Whether any point of `map` lies within the grown outline of a robot at `pose` (x, y, yaw).
    pub fn collides(&self, map: &ScanMap, pose: [f64; 3]) -> bool {
        let (s, c) = pose[2].sin_cos();
        let ahead = (self.front + self.rear) / 2.0;
        let centre = [pose[0] + ahead * c, pose[1] + ahead * s];
        let half_length = (self.front - self.rear) / 2.0;
        let reach = half_length.hypot(self.half_width) + self.inflation;
        map.any_near(centre, reach, |p| {
            let d = [p[0] - centre[0], p[1] - centre[1]];
            let along = (d[0] * c + d[1] * s).abs() - half_length;
            let across = (-d[0] * s + d[1] * c).abs() - self.half_width;
            (along <= 0.0 && across <= 0.0) || along.max(0.0).hypot(across.max(0.0)) < self.inflation
        })
    }

    /// The radius of the largest disc about the robot's centre inside the grown outline: wherever the centre
    /// goes, this disc goes, so a point within it of the centre always collides.
    pub fn inscribed_radius(&self) -> f64 {
        self.half_width.min(self.front).min(-self.rear) + self.inflation
    }
}

/// Where a plan must end: a position (any final heading) or a pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Goal {
    Position(Point),
    Pose(Pose2),
}

impl Goal {
    fn position(&self) -> Point {
        match self {
            Goal::Position(p) => *p,
            Goal::Pose(pose) => pose.position(),
        }
    }
}

/// A path found, as legs of one driving direction each, and what finding it took.
#[derive(Clone, Debug)]
pub struct Found {
    pub legs: Vec<Leg>,
    pub expansions: usize,
    /// The outline the path keeps clear: the planner's, or one grown less when the goal lies too close to an
    /// obstacle for the planner's.
    pub outline: Outline,
}

/// Why no path was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NotFound {
    /// The start pose collides with the map, even with the bare outline.
    StartBlocked,
    /// No outline, not even the bare one, is clear of the map at the goal (at any heading for a position).
    GoalBlocked,
    /// The goal position is walled off for the robot's centre, or the search ran out of states.
    Unreachable { expansions: usize },
    /// `max_expansions` were used up.
    GaveUp { expansions: usize },
}

/// The planning problem: who plans (turning radius, cusp penalty, outline), among what, how finely.
pub struct Planner<'a> {
    pub map: &'a ScanMap,
    /// The outline grown by `settings.inflation`; the search first grows it to `settings.preferred_inflation`.
    pub outline: Outline,
    pub settings: &'a SearchConfig,
    /// Planning turning radius (m).
    pub radius: f64,
    /// Cost of a change of direction (m), as in the free-space planner.
    pub cusp_penalty: f64,
    /// Spacing of the returned legs' poses (m).
    pub resolution: f64,
}

/// The collision test of one search: the outline, or away from the path's ends a roomier one.
struct Pass {
    outline: Outline,
    /// The roomier outline, the path's ends (start and goal positions) and the distance from them within which
    /// only `outline` holds.
    roomy: Option<(Outline, [Point; 2], f64)>,
}

impl Pass {
    /// The outline near the `ends` (within `settings.tight_within`), and away from them the same grown to
    /// `settings.preferred_inflation`.
    fn roomy(outline: Outline, settings: &SearchConfig, ends: [Point; 2]) -> Self {
        let roomy = Outline { inflation: settings.preferred_inflation, ..outline };
        Self { outline, roomy: Some((roomy, ends, settings.tight_within)) }
    }

    fn collides(&self, map: &ScanMap, pose: [f64; 3]) -> bool {
        let outline = match &self.roomy {
            Some((roomy, ends, within))
                if ends.iter().all(|e| (pose[0] - e[0]).hypot(pose[1] - e[1]) > *within) => roomy,
            _ => &self.outline,
        };
        outline.collides(map, pose)
    }
}

/// Spacing of the collision checks along an arc or a Reeds-Shepp path (m).
const CHECK_SPACING: f64 = 0.05;

/// The poses of `legs` (`resolution` apart) a path's collision check looks at: every few centimetres, from pose
/// `from` of the first leg on.
pub fn checked_poses(legs: &[Leg], from: usize, resolution: f64) -> impl Iterator<Item = &[f64; 3]> {
    let every = ((CHECK_SPACING / resolution).round() as usize).max(1);
    legs.iter()
        .enumerate()
        .flat_map(move |(i, leg)| leg.poses.iter().skip(if i == 0 { from } else { 0 }).step_by(every))
}
/// Free final headings of the analytic expansions towards a position goal, and how many of the cheapest are
/// checked against the map.
const ANALYTIC_HEADINGS: usize = 16;
const ANALYTIC_TRIES: usize = 3;
/// How far from the goal's axis (m) and from its heading (rad) a robot counts as on its way in from the staging
/// pose, which it then does not go back to.
const ON_THE_WAY_IN: [f64; 2] = [0.03, 0.05];
/// Headings at which a position goal is tested for room.
const GOAL_HEADINGS: usize = 36;

#[derive(Clone, Copy, Debug)]
struct Node {
    pose: [f64; 3],
    g: f64,
    parent: usize,
    /// +1 forward, -1 reverse, 0 for the start.
    direction: i8,
    curvature: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Open {
    f: f64,
    node: usize,
}

impl Eq for Open {}

impl Ord for Open {
    /// The smallest f first (BinaryHeap is a max-heap).
    fn cmp(&self, other: &Self) -> Ordering {
        other.f.total_cmp(&self.f).then(other.node.cmp(&self.node))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// The pose reached from `pose` after a signed arc length `s` (m, negative in reverse) at `curvature` (1/m).
fn arc(pose: [f64; 3], curvature: f64, s: f64) -> [f64; 3] {
    let yaw = pose[2] + curvature * s;
    if curvature.abs() < 1e-9 {
        [pose[0] + s * pose[2].cos(), pose[1] + s * pose[2].sin(), pose[2]]
    } else {
        [
            pose[0] + (yaw.sin() - pose[2].sin()) / curvature,
            pose[1] - (yaw.cos() - pose[2].cos()) / curvature,
            yaw,
        ]
    }
}

/// The centre path's lower bound: the shortest 8-connected grid distance from each cell to the goal's cell
/// through cells whose centres keep the inscribed disc (less half a cell's diagonal) clear of the map.
struct CentreDistances {
    origin: Point,
    cell: f64,
    size: [usize; 2],
    distance: Vec<f64>,
}

impl CentreDistances {
    fn new(map: &ScanMap, outline: &Outline, origin: Point, size: [usize; 2], cell: f64, goal: Point) -> Self {
        let clear = (outline.inscribed_radius() - cell * std::f64::consts::FRAC_1_SQRT_2).max(0.0);
        let centre = |i: usize, j: usize| [origin[0] + (i as f64 + 0.5) * cell, origin[1] + (j as f64 + 0.5) * cell];
        let mut this = Self { origin, cell, size, distance: vec![f64::INFINITY; size[0] * size[1]] };
        let Some(goal_cell) = this.index(goal) else { return this };
        let blocked: Vec<bool> = (0..size[0] * size[1])
            .map(|k| {
                let c = centre(k % size[0], k / size[0]);
                map.any_near(c, clear, |p| (p[0] - c[0]).hypot(p[1] - c[1]) < clear)
            })
            .collect();
        let mut heap = BinaryHeap::new();
        this.distance[goal_cell] = 0.0;
        heap.push(Open { f: 0.0, node: goal_cell });
        while let Some(Open { f, node }) = heap.pop() {
            if f > this.distance[node] {
                continue;
            }
            let (i, j) = ((node % size[0]) as i64, (node / size[0]) as i64);
            for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
                let (ni, nj) = (i + di, j + dj);
                if ni < 0 || nj < 0 || ni >= size[0] as i64 || nj >= size[1] as i64 {
                    continue;
                }
                let next = nj as usize * size[0] + ni as usize;
                if blocked[next] {
                    continue;
                }
                let d = f + cell * if di != 0 && dj != 0 { std::f64::consts::SQRT_2 } else { 1.0 };
                if d < this.distance[next] {
                    this.distance[next] = d;
                    heap.push(Open { f: d, node: next });
                }
            }
        }
        this
    }

    fn index(&self, p: Point) -> Option<usize> {
        let i = ((p[0] - self.origin[0]) / self.cell).floor();
        let j = ((p[1] - self.origin[1]) / self.cell).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.size[0] && (j as usize) < self.size[1])
            .then(|| j as usize * self.size[0] + i as usize)
    }

    /// The lower bound from `p` (infinite outside the window or behind walls).
    fn at(&self, p: Point) -> f64 {
        self.index(p).map_or(f64::INFINITY, |k| self.distance[k])
    }
}

/// Appends poses to legs of one direction each, starting a new leg (at the last pose) when the direction flips.
#[derive(Default)]
struct LegBuilder {
    legs: Vec<Leg>,
}

impl LegBuilder {
    fn push(&mut self, direction: f64, from: [f64; 3], to: [f64; 3]) {
        if self.legs.last().is_none_or(|l| l.direction != direction) {
            let start = self.legs.last().map_or(from, |l| *l.poses.last().expect("legs are never empty"));
            self.legs.push(Leg { direction, poses: vec![start], arc: vec![0.0] });
        }
        let leg = self.legs.last_mut().expect("a leg was just ensured");
        let last = *leg.poses.last().expect("legs are never empty");
        let arc = leg.length() + (to[0] - last[0]).hypot(to[1] - last[1]);
        leg.poses.push(to);
        leg.arc.push(arc);
    }
}

impl Planner<'_> {
    fn curvature(&self, k: usize) -> f64 {
        let n = self.settings.curvatures - 1;
        (2.0 * k as f64 / n as f64 - 1.0) / self.radius
    }

    fn key(&self, pose: [f64; 3]) -> (i64, i64, i64) {
        let s = self.settings;
        let bin = std::f64::consts::TAU / s.heading_bins as f64;
        let h = (wrap_angle(pose[2]) / bin).round() as i64;
        ((pose[0] / s.cell).floor() as i64, (pose[1] / s.cell).floor() as i64, h.rem_euclid(s.heading_bins as i64))
    }

    /// The Reeds-Shepp path from `pose` to the goal, when it is free of the map. A position goal tries the
    /// shortest paths over a grid of final headings, the cheapest first, and keeps the first free one.
    fn analytic(&self, pose: [f64; 3], goal: &Goal, pass: &Pass) -> Option<Vec<Leg>> {
        let from = Pose2 { x: pose[0], y: pose[1], yaw: pose[2] };
        let local = from.point_to_local(goal.position());
        let plans: Vec<PointPlan> = match goal {
            Goal::Position(_) => {
                let (x, y) = (local[0] / self.radius, local[1] / self.radius);
                let mut plans: Vec<(f64, PointPlan)> = (0..ANALYTIC_HEADINGS)
                    .map(|k| {
                        let yaw = -PI + k as f64 * TAU / ANALYTIC_HEADINGS as f64;
                        let plan = PointPlan { path: shortest_path_unit(x, y, yaw), final_yaw: yaw, radius: self.radius };
                        (plan.length() + self.cusp_penalty * plan.cusps() as f64, plan)
                    })
                    .collect();
                plans.sort_by(|a, b| a.0.total_cmp(&b.0));
                plans.into_iter().take(ANALYTIC_TRIES).map(|(_, plan)| plan).collect()
            }
            Goal::Pose(g) => vec![plan_to_pose(local, wrap_angle(g.yaw - from.yaw), self.radius, self.cusp_penalty)],
        };
        plans.iter().find_map(|plan| {
            let legs = sample_legs(plan, from, CHECK_SPACING);
            let free = legs.iter().all(|leg| leg.poses.iter().all(|p| !pass.collides(self.map, *p)));
            free.then_some(legs)
        })
    }

    /// A lower bound on the cost from `pose` to the goal, before the heuristic weight.
    fn cost_to_go(&self, pose: [f64; 3], goal: &Goal, centre: &CentreDistances) -> f64 {
        let around = centre.at([pose[0], pose[1]]);
        match goal {
            Goal::Position(_) => around,
            Goal::Pose(g) => {
                let from = Pose2 { x: pose[0], y: pose[1], yaw: pose[2] };
                let local = from.point_to_local(g.position());
                around.max(shortest_length(local[0], local[1], wrap_angle(g.yaw - pose[2]), self.radius))
            }
        }
    }

    /// A collision-free path from `start` to `goal` (episode frame), its legs' poses `resolution` apart: with the
    /// preferred room away from the ends when there is such a path (searched with a quarter of the expansions),
    /// else with the outline's. A start or goal closer to an obstacle than the outline allows is planned with the
    /// largest growth, in whole centimetres, that leaves the start and some pose at the goal clear.
    pub fn plan(&self, start: Pose2, goal: Goal) -> Result<Found, NotFound> {
        if let Goal::Pose(pose) = goal
            && let Some((staging, direction, way_in)) = self.staging(start, pose)
            && let Ok(mut found) = self.plan_directly(start, Goal::Pose(staging))
        {
            if way_in.inflation < found.outline.inflation {
                found.outline = way_in;
            }
            let mut builder = LegBuilder { legs: std::mem::take(&mut found.legs) };
            let from = [staging.x, staging.y, staging.yaw];
            let to = [pose.x, pose.y, pose.yaw];
            let pieces = ((self.settings.staging_distance / self.resolution).ceil() as usize).max(1);
            for i in 1..=pieces {
                let t = i as f64 / pieces as f64;
                builder.push(direction, from, [from[0] + (to[0] - from[0]) * t, from[1] + (to[1] - from[1]) * t, pose.yaw]);
            }
            found.legs = builder.legs;
            return Ok(found);
        }
        self.plan_directly(start, goal)
    }

    /// Where to dock at `goal` from, in which direction (+1 forwards, -1 in reverse) and with which outline
    /// clear: when the goal lacks the preferred room, the pose `staging_distance` out along its heading (behind
    /// it to enter forwards, ahead of it to enter in reverse) whose straight way in is clear for the outline grown
    /// as much as it can be (whole centimetres); none when the goal has room, when no way in is clear, and when
    /// `start` is on the way in already (aligned with the goal, on its axis within the staging distance).
    fn staging(&self, start: Pose2, goal: Pose2) -> Option<(Pose2, f64, Outline)> {
        let d = self.settings.staging_distance;
        let roomy = Outline { inflation: self.settings.preferred_inflation, ..self.outline };
        if d <= 0.0 || !roomy.collides(self.map, [goal.x, goal.y, goal.yaw]) {
            return None;
        }
        let (sin, cos) = goal.yaw.sin_cos();
        let (dx, dy) = (start.x - goal.x, start.y - goal.y);
        let (along, across) = (dx * cos + dy * sin, -dx * sin + dy * cos);
        let on_the_way_in = along.abs() <= d + ON_THE_WAY_IN[0]
            && across.abs() <= ON_THE_WAY_IN[0]
            && wrap_angle(start.yaw - goal.yaw).abs() <= ON_THE_WAY_IN[1];
        if on_the_way_in {
            return None;
        }
        [1.0, -1.0].into_iter().find_map(|direction: f64| {
            let staging = Pose2 { x: goal.x - direction * d * cos, y: goal.y - direction * d * sin, yaw: goal.yaw };
            let steps = (d / CHECK_SPACING).ceil() as usize;
            let way_in_clear = |outline: &Outline| {
                (0..=steps).all(|i| {
                    let t = i as f64 / steps as f64;
                    let at = [staging.x + (goal.x - staging.x) * t, staging.y + (goal.y - staging.y) * t, goal.yaw];
                    !outline.collides(self.map, at)
                })
            };
            self.growths().find(way_in_clear).map(|outline| (staging, direction, outline))
        })
    }

    /// The planner's outline, then the same grown less by whole centimetres down to not at all.
    fn growths(&self) -> impl Iterator<Item = Outline> + '_ {
        let centimetres = (self.outline.inflation * 100.0).floor() as i64;
        std::iter::once(self.outline.inflation)
            .chain((0..centimetres).rev().map(|cm| cm as f64 / 100.0))
            .map(|inflation| Outline { inflation, ..self.outline })
    }

    fn plan_directly(&self, start: Pose2, goal: Goal) -> Result<Found, NotFound> {
        let outline = self.clear_at_ends(start, &goal)?;
        let budget = self.settings.max_expansions;
        if self.settings.preferred_inflation > outline.inflation {
            let pass = Pass::roomy(outline, self.settings, [start.position(), goal.position()]);
            if let Ok(found) = self.search(start, goal, &pass, budget.div_ceil(4)) {
                return Ok(found);
            }
        }
        self.search(start, goal, &Pass { outline, roomy: None }, budget)
    }

    /// The planner's outline, or the same grown less (by whole centimetres, down to not at all) so that the start
    /// and some pose at the goal (any heading for a position) are clear of the map.
    fn clear_at_ends(&self, start: Pose2, goal: &Goal) -> Result<Outline, NotFound> {
        let start_clear = |outline: &Outline| !outline.collides(self.map, [start.x, start.y, start.yaw]);
        let goal_clear = |outline: &Outline| match goal {
            Goal::Pose(g) => !outline.collides(self.map, [g.x, g.y, g.yaw]),
            Goal::Position(p) => (0..GOAL_HEADINGS)
                .any(|k| !outline.collides(self.map, [p[0], p[1], -PI + k as f64 * TAU / GOAL_HEADINGS as f64])),
        };
        let mut growths = self.growths();
        let bare = Outline { inflation: 0.0, ..self.outline };
        match growths.find(|o| start_clear(o) && goal_clear(o)) {
            Some(outline) => Ok(outline),
            None if !start_clear(&bare) => Err(NotFound::StartBlocked),
            None => Err(NotFound::GoalBlocked),
        }
    }

    /// Whether `legs` from `start` to `goal` keep the preferred room (checked every few centimetres): a path
    /// that does needs no search.
    pub fn has_room(&self, legs: &[Leg], start: Point, goal: Point) -> bool {
        let pass = Pass::roomy(self.outline, self.settings, [start, goal]);
        !checked_poses(legs, 0, self.resolution).any(|p| pass.collides(self.map, *p))
    }

    fn search(&self, start: Pose2, goal: Goal, pass: &Pass, max_expansions: usize) -> Result<Found, NotFound> {
        let s = self.settings;
        let start_pose = [start.x, start.y, start.yaw];
        let g = goal.position();
        let origin = [start.x.min(g[0]) - s.window_margin, start.y.min(g[1]) - s.window_margin];
        let far = [start.x.max(g[0]) + s.window_margin, start.y.max(g[1]) + s.window_margin];
        let size = [((far[0] - origin[0]) / s.cell).ceil() as usize, ((far[1] - origin[1]) / s.cell).ceil() as usize];
        let centre = CentreDistances::new(self.map, &pass.outline, origin, size, s.cell, g);
        if !centre.at([start.x, start.y]).is_finite() {
            return Err(NotFound::Unreachable { expansions: 0 });
        }
        let mut nodes = vec![Node { pose: start_pose, g: 0.0, parent: 0, direction: 0, curvature: s.curvatures / 2 }];
        let mut best: HashMap<(i64, i64, i64), f64> = HashMap::new();
        let mut closed: HashSet<(i64, i64, i64)> = HashSet::new();
        let mut open = BinaryHeap::new();
        open.push(Open { f: 0.0, node: 0 });
        let mut expansions = 0;
        let substeps = (s.step / CHECK_SPACING).ceil() as usize;
        while let Some(Open { node, .. }) = open.pop() {
            let current = nodes[node];
            if !closed.insert(self.key(current.pose)) {
                continue;
            }
            if expansions % s.analytic_interval == 0
                && let Some(tail) = self.analytic(current.pose, &goal, pass)
            {
                return Ok(Found { legs: self.legs(&nodes, node, &tail), expansions, outline: pass.outline });
            }
            expansions += 1;
            if expansions > max_expansions {
                return Err(NotFound::GaveUp { expansions });
            }
            for direction in [1i8, -1] {
                for k in 0..s.curvatures {
                    let curvature = self.curvature(k);
                    let signed = f64::from(direction) * s.step;
                    let blocked = (1..=substeps).any(|i| {
                        let p = arc(current.pose, curvature, signed * i as f64 / substeps as f64);
                        pass.collides(self.map, p)
                    });
                    if blocked {
                        continue;
                    }
                    let pose = arc(current.pose, curvature, signed);
                    let key = self.key(pose);
                    if closed.contains(&key) {
                        continue;
                    }
                    let h = self.cost_to_go(pose, &goal, &centre);
                    if !h.is_finite() {
                        continue;
                    }
                    let length_cost = s.step * if direction < 0 { s.reverse_factor } else { 1.0 };
                    let cusp = current.direction != 0 && current.direction != direction;
                    let swing = k.abs_diff(current.curvature) as f64 / (s.curvatures - 1) as f64;
                    let g = current.g
                        + length_cost
                        + if cusp { self.cusp_penalty } else { 0.0 }
                        + s.curvature_change_cost * swing;
                    if best.get(&key).is_some_and(|&b| b <= g) {
                        continue;
                    }
                    best.insert(key, g);
                    nodes.push(Node { pose, g, parent: node, direction, curvature: k });
                    open.push(Open { f: g + s.heuristic_weight * h, node: nodes.len() - 1 });
                }
            }
        }
        Err(NotFound::Unreachable { expansions })
    }

    /// The legs from the start through the searched arcs to `last`, then the analytic `tail`.
    fn legs(&self, nodes: &[Node], last: usize, tail: &[Leg]) -> Vec<Leg> {
        let mut chain = vec![last];
        while chain[chain.len() - 1] != 0 {
            chain.push(nodes[chain[chain.len() - 1]].parent);
        }
        chain.reverse();
        let mut builder = LegBuilder::default();
        let pieces = (self.settings.step / self.resolution).ceil() as usize;
        for pair in chain.windows(2) {
            let (from, to) = (nodes[pair[0]], nodes[pair[1]]);
            let signed = f64::from(to.direction) * self.settings.step;
            for i in 1..=pieces {
                let pose = arc(from.pose, self.curvature(to.curvature), signed * i as f64 / pieces as f64);
                builder.push(f64::from(to.direction), from.pose, pose);
            }
        }
        for leg in tail {
            for pair in leg.poses.windows(2) {
                // The tail was checked at CHECK_SPACING; the tracker wants `resolution`.
                let n = ((leg_step(pair) / self.resolution).ceil() as usize).max(1);
                for i in 1..=n {
                    let t = i as f64 / n as f64;
                    let yaw = pair[0][2] + wrap_angle(pair[1][2] - pair[0][2]) * t;
                    let pose = [pair[0][0] + (pair[1][0] - pair[0][0]) * t, pair[0][1] + (pair[1][1] - pair[0][1]) * t, yaw];
                    builder.push(leg.direction, pair[0], pose);
                }
            }
        }
        builder.legs
    }
}

fn leg_step(pair: &[[f64; 3]]) -> f64 {
    (pair[1][0] - pair[0][0]).hypot(pair[1][1] - pair[0][1])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::RobotParams;

    fn radius() -> f64 {
        1.1 * RobotParams::default().min_turning_radius()
    }

    fn outline() -> Outline {
        Outline::of_config(&crate::config::Config::default(), 0.07)
    }

    fn wall(map: &mut ScanMap, from: Point, to: Point) {
        let n = ((to[0] - from[0]).hypot(to[1] - from[1]) / 0.03).ceil() as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            map.add([from[0] + (to[0] - from[0]) * t, from[1] + (to[1] - from[1]) * t]);
        }
    }

    fn planner<'a>(map: &'a ScanMap, settings: &'a SearchConfig) -> Planner<'a> {
        Planner { map, outline: outline(), settings, radius: radius(), cusp_penalty: 0.3, resolution: 0.01 }
    }

    fn end(found: &Found) -> [f64; 3] {
        *found.legs.last().unwrap().poses.last().unwrap()
    }

    fn assert_free(found: &Found, map: &ScanMap) {
        for leg in &found.legs {
            for p in &leg.poses {
                assert!(!found.outline.collides(map, *p), "{p:?} collides");
            }
        }
    }

    #[test]
    fn the_outline_covers_the_chassis_and_wheels_and_a_point_inside_or_near_collides() {
        let o = outline();
        let f = Footprint::default();
        assert!(o.front >= f.axles[0] + f.wheel[0] / 2.0 && o.rear <= f.axles[1] - f.wheel[0] / 2.0);
        assert!(o.half_width >= f.chassis[1] / 2.0);
        let straight = Outline::of(&f, 0.0, 0.07);
        assert!(o.half_width > straight.half_width + 0.05, "turned wheels reach out: {o:?} vs {straight:?}");
        let mut map = ScanMap::default();
        map.add([o.front + 0.05, 0.0]);
        assert!(o.collides(&map, [0.0, 0.0, 0.0]), "within the inflation ahead");
        assert!(!o.collides(&map, [-0.03, 0.0, 0.0]), "0.08 m ahead of the front is clear of 0.07");
        assert!(o.collides(&map, [o.front + 0.05, -0.1, std::f64::consts::FRAC_PI_2]), "inside, turned");
        assert!(!o.collides(&map, [0.0, 0.0, std::f64::consts::FRAC_PI_2]), "turned away");
    }

    #[test]
    fn in_free_space_the_plan_is_the_reeds_shepp_path() {
        let map = ScanMap::default();
        let settings = SearchConfig::default();
        let goal = Pose2 { x: 1.5, y: 0.8, yaw: 1.0 };
        let found = planner(&map, &settings).plan(Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }, Goal::Pose(goal)).unwrap();
        assert_eq!(found.expansions, 0, "the first analytic expansion succeeds");
        let e = end(&found);
        assert!((e[0] - 1.5).abs() < 1e-6 && (e[1] - 0.8).abs() < 1e-6 && wrap_angle(e[2] - 1.0).abs() < 1e-6);
        let length: f64 = found.legs.iter().map(Leg::length).sum();
        let want = shortest_length(1.5, 0.8, 1.0, radius());
        assert!(length <= want + 0.35 && length >= want - 1e-3, "{length} vs {want}");
    }

    #[test]
    fn a_wall_across_the_way_is_driven_around_and_every_pose_is_clear() {
        let mut map = ScanMap::default();
        wall(&mut map, [1.5, -1.0], [1.5, 1.0]);
        let settings = SearchConfig::default();
        let found = planner(&map, &settings)
            .plan(Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }, Goal::Position([3.0, 0.0]))
            .unwrap();
        assert!(found.expansions > 0, "the straight path is blocked");
        assert_free(&found, &map);
        let e = end(&found);
        assert!((e[0] - 3.0).abs() < 1e-6 && e[1].abs() < 1e-6, "{e:?}");
        let length: f64 = found.legs.iter().map(Leg::length).sum();
        assert!(length > 3.0 && length < 7.0, "{length}");
    }

    #[test]
    fn a_bay_is_entered_to_its_back_and_a_closed_box_is_unreachable() {
        // A bay 0.95 m wide and 1.2 m deep opening towards -x, its goal pose facing +x at its middle.
        let mut map = ScanMap::default();
        let (x0, x1, half) = (1.9, 3.1, 0.475);
        wall(&mut map, [x1, -half], [x1, half]);
        wall(&mut map, [x0, half], [x1, half]);
        wall(&mut map, [x0, -half], [x1, -half]);
        let settings = SearchConfig::default();
        let goal = Pose2 { x: 2.5, y: 0.0, yaw: 0.0 };
        let start = Pose2 { x: 0.0, y: 1.5, yaw: -1.0 };
        let found = planner(&map, &settings).plan(start, Goal::Pose(goal)).unwrap();
        assert_free(&found, &map);
        let e = end(&found);
        assert!((e[0] - 2.5).abs() < 1e-6 && e[1].abs() < 1e-6 && wrap_angle(e[2]).abs() < 1e-6, "{e:?}");
        wall(&mut map, [x0, -half], [x0, half]);
        let closed = planner(&map, &settings).plan(start, Goal::Pose(goal)).unwrap_err();
        assert!(matches!(closed, NotFound::Unreachable { .. }), "{closed:?}");
    }

    #[test]
    fn a_blocked_start_and_bad_settings_are_reported() {
        let mut map = ScanMap::default();
        map.add([0.1, 0.0]);
        let settings = SearchConfig::default();
        let e = planner(&map, &settings).plan(Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }, Goal::Position([2.0, 0.0]));
        assert_eq!(e.unwrap_err(), NotFound::StartBlocked);
        // A start 3.5 cm from a post beside it plans with the outline grown 3 cm, not 7.
        let mut beside = ScanMap::default();
        beside.add([0.0, outline().half_width + 0.035]);
        let found = planner(&beside, &settings).plan(Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }, Goal::Position([2.0, 0.0]));
        let inflation = found.unwrap().outline.inflation;
        assert!((inflation - 0.03).abs() < 1e-9, "{inflation}");
        let bad = SearchConfig { curvatures: 4, ..SearchConfig::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("classical.search.curvatures"));
        let bad = SearchConfig { step: 0.1, ..SearchConfig::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("classical.search.step"));
    }
}
