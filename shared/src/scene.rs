//! Static obstacles, the robot's footprint among them, and the range scan that sees them.
//!
//! A field robot knows its obstacles through its LiDAR, and it is judged by whether its body touched one. This
//! module holds both sides as plain 2-D data, the same for every backend: a [`Scene`] is a list of
//! [`Obstacle`]s in the world frame (the workspace square's, where the robot starts an episode at the origin),
//! [`Footprint`] is the chassis and the four wheels in the robot's frame (the wheels turn with their steering
//! angles), [`Scene::clearance`] is the smallest distance between them (0 on contact) and [`Scene::scan`] casts the
//! beams of a planar scan from the robot's pose. The kinematic backend uses them as they are; the rapier backend
//! builds its colliders from the same obstacles, so what the policy sees and what it hits cannot disagree.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::error::Error;
use crate::geometry::{Point, Polygon, ellipse_polygon, ray_ellipse, transform};
use crate::robot::{FL, FR, RL, RR, RobotState};
use crate::task::{Pose2, unit_interval};

/// One static obstacle, in the world frame (`[scene] obstacles = [{ shape = "circle", at = [1, 0.5], ... }]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum Obstacle {
    /// A circle (a post, a tree trunk) of `radius` centred at `at`.
    Circle { at: Point, radius: f64 },
    /// An ellipse of semi-axes `radii` (along its own x and y) centred at `at`, turned by `yaw` (rad).
    Ellipse {
        at: Point,
        radii: [f64; 2],
        #[serde(default)]
        yaw: f64,
    },
    /// A box of `size` (length along its own x, width along y) centred at `at`, turned by `yaw` (rad).
    Box {
        at: Point,
        size: [f64; 2],
        #[serde(default)]
        yaw: f64,
    },
    /// A wall from `from` to `to`, `thickness` thick (0.05 m by default), centred on that line.
    Wall {
        from: Point,
        to: Point,
        #[serde(default = "default_wall_thickness")]
        thickness: f64,
    },
}

fn default_wall_thickness() -> f64 {
    0.05
}

impl Obstacle {
    /// The obstacle as a convex polygon for distances (an ellipse or a circle as its circumscribing polygon).
    pub fn polygon(&self) -> Polygon {
        match *self {
            Obstacle::Circle { at, radius } => ellipse_polygon(at, 0.0, [radius, radius]),
            Obstacle::Ellipse { at, radii, yaw } => ellipse_polygon(at, yaw, radii),
            Obstacle::Box { at, size, yaw } => Polygon::rectangle(at, yaw, size),
            Obstacle::Wall { .. } => {
                let (centre, yaw, size) = self.as_box().expect("a wall is a box");
                Polygon::rectangle(centre, yaw, size)
            }
        }
    }

    /// A box or a wall as (centre, yaw, size), the form a physics engine's cuboid takes.
    pub fn as_box(&self) -> Option<(Point, f64, [f64; 2])> {
        match *self {
            Obstacle::Box { at, size, yaw } => Some((at, yaw, size)),
            Obstacle::Wall { from, to, thickness } => {
                let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
                let centre = [(from[0] + to[0]) / 2.0, (from[1] + to[1]) / 2.0];
                Some((centre, dy.atan2(dx), [dx.hypot(dy), thickness]))
            }
            _ => None,
        }
    }

    /// Distance from the convex polygon `body` to the obstacle (0 on contact).
    pub fn distance(&self, body: &Polygon) -> f64 {
        match *self {
            // A circle's distance is exact: the body's distance to its centre, less the radius.
            Obstacle::Circle { at, radius } => (body.distance_to_point(at) - radius).max(0.0),
            _ => body.distance(&self.polygon()),
        }
    }

    /// The length of a ray from `origin` along the unit vector `dir` to the obstacle, or `None`.
    pub fn ray_cast(&self, origin: Point, dir: Point) -> Option<f64> {
        match *self {
            Obstacle::Circle { at, radius } => ray_ellipse(origin, dir, at, 0.0, [radius, radius]),
            Obstacle::Ellipse { at, radii, yaw } => ray_ellipse(origin, dir, at, yaw, radii),
            _ => self.polygon().ray_cast(origin, dir),
        }
    }

    /// Checks the sizes, naming `key` (the obstacle's place in the config).
    pub fn validate(&self, key: &str) -> Result<(), Error> {
        let positive = |what: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(key, format!("{what} must be a positive number of metres, got {v}")))
            }
        };
        let finite = |what: &str, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(Error::config(key, format!("{what} must be finite, got {v:?}")))
            }
        };
        match self {
            Obstacle::Circle { at, radius } => {
                finite("at", at)?;
                positive("radius", *radius)
            }
            Obstacle::Ellipse { at, radii, yaw } => {
                finite("at and yaw", &[at[0], at[1], *yaw])?;
                positive("radii[0]", radii[0])?;
                positive("radii[1]", radii[1])
            }
            Obstacle::Box { at, size, yaw } => {
                finite("at and yaw", &[at[0], at[1], *yaw])?;
                positive("size[0]", size[0])?;
                positive("size[1]", size[1])
            }
            Obstacle::Wall { from, to, thickness } => {
                finite("from and to", &[from[0], from[1], to[0], to[1]])?;
                positive("the wall's length", (to[0] - from[0]).hypot(to[1] - from[1]))?;
                positive("thickness", *thickness)
            }
        }
    }
}

