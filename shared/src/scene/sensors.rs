//! What an env senses of its world besides the robot's state (the scan, the clearance), and what a collision is.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

use super::{Footprint, Obstacle, ScanGeometry, Scene, SceneConfig, world_scene};
use crate::config::Config;
use crate::geometry::{Point, Polygon};
use crate::robot::RobotState;
use crate::task::unit_interval;

/// What a collision is and what it costs, from `[scene]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollisionRule {
    pub margin: f64,
    pub penalty: f64,
    pub terminate: bool,
    pub proximity_zone: f64,
    pub proximity_penalty: f64,
    /// Whether anything reads the clearance: the run has obstacles, or a collision costs or ends something. A
    /// run without either (the paper's task) skips the measurement, which is most of a kinematic step's cost.
    pub measured: bool,
}

impl CollisionRule {
    pub fn of(config: &SceneConfig) -> Self {
        Self {
            margin: config.collision_margin,
            penalty: config.collision_penalty,
            terminate: config.terminate_on_collision,
            proximity_zone: config.proximity_zone,
            proximity_penalty: config.proximity_penalty,
            measured: config.has_obstacles()
                || config.collision_penalty > 0.0
                || config.terminate_on_collision
                || config.proximity_penalty > 0.0,
        }
    }

    /// Whether a step that ends at `clearance` collides.
    pub fn collides(&self, clearance: f64) -> bool {
        clearance < self.margin
    }

    /// The reward a step that ends at `clearance` gets for its nearness to the world: `-penalty` if it collides,
    /// plus `-proximity_penalty * (1 - clearance / proximity_zone)` inside the zone. It does not depend on the
    /// goal.
    pub fn reward(&self, clearance: f64) -> f64 {
        let collision = if self.collides(clearance) { -self.penalty } else { 0.0 };
        let depth =
            if self.proximity_zone > 0.0 { (1.0 - clearance / self.proximity_zone).clamp(0.0, 1.0) } else { 0.0 };
        collision - self.proximity_penalty * depth
    }
}

/// What an env senses of its world besides the robot's state: the range scan of its layout, with noise drawn
/// from the env's seed; and how near the robot's body is to the world (the collision test).
#[derive(Clone, Debug)]
pub struct Sensors {
    scene: Scene,
    /// `scene`'s outlines, built when its obstacles change rather than at every step.
    outlines: Vec<Polygon>,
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
            outlines: scene.outlines(),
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
        self.scene.scan_with(&self.outlines, geometry, state, &mut ranges);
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
        self.outlines.truncate(self.fixed);
        self.outlines.extend(obstacles.iter().map(Obstacle::polygon));
    }

    /// The smallest distance between the robot's footprint in `state` (world frame) and the world's obstacles
    /// and walls (0 on contact).
    pub fn clearance(&self, state: &RobotState) -> f64 {
        self.scene.clearance_with(&self.outlines, &self.footprint, state)
    }

    /// The scan of the last [`Sensors::read`] (what the controller saw last); empty when the layout has none.
    pub fn last_scan(&self) -> &[f64] {
        &self.ranges
    }

    /// The scan from the robot in `state` (world frame); empty when the layout has none.
    pub fn read(&mut self, state: &RobotState) -> &[f64] {
        if let Some(geometry) = &self.scan {
            self.scene.scan_with(&self.outlines, geometry, state, &mut self.ranges);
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

    #[test]
    fn the_proximity_cost_ramps_from_the_zone_edge_to_contact_and_adds_to_the_collision_penalty() {
        let config = SceneConfig {
            collision_margin: 0.05,
            collision_penalty: 5.0,
            proximity_zone: 0.25,
            proximity_penalty: 2.0,
            ..SceneConfig::default()
        };
        let rule = CollisionRule::of(&config);
        assert!(rule.measured, "a proximity cost needs the clearance");
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert_eq!(rule.reward(f64::INFINITY), 0.0);
        assert_eq!(rule.reward(0.25), 0.0);
        assert!(close(rule.reward(0.125), -1.0), "{}", rule.reward(0.125));
        assert!(close(rule.reward(0.05), -1.6), "at the margin, not yet a collision: {}", rule.reward(0.05));
        assert!(close(rule.reward(0.0), -7.0), "contact: {}", rule.reward(0.0));
        let without = CollisionRule::of(&SceneConfig { proximity_zone: 0.0, ..config.clone() });
        assert_eq!(without.reward(0.01), -5.0);
        assert_eq!(without.reward(0.1), 0.0);
    }
}
