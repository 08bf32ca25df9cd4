//! The classical reference controller, in place of the paper's TEB planner: the Reeds-Shepp shortest path to
//! the goal position (free final heading), tracked by pure pursuit leg by leg (forward or reverse), with
//! replanning at every cusp and whenever the robot strays from the path or passes the goal. For a pose goal (a
//! layout with `goal_heading`) the path ends in the goal heading ([`plan_to_pose`]), and pure pursuit, which
//! aims past the end of the last leg along its final direction, arrives along it.
//!
//! Why this design: Reeds-Shepp paths are the shortest paths of a car that may reverse, so the controller's SPL_RS
//! shows how much the action pipeline's rate limits and the tracker cost against the kinematic optimum. The
//! plan uses a turning radius a little above R_min (`classical.turning_radius_factor`) so that pure pursuit keeps
//! some curvature to correct errors, and the speed plan brakes with a fraction of the rate-limited deceleration
//! so the robot stops at cusps instead of overshooting them.
//!
//! The controller sees only the observation: position, yaw and velocity in the episode frame, and the steering
//! angles FL/FR from which it recovers the virtual centre wheel's angle phi_c (the double-Ackermann mapping
//! gives cot(phi_FL) + cot(phi_FR) = 2 cot(phi_c)). Its output is the normalised action (a0, a1).
//!
//! Among obstacles it sees them as a policy does, through the layout's range scan: every return joins a map of
//! the goal ([`ScanMap`]), and when the free-space path crosses the map, [`crate::hybrid_astar`] searches a path
//! around; when new returns block the path being driven, it plans again.

use std::f64::consts::{PI, TAU};

use std::ops::Range;
use std::time::Instant;

use crate::config::ClassicalConfig;
use crate::error::Error;
use crate::evaluation::Controller;
use crate::hybrid_astar::{Goal, NotFound, Outline, Planner, checked_poses};
use crate::reeds_shepp::{RsPath, Segment, for_each_candidate, shortest_path_unit};
use crate::robot::RobotParams;
use crate::observation::{ObsField, ObservationLayout};
use crate::scan_map::ScanMap;
use crate::scene::ScanGeometry;
use crate::task::{Pose2, wrap_angle};

/// Golden-section iterations refining the best final headings of the grid.
const HEADING_REFINE_ITERATIONS: usize = 30;
/// Grid headings refined by golden-section search.
const HEADING_REFINE_CANDIDATES: usize = 3;
/// Below this (turning radius units) a segment is empty.
const EMPTY_SEGMENT: f64 = 1e-9;
/// A robot that moved less than `STUCK_DISTANCE` (m) in `STUCK_STEPS` steps while driving is stuck.
const STUCK_STEPS: u32 = 40;
const STUCK_DISTANCE: f64 = 0.02;

/// A Reeds-Shepp path chosen for a goal position, in the frame of the pose it starts from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointPlan {
    /// The path in turning-radius units.
    pub path: RsPath,
    /// Final heading of the path (rad).
    pub final_yaw: f64,
    /// Planning turning radius (m).
    pub radius: f64,
}

impl PointPlan {
    /// Path length (m).
    pub fn length(&self) -> f64 {
        self.radius * self.path.length()
    }

    /// Number of changes of driving direction.
    pub fn cusps(&self) -> usize {
        cusps(&self.path)
    }
}

fn cusps(path: &RsPath) -> usize {
    let signs: Vec<bool> = path
        .lengths
        .iter()
        .filter(|l| l.abs() > EMPTY_SEGMENT)
        .map(|l| *l > 0.0)
        .collect();
    signs.windows(2).filter(|w| w[0] != w[1]).count()
}