/// The robot's outline in its own frame: the chassis and the four wheels, each a box, about the robot's centre
/// (midway between the axles: the position both backends report). The front wheels reach past the chassis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// Chassis length and width (m).
    pub chassis: [f64; 2],
    /// The chassis box's centre ahead of the robot's centre (m; the URDF's axles are not centred on it).
    pub chassis_ahead: f64,
    /// A wheel's outline from above: its diameter and its width (m).
    pub wheel: [f64; 2],
    /// Wheel centres ahead of the robot's centre (front axle, rear axle; m).
    pub axles: [f64; 2],
    /// Distance between the left and right wheel centres (m).
    pub track: f64,
}

impl Default for Footprint {
    /// The RR100's (SPEC section 1): the physics config's chassis, axles and wheels.
    fn default() -> Self {
        Self::of(&Config::default())
    }
}

impl Footprint {
    /// The robot's outline as the config's physics section builds its body.
    pub fn of(config: &Config) -> Self {
        let p = &config.physics;
        let centre = (p.front_axle_x + p.rear_axle_x) / 2.0;
        Self {
            chassis: [p.chassis_size[0], p.chassis_size[1]],
            chassis_ahead: -centre,
            wheel: [2.0 * config.robot.r, p.rapier.wheel_width],
            axles: [p.front_axle_x - centre, p.rear_axle_x - centre],
            track: p.track,
        }
    }

    /// The chassis and the four wheels of a robot in `state` (world frame), wheels turned by their steering.
    pub fn bodies(&self, state: &RobotState) -> [Polygon; 5] {
        let centre = [state.x, state.y];
        let wheel = |i: usize, ahead: f64, left: f64| {
            let at = transform([ahead, left], state.yaw, centre);
            Polygon::rectangle(at, state.yaw + state.steer[i], self.wheel)
        };
        let half = self.track / 2.0;
        [
            Polygon::rectangle(transform([self.chassis_ahead, 0.0], state.yaw, centre), state.yaw, self.chassis),
            wheel(FL, self.axles[0], half),
            wheel(FR, self.axles[0], -half),
            wheel(RL, self.axles[1], half),
            wheel(RR, self.axles[1], -half),
        ]
    }
}

/// The geometry of a planar range scan: `beams` rays over `fov_deg` centred on the robot's heading, from the
/// robot's centre. It is part of the observation layout (`{ range_scan = { beams = 36 } }`), since a policy's
/// inputs mean nothing under another geometry.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanGeometry {
    pub beams: usize,
    /// Field of view (deg); 360 spreads the beams evenly around the robot.
    pub fov_deg: f64,
    /// A beam that meets nothing within `max_range` (m) reads `max_range`.
    pub max_range: f64,
}

/// Validated finite, so equality is an equivalence.
impl Eq for ScanGeometry {}

impl Default for ScanGeometry {
    fn default() -> Self {
        Self {
            beams: 36,
            fov_deg: 360.0,
            max_range: 4.5,
        }
    }
}

/// The most beams a scan may have.
pub const MAX_BEAMS: usize = 720;

impl ScanGeometry {
    /// Each beam's angle from the robot's heading (rad), in order from the right (clockwise edge) to the left.
    pub fn angles(&self) -> Vec<f64> {
        let fov = self.fov_deg.to_radians();
        let full = (self.fov_deg - 360.0).abs() < 1e-9;
        // A full circle spaces n beams by fov / n (the last is not the first again); an arc puts beams on its ends.
        let spacing = if full || self.beams == 1 { fov / self.beams as f64 } else { fov / (self.beams - 1) as f64 };
        let first = if full { -std::f64::consts::PI } else if self.beams == 1 { 0.0 } else { -fov / 2.0 };
        (0..self.beams).map(|k| first + k as f64 * spacing).collect()
    }

    /// Checks every value, naming `key` (where the geometry stands in the config).
    pub fn validate(&self, key: &str) -> Result<(), Error> {
        if self.beams == 0 || self.beams > MAX_BEAMS {
            return Err(Error::config(key, format!("beams must be 1..={MAX_BEAMS}, got {}", self.beams)));
        }
        if !(self.fov_deg > 0.0 && self.fov_deg <= 360.0) {
            return Err(Error::config(key, format!("fov_deg must be in (0, 360], got {}", self.fov_deg)));
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0) {
            let got = self.max_range;
            return Err(Error::config(key, format!("max_range must be a positive number of metres, got {got}")));
        }
        Ok(())
    }
}

/// `[scene]`: the static obstacles of every episode, the noise of the range scan that sees them, and what a
/// collision costs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Which obstacles each episode adds to `obstacles`: none (`"fixed"`), or one drawn around its goal
    /// (`"single_obstacle"`, the authors' obstacle task).
    pub kind: SceneKind,
    /// Obstacles of every episode, in the world frame (the robot starts an episode at the origin, facing +x).
    pub obstacles: Vec<Obstacle>,
    /// How `kind = "single_obstacle"` draws its obstacle.
    pub single_obstacle: SingleObstacleConfig,
    /// How `kind = "clutter"` draws its obstacles.
    pub clutter: ClutterConfig,
    /// The charger bay of `kind = "charger_bay"`.
    pub charger_bay: ChargerBayConfig,
    /// Standard deviation of Gaussian noise on each range (m), clipped to [0, max_range]; 0: none.
    pub scan_noise: f64,
    /// A step collides when the footprint comes nearer than this to an obstacle or a wall (m); contact is 0.
    pub collision_margin: f64,
    /// Subtracted from the reward of every step that collides (the authors' obstacle task: 5); 0: none.
    /// HER keeps it when it relabels the goal, since it does not depend on the goal.
    pub collision_penalty: f64,
    /// A collision ends the episode as a terminal state (no bootstrap; the penalty is its last reward).
    pub terminate_on_collision: bool,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            kind: SceneKind::Fixed,
            obstacles: Vec::new(),
            single_obstacle: SingleObstacleConfig::default(),
            clutter: ClutterConfig::default(),
            charger_bay: ChargerBayConfig::default(),
            scan_noise: 0.0,
            collision_margin: 0.05,
            collision_penalty: 0.0,
            terminate_on_collision: false,
        }
    }
}

