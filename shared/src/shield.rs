//! A collision monitor between the controller and the wheels, as ROS 2 Nav2's collision monitor in its
//! "approach" mode: it slows the commanded motion so that the robot's footprint, moved along that motion, stays
//! at least `horizon` seconds from touching any return of the range scan.
//!
//! It exists because a learned policy (or a planner tracking a path) may steer its corner into an obstacle that
//! its scan shows plainly; a field robot carries such a monitor whatever drives it. It knows the world only
//! through the scan the controller sees, so it runs the same in the simulator and on the robot (the bridge). It
//! slows the wheels, and holds the steering where turning the wheels alone would swing one into a return (a
//! wheel at full lock reaches 16 cm further out than straight), so it cannot drive the robot anywhere the
//! controller did not ask to go. A motion that takes the footprint away from the nearest return is never slowed,
//! so a robot that starts (or was pushed) within the margin can always back out.
//!
//! [`command`] is the one way the env and the bridge send a command through it.
//!
//! The prediction is the kinematic model's arc at the commanded centre speed and steering
//! ([`crate::robot::kinematic_step`]), checked at `checks` instants over the horizon; the footprint is
//! [`Footprint`] (chassis and wheels, the wheels turned as the command turns them). Neighbouring returns closer
//! than `join` are joined by a segment: a scan samples an obstacle's edge only where its beams fall, and a corner
//! would otherwise slip between two samples of a post, while a robot wider than `join` cannot pass between
//! them anyway.

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::error::Error;
use crate::geometry::Point;
use crate::robot::{ActionPipeline, CentreCommand, RobotParams, RobotState, double_ackermann, kinematic_step};
use crate::scene::{Footprint, ScanGeometry};

/// `[shield]`: the collision monitor (off by default).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShieldConfig {
    pub enabled: bool,
    /// How far ahead the commanded motion is checked (s): the speed is cut so that contact is at least this
    /// far away in time.
    pub horizon: f64,
    /// The clearance the moved footprint must keep from every return (m); a little above
    /// `scene.collision_margin`, since the scan samples an obstacle's edge only where its beams fall.
    pub margin: f64,
    /// Instants checked along the horizon.
    pub checks: usize,
    /// Returns of neighbouring beams nearer each other than this (m) are one edge; keep it under the robot's
    /// width (0.66 m), so that no gap the robot could pass through is closed.
    pub join: f64,
}

impl Default for ShieldConfig {
    fn default() -> Self {
        Self { enabled: false, horizon: 0.5, margin: 0.07, checks: 10, join: 0.5 }
    }
}

impl ShieldConfig {
    pub fn validate(&self) -> Result<(), Error> {
        let finite = self.horizon.is_finite() && self.margin.is_finite() && self.join.is_finite();
        if !finite || self.horizon <= 0.0 || self.margin < 0.0 || self.checks == 0 || self.join < 0.0 {
            return Err(Error::config(
                "shield",
                format!("needs horizon > 0 (s), margin >= 0 (m), checks >= 1 and join >= 0 (m), got {self:?}"),
            ));
        }
        Ok(())
    }
}

/// The monitor of one robot: its footprint, its kinematic model and its scan's beam directions.
#[derive(Clone, Debug)]
pub struct Shield {
    config: ShieldConfig,
    footprint: Footprint,
    params: RobotParams,
    /// Each beam's direction in the robot's frame (cos, sin).
    beams: Vec<Point>,
    max_range: f64,
    /// Whether the beams go all the way round, so the last one neighbours the first.
    full_circle: bool,
    /// Each beam's return in the robot's frame (none where it met nothing).
    returns: Vec<Option<Point>>,
    /// The edges the footprint must keep clear of: joined neighbouring returns, and lone returns as points
    /// (a return that ends a joined edge is not repeated as a point).
    edges: Vec<(Point, Point)>,
}

