//! Static obstacles, the robot's footprint among them, and the range scan that sees them.
//!
//! A field robot knows its obstacles through its LiDAR, and it is judged by whether its body touched one. This
//! module holds both sides as plain 2-D data, the same for every backend: a [`Scene`] is a list of
//! [`Obstacle`]s in the world frame (the workspace square's, where the robot starts an episode at the origin),
//! [`Footprint`] is the chassis and the four wheels in the robot's frame (the wheels turn with their steering
//! angles), [`Scene::clearance`] is the smallest distance between them (0 on contact) and [`Scene::scan`] casts the
//! beams of a planar scan from the robot's pose. The kinematic backend uses them as they are; the rapier backend
//! builds its colliders from the same obstacles, so what the policy sees and what it hits cannot disagree.
//!
//! One concept per file: `obstacle.rs` (the shapes), `footprint.rs` (the robot's outline), `scan.rs` (the scan's
//! geometry), `episodes.rs` (the obstacles each episode adds) and `sensors.rs` (what an env measures with them).

mod episodes;
mod footprint;
mod obstacle;
mod scan;
mod sensors;

pub use episodes::{ChargerBayConfig, ClutterConfig, EpisodeScenes, MAX_CLUTTER, SceneKind, SingleObstacleConfig};
pub use footprint::Footprint;
pub use obstacle::Obstacle;
pub use scan::{MAX_BEAMS, ScanGeometry};
pub use sensors::{CollisionRule, Sensors};

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::error::Error;
use crate::geometry::Polygon;
use crate::robot::RobotState;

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
    /// A step whose clearance is under this (m) pays `proximity_penalty` times how far into the zone it is,
    /// from 0 at its edge to 1 at contact: a warning before the collision, which a binary penalty gives only
    /// once it is too late to turn. 0: none. Goal-free, so HER keeps it like the collision penalty.
    pub proximity_zone: f64,
    /// The proximity cost at contact (see `proximity_zone`).
    pub proximity_penalty: f64,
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
            proximity_zone: 0.0,
            proximity_penalty: 0.0,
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
            ("scene.proximity_zone", self.proximity_zone),
            ("scene.proximity_penalty", self.proximity_penalty),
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
        self.clearance_with(&self.outlines(), footprint, state)
    }

    /// Every obstacle's outline ([`Obstacle::polygon`]), in order: what [`Scene::clearance_with`] and
    /// [`Scene::scan_with`] take, so that a scene measured every step builds them once.
    pub fn outlines(&self) -> Vec<Polygon> {
        self.obstacles.iter().map(Obstacle::polygon).collect()
    }

    /// [`Scene::clearance`] with the obstacles' outlines already built.
    pub fn clearance_with(&self, outlines: &[Polygon], footprint: &Footprint, state: &RobotState) -> f64 {
        if self.obstacles.is_empty() {
            return f64::INFINITY;
        }
        let bodies = footprint.bodies(state);
        let mut best = f64::INFINITY;
        for (obstacle, outline) in self.obstacles.iter().zip(outlines) {
            for body in &bodies {
                best = best.min(obstacle.distance_with(outline, body));
            }
        }
        best
    }

    /// The noiseless ranges of `scan` from the robot in `state` (world frame) into `out` (one per beam).
    pub fn scan(&self, scan: &ScanGeometry, state: &RobotState, out: &mut [f64]) {
        self.scan_with(&self.outlines(), scan, state, out)
    }

    /// [`Scene::scan`] with the obstacles' outlines already built.
    pub fn scan_with(&self, outlines: &[Polygon], scan: &ScanGeometry, state: &RobotState, out: &mut [f64]) {
        assert_eq!(out.len(), scan.beams, "a range buffer of the wrong length");
        let origin = [state.x, state.y];
        for (range, angle) in out.iter_mut().zip(scan.angles()) {
            let (s, c) = (state.yaw + angle).sin_cos();
            *range = self
                .obstacles
                .iter()
                .zip(outlines)
                .filter_map(|(o, outline)| o.ray_cast_with(outline, origin, [c, s]))
                .fold(scan.max_range, f64::min);
        }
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


#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::{ObsField, ObservationLayout};
    use crate::task::Pose2;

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