impl SceneConfig {
    /// Whether the run has obstacles besides the workspace walls.
    pub fn has_obstacles(&self) -> bool {
        self.kind != SceneKind::Fixed || !self.obstacles.is_empty()
    }

    pub fn validate(&self) -> Result<(), Error> {
        for (i, o) in self.obstacles.iter().enumerate() {
            o.validate(&format!("scene.obstacles[{i}]"))?;
        }
        self.single_obstacle.validate()?;
        self.clutter.validate()?;
        self.charger_bay.validate()?;
        for (key, value) in [
            ("scene.scan_noise", self.scan_noise),
            ("scene.collision_margin", self.collision_margin),
            ("scene.collision_penalty", self.collision_penalty),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(Error::config(key, format!("must be a finite number >= 0, got {value}")));
            }
        }
        Ok(())
    }

    pub fn scene(&self) -> Scene {
        Scene { obstacles: self.obstacles.clone() }
    }
}

/// The obstacles of an episode, in the world frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scene {
    pub obstacles: Vec<Obstacle>,
}

impl Scene {
    /// The smallest distance between the robot's footprint in `state` (world frame) and any obstacle: 0 on
    /// contact, infinite without obstacles.
    pub fn clearance(&self, footprint: &Footprint, state: &RobotState) -> f64 {
        if self.obstacles.is_empty() {
            return f64::INFINITY;
        }
        let bodies = footprint.bodies(state);
        let mut best = f64::INFINITY;
        for obstacle in &self.obstacles {
            for body in &bodies {
                best = best.min(obstacle.distance(body));
            }
        }
        best
    }

    /// The noiseless ranges of `scan` from the robot in `state` (world frame) into `out` (one per beam).
    pub fn scan(&self, scan: &ScanGeometry, state: &RobotState, out: &mut [f64]) {
        assert_eq!(out.len(), scan.beams, "a range buffer of the wrong length");
        let origin = [state.x, state.y];
        for (range, angle) in out.iter_mut().zip(scan.angles()) {
            let (s, c) = (state.yaw + angle).sin_cos();
            *range = self
                .obstacles
                .iter()
                .filter_map(|o| o.ray_cast(origin, [c, s]))
                .fold(scan.max_range, f64::min);
        }
    }
}

/// Which obstacles an episode adds to the run's fixed ones (`scene.kind`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    /// None: the scene is `scene.obstacles` for every episode.
    #[default]
    Fixed,
    /// One post drawn around each episode's goal ([`SingleObstacleConfig`]).
    SingleObstacle,
    /// A few obstacles of mixed shapes strewn over the goal square ([`ClutterConfig`]).
    Clutter,
    /// A charger bay, a U of three walls, with the goal at its back ([`ChargerBayConfig`]).
    ChargerBay,
}

/// `[scene.charger_bay]`: a U of three walls, `width` inside (the RR100 with its wheels is 0.66 m wide) and `depth`
/// deep, the goal pose at the middle of its depth heading to its back (entered forwards) or, for
/// `reverse_share` of the episodes, heading out (entered in reverse). The goal stands `start_distance` from the
/// start, the bay's opening facing the start within `facing_start_deg`, all of it inside the workspace.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChargerBayConfig {
    pub width: f64,
    pub depth: f64,
    pub wall_thickness: f64,
    pub start_distance: [f64; 2],
    pub facing_start_deg: f64,
    pub reverse_share: f64,
}

impl Default for ChargerBayConfig {
    fn default() -> Self {
        Self {
            width: 0.95,
            depth: 1.2,
            wall_thickness: 0.05,
            start_distance: [2.0, 3.5],
            facing_start_deg: 90.0,
            reverse_share: 0.5,
        }
    }
}

impl ChargerBayConfig {
    pub fn validate(&self) -> Result<(), Error> {
        let [near, far] = self.start_distance;
        let positive = [self.width, self.depth, self.wall_thickness].iter().all(|v| v.is_finite() && *v > 0.0);
        let ok = positive
            && near.is_finite()
            && far.is_finite()
            && 0.0 < near
            && near <= far
            && (0.0..=180.0).contains(&self.facing_start_deg)
            && (0.0..=1.0).contains(&self.reverse_share);
        if ok {
            Ok(())
        } else {
            Err(Error::config(
                "scene.charger_bay",
                format!(
                    "needs width, depth, wall_thickness > 0 (m), start_distance [low, high] with 0 < low <= high, \
                     facing_start_deg in [0, 180] and reverse_share in [0, 1]; got {self:?}"
                ),
            ))
        }
    }

    /// The bay's three walls for a goal at `goal` whose bay's back lies along `axis` (rad), world frame.
    pub fn walls(&self, goal: Point, axis: f64) -> [Obstacle; 3] {
        let (half_depth, half_width, t) = (self.depth / 2.0, self.width / 2.0, self.wall_thickness);
        let at = |x: f64, y: f64| transform([x, y], axis, goal);
        let back = half_depth + t / 2.0;
        let side = half_width + t / 2.0;
        [
            Obstacle::Wall { from: at(back, -side - t / 2.0), to: at(back, side + t / 2.0), thickness: t },
            Obstacle::Wall { from: at(-half_depth, side), to: at(back, side), thickness: t },
            Obstacle::Wall { from: at(-half_depth, -side), to: at(back, -side), thickness: t },
        ]
    }
}