/// The Reeds-Shepp path from the origin (heading 0) to the position `goal` (m) with the lowest
/// `length + cusp_penalty * cusps`, over all final headings: a grid of `heading_grid` headings, then
/// golden-section refinement around the best few.
pub fn plan_to_point(
    goal: [f64; 2],
    radius: f64,
    heading_grid: usize,
    cusp_penalty: f64,
) -> PointPlan {
    let (x, y) = (goal[0] / radius, goal[1] / radius);
    let penalty = cusp_penalty / radius;
    let cost_of = |yaw: f64| {
        let path = shortest_path_unit(x, y, yaw);
        (path.length() + penalty * cusps(&path) as f64, path)
    };
    let step = TAU / heading_grid as f64;
    let grid: Vec<(f64, f64, RsPath)> = (0..heading_grid)
        .map(|k| {
            let yaw = -PI + k as f64 * step;
            let (cost, path) = cost_of(yaw);
            (yaw, cost, path)
        })
        .collect();
    let mut order: Vec<usize> = (0..heading_grid).collect();
    order.sort_by(|a, b| grid[*a].1.total_cmp(&grid[*b].1));
    let (mut best_yaw, mut best_cost, mut best_path) = grid[order[0]];
    let inv_phi = (5f64.sqrt() - 1.0) / 2.0;
    for &k in order.iter().take(HEADING_REFINE_CANDIDATES) {
        let (mut lo, mut hi) = (grid[k].0 - step, grid[k].0 + step);
        for _ in 0..HEADING_REFINE_ITERATIONS {
            let a = hi - inv_phi * (hi - lo);
            let b = lo + inv_phi * (hi - lo);
            let (ca, pa) = cost_of(a);
            let (cb, pb) = cost_of(b);
            for (yaw, c, p) in [(a, ca, pa), (b, cb, pb)] {
                if c < best_cost {
                    (best_yaw, best_cost, best_path) = (yaw, c, p);
                }
            }
            if ca < cb {
                hi = b;
            } else {
                lo = a;
            }
        }
    }
    PointPlan {
        path: best_path,
        final_yaw: wrap_angle(best_yaw),
        radius,
    }
}

/// The Reeds-Shepp path from the origin (heading 0) to the pose (`goal`, `goal_yaw`) (m, rad) with the lowest
/// `length + cusp_penalty * cusps`: a pose goal fixes the final heading, so every candidate word is tried.
pub fn plan_to_pose(goal: [f64; 2], goal_yaw: f64, radius: f64, cusp_penalty: f64) -> PointPlan {
    let (x, y) = (goal[0] / radius, goal[1] / radius);
    let penalty = cusp_penalty / radius;
    let mut best: Option<(f64, RsPath)> = None;
    for_each_candidate(x, y, goal_yaw, |path| {
        let cost = path.length() + penalty * cusps(&path) as f64;
        if best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, path));
        }
    });
    PointPlan {
        path: best.map_or_else(|| shortest_path_unit(x, y, goal_yaw), |(_, p)| p),
        final_yaw: wrap_angle(goal_yaw),
        radius,
    }
}

/// A stretch of the path driven in one direction, sampled as poses (x, y, yaw) in the episode frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Leg {
    /// +1 forward, -1 reverse.
    pub direction: f64,
    pub poses: Vec<[f64; 3]>,
    /// Arc length from the leg's start to each pose (m).
    pub arc: Vec<f64>,
}

impl Leg {
    pub fn length(&self) -> f64 {
        *self.arc.last().unwrap_or(&0.0)
    }
}

