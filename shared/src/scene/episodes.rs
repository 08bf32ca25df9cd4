//! The obstacles each episode adds (`scene.kind`): the authors' single post, clutter, a charger bay; drawn from
//! the env's seed.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::{Footprint, Obstacle, Scene};
use crate::config::Config;
use crate::error::Error;
use crate::geometry::{Point, transform};
use crate::robot::RobotState;
use crate::task::{Pose2, unit_interval};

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

/// `[scene.single_obstacle]`: the authors' obstacle task (arXiv 2510.10332 and its env code), with its defects
/// fixed. Their post is an ellipsoid of horizontal radius 0.2 m, its centre at a distance drawn in `from_goal`
/// and an angle drawn in [0, 2 pi) around the goal, redrawn until it stands `from_robot` from the robot. Their
/// code leaves the rest to chance; here the post is also redrawn until the robot's footprint at its start is clear
/// of it and the goal can be reached without touching it (`goal_gap`), and its draws come from the env's seed.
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
            let distance = self.uniform(b.start_distance);
            let bearing = self.uniform([-std::f64::consts::PI, std::f64::consts::PI]);
            let axis = self.uniform([-std::f64::consts::PI, std::f64::consts::PI]);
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
        range[0] + (range[1] - range[0]) * self.unit()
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
            let r = self.uniform(c.from_goal);
            let angle = 2.0 * std::f64::consts::PI * self.unit();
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