/// `[scene.clutter]`: `count` obstacles (drawn uniformly in the range, inclusive), each a circle, an ellipse or
/// a box with equal chances, of sizes drawn in `radius` (circles, ellipses' semi-axes) or `box_side`, at a
/// uniform place in the square of half size `half_size` about the start and a uniform heading; each is redrawn
/// until its edge stands `goal_gap` from the goal and `start_gap` from the robot's footprint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClutterConfig {
    pub count: [u32; 2],
    pub radius: [f64; 2],
    pub box_side: [f64; 2],
    pub half_size: f64,
    pub goal_gap: f64,
    pub start_gap: f64,
}

impl Default for ClutterConfig {
    fn default() -> Self {
        Self {
            count: [0, 6],
            radius: [0.1, 0.3],
            box_side: [0.2, 0.8],
            half_size: 2.5,
            goal_gap: 0.38,
            start_gap: 0.3,
        }
    }
}

/// The most obstacles a clutter scene may have.
pub const MAX_CLUTTER: u32 = 50;

impl ClutterConfig {
    pub fn validate(&self) -> Result<(), Error> {
        let ordered = |r: [f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] > 0.0 && r[0] <= r[1];
        let ok = self.count[0] <= self.count[1]
            && self.count[1] <= MAX_CLUTTER
            && ordered(self.radius)
            && ordered(self.box_side)
            && [self.half_size, self.goal_gap, self.start_gap].iter().all(|v| v.is_finite() && *v >= 0.0)
            && self.half_size > 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::config(
                "scene.clutter",
                format!(
                    "needs count [low, high] with high <= {MAX_CLUTTER}, radius and box_side [low, high] with \
                     0 < low <= high, half_size > 0, goal_gap and start_gap >= 0 (m); got {self:?}"
                ),
            ))
        }
    }
}

/// `[scene.single_obstacle]`: the authors' obstacle task (SPEC section 9), with its defects fixed. Their post is
/// an ellipsoid of horizontal radius 0.2 m, its centre at a distance drawn in `from_goal` and an angle drawn
/// in [0, 2 pi) around the goal, redrawn until it stands `from_robot` from the robot. Their code leaves the
/// rest to chance; here the post is also redrawn until the robot's footprint at its start is clear of it and
/// the goal can be reached without touching it (`goal_gap`), and its draws come from the env's seed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SingleObstacleConfig {
    /// The post's radius (m).
    pub radius: f64,
    /// The range of its centre's distance from the goal (m).
    pub from_goal: [f64; 2],
    /// The least distance of its centre from the robot's centre at the episode's start (m).
    pub from_robot: f64,
    /// The least distance between its edge and the goal (m): the robot's half-width with its wheels (0.33 m)
    /// and the collision margin let it stand at the goal clear of the post, heading past it.
    pub goal_gap: f64,
}

impl Default for SingleObstacleConfig {
    fn default() -> Self {
        Self {
            radius: 0.2,
            from_goal: [0.3, 1.5],
            from_robot: 0.76,
            goal_gap: 0.38,
        }
    }
}

impl SingleObstacleConfig {
    pub fn validate(&self) -> Result<(), Error> {
        let key = "scene.single_obstacle";
        let [near, far] = self.from_goal;
        let finite = [self.radius, near, far, self.from_robot, self.goal_gap].iter().all(|v| v.is_finite());
        if !finite || self.radius <= 0.0 || near < 0.0 || far <= near || self.from_robot < 0.0 || self.goal_gap < 0.0 {
            return Err(Error::config(
                key,
                format!(
                    "needs radius > 0, 0 <= from_goal[0] < from_goal[1], from_robot >= 0 and goal_gap >= 0 (m), \
                     got {self:?}"
                ),
            ));
        }
        if far < self.radius + self.goal_gap {
            return Err(Error::config(
                key,
                format!(
                    "from_goal[1] = {far} leaves no room: the post's edge must be goal_gap = {} from the goal",
                    self.goal_gap
                ),
            ));
        }
        Ok(())
    }
}

/// Draws of an episode's own obstacle before the sampler gives up: the constraints leave most of the annulus
/// free, so this is never reached but by a config that leaves no room at all.
const MAX_OBSTACLE_DRAWS: u32 = 10_000;

/// The obstacles each episode adds (`scene.kind`), drawn from the env's seed.
#[derive(Clone, Debug)]
pub struct EpisodeScenes {
    kind: SceneKind,
    single: SingleObstacleConfig,
    clutter: ClutterConfig,
    bay: ChargerBayConfig,
    footprint: Footprint,
    margin: f64,
    workspace_half_size: f64,
    /// Whether the goal that [`EpisodeScenes::goal`] chose last is entered in reverse (its bay's back lies
    /// behind its heading); consumed by the next draw.
    reverse: Option<bool>,
    rng: ChaCha8Rng,
}

impl EpisodeScenes {
    pub fn new(config: &Config, seed: u64) -> Self {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        // Another stream than the goals', the actuators' and the scanner's.
        key[8..16].copy_from_slice(b"obstacle");
        Self {
            kind: config.scene.kind,
            single: config.scene.single_obstacle,
            clutter: config.scene.clutter,
            bay: config.scene.charger_bay,
            footprint: Footprint::of(config),
            margin: config.scene.collision_margin,
            workspace_half_size: config.task.workspace_half_size,
            reverse: None,
            rng: ChaCha8Rng::from_seed(key),
        }
    }