/// Samples a plan starting at `start` (episode frame) into legs of poses `resolution` apart at most.
pub fn sample_legs(plan: &PointPlan, start: Pose2, resolution: f64) -> Vec<Leg> {
    let rho = plan.radius;
    let mut legs: Vec<Leg> = Vec::new();
    // Unit-radius pose along the path, in the plan's frame.
    let (mut x, mut y, mut phi) = (0.0f64, 0.0f64, 0.0f64);
    let to_episode = |x: f64, y: f64, phi: f64| {
        let p = start.point_to_outer([rho * x, rho * y]);
        [p[0], p[1], start.yaw + phi]
    };
    for (kind, &t) in plan.path.kinds.iter().zip(plan.path.lengths.iter()) {
        if *kind == Segment::None || t.abs() <= EMPTY_SEGMENT {
            continue;
        }
        let direction = t.signum();
        let starts_leg = legs.last().is_none_or(|l| l.direction != direction);
        if starts_leg {
            let mut leg = Leg {
                direction,
                poses: vec![to_episode(x, y, phi)],
                arc: vec![0.0],
            };
            if let Some(prev) = legs.last() {
                leg.poses[0] = *prev.poses.last().expect("legs are never empty");
            }
            legs.push(leg);
        }
        let leg = legs.last_mut().expect("a leg was just ensured");
        let n = ((t.abs() * rho) / resolution).ceil().max(1.0) as usize;
        let (x0, y0, phi0) = (x, y, phi);
        for k in 1..=n {
            let s = t * k as f64 / n as f64;
            (x, y, phi) = match kind {
                Segment::Left => (
                    x0 + (phi0 + s).sin() - phi0.sin(),
                    y0 - (phi0 + s).cos() + phi0.cos(),
                    phi0 + s,
                ),
                Segment::Right => (
                    x0 - (phi0 - s).sin() + phi0.sin(),
                    y0 + (phi0 - s).cos() - phi0.cos(),
                    phi0 - s,
                ),
                _ => (x0 + s * phi0.cos(), y0 + s * phi0.sin(), phi0),
            };
            let pose = to_episode(x, y, phi);
            let last = *leg.poses.last().expect("legs are never empty");
            let step = (pose[0] - last[0]).hypot(pose[1] - last[1]);
            let arc = leg.length() + step;
            leg.poses.push(pose);
            leg.arc.push(arc);
        }
    }
    legs
}

/// Angle of the virtual centre wheel from the front steering angles (the double-Ackermann mapping gives
/// cot(phi_FL) + cot(phi_FR) = 2 cot(phi_c), so tan(phi_c) = 2 tan_l tan_r / (tan_l + tan_r)).
pub fn centre_steering(phi_fl: f64, phi_fr: f64) -> f64 {
    let (tl, tr) = (phi_fl.tan(), phi_fr.tan());
    let sum = tl + tr;
    if sum.abs() < 1e-12 {
        0.0
    } else {
        (2.0 * tl * tr / sum).atan()
    }
}

/// Why the controller replanned, counted for diagnostics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReplanCounts {
    pub goals: usize,
    pub cusps: usize,
    pub tracking_error: usize,
    pub passed_goal: usize,
    /// New scan returns blocked the path being driven.
    pub blocked: usize,
    /// The robot stood still while driving (an obstacle the scan does not show, such as a wall's end between
    /// two beams).
    pub stuck: usize,
}

/// What the Hybrid A* searches cost, for the planning time beside the baseline's figures.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SearchCounts {
    pub searches: usize,
    /// Searches that found no path (the controller then drove the free-space path).
    pub failed: usize,
    pub expansions: usize,
    /// Wall time of every search together, and of the longest (s).
    pub seconds: f64,
    pub longest_seconds: f64,
}

impl SearchCounts {
    /// The counts of two controllers together (several envs).
    pub fn merged(self, other: Self) -> Self {
        Self {
            searches: self.searches + other.searches,
            failed: self.failed + other.failed,
            expansions: self.expansions + other.expansions,
            seconds: self.seconds + other.seconds,
            longest_seconds: self.longest_seconds.max(other.longest_seconds),
        }
    }
}

/// Where the scan sits in an observation, and its beams' angles.
#[derive(Clone, Debug)]
struct ScanReader {
    range: Range<usize>,
    geometry: ScanGeometry,
    angles: Vec<f64>,
}