/// The pipeline's command for `action`, through `shield` when there is one: the command to send, and whether the
/// shield changed it. The pipeline then remembers the sent command, so that the next one is rate limited from
/// it. `ranges` is the last scan the controller saw, `steer` the wheels' steering angles now.
pub fn command(
    pipeline: &mut ActionPipeline,
    shield: Option<&mut Shield>,
    action: [f32; 2],
    ranges: &[f64],
    steer: [f64; 4],
) -> Result<(CentreCommand, bool), Error> {
    let previous = pipeline.previous();
    let asked = pipeline.apply(action)?;
    let Some(shield) = shield else { return Ok((asked, false)) };
    let sent = shield.limit(asked, previous, ranges, steer).command;
    pipeline.replace_previous(sent);
    Ok((sent, sent != asked))
}

/// What the monitor did to one command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Verdict {
    pub command: CentreCommand,
    /// The factor on the commanded wheel speed: 1 when the motion is clear for the whole horizon.
    pub scale: f64,
}

impl Shield {
    /// Whether `config` runs a shield: `[shield]` is on and the layout has a scan for it to read.
    pub fn active(config: &Config) -> bool {
        config.shield.enabled && config.task.observation.scan().is_some()
    }

    /// The monitor of `config`'s robot and scan, or none when it is not [`Shield::active`].
    pub fn of_config(config: &Config) -> Option<Self> {
        let geometry = config.task.observation.scan()?;
        config.shield.enabled.then(|| Self::new(config.shield, Footprint::of(config), config.robot, geometry))
    }

    pub fn new(config: ShieldConfig, footprint: Footprint, params: RobotParams, scan: &ScanGeometry) -> Self {
        let beams = scan.angles().into_iter().map(|a| [a.cos(), a.sin()]).collect();
        Self {
            config,
            footprint,
            params,
            beams,
            max_range: scan.max_range,
            full_circle: scan.full_circle(),
            returns: Vec::with_capacity(scan.beams),
            edges: Vec::with_capacity(2 * scan.beams),
        }
    }

    /// The command to send instead of `command` for a robot whose scan (in the layout's beam order) is `ranges`,
    /// whose wheels are turned by `steer` and whose last command was `previous`: `command` with its wheel speed
    /// cut so that the footprint moved along it keeps `margin` from every return for `horizon` seconds (kept
    /// whole when it moves away from the nearest return), and its steering held at `previous` where the wheels
    /// turned to it would come within `margin` of a return.
    pub fn limit(
        &mut self,
        mut command: CentreCommand,
        previous: CentreCommand,
        ranges: &[f64],
        steer: [f64; 4],
    ) -> Verdict {
        self.read(ranges);
        let now = RobotState { steer, ..RobotState::default() };
        let start = self.clearance(&now);
        let turned = RobotState { steer: double_ackermann(&self.params, &command).steer, ..now };
        let turned_clearance = self.clearance(&turned);
        if turned_clearance < self.config.margin && turned_clearance < start {
            command.phi_c = previous.phi_c;
        }
        let whole = Verdict { command, scale: 1.0 };
        if command.omega_c == 0.0 {
            return whole;
        }
        let dt = self.config.horizon / self.config.checks as f64;
        let mut moved = now;
        for k in 1..=self.config.checks {
            moved = kinematic_step(&moved, &command, &self.params, dt);
            let clearance = self.clearance(&moved);
            if clearance < self.config.margin && clearance < start {
                // The motion is clear up to the instant before this one: cut the speed in proportion.
                let scale = (k - 1) as f64 / self.config.checks as f64;
                let command = CentreCommand { omega_c: command.omega_c * scale, ..command };
                return Verdict { command, scale };
            }
        }
        whole
    }

    /// Turns `ranges` into the edges to keep clear of.
    fn read(&mut self, ranges: &[f64]) {
        // A return at the range limit is "nothing there"; a beam's reading at the limit minus noise is kept.
        let limit = self.max_range * (1.0 - 1e-6);
        self.returns.clear();
        self.returns.extend(self.beams.iter().zip(ranges).map(|(direction, &range)| {
            (range.is_finite() && range < limit).then(|| [range * direction[0], range * direction[1]])
        }));
        self.edges.clear();
        let n = self.returns.len();
        let next = |k: usize| if k + 1 < n { Some(k + 1) } else { self.full_circle.then_some(0) };
        // The return after beam k's, when the two are near enough to be one edge.
        let joined = |k: usize| {
            let p = self.returns[k]?;
            let q = self.returns[next(k)?]?;
            ((q[0] - p[0]).hypot(q[1] - p[1]) < self.config.join).then_some(q)
        };
        let mut joined_from_previous = n > 0 && self.full_circle && joined(n - 1).is_some();
        for k in 0..n {
            let Some(p) = self.returns[k] else {
                joined_from_previous = false;
                continue;
            };
            let link = joined(k);
            match link {
                Some(q) => self.edges.push((p, q)),
                None if !joined_from_previous => self.edges.push((p, p)),
                None => {}
            }
            joined_from_previous = link.is_some();
        }
    }