    /// The goal pose this scene puts an episode's goal at, in the episode frame whose origin is `anchor` (world
    /// frame): the charger bay's back, drawn here; `None` for the other kinds, whose goal is the task's.
    pub fn goal(&mut self, anchor: &Pose2) -> Option<Pose2> {
        if self.kind != SceneKind::ChargerBay {
            return None;
        }
        let b = self.bay;
        let inner = self.workspace_half_size - b.wall_thickness;
        for _ in 0..MAX_OBSTACLE_DRAWS {
            let distance = b.start_distance[0] + (b.start_distance[1] - b.start_distance[0]) * self.unit();
            let bearing = 2.0 * std::f64::consts::PI * self.unit() - std::f64::consts::PI;
            let axis = 2.0 * std::f64::consts::PI * self.unit() - std::f64::consts::PI;
            let reverse = self.unit() < b.reverse_share;
            let goal = [distance * bearing.cos(), distance * bearing.sin()];
            // The opening (-axis) faces the start (at the origin, -goal from the goal) within facing_start_deg.
            let facing = (-(axis.cos() * goal[0] + axis.sin() * goal[1]) / distance).clamp(-1.0, 1.0).acos();
            let world_walls = self.bay.walls(anchor.point_to_outer(goal), anchor.yaw + axis);
            let inside = world_walls.iter().all(|w| {
                let Obstacle::Wall { from, to, .. } = w else { unreachable!("a bay is walls") };
                [from, to].iter().all(|p| p[0].abs() <= inner && p[1].abs() <= inner)
            });
            if facing <= b.facing_start_deg.to_radians() && inside {
                self.reverse = Some(reverse);
                let heading = if reverse { axis + std::f64::consts::PI } else { axis };
                return Some(Pose2 { x: goal[0], y: goal[1], yaw: crate::task::wrap_angle(heading) });
            }
        }
        panic!("scene.charger_bay found no place for its bay after {MAX_OBSTACLE_DRAWS} draws: {b:?}")
    }

    /// The obstacles of an episode whose goal is `goal` (its heading too) with the robot in `robot`, both in the
    /// world frame. Draws nothing for the fixed kind, so a run without episode obstacles keeps its random
    /// streams. A charger bay stands around the goal, its back ahead of the goal's heading unless
    /// [`EpisodeScenes::goal`] chose a reverse entry (a goal given from outside is entered forwards).
    pub fn draw(&mut self, goal: Pose2, robot: &RobotState) -> Vec<Obstacle> {
        match self.kind {
            SceneKind::Fixed => Vec::new(),
            SceneKind::SingleObstacle => vec![self.single_obstacle(goal.position(), robot)],
            SceneKind::Clutter => self.clutter(goal.position(), robot),
            SceneKind::ChargerBay => {
                let reverse = self.reverse.take().unwrap_or(false);
                let axis = if reverse { goal.yaw + std::f64::consts::PI } else { goal.yaw };
                self.bay.walls(goal.position(), axis).to_vec()
            }
        }
    }

    fn unit(&mut self) -> f64 {
        unit_interval(self.rng.next_u64())
    }

    /// A uniform draw in `[range[0], range[1]]`.
    fn uniform(&mut self, range: [f64; 2]) -> f64 {
        range[0] + (range[1] - range[0]) * unit_interval(self.rng.next_u64())
    }

    fn clutter(&mut self, goal: Point, robot: &RobotState) -> Vec<Obstacle> {
        let c = self.clutter;
        let count = c.count[0] + (self.rng.next_u64() % u64::from(c.count[1] - c.count[0] + 1)) as u32;
        let square = [-c.half_size, c.half_size];
        (0..count)
            .map(|_| {
                for _ in 0..MAX_OBSTACLE_DRAWS {
                    let at = [robot.x + self.uniform(square), robot.y + self.uniform(square)];
                    let yaw = self.uniform([-std::f64::consts::PI, std::f64::consts::PI]);
                    let obstacle = match self.rng.next_u64() % 3 {
                        0 => Obstacle::Circle { at, radius: self.uniform(c.radius) },
                        1 => Obstacle::Ellipse { at, radii: [self.uniform(c.radius), self.uniform(c.radius)], yaw },
                        _ => Obstacle::Box { at, size: [self.uniform(c.box_side), self.uniform(c.box_side)], yaw },
                    };
                    let clear_of_goal = obstacle.polygon().distance_to_point(goal) >= c.goal_gap;
                    let clear_of_start =
                        Scene { obstacles: vec![obstacle.clone()] }.clearance(&self.footprint, robot) >= c.start_gap;
                    if clear_of_goal && clear_of_start {
                        return obstacle;
                    }
                }
                panic!("scene.clutter left no room for an obstacle after {MAX_OBSTACLE_DRAWS} draws: {c:?}")
            })
            .collect()
    }

    fn single_obstacle(&mut self, goal: Point, robot: &RobotState) -> Obstacle {
        let c = self.single;
        for _ in 0..MAX_OBSTACLE_DRAWS {
            let r = c.from_goal[0] + (c.from_goal[1] - c.from_goal[0]) * unit_interval(self.rng.next_u64());
            let angle = 2.0 * std::f64::consts::PI * unit_interval(self.rng.next_u64());
            let at = [goal[0] + r * angle.cos(), goal[1] + r * angle.sin()];
            let post = Obstacle::Circle { at, radius: c.radius };
            let from_robot = (at[0] - robot.x).hypot(at[1] - robot.y);
            let start_clear = Scene { obstacles: vec![post.clone()] }.clearance(&self.footprint, robot) >= self.margin;
            if r - c.radius >= c.goal_gap && from_robot >= c.from_robot && start_clear {
                return post;
            }
        }
        panic!("scene.single_obstacle left no room for its post after {MAX_OBSTACLE_DRAWS} draws: {c:?}")
    }
}