/// Reeds-Shepp planning with pure-pursuit tracking.
#[derive(Clone, Debug)]
pub struct ClassicalController {
    robot: RobotParams,
    /// Where the pose, the goal and the front steering angles sit in an observation.
    layout: ObservationLayout,
    steering: usize,
    settings: ClassicalConfig,
    radius: f64,
    goal: [f64; 2],
    /// A pose goal's heading (episode frame): the plan then ends in it.
    goal_heading: Option<f64>,
    legs: Vec<Leg>,
    /// Index of the closest pose of the current leg found so far (progress only moves forward).
    progress: usize,
    steps_since_replan: u32,
    replans: ReplanCounts,
    /// The scan's place in the observation, when the layout has one; the obstacles it showed this goal.
    scan: Option<ScanReader>,
    map: ScanMap,
    /// The map gained points since the path was last checked against it.
    map_unchecked: bool,
    /// Where the robot was `STUCK_STEPS` steps ago at most, and how many steps since.
    stuck_watch: ([f64; 2], u32),
    outline: Outline,
    /// The outline the current path keeps clear of the map, and whether it is a search's (a free-space path
    /// driven because no search found a way is not checked: replanning would only find none again).
    path_outline: Option<Outline>,
    searches: SearchCounts,
}

impl ClassicalController {
    /// A controller for the robot `robot` with the settings `settings` (both validated by
    /// [`crate::config::Config::validate`]), reading observations of `layout`, which must hold the front
    /// steering angles (the tracker slows down while they lag).
    pub fn new(
        robot: RobotParams,
        settings: ClassicalConfig,
        layout: &ObservationLayout,
    ) -> Result<Self, Error> {
        let steering = layout.range(ObsField::SteeringAngles).ok_or_else(|| {
            Error::config(
                "task.observation",
                format!(
                    "the classical controller reads `{}`, which the layout {} does not hold",
                    ObsField::SteeringAngles.name(),
                    layout.describe()
                ),
            )
        })?;
        let scan = layout.scan().map(|geometry| ScanReader {
            range: layout.range(ObsField::RangeScan).expect("a layout with a scan geometry has the field"),
            geometry: *geometry,
            angles: geometry.angles(),
        });
        Ok(Self {
            radius: settings.turning_radius_factor * robot.min_turning_radius(),
            robot,
            layout: layout.clone(),
            steering: steering.start,
            outline: Outline::of_config(&crate::config::Config::default(), settings.search.inflation),
            settings,
            goal: [0.0; 2],
            goal_heading: None,
            legs: Vec::new(),
            progress: 0,
            steps_since_replan: 0,
            replans: ReplanCounts::default(),
            scan,
            map: ScanMap::default(),
            map_unchecked: false,
            stuck_watch: ([0.0; 2], 0),
            path_outline: None,
            searches: SearchCounts::default(),
        })
    }

    /// A controller from a whole config, checked first; it plans with the robot's outline of `[physics]`.
    pub fn from_config(config: &crate::config::Config) -> Result<Self, Error> {
        config.validate()?;
        let mut controller = Self::new(config.robot, config.classical.clone(), &config.task.observation)?;
        controller.outline = Outline::of_config(config, config.classical.search.inflation);
        Ok(controller)
    }

    fn pose_of(&self, obs: &[f32]) -> Pose2 {
        let [x, y] = self.layout.robot_position(obs);
        Pose2 {
            x: x as f64,
            y: y as f64,
            yaw: obs[self.layout.yaw()] as f64,
        }
    }

    /// The planning turning radius (m).
    pub fn turning_radius(&self) -> f64 {
        self.radius
    }

    /// How often the controller replanned, by cause, since it was made.
    pub fn replans(&self) -> ReplanCounts {
        self.replans
    }

    /// The legs still to drive, the current one first.
    pub fn legs(&self) -> &[Leg] {
        &self.legs
    }

    /// What the obstacle searches cost since the controller was made.
    pub fn searches(&self) -> SearchCounts {
        self.searches
    }

    /// The obstacles seen since the goal was set.
    pub fn map(&self) -> &ScanMap {
        &self.map
    }

    /// Adds the observation's scan to the map; whether it showed anything new.
    fn read_scan(&mut self, obs: &[f32], pose: Pose2) -> bool {
        let Some(scan) = &self.scan else { return false };
        let ranges = &obs[scan.range.clone()];
        self.map.add_scan(pose, &scan.geometry, &scan.angles, ranges) > 0
    }