    /// The smallest distance between the footprint in `state` (the current robot's frame) and the edges.
    fn clearance(&self, state: &RobotState) -> f64 {
        let bodies = self.footprint.bodies(state);
        let mut best = f64::INFINITY;
        for &(a, b) in &self.edges {
            for body in &bodies {
                best = best.min(body.distance_to_segment(a, b));
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shield() -> (Shield, ScanGeometry) {
        let config = Config::default();
        let scan = ScanGeometry { beams: 360, fov_deg: 360.0, max_range: 4.5 };
        let on = ShieldConfig { enabled: true, ..ShieldConfig::default() };
        (Shield::new(on, Footprint::of(&config), config.robot, &scan), scan)
    }

    /// The ranges of a wall across the way `ahead` metres in front of the robot's centre (x = ahead).
    fn wall_ahead(scan: &ScanGeometry, ahead: f64) -> Vec<f64> {
        scan.angles()
            .iter()
            .map(|a| if a.cos() > 1e-9 { (ahead / a.cos()).min(scan.max_range) } else { scan.max_range })
            .collect()
    }

    fn straight(omega_c: f64) -> CentreCommand {
        CentreCommand { omega_c, phi_c: 0.0 }
    }

    #[test]
    fn a_clear_motion_keeps_its_speed_and_one_toward_a_near_wall_is_slowed_in_proportion() {
        let (mut shield, scan) = shield();
        let params = Config::default().robot;
        let top = params.max_omega_c;
        let v = params.r * top;
        // The chassis and front wheels reach about 0.5 m ahead of the centre; at full speed the horizon covers
        // v * 0.5 s.
        let far = wall_ahead(&scan, 0.6 + v * 0.5 + 0.3);
        assert_eq!(shield.limit(straight(top), straight(top), &far, [0.0; 4]).scale, 1.0);
        let near = wall_ahead(&scan, 0.75);
        let verdict = shield.limit(straight(top), straight(top), &near, [0.0; 4]);
        assert!(verdict.scale < 1.0 && verdict.command.omega_c < top, "{verdict:?}");
        assert_eq!(verdict.command.phi_c, 0.0, "the steering is never changed");
        // Backing away from the wall is never slowed.
        assert_eq!(shield.limit(straight(-top), straight(-top), &near, [0.0; 4]).scale, 1.0);
    }

    #[test]
    fn the_robot_driven_at_a_wall_through_the_shield_stops_short_of_it_and_can_back_out() {
        let (mut shield, scan) = shield();
        let params = Config::default().robot;
        let footprint = Footprint::of(&Config::default());
        let front = footprint.axles[0] + footprint.wheel[0] / 2.0;
        let wall = 1.5;
        let mut state = RobotState::default();
        for _ in 0..400 {
            let ranges = wall_ahead(&scan, wall - state.x);
            let verdict = shield.limit(straight(params.max_omega_c), straight(params.max_omega_c), &ranges, state.steer);
            state = kinematic_step(&state, &verdict.command, &params, params.dt);
        }
        let gap = wall - (state.x + front);
        assert!(gap >= 0.07 - 1e-9 && gap < 0.2, "stopped {gap} m from the wall");
        let ranges = wall_ahead(&scan, wall - state.x);
        assert_eq!(shield.limit(straight(-params.max_omega_c), straight(0.0), &ranges, state.steer).scale, 1.0);
    }

    #[test]
    fn a_turn_whose_corner_would_sweep_into_a_post_is_slowed_where_straight_on_is_not() {
        let (mut shield, scan) = shield();
        let params = Config::default().robot;
        // A post 0.15 m off the front-left corner's side: straight on passes it, a hard left turn does not.
        let post = [0.55, 0.55];
        let ranges: Vec<f64> = scan
            .angles()
            .iter()
            .map(|a| {
                let dir = [a.cos(), a.sin()];
                crate::geometry::ray_circle([0.0, 0.0], dir, post, 0.1).unwrap_or(scan.max_range)
            })
            .collect();
        let top = params.max_omega_c;
        assert_eq!(shield.limit(straight(top), straight(top), &ranges, [0.0; 4]).scale, 1.0);
        let left = CentreCommand { omega_c: top, phi_c: params.max_phi_c };
        let steer = double_ackermann(&params, &left).steer;
        assert!(shield.limit(left, left, &ranges, steer).scale < 1.0);
    }

    #[test]
    fn a_corner_between_two_samples_of_a_wall_is_seen_through_the_joined_edge() {
        let config = Config::default();
        let footprint = Footprint::of(&config);
        // A sparse scan (36 beams, 10 degrees apart) of a wall 0.62 m ahead of a robot turned 0.6 rad from it:
        // the front-left corner leads, between two beams' returns.
        let scan = ScanGeometry { beams: 36, fov_deg: 360.0, max_range: 4.5 };
        let wall = crate::scene::Obstacle::Wall { from: [0.62, -3.0], to: [0.62, 3.0], thickness: 0.0 };
        let scene = crate::scene::Scene { obstacles: vec![wall] };
        let turned = RobotState { yaw: 0.6, ..RobotState::default() };
        let mut ranges = vec![0.0; scan.beams];
        scene.scan(&scan, &turned, &mut ranges);
        let on = ShieldConfig { enabled: true, ..ShieldConfig::default() };
        let mut joined = Shield::new(on, footprint, config.robot, &scan);
        let mut points = Shield::new(ShieldConfig { join: 0.0, ..on }, footprint, config.robot, &scan);
        joined.read(&ranges);
        points.read(&ranges);
        let state = RobotState::default();
        let truth = scene.clearance(&footprint, &turned);
        let (with_edges, with_points) = (joined.clearance(&state), points.clearance(&state));
        assert!((with_edges - truth).abs() < 1e-6, "edges {with_edges} m, truth {truth} m");
        assert!(with_points - truth > 0.01, "points {with_points} m, truth {truth} m");
        // No edge spans a gap the robot could pass: two posts 1 m apart stay two.
        let apart: Vec<f64> = scan
            .angles()
            .iter()
            .map(|a| {
                let dir = [a.cos(), a.sin()];
                [[1.0, 0.5], [1.0, -0.5]]
                    .iter()
                    .filter_map(|&c| crate::geometry::ray_circle([0.0, 0.0], dir, c, 0.15))
                    .fold(4.5, f64::min)
            })
            .collect();
        joined.read(&apart);
        assert!(joined.edges.iter().all(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]) < 0.5));
        assert!(joined.edges.len() >= 2);
    }

    #[test]
    fn a_wheel_that_would_swing_into_a_post_at_a_standstill_keeps_its_steering() {
        let (mut shield, scan) = shield();
        let params = Config::default().robot;
        let footprint = Footprint::of(&Config::default());
        // A post just off the front-right wheel's outer face: turning the wheels swings its front end into it.
        let wheel_face = -(footprint.track / 2.0 + footprint.wheel[1] / 2.0);
        let post = [footprint.axles[0] + 0.15, wheel_face - 0.09 - 0.05];
        let ranges: Vec<f64> = scan
            .angles()
            .iter()
            .map(|a| crate::geometry::ray_circle([0.0, 0.0], [a.cos(), a.sin()], post, 0.05).unwrap_or(4.5))
            .collect();
        let hold = straight(0.0);
        let right = CentreCommand { omega_c: 0.0, phi_c: -params.max_phi_c };
        assert_eq!(shield.limit(right, hold, &ranges, [0.0; 4]).command.phi_c, 0.0, "held straight");
        let left = CentreCommand { omega_c: 0.0, phi_c: params.max_phi_c };
        assert_eq!(shield.limit(left, hold, &ranges, [0.0; 4]).command.phi_c, params.max_phi_c, "turns away");
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let bad = ShieldConfig { horizon: 0.0, ..ShieldConfig::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("shield"));
    }
}