/// What a collision is and what it costs, from `[scene]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollisionRule {
    pub margin: f64,
    pub penalty: f64,
    pub terminate: bool,
}

impl CollisionRule {
    pub fn of(config: &SceneConfig) -> Self {
        Self {
            margin: config.collision_margin,
            penalty: config.collision_penalty,
            terminate: config.terminate_on_collision,
        }
    }

    /// Whether a step that ends at `clearance` collides.
    pub fn collides(&self, clearance: f64) -> bool {
        clearance < self.margin
    }

    /// The reward a step gets for colliding or not: `-penalty` or 0. It does not depend on the goal.
    pub fn reward(&self, collided: bool) -> f64 {
        if collided { -self.penalty } else { 0.0 }
    }
}

/// The obstacles of a run's world: `[scene] obstacles` and the four walls at the workspace border (where the
/// rapier backend stands its walls, `physics.rapier.wall_thickness` thick), which a scan sees too.
pub fn world_scene(config: &Config) -> Scene {
    let (d, t) = (config.task.workspace_half_size, config.physics.rapier.wall_thickness);
    let long = 2.0 * (d + 2.0 * t);
    let mut obstacles = config.scene.obstacles.clone();
    for (at, size) in [
        ([d + t / 2.0, 0.0], [t, long]),
        ([-d - t / 2.0, 0.0], [t, long]),
        ([0.0, d + t / 2.0], [long, t]),
        ([0.0, -d - t / 2.0], [long, t]),
    ] {
        obstacles.push(Obstacle::Box { at, size, yaw: 0.0 });
    }
    Scene { obstacles }
}

/// What an env senses of its world besides the robot's state: the range scan of its layout, with noise drawn
/// from the env's seed; and how near the robot's body is to the world (the collision test).
#[derive(Clone, Debug)]
pub struct Sensors {
    scene: Scene,
    /// How many of `scene`'s obstacles are the config's (`scene.obstacles`); the four walls follow them.
    configured: usize,
    /// How many of `scene`'s obstacles are the run's (fixed ones and walls); an episode's follow them.
    fixed: usize,
    footprint: Footprint,
    scan: Option<ScanGeometry>,
    noise: f64,
    rng: ChaCha8Rng,
    ranges: Vec<f64>,
}

impl Sensors {
    /// The sensors of `config`'s layout in its world, for an env drawing goals from `seed`.
    pub fn new(config: &Config, seed: u64) -> Self {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        // Another stream than the goals' and the actuators'.
        key[8..16].copy_from_slice(b"scanner!");
        let scan = config.task.observation.scan().copied();
        let scene = world_scene(config);
        Self {
            configured: config.scene.obstacles.len(),
            fixed: scene.obstacles.len(),
            scene,
            footprint: Footprint::of(config),
            scan,
            noise: config.scene.scan_noise,
            rng: ChaCha8Rng::from_seed(key),
            ranges: vec![0.0; scan.map_or(0, |g| g.beams)],
        }
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The obstacles but the workspace walls: the config's and the episode's (world frame).
    pub fn obstacles_within_walls(&self) -> impl Iterator<Item = &Obstacle> {
        let o = &self.scene.obstacles;
        o[..self.configured].iter().chain(&o[self.fixed..])
    }

    /// The footprint's outline and the scan's hit points of a robot in `state` (world frame), for figures:
    /// the five polygons of [`Footprint::bodies`], and where each beam of the layout's scan ends (none without
    /// a scan), noiseless.
    pub fn outline_and_scan(&self, state: &RobotState) -> (Vec<Vec<Point>>, Vec<Point>) {
        let outline = self.footprint.bodies(state).into_iter().map(|p| p.vertices).collect();
        let Some(geometry) = &self.scan else { return (outline, Vec::new()) };
        let mut ranges = vec![0.0; geometry.beams];
        self.scene.scan(geometry, state, &mut ranges);
        let hits = ranges
            .iter()
            .zip(geometry.angles())
            .map(|(r, a)| {
                let (s, c) = (state.yaw + a).sin_cos();
                [state.x + r * c, state.y + r * s]
            })
            .collect();
        (outline, hits)
    }

    /// Puts an episode's own obstacles (world frame) beside the run's fixed ones and walls.
    pub fn set_episode_obstacles(&mut self, obstacles: &[Obstacle]) {
        self.scene.obstacles.truncate(self.fixed);
        self.scene.obstacles.extend_from_slice(obstacles);
    }

    /// The smallest distance between the robot's footprint in `state` (world frame) and the world's obstacles
    /// and walls (0 on contact).
    pub fn clearance(&self, state: &RobotState) -> f64 {
        self.scene.clearance(&self.footprint, state)
    }

    /// The scan from the robot in `state` (world frame); empty when the layout has none.
    pub fn read(&mut self, state: &RobotState) -> &[f64] {
        if let Some(geometry) = &self.scan {
            self.scene.scan(geometry, state, &mut self.ranges);
            if self.noise > 0.0 {
                for range in &mut self.ranges {
                    let noisy = *range + self.noise * standard_normal(&mut self.rng);
                    *range = noisy.clamp(0.0, geometry.max_range);
                }
            }
        }
        &self.ranges
    }
}

/// One draw of N(0, 1) (Box-Muller).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - unit_interval(rng.next_u64()); // (0, 1]: the logarithm stays finite
    let u2 = unit_interval(rng.next_u64());
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::{ObsField, ObservationLayout};

    fn at(x: f64, y: f64, yaw: f64) -> RobotState {
        RobotState { x, y, yaw, ..RobotState::default() }
    }