    /// Whether the map blocks the path being driven from pose `from` of its first leg on (checked every few
    /// centimetres), with the robot's bare outline.
    fn path_blocked(&self, from: usize) -> bool {
        // The bare outline: a path that only lost some of its planned room is driven on; replanning for room
        // would turn back from a bay whose inner walls come into view.
        let Some(outline) = self.path_outline.map(|o| Outline { inflation: 0.0, ..o }) else { return false };
        checked_poses(&self.legs, from, self.settings.path_resolution).any(|p| outline.collides(&self.map, *p))
    }

    fn planner(&self) -> Planner<'_> {
        Planner {
            map: &self.map,
            outline: self.outline,
            settings: &self.settings.search,
            radius: self.radius,
            cusp_penalty: self.settings.cusp_penalty,
            resolution: self.settings.path_resolution,
        }
    }

    /// A path around the map's obstacles from `pose`, timed and counted; `None` when the search finds none.
    fn search(&mut self, pose: Pose2) -> Option<(Vec<Leg>, Outline)> {
        let started = Instant::now();
        let goal = match self.goal_heading {
            Some(yaw) => Goal::Pose(Pose2 { x: self.goal[0], y: self.goal[1], yaw }),
            None => Goal::Position(self.goal),
        };
        let result = self.planner().plan(pose, goal);
        let seconds = started.elapsed().as_secs_f64();
        let s = &mut self.searches;
        s.searches += 1;
        s.seconds += seconds;
        s.longest_seconds = s.longest_seconds.max(seconds);
        match result {
            Ok(found) => {
                s.expansions += found.expansions;
                Some((found.legs, found.outline))
            }
            Err(NotFound::StartBlocked | NotFound::GoalBlocked) => {
                s.failed += 1;
                None
            }
            Err(NotFound::Unreachable { expansions } | NotFound::GaveUp { expansions }) => {
                s.failed += 1;
                s.expansions += expansions;
                None
            }
        }
    }

    fn replan(&mut self, pose: Pose2) {
        let local_goal = pose.point_to_local(self.goal);
        let plan = match self.goal_heading {
            Some(heading) => plan_to_pose(
                local_goal,
                wrap_angle(heading - pose.yaw),
                self.radius,
                self.settings.cusp_penalty,
            ),
            None => plan_to_point(
                local_goal,
                self.radius,
                self.settings.heading_grid,
                self.settings.cusp_penalty,
            ),
        };
        let mut legs = sample_legs(&plan, pose, self.settings.path_resolution);
        self.path_outline = Some(self.outline);
        if !self.map.is_empty() && !self.planner().has_room(&legs, pose.position(), self.goal) {
            match self.search(pose) {
                Some((around, outline)) => (legs, self.path_outline) = (around, Some(outline)),
                None => self.path_outline = None,
            }
        }
        // A leading leg shorter than the cusp tolerance is already done: replanning there again would loop.
        if legs.len() > 1 && legs[0].length() < self.settings.cusp_tolerance {
            legs.remove(0);
        }
        self.legs = legs;
        self.progress = 0;
        self.steps_since_replan = 0;
    }

    /// The index of the closest pose of the current leg at or after the progress so far.
    fn closest(&self, p: [f64; 2]) -> (usize, f64) {
        let leg = &self.legs[0];
        let mut best = (self.progress, f64::INFINITY);
        // Search ahead a bounded stretch so that a leg that loops back near itself is not skipped.
        let window =
            (2.0 * self.settings.lookahead / self.settings.path_resolution).ceil() as usize + 2;
        for (i, q) in leg
            .poses
            .iter()
            .enumerate()
            .skip(self.progress)
            .take(window)
        {
            let d = (q[0] - p[0]).hypot(q[1] - p[1]);
            if d < best.1 {
                best = (i, d);
            }
        }
        best
    }

    /// Whether the robot is past the end of the current leg along the leg's final direction of motion.
    fn past_leg_end(&self, p: [f64; 2]) -> bool {
        let leg = &self.legs[0];
        let end = *leg.poses.last().expect("legs are never empty");
        let (s, c) = end[2].sin_cos();
        let along = leg.direction * ((p[0] - end[0]) * c + (p[1] - end[1]) * s);
        along >= 0.0
    }

    /// The pure-pursuit target: the pose `lookahead` ahead along the leg, extended along the leg's final
    /// direction of motion past its end.
    fn lookahead_point(&self, from: usize) -> [f64; 2] {
        let leg = &self.legs[0];
        let target_arc = leg.arc[from] + self.settings.lookahead;
        match leg.arc.iter().position(|a| *a >= target_arc) {
            Some(i) => [leg.poses[i][0], leg.poses[i][1]],
            None => {
                let end = *leg.poses.last().expect("legs are never empty");
                let beyond = target_arc - leg.length();
                let (s, c) = end[2].sin_cos();
                [
                    end[0] + leg.direction * beyond * c,
                    end[1] + leg.direction * beyond * s,
                ]
            }
        }
    }

    /// Speed (m/s, unsigned) that still lets the robot brake to `end_speed` within `remaining` metres.
    fn planned_speed(&self, remaining: f64, end_speed: f64) -> f64 {
        let r = &self.robot;
        let deceleration = self.settings.deceleration_fraction * r.r * r.max_omega_c_accel;
        let v_max = r.top_speed();
        let v = (end_speed * end_speed + 2.0 * deceleration * remaining.max(0.0)).sqrt();
        v.clamp(self.settings.min_speed_fraction * v_max, v_max)
    }
}