    #[test]
    fn obstacles_read_from_toml_and_bad_ones_name_the_problem() {
        #[derive(Debug, Deserialize)]
        struct T {
            obstacles: Vec<Obstacle>,
        }
        let t: T = toml::from_str(
            r#"obstacles = [
                { shape = "circle", at = [1.0, 0.5], radius = 0.2 },
                { shape = "ellipse", at = [0.0, 2.0], radii = [0.4, 0.2], yaw = 0.5 },
                { shape = "box", at = [-1.0, 0.0], size = [0.5, 0.3] },
                { shape = "wall", from = [0.0, -1.0], to = [2.0, -1.0] },
            ]"#,
        )
        .unwrap();
        assert_eq!(t.obstacles[3], Obstacle::Wall { from: [0.0, -1.0], to: [2.0, -1.0], thickness: 0.05 });
        assert_eq!(t.obstacles[2].as_box(), Some(([-1.0, 0.0], 0.0, [0.5, 0.3])));
        let with_height = r#"obstacles = [{ shape = "circle", at = [0.0, 0.0], radius = 1.0, height = 2.0 }]"#;
        let unknown = toml::from_str::<T>(with_height);
        assert!(unknown.unwrap_err().to_string().contains("height"));
        let e = Obstacle::Circle { at: [0.0, 0.0], radius: -1.0 }.validate("scene.obstacles[0]").unwrap_err();
        assert!(e.to_string().contains("scene.obstacles[0]") && e.to_string().contains("radius"), "{e}");
        let flat = Obstacle::Wall { from: [1.0, 1.0], to: [1.0, 1.0], thickness: 0.05 };
        assert!(flat.validate("w").unwrap_err().to_string().contains("length"));
    }

    #[test]
    fn an_envs_scan_sees_the_obstacles_and_the_workspace_walls_with_seeded_noise() {
        let mut config = Config::default();
        let fields = vec![ObsField::RobotPosition, ObsField::GoalPosition, ObsField::Yaw, ObsField::RangeScan];
        let four_beams = ScanGeometry { beams: 4, ..ScanGeometry::default() };
        config.task.observation = ObservationLayout::with_scan(fields, Some(four_beams)).unwrap();
        config.scene.obstacles = vec![Obstacle::Circle { at: [1.0, 0.0], radius: 0.25 }];
        let d = config.task.workspace_half_size;
        let max = ScanGeometry::default().max_range;
        let mut sensors = Sensors::new(&config, 7);
        let ranges = sensors.read(&at(0.0, 0.0, 0.0)).to_vec();
        // Behind, right, ahead, left: the post ahead at 0.75 m; the walls 4 m away on the other sides.
        assert_eq!(ranges, vec![d, d, 0.75, d].into_iter().map(|r: f64| r.min(max)).collect::<Vec<_>>());
        config.scene.scan_noise = 0.05;
        let noisy = |seed| Sensors::new(&config, seed).read(&at(0.0, 0.0, 0.0)).to_vec();
        assert_eq!(noisy(7), noisy(7), "the same seed, the same noise");
        assert_ne!(noisy(7), noisy(8));
        assert!(noisy(7).iter().zip(&ranges).all(|(n, r)| (n - r).abs() < 0.3 && *n <= max));
        // Without a scan in the layout nothing is read.
        assert!(Sensors::new(&Config::default(), 7).read(&at(0.0, 0.0, 0.0)).is_empty());
    }

    #[test]
    fn the_single_obstacle_task_draws_its_post_around_the_goal_within_every_rule() {
        let mut config = Config::default();
        config.scene.kind = SceneKind::SingleObstacle;
        let c = config.scene.single_obstacle;
        let footprint = Footprint::of(&config);
        let mut scenes = EpisodeScenes::new(&config, 5);
        let robot = at(0.0, 0.0, 0.0);
        let mut goals = crate::task::GoalSampler::new(5, 2.0, 0.15).unwrap();
        let mut spread = [f64::INFINITY, 0.0f64];
        for _ in 0..2000 {
            let goal = goals.next_goal();
            let drawn = scenes.draw(Pose2::at(goal), &robot);
            let [Obstacle::Circle { at, radius }] = drawn[..] else { panic!("one post: {drawn:?}") };
            assert_eq!(radius, c.radius);
            let from_goal = (at[0] - goal[0]).hypot(at[1] - goal[1]);
            assert!(from_goal >= c.from_goal[0] && from_goal <= c.from_goal[1] && from_goal - radius >= c.goal_gap);
            assert!(at[0].hypot(at[1]) >= c.from_robot);
            assert!(Scene { obstacles: drawn.clone() }.clearance(&footprint, &robot) >= config.scene.collision_margin);
            spread = [spread[0].min(from_goal), spread[1].max(from_goal)];
        }
        assert!(spread[0] < c.radius + c.goal_gap + 0.05 && spread[1] > 1.45, "the whole annulus is used: {spread:?}");
        // The same seed draws the same posts; the fixed kind draws none.
        let first = |seed| EpisodeScenes::new(&config, seed).draw(Pose2::at([1.0, 1.0]), &robot);
        assert_eq!(first(5), first(5));
        assert_ne!(first(5), first(6));
        assert!(EpisodeScenes::new(&Config::default(), 5).draw(Pose2::at([1.0, 1.0]), &robot).is_empty());
        let mut cramped = config.scene.single_obstacle;
        cramped.from_goal = [0.3, 0.5];
        assert!(cramped.validate().unwrap_err().to_string().contains("no room"));
    }

    #[test]
    fn clutter_strews_seeded_obstacles_of_every_shape_clear_of_the_goal_and_the_start() {
        let mut config = Config::default();
        config.scene.kind = SceneKind::Clutter;
        let c = config.scene.clutter;
        let footprint = Footprint::of(&config);
        let mut scenes = EpisodeScenes::new(&config, 9);
        let robot = at(0.0, 0.0, 0.0);
        let mut goals = crate::task::GoalSampler::new(9, 2.0, 0.15).unwrap();
        let (mut counts, mut shapes) = ([0usize; 7], [0usize; 3]);
        for _ in 0..500 {
            let goal = goals.next_goal();
            let drawn = scenes.draw(Pose2::at(goal), &robot);
            counts[drawn.len()] += 1;
            for o in &drawn {
                shapes[match o {
                    Obstacle::Circle { .. } => 0,
                    Obstacle::Ellipse { .. } => 1,
                    _ => 2,
                }] += 1;
                assert!(o.polygon().distance_to_point(goal) >= c.goal_gap, "{o:?} too near the goal {goal:?}");
                let alone = Scene { obstacles: vec![o.clone()] };
                assert!(alone.clearance(&footprint, &robot) >= c.start_gap, "{o:?} too near the start");
                assert!(o.validate("clutter").is_ok());
            }
        }
        assert!(counts.iter().all(|&n| n > 40), "every count 0-6 about equally often: {counts:?}");
        assert!(shapes.iter().all(|&n| n > 300), "every shape: {shapes:?}");
        let first = |seed| EpisodeScenes::new(&config, seed).draw(Pose2::at([1.0, 1.0]), &robot);
        assert_eq!(first(9), first(9));
    }

    #[test]
    fn a_wall_is_a_box_along_its_line() {
        let wall = Obstacle::Wall { from: [0.0, 0.0], to: [0.0, 2.0], thickness: 0.1 };
        let (centre, yaw, size) = wall.as_box().unwrap();
        assert_eq!(centre, [0.0, 1.0]);
        assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(size, [2.0, 0.1]);
    }

    #[test]
    fn clearance_is_the_gap_between_the_footprint_and_the_nearest_obstacle() {
        let f = Footprint::default();
        // A post 1 m ahead of the robot's centre.
        let post = Scene { obstacles: vec![Obstacle::Circle { at: [1.0, 0.0], radius: 0.1 }] };
        let robot = at(0.0, 0.0, 0.0);
        // The axles stand 0.275 m either side of the centre, the chassis 0.025 m behind it. The front-left
        // wheel's front inner corner, (0.275 + 0.21, 0.279 - 0.05), is nearer than the chassis front at 0.425 m.
        let near = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(near(f.axles[0], 0.275) && near(f.axles[1], -0.275) && near(f.chassis_ahead, -0.025), "{f:?}");
        let corner = (1.0f64 - 0.485).hypot(0.229);
        let gap = post.clearance(&f, &robot);
        assert!((gap - (corner - 0.1)).abs() < 1e-12 && gap < 1.0 - 0.1 - 0.425, "{gap}");
        // A wall 0.5 m left of the centre, its near face at 0.475 m: the wheels' outer faces at 0.279 + 0.05 m
        // stand 4 mm outside the chassis side (0.325 m), so the gap is 0.146 m.
        let wall = Scene { obstacles: vec![Obstacle::Wall { from: [-2.0, 0.5], to: [2.0, 0.5], thickness: 0.05 }] };
        assert!((wall.clearance(&f, &robot) - 0.146).abs() < 1e-12, "{}", wall.clearance(&f, &robot));
        // Turned 90 deg towards it, the robot's front wheels reach past the wall: contact.
        assert_eq!(wall.clearance(&f, &at(0.0, 0.0, std::f64::consts::FRAC_PI_2)), 0.0);
        assert_eq!(Scene::default().clearance(&f, &robot), f64::INFINITY);
    }

    #[test]
    fn a_scan_reads_each_obstacle_where_its_beam_meets_it() {
        let scan = ScanGeometry { beams: 4, ..ScanGeometry::default() };
        // Beams at -180, -90, 0 and 90 deg from the heading.
        let angles = scan.angles();
        assert!((angles[0] + std::f64::consts::PI).abs() < 1e-12 && angles[2].abs() < 1e-12);
        let scene = Scene {
            obstacles: vec![
                Obstacle::Circle { at: [2.0, 0.0], radius: 0.5 },
                Obstacle::Box { at: [0.0, -3.0], size: [1.0, 1.0], yaw: 0.0 },
            ],
        };
        let mut ranges = [0.0; 4];
        scene.scan(&scan, &at(0.0, 0.0, 0.0), &mut ranges);
        assert!((ranges[2] - 1.5).abs() < 1e-12, "ahead: {ranges:?}");
        assert!((ranges[1] - 2.5).abs() < 1e-12, "right: {ranges:?}");
        assert_eq!(ranges[0], scan.max_range, "behind: nothing");
        assert_eq!(ranges[3], scan.max_range, "left: nothing");
        // Turned to face the box, the beam ahead reads it.
        scene.scan(&scan, &at(0.0, 0.0, -std::f64::consts::FRAC_PI_2), &mut ranges);
        assert!((ranges[2] - 2.5).abs() < 1e-12, "{ranges:?}");
        // An arc of 3 beams over 90 deg has its ends on the arc's edges.
        let arc = ScanGeometry { beams: 3, fov_deg: 90.0, ..ScanGeometry::default() }.angles();
        let quarter = std::f64::consts::FRAC_PI_4;
        assert!((arc[0] + quarter).abs() < 1e-12 && (arc[2] - quarter).abs() < 1e-12);
        let none = ScanGeometry { beams: 0, ..ScanGeometry::default() }.validate("task.observation").unwrap_err();
        assert!(none.to_string().contains("beams"), "{none}");
    }
}