impl Controller for ClassicalController {
    fn reset(&mut self, obs: &[f32]) {
        let [gx, gy] = self.layout.goal_position(obs);
        self.goal = [gx as f64, gy as f64];
        self.goal_heading = self.layout.goal_heading().map(|i| obs[i] as f64);
        self.replans.goals += 1;
        let pose = self.pose_of(obs);
        self.stuck_watch = (pose.position(), 0);
        self.map.clear();
        self.read_scan(obs, pose);
        self.replan(pose);
    }

    fn act(&mut self, obs: &[f32]) -> Result<[f32; 2], Error> {
        if let Some((index, v)) = obs.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::invalid(
                "classical controller observation",
                format!("value {index} is not finite: {v}"),
            ));
        }
        let pose = self.pose_of(obs);
        let p = [pose.x, pose.y];
        self.steps_since_replan += 1;
        if self.legs.is_empty() {
            self.replan(pose);
        }
        // Replan at a cusp, on the goal leg when the goal is passed, and when the robot strays; at most once a
        // step, since a fresh plan starts where the robot is.
        let (index, distance) = self.closest(p);
        self.progress = index;
        let leg = &self.legs[0];
        let remaining = leg.length() - leg.arc[index];
        let leg_done = remaining < self.settings.cusp_tolerance || self.past_leg_end(p);
        let may_replan = self.steps_since_replan >= self.settings.replan_interval;
        let stray = distance > self.settings.replan_error && may_replan;
        self.map_unchecked |= self.read_scan(obs, pose);
        let blocked = self.map_unchecked && may_replan && {
            self.map_unchecked = false;
            self.path_blocked(index)
        };
        let (anchor, since) = self.stuck_watch;
        let moved = (p[0] - anchor[0]).hypot(p[1] - anchor[1]);
        let stuck = since >= STUCK_STEPS && moved < STUCK_DISTANCE;
        self.stuck_watch = if moved >= STUCK_DISTANCE || stuck { (p, 0) } else { (anchor, since + 1) };
        if leg_done || stray || blocked || stuck {
            if stuck {
                self.replans.stuck += 1;
            } else if blocked {
                self.replans.blocked += 1;
            } else if leg_done && self.legs.len() > 1 {
                self.replans.cusps += 1;
            } else if leg_done {
                self.replans.passed_goal += 1;
            } else {
                self.replans.tracking_error += 1;
            }
            self.replan(pose);
            self.progress = self.closest(p).0;
        }
        let leg = &self.legs[0];
        let direction = leg.direction;
        let remaining = leg.length() - leg.arc[self.progress];
        let is_goal_leg = self.legs.len() == 1;
        let speed = if is_goal_leg {
            self.planned_speed(remaining, self.settings.goal_speed)
        } else {
            self.planned_speed(remaining, 0.0)
        };
        let target = pose.point_to_local(self.lookahead_point(self.progress));
        let ld2 = (target[0] * target[0] + target[1] * target[1]).max(1e-9);
        // Pure pursuit on the centre, which moves as a unicycle with curvature tan(phi_c) / l; the same formula
        // holds in reverse because both the motion and the target flip.
        let phi_c = (2.0 * target[1] * self.robot.l / ld2).atan();
        let phi_c = phi_c.clamp(-self.robot.max_phi_c, self.robot.max_phi_c);
        // Slow down while the steering is far from where it must be: the rate limit makes it lag.
        let phi_now = centre_steering(obs[self.steering] as f64, obs[self.steering + 1] as f64);
        let lag = ((phi_c - phi_now).abs() / self.robot.max_phi_c).min(1.0);
        let speed = speed * (1.0 - 0.5 * lag);
        let omega_c = direction * speed / (self.robot.r * phi_c.cos());
        Ok([
            (omega_c / self.robot.max_omega_c).clamp(-1.0, 1.0) as f32,
            (phi_c / self.robot.max_phi_c).clamp(-1.0, 1.0) as f32,
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reeds_shepp::shortest_length_to_point;

    fn r_min() -> f64 {
        RobotParams::default().min_turning_radius()
    }

    #[test]
    fn point_plan_matches_the_free_heading_length_without_cusp_penalty() {
        for goal in [[1.0, 0.0], [0.0, 1.0], [-1.2, 0.4], [0.3, -1.7], [1.5, 1.5]] {
            let plan = plan_to_point(goal, r_min(), 180, 0.0);
            let want = shortest_length_to_point(goal[0], goal[1], r_min());
            assert!(
                (plan.length() - want).abs() < 2e-3,
                "{goal:?}: {} vs {want}",
                plan.length()
            );
            let end = plan.path.end_pose();
            assert!((end[0] * r_min() - goal[0]).abs() < 1e-6);
            assert!((end[1] * r_min() - goal[1]).abs() < 1e-6);
        }
    }

    #[test]
    fn sampled_legs_end_at_the_goal_and_alternate_direction() {
        let goal = [0.2, 0.9];
        let plan = plan_to_point(goal, 0.76, 72, 0.0);
        let start = Pose2 {
            x: 0.5,
            y: -0.3,
            yaw: 0.7,
        };
        let legs = sample_legs(&plan, start, 0.01);
        assert_eq!(legs.len(), plan.cusps() + 1);
        for pair in legs.windows(2) {
            assert_eq!(pair[0].direction, -pair[1].direction);
            assert_eq!(pair[0].poses.last(), pair[1].poses.first());
        }
        let end = legs.last().unwrap().poses.last().unwrap();
        let want = start.point_to_outer(goal);
        assert!((end[0] - want[0]).abs() < 1e-9 && (end[1] - want[1]).abs() < 1e-9);
        let total: f64 = legs.iter().map(Leg::length).sum();
        assert!(
            (total - plan.length()).abs() < 1e-3,
            "{total} vs {}",
            plan.length()
        );
    }

    #[test]
    fn centre_steering_inverts_the_double_ackermann_mapping() {
        let p = RobotParams::default();
        for phi_c in [-0.347, -0.1, 0.0, 0.05, 0.3] {
            let t = crate::robot::double_ackermann(
                &p,
                &crate::robot::CentreCommand {
                    omega_c: 1.0,
                    phi_c,
                },
            );
            let got = centre_steering(t.steer[crate::robot::FL], t.steer[crate::robot::FR]);
            assert!((got - phi_c).abs() < 1e-12, "{phi_c}: {got}");
        }
    }

    #[test]
    fn goal_behind_is_reached_in_reverse() {
        let layout = ObservationLayout::paper();
        let mut c =
            ClassicalController::new(RobotParams::default(), ClassicalConfig::default(), &layout)
                .unwrap();
        let mut obs = vec![0f32; layout.len()];
        obs[2] = -1.0;
        c.reset(&obs);
        assert_eq!(c.legs().len(), 1);
        assert_eq!(c.legs()[0].direction, -1.0);
        let a = c.act(&obs).unwrap();
        assert!(a[0] < 0.0 && a[1].abs() < 1e-3, "{a:?}");
    }

    #[test]
    fn among_obstacles_it_plans_from_the_scan_alone_and_drives_around_a_wall_to_the_goal() {
        use crate::env::Env;
        use crate::robot::KinematicPlant;
        use crate::scene::{Obstacle, ScanGeometry};
        let mut config = crate::config::Config::default();
        let mut fields = ObservationLayout::paper().fields().to_vec();
        fields.push(ObsField::RangeScan);
        config.task.observation = ObservationLayout::with_scan(fields, Some(ScanGeometry::default())).unwrap();
        config.task.max_episode_steps = 600;
        config.scene.obstacles = vec![Obstacle::Wall { from: [1.0, -0.6], to: [1.0, 0.6], thickness: 0.05 }];
        let mut env = Env::new(KinematicPlant::new(config.robot), &config, 3).unwrap();
        let mut controller = ClassicalController::from_config(&config).unwrap();
        let mut obs = env.reset_with_goal([2.2, 0.0]).unwrap();
        controller.reset(&obs);
        assert!(controller.map().len() > 10, "the wall is seen at the start");
        let mut least_clearance = f64::INFINITY;
        let mut reached = false;
        for _ in 0..600 {
            let outcome = env.step(controller.act(&obs).unwrap()).unwrap();
            least_clearance = least_clearance.min(outcome.clearance);
            obs = outcome.obs;
            if outcome.success || outcome.truncated {
                reached = outcome.success;
                break;
            }
        }
        let searches = controller.searches();
        assert!(reached, "the goal behind the wall is reached; searches {searches:?}");
        assert!(searches.searches >= 1 && searches.failed == 0, "{searches:?}");
        assert!(least_clearance > config.scene.collision_margin, "closest {least_clearance} m");
    }

    #[test]
    fn a_robot_that_stands_still_while_driving_replans_once_a_second() {
        let layout = ObservationLayout::paper();
        let mut c =
            ClassicalController::new(RobotParams::default(), ClassicalConfig::default(), &layout).unwrap();
        let mut obs = vec![0f32; layout.len()];
        obs[2] = 2.0;
        c.reset(&obs);
        for _ in 0..STUCK_STEPS {
            c.act(&obs).unwrap();
        }
        assert_eq!(c.replans().stuck, 0, "not before {STUCK_STEPS} steps");
        for _ in 0..STUCK_STEPS {
            c.act(&obs).unwrap();
        }
        assert_eq!(c.replans().stuck, 1);
        // A robot that moves is not stuck.
        for k in 0..3 * STUCK_STEPS {
            obs[0] = 0.03 * k as f32;
            c.act(&obs).unwrap();
        }
        assert_eq!(c.replans().stuck, 1, "{:?}", c.replans());
    }

    #[test]
    fn non_finite_observation_and_bad_settings_are_errors_naming_them() {
        let layout = ObservationLayout::paper();
        let mut c =
            ClassicalController::new(RobotParams::default(), ClassicalConfig::default(), &layout)
                .unwrap();
        let mut obs = vec![0f32; layout.len()];
        obs[2] = 1.0;
        c.reset(&obs);
        obs[12] = f32::NAN;
        let e = c.act(&obs).unwrap_err().to_string();
        assert!(e.contains("value 12") && e.contains("NaN"), "{e}");
        let mut config = crate::config::Config::default();
        config.classical.turning_radius_factor = 0.9;
        let e = ClassicalController::from_config(&config)
            .unwrap_err()
            .to_string();
        assert!(e.contains("classical.turning_radius_factor"), "{e}");
        let mut config = crate::config::Config::default();
        config.classical.path_resolution = 0.5;
        let e = config.validate().unwrap_err().to_string();
        assert!(e.contains("classical.path_resolution"), "{e}");
    }
}
