//! The goal-reaching environment: a [`Plant`] wrapped with the action pipeline, the task and a reward.
//!
//! `Env` is what the learner's in-process loop (with the kinematic plant) and `sim-proc` (with physics) step. Its
//! contract:
//!
//! - [`Env::reset`] starts the next episode and returns its first observation. In reset mode the plant and the
//!   action pipeline are reset; in continual mode the robot keeps moving and only the episode frame is re-anchored
//!   to the robot's current pose (see [`crate::task`]) before the new goal is drawn; a continual goal is redrawn
//!   until it lies `task.continual_wall_margin` inside the workspace square, which stays fixed in the world; a
//!   robot that left the square starts the next goal from rest at the origin.
//! - [`Env::step`] applies one action. A non-finite action is an error and changes nothing; the caller may then
//!   apply a zero action, which [`Env::step_or_zero`] does for it. A non-finite plant state is an error too: the
//!   episode is then poisoned and the caller must reset.
//! - Success (d < d_th; for a pose goal also the heading within `heading_th`; with `require_stop` a stopped
//!   robot; held `hold_steps` steps) terminates. The time limit, leaving the workspace (a square fixed in the plant's world
//!   frame, where the simulator's walls stand) and FastRLap's stuck rule truncate.
//!   After either, `step` refuses until `reset` is called.

use crate::actuation::Actuation;
use crate::config::Config;
use crate::error::Error;
use crate::observation::Readings;
use crate::rewards::{Reward, RewardInput};
use crate::scene::{CollisionRule, EpisodeScenes, Scene, Sensors};
use crate::shield::{self, Shield};
use crate::robot::{
    ActionPipeline, CentreCommand, Plant, RobotParams, RobotState, double_ackermann,
};
use crate::task::{
    EpisodeMode, GoalError, GoalKind, GoalSampler, Pose2, SuccessTest, TaskConfig,
    outside_workspace,
};

/// The action applied in place of a rejected one: zero speed and zero steering targets, still rate limited,
/// so the robot slows down smoothly.
pub const ZERO_ACTION: [f32; 2] = [0.0, 0.0];

/// Facts about the current episode that the metrics need.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeInfo {
    /// The episode frame's origin in the plant's world frame (the robot's pose when the goal was drawn).
    /// In the episode frame the start pose is always (0, 0, 0).
    pub start_pose: Pose2,
    /// The goal position in the episode frame.
    pub goal: [f64; 2],
    /// The goal heading in the episode frame, for a pose goal.
    pub goal_heading: Option<f64>,
    /// Straight-line distance from the start position to the goal (m).
    pub straight_distance: f64,
    /// Length of the path the centre drove so far, forward and reverse (m).
    pub path_length: f64,
    /// Steps taken in this episode.
    pub steps: u32,
    /// Steps of this episode that collided (`scene.collision_margin`).
    pub collision_steps: u32,
    /// Steps of this episode whose command the shield changed (`[shield]`).
    pub shielded_steps: u32,
}

/// The result of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOutcome {
    /// The observation after the step, in the task's layout.
    pub obs: Vec<f32>,
    pub reward: f32,
    /// The episode ended in a terminal state (no bootstrapping): success, or a collision where
    /// `scene.terminate_on_collision` makes it one.
    pub terminated: bool,
    /// Time limit, workspace exit or stuck: the episode was cut (bootstrapping).
    pub truncated: bool,
    pub success: bool,
    /// Distance from the robot centre to the goal after the step (m).
    pub distance: f64,
    /// The goal heading minus the robot's after the step, in (-pi, pi] (0 for a position goal).
    pub heading_error: f64,
    /// The centre's speed after the step (m/s).
    pub speed: f64,
    /// The centre command actually applied.
    pub command: CentreCommand,
    /// The smallest distance between the robot's footprint and any obstacle or wall after the step (m); infinite
    /// when the run has no obstacles and a collision costs nothing (nothing reads it then).
    pub clearance: f64,
    /// The clearance is under `scene.collision_margin`.
    pub collided: bool,
    /// The part of `reward` that does not depend on the goal (the collision penalty): HER keeps it.
    pub goal_free_reward: f32,
    pub episode: EpisodeInfo,
}

/// Draws of a continual goal before the env gives up on the robot's spot and restarts from rest.
const MAX_CONTINUAL_GOAL_DRAWS: u32 = 10_000;

/// A goal-reaching env on any plant.
pub struct Env<P: Plant> {
    plant: P,
    task: TaskConfig,
    pipeline: ActionPipeline,
    actuation: Actuation,
    goals: GoalSampler,
    success: SuccessTest,
    reward: Reward,
    sensors: Sensors,
    episode_scenes: EpisodeScenes,
    collision: CollisionRule,
    /// `[shield]`: slows a command whose motion would bring the footprint to a return of the last scan.
    shield: Option<Shield>,
    /// The episode frame in the plant's world frame.
    anchor: Pose2,
    /// Pose of the centre in the episode frame after the last step or reset.
    pose: Pose2,
    /// The goal pose in the episode frame (heading 0 for a position goal).
    goal: Pose2,
    /// Consecutive steps at the goal so far (`task.hold_steps`).
    held: u32,
    episode: EpisodeInfo,
    plant_was_reset: bool,
    episode_over: bool,
}

impl<P: Plant> Env<P> {
    /// An env with the robot, task and reward sections of `config`, drawing goals from `seed`.
    /// Call [`Env::reset`] before the first step.
    pub fn new(plant: P, config: &Config, seed: u64) -> Result<Self, Error> {
        config.validate()?;
        let mut env = Self::from_parts(
            plant,
            config.robot,
            config.task.clone(),
            Reward::for_run(config),
            Actuation::new(&config.actuation, config.robot.dt, seed, config.learner.total_steps),
            Sensors::new(config, seed),
            EpisodeScenes::new(config, seed),
            CollisionRule::of(&config.scene),
            seed,
        )?;
        env.shield = Shield::of_config(config);
        Ok(env)
    }

    fn from_parts(
        plant: P,
        robot: RobotParams,
        task: TaskConfig,
        reward: Reward,
        actuation: Actuation,
        sensors: Sensors,
        episode_scenes: EpisodeScenes,
        collision: CollisionRule,
        seed: u64,
    ) -> Result<Self, Error> {
        let goals = GoalSampler::new(seed, task.goal_half_size, task.d_th)?.with_near_goals(seed, task.near_goals);
        Ok(Self {
            plant,
            success: SuccessTest::of(&task),
            task,
            pipeline: ActionPipeline::new(robot),
            actuation,
            goals,
            reward,
            sensors,
            episode_scenes,
            collision,
            shield: None,
            anchor: Pose2::default(),
            pose: Pose2::default(),
            goal: Pose2::default(),
            held: 0,
            episode: EpisodeInfo::default(),
            plant_was_reset: false,
            episode_over: true,
        })
    }

    /// Starts the next episode with a freshly drawn goal and returns its first observation.
    pub fn reset(&mut self) -> Vec<f32> {
        self.begin_episode();
        let mut goal = self.goals.next(self.task.goal);
        if let Some(scene_goal) = self.episode_scenes.goal(&self.anchor) {
            // A charger bay's goal is its back, inside the workspace by construction.
            goal = scene_goal;
        } else if self.task.mode == EpisodeMode::Continual {
            let mut draws = 1;
            while !self.reachable_in_world(goal.position()) {
                if draws == MAX_CONTINUAL_GOAL_DRAWS {
                    // The robot stands where hardly any goal of its frame is inside the walls: start over.
                    self.restart_from_rest();
                    draws = 0;
                }
                goal = self.goals.next(self.task.goal);
                draws += 1;
            }
        }
        self.set_goal_unchecked(goal)
    }

    /// Whether a goal of the episode frame lies inside the world's workspace square by the continual margin.
    fn reachable_in_world(&self, goal: [f64; 2]) -> bool {
        let world = self.anchor.point_to_outer(goal);
        let inner = self.task.workspace_half_size - self.task.continual_wall_margin;
        world[0].abs() <= inner && world[1].abs() <= inner
    }

    /// Starts the next episode with a given goal position (episode frame, i.e. relative to the robot's pose
    /// now), e.g. a goal sent by an operator. A goal outside the workspace or not finite is an error, and nothing
    /// changes. A pose task needs a heading too: [`Env::reset_with_pose`].
    pub fn reset_with_goal(&mut self, goal: [f64; 2]) -> Result<Vec<f32>, Error> {
        if self.task.goal == GoalKind::Pose {
            return Err(Error::invalid(
                "goal",
                format!(
                    "({}, {}) is a position, but this task's goals are poses (task.goal = \"pose\"): give a heading",
                    goal[0], goal[1]
                ),
            ));
        }
        self.reset_with_pose(Pose2::at(goal))
    }

    /// Starts the next episode with a given goal pose (episode frame). A position task ignores the heading.
    pub fn reset_with_pose(&mut self, goal: Pose2) -> Result<Vec<f32>, Error> {
        let world_goal = self.anchor_of_next_episode().point_to_outer(goal.position());
        if !(goal.x.is_finite() && goal.y.is_finite() && goal.yaw.is_finite())
            || outside_workspace(world_goal, self.task.workspace_half_size)
        {
            return Err(Error::invalid(
                "goal",
                format!(
                    "({}, {}, heading {}) is not finite or not inside the workspace [-{h}, {h}]^2 \
                     (task.workspace_half_size)",
                    goal.x,
                    goal.y,
                    goal.yaw,
                    h = self.task.workspace_half_size
                ),
            ));
        }
        self.begin_episode();
        let goal = match self.task.goal {
            GoalKind::Position => Pose2::at(goal.position()),
            GoalKind::Pose => Pose2 { yaw: crate::task::wrap_angle(goal.yaw), ..goal },
        };
        Ok(self.set_goal_unchecked(goal))
    }

    /// The frame the next episode will use: the robot's pose in continual mode, the rest pose otherwise.
    fn anchor_of_next_episode(&self) -> Pose2 {
        let state = self.plant.state();
        if self.task.mode == EpisodeMode::Continual
            && self.plant_was_reset
            && pose_is_finite(&state)
            && !outside_workspace([state.x, state.y], self.task.workspace_half_size)
        {
            Pose2::of(&state)
        } else {
            Pose2::default()
        }
    }

    fn begin_episode(&mut self) {
        let continual = self.task.mode == EpisodeMode::Continual && self.plant_was_reset;
        // A continual run whose plant diverged, or whose robot left the workspace, starts over from rest rather
        // than anchoring at NaN or beyond the walls.
        if !continual
            || !pose_is_finite(&self.plant.state())
            || outside_workspace(self.world_position(), self.task.workspace_half_size)
        {
            self.restart_from_rest();
        }
        self.anchor = Pose2::of(&self.plant.state());
        self.pose = Pose2::default();
        self.held = 0;
        self.reward.reset();
        self.actuation.begin_episode();
        self.episode_over = false;
    }

    fn restart_from_rest(&mut self) {
        self.plant.reset();
        self.pipeline.reset();
        self.actuation.rest();
        self.plant_was_reset = true;
        self.anchor = Pose2::of(&self.plant.state());
    }

    fn set_goal_unchecked(&mut self, goal: Pose2) -> Vec<f32> {
        let robot = self.plant.state();
        let world_position = self.anchor.point_to_outer(goal.position());
        let world_goal = Pose2 { yaw: self.anchor.yaw + goal.yaw, ..Pose2::at(world_position) };
        let obstacles = self.episode_scenes.draw(world_goal, &robot);
        self.sensors.set_episode_obstacles(&obstacles);
        self.plant.set_episode_obstacles(&obstacles);
        // A position goal has no heading (a charger bay's goal had one, for its walls).
        let goal = if self.task.goal == GoalKind::Position { Pose2::at(goal.position()) } else { goal };
        self.goal = goal;
        self.episode = EpisodeInfo {
            start_pose: self.anchor,
            goal: goal.position(),
            goal_heading: (self.task.goal == GoalKind::Pose).then_some(goal.yaw),
            straight_distance: goal.x.hypot(goal.y),
            path_length: 0.0,
            steps: 0,
            collision_steps: 0,
            shielded_steps: 0,
        };
        let local = self.local_state();
        self.pose = Pose2::of(&local);
        let readings = Readings {
            previous_command: self.pipeline.previous(),
            ranges: self.sensors.read(&self.plant.state()),
        };
        // After a reset the state is the plant's rest state re-expressed in its own frame: finite.
        self.task
            .observation
            .observe(&local, goal, &readings)
            .expect("a freshly anchored state is finite")
    }

    /// The centre in the plant's world frame, where the workspace square (and the simulator's walls) stand.
    fn world_position(&self) -> [f64; 2] {
        let state = self.plant.state();
        [state.x, state.y]
    }

    fn local_state(&self) -> RobotState {
        self.anchor.state_to_local(&self.plant.state())
    }

    /// Applies one action and advances the plant by one control period.
    pub fn step(&mut self, action: [f32; 2]) -> Result<StepOutcome, Error> {
        if self.episode_over {
            return Err(Error::invalid(
                "step",
                "the episode is over (or never started): call reset() first",
            ));
        }
        let (command, shielded) = shield::command(
            &mut self.pipeline,
            self.shield.as_mut(),
            action,
            self.sensors.last_scan(),
            self.plant.state().steer,
        )?;
        self.episode.shielded_steps += shielded as u32;
        let actuated = self.actuation.apply(command);
        let targets = double_ackermann(self.pipeline.params(), &actuated);
        self.plant.step(&actuated, &targets);
        // The plant's state once per step: a physics plant computes it from its bodies.
        let world = self.plant.state();
        let state = self.anchor.state_to_local(&world);
        let readings = Readings {
            previous_command: command,
            ranges: self.sensors.read(&world),
        };
        let obs = self
            .task
            .observation
            .observe(&state, self.goal, &readings)
            .inspect_err(|_| self.episode_over = true)?;

        let previous = self.pose;
        let pose = Pose2::of(&state);
        self.episode.path_length += (pose.x - previous.x).hypot(pose.y - previous.y);
        self.episode.steps += 1;
        self.pose = pose;

        let error = GoalError::between(pose, self.goal, self.task.goal);
        let speed = state.vx.hypot(state.vy);
        self.held = if self.success.reached(&error, speed) { self.held + 1 } else { 0 };
        let success = self.held >= self.task.hold_steps;
        let judged = self.reward.evaluate(&RewardInput {
            dx: error.dx,
            dy: error.dy,
            d_th: self.task.d_th,
            position: pose.position(),
            velocity: [state.vx, state.vy],
            goal: self.goal.position(),
            success,
            previous,
            pose,
            goal_pose: self.goal,
        });
        let clearance = if self.collision.measured { self.sensors.clearance(&world) } else { f64::INFINITY };
        let collided = self.collision.collides(clearance);
        self.episode.collision_steps += collided as u32;
        let goal_free_reward = self.collision.reward(clearance);
        // Added only where it is not 0, so that a run without obstacles keeps its rewards bit for bit.
        let reward = if goal_free_reward != 0.0 { judged.reward + goal_free_reward } else { judged.reward };
        let terminated = success || (collided && self.collision.terminate);
        let truncated = !terminated
            && (self.episode.steps >= self.task.max_episode_steps
                || outside_workspace([world.x, world.y], self.task.workspace_half_size)
                || judged.stuck);
        self.episode_over = terminated || truncated;
        Ok(StepOutcome {
            obs,
            reward: reward as f32,
            terminated,
            truncated,
            success,
            distance: error.distance,
            heading_error: error.heading,
            speed,
            command,
            clearance,
            collided,
            goal_free_reward: goal_free_reward as f32,
            episode: self.episode,
        })
    }

    /// Like [`Env::step`], but a non-finite action is replaced by [`ZERO_ACTION`]; the rejection is returned
    /// beside the outcome so the caller can report it.
    pub fn step_or_zero(
        &mut self,
        action: [f32; 2],
    ) -> Result<(StepOutcome, Option<Error>), Error> {
        match self.step(action) {
            Err(rejected @ Error::NonFiniteAction { .. }) => {
                Ok((self.step(ZERO_ACTION)?, Some(rejected)))
            }
            other => other.map(|o| (o, None)),
        }
    }

    /// Tells the env how many env steps the run has taken (all envs of all simulators): episodes that begin
    /// past `actuation.randomise_from` of the run draw their faults.
    pub fn set_run_env_steps(&mut self, steps: u64) {
        self.actuation.set_run_env_steps(steps);
    }

    /// The actuation faults in force in this episode.
    pub fn faults(&self) -> crate::actuation::Faults {
        self.actuation.faults()
    }

    /// The current episode's facts.
    pub fn episode(&self) -> &EpisodeInfo {
        &self.episode
    }

    /// Whether the last step ended the episode (or no episode was started).
    pub fn episode_over(&self) -> bool {
        self.episode_over
    }

    /// What the robot observes: the task's observation layout.
    pub fn layout(&self) -> &crate::observation::ObservationLayout {
        &self.task.observation
    }

    /// The obstacles and walls of the episode under way, in the plant's world frame.
    pub fn scene(&self) -> &Scene {
        self.sensors.scene()
    }

    /// What the env senses of its world (the scene, the footprint, the scan), for figures.
    pub fn sensors(&self) -> &Sensors {
        &self.sensors
    }

    /// The robot's state in the plant's world frame.
    pub fn world_state(&self) -> RobotState {
        self.plant.state()
    }

    pub fn task(&self) -> &TaskConfig {
        &self.task
    }

    pub fn plant(&self) -> &P {
        &self.plant
    }
}

fn pose_is_finite(s: &RobotState) -> bool {
    s.x.is_finite() && s.y.is_finite() && s.yaw.is_finite()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::{ObsField, ObservationLayout};
    use crate::rewards::RewardKind;
    use crate::robot::KinematicPlant;

    fn config_with(f: impl FnOnce(&mut Config)) -> Config {
        let mut c = Config::default();
        f(&mut c);
        c
    }

    fn env(config: &Config, seed: u64) -> Env<KinematicPlant> {
        Env::new(KinematicPlant::new(config.robot), config, seed).unwrap()
    }

    #[test]
    fn reset_observation_has_the_robot_at_the_origin_and_the_first_goal() {
        let c = Config::default();
        let mut e = env(&c, 9527);
        let obs = e.reset();
        let mut g = GoalSampler::new(9527, 2.0, 0.15).unwrap();
        let goal = g.next_goal();
        assert_eq!(&obs[..2], &[0.0, 0.0]);
        assert_eq!(obs[2..4], [goal[0] as f32, goal[1] as f32]);
        assert!(obs[4..].iter().all(|v| *v == 0.0));
    }

    #[test]
    fn driving_straight_reaches_a_goal_ahead_and_terminates() {
        let c = config_with(|c| c.task.max_episode_steps = 1000);
        let mut e = env(&c, 1);
        e.reset_with_goal([1.0, 0.0]).unwrap();
        let mut last = None;
        for _ in 0..200 {
            let o = e.step([1.0, 0.0]).unwrap();
            let over = o.terminated || o.truncated;
            last = Some(o);
            if over {
                break;
            }
        }
        let o = last.unwrap();
        assert!(o.terminated && o.success && !o.truncated);
        assert!(o.distance < 0.15);
        // Path length driven equals the x advance on a straight line.
        assert!((o.episode.path_length - o.obs[0] as f64).abs() < 1e-5);
        assert!((o.episode.straight_distance - 1.0).abs() < 1e-12);
        assert!(
            e.step([1.0, 0.0]).is_err(),
            "stepping a finished episode is refused"
        );
    }

    fn pose_config(f: impl FnOnce(&mut TaskConfig)) -> Config {
        config_with(|c| {
            c.task.goal = GoalKind::Pose;
            c.task.observation = crate::observation::ObservationLayout::pose();
            c.task.d_th = 0.1;
            c.task.max_episode_steps = 400;
            f(&mut c.task);
        })
    }

    /// Drives straight ahead to a goal 1 m away with `goal_yaw` until the episode ends: the last outcome.
    fn drive_to(e: &mut Env<KinematicPlant>, goal_yaw: f64) -> StepOutcome {
        e.reset_with_pose(Pose2 { x: 1.0, y: 0.0, yaw: goal_yaw }).unwrap();
        loop {
            let o = e.step([0.5, 0.0]).unwrap();
            if o.terminated || o.truncated {
                return o;
            }
        }
    }

    #[test]
    fn a_pose_goal_needs_the_heading_and_observes_it() {
        let c = pose_config(|_| {});
        let mut e = env(&c, 1);
        let obs = e.reset();
        assert_eq!(obs.len(), 15);
        assert_eq!(e.episode().goal_heading.map(|h| h as f32), Some(obs[14]));
        // Straight at the right heading: reached. At a heading 1 rad off: driven through, never reached.
        let o = drive_to(&mut e, 0.1);
        assert!(o.success && o.terminated && o.heading_error.abs() < 0.2, "{o:?}");
        let o = drive_to(&mut e, 1.0);
        assert!(!o.success && o.truncated, "{o:?}");
        let e2 = e.reset_with_goal([1.0, 0.0]).unwrap_err().to_string();
        assert!(e2.contains("give a heading"), "{e2}");
    }

    #[test]
    fn the_previous_command_is_observed_after_the_rate_limits_and_before_the_faults() {
        let c = config_with(|c| {
            c.task.goal = GoalKind::Pose;
            c.task.observation = ObservationLayout::preset("pose_command").unwrap();
            c.actuation.servo_lag = 0.3;
        });
        let mut e = env(&c, 1);
        let obs = e.reset();
        assert_eq!(obs.len(), 17);
        assert_eq!(&obs[15..], &[0.0, 0.0], "nothing was commanded after a reset");
        let steer_fl = c.task.observation.range(ObsField::SteeringAngles).unwrap().start;
        let mut seen = Vec::new();
        for _ in 0..3 {
            let o = e.step([1.0, 1.0]).unwrap();
            let command = [o.command.omega_c as f32, o.command.phi_c as f32];
            assert_eq!(o.obs[15..], command, "the command the pipeline applied");
            seen.push(o);
        }
        // The rate limits raise the command step by step; the lagging servo keeps the wheels behind it.
        assert!(seen[0].command.phi_c > 0.0 && seen[1].command.phi_c > seen[0].command.phi_c);
        let (steered, commanded) = (seen[2].obs[steer_fl] as f64, seen[2].command.phi_c);
        assert!(steered < commanded, "a 0.3 s lag leaves the wheels behind: {steered} vs {commanded}");
        assert_eq!(&e.reset()[15..], &[0.0, 0.0], "a reset forgets the command");
    }

    #[test]
    fn a_range_scan_in_the_layout_reads_the_scene_as_the_robot_drives() {
        use crate::scene::{Obstacle, ScanGeometry};
        let c = config_with(|c| {
            let fields = vec![ObsField::RobotPosition, ObsField::GoalPosition, ObsField::Yaw, ObsField::RangeScan];
            let geometry = ScanGeometry { beams: 4, ..ScanGeometry::default() };
            c.task.observation = ObservationLayout::with_scan(fields, Some(geometry)).unwrap();
            c.scene.obstacles = vec![Obstacle::Circle { at: [2.5, 0.0], radius: 0.5 }];
        });
        let ahead = c.task.observation.range(ObsField::RangeScan).unwrap().start + 2;
        let mut e = env(&c, 1);
        let obs = e.reset_with_goal([1.0, 0.0]).unwrap();
        assert_eq!(obs.len(), 5 + 4);
        assert_eq!(obs[ahead], 2.0, "the post's face 2 m ahead");
        let mut last = obs;
        for _ in 0..20 {
            last = e.step([1.0, 0.0]).unwrap().obs;
        }
        let driven = last[0];
        assert!(driven > 0.05 && (last[ahead] - (2.0 - driven)).abs() < 1e-5, "{last:?}");
    }

    #[test]
    fn a_collision_costs_its_penalty_and_ends_the_episode_when_configured() {
        use crate::scene::Obstacle;
        let with = |terminate| {
            config_with(|c| {
                c.task.max_episode_steps = 200;
                c.scene.obstacles = vec![Obstacle::Wall { from: [1.2, -1.0], to: [1.2, 1.0], thickness: 0.05 }];
                c.scene.collision_penalty = 5.0;
                c.scene.terminate_on_collision = terminate;
            })
        };
        let mut e = env(&with(false), 1);
        e.reset_with_goal([3.0, 0.0]).unwrap();
        let outcomes: Vec<StepOutcome> = (0..120).map(|_| e.step([1.0, 0.0]).unwrap()).collect();
        let first = outcomes.iter().position(|o| o.collided).expect("the wall 1.2 m ahead is reached");
        let (before, at) = (&outcomes[first - 1], &outcomes[first]);
        assert!(before.clearance >= 0.05 && at.clearance < 0.05, "{} then {}", before.clearance, at.clearance);
        assert_eq!((before.goal_free_reward, at.goal_free_reward), (0.0, -5.0));
        // The kinematic robot drives through; every step within the margin pays.
        assert!(outcomes[first..].iter().take_while(|o| o.collided).all(|o| o.goal_free_reward == -5.0));
        assert!(!at.terminated);
        assert!(at.episode.collision_steps == 1 && before.episode.collision_steps == 0);
        let record = crate::metrics::EpisodeRecord::from_final_step(at, 0.69);
        assert!(record.collided);
        // The same step with the same goal reward, less the penalty: the goal part is unchanged.
        let mut free = env(&config_with(|c| c.task.max_episode_steps = 200), 1);
        free.reset_with_goal([3.0, 0.0]).unwrap();
        let free_at = (0..=first).map(|_| free.step([1.0, 0.0]).unwrap()).last().unwrap();
        assert!(!free_at.collided && (free_at.reward - 5.0 - at.reward).abs() < 1e-4);

        let mut e = env(&with(true), 1);
        e.reset_with_goal([3.0, 0.0]).unwrap();
        let last = (0..=first).map(|_| e.step([1.0, 0.0]).unwrap()).last().unwrap();
        assert!(last.collided && last.terminated && !last.success && !last.truncated, "{last:?}");
    }

    #[test]
    fn the_shield_stops_a_robot_driven_at_a_wall_short_of_a_collision_and_lets_it_back_away() {
        use crate::observation::{ObsField, ObservationLayout};
        use crate::scene::Obstacle;
        let config = config_with(|c| {
            c.task.max_episode_steps = 400;
            let mut fields = ObservationLayout::paper().fields().to_vec();
            fields.push(ObsField::RangeScan);
            c.task.observation = ObservationLayout::from_fields(fields).unwrap();
            c.scene.obstacles = vec![Obstacle::Wall { from: [1.2, -1.0], to: [1.2, 1.0], thickness: 0.05 }];
            c.shield.enabled = true;
        });
        let mut e = env(&config, 1);
        e.reset_with_goal([3.0, 0.0]).unwrap();
        let outcomes: Vec<StepOutcome> = (0..300).map(|_| e.step([1.0, 0.0]).unwrap()).collect();
        assert!(outcomes.iter().all(|o| !o.collided), "closest {}", outcomes.last().unwrap().clearance);
        let last = outcomes.last().unwrap();
        assert!(last.clearance < 0.2 && last.speed < 0.01, "stopped {} m short at {} m/s", last.clearance, last.speed);
        assert!(last.episode.shielded_steps > 0 && outcomes[0].episode.shielded_steps == 0);
        let back = (0..20).map(|_| e.step([-1.0, 0.0]).unwrap()).last().unwrap();
        assert!(back.clearance > last.clearance + 0.1, "backed away to {}", back.clearance);
    }

    #[test]
    fn each_episode_of_the_single_obstacle_task_has_its_own_post_around_its_goal() {
        use crate::scene::{Obstacle, SceneKind};
        let c = config_with(|c| c.scene.kind = SceneKind::SingleObstacle);
        let mut e = env(&c, 3);
        let walls = env(&Config::default(), 3).scene().obstacles.len();
        let mut posts = Vec::new();
        for _ in 0..5 {
            e.reset();
            let goal = e.episode().goal;
            let obstacles = &e.scene().obstacles;
            assert_eq!(obstacles.len(), walls + 1, "the walls and one post");
            let Obstacle::Circle { at, .. } = obstacles[walls] else { panic!("{obstacles:?}") };
            // Reset mode: the episode frame is the world frame.
            assert!((at[0] - goal[0]).hypot(at[1] - goal[1]) <= 1.5 + 1e-9);
            posts.push(at);
        }
        posts.dedup();
        assert_eq!(posts.len(), 5, "{posts:?}");
    }

    #[test]
    fn a_charger_bay_puts_the_goal_at_its_back_where_the_robot_fits_facing_the_start() {
        use crate::scene::{Footprint, SceneKind};
        let c = config_with(|c| {
            c.task.goal = GoalKind::Pose;
            c.task.observation = ObservationLayout::pose();
            c.scene.kind = SceneKind::ChargerBay;
        });
        let bay = c.scene.charger_bay;
        let footprint = Footprint::of(&c);
        let walls = env(&Config::default(), 3).scene().obstacles.len();
        let mut e = env(&c, 3);
        let mut reversed = 0;
        for _ in 0..200 {
            e.reset();
            let goal = e.episode().goal;
            let heading = e.episode().goal_heading.unwrap();
            let distance = goal[0].hypot(goal[1]);
            assert!(distance >= bay.start_distance[0] - 1e-9 && distance <= bay.start_distance[1] + 1e-9);
            assert_eq!(e.scene().obstacles.len(), walls + 3, "the walls and the bay's three");
            let scene = e.scene();
            let at_goal = RobotState { x: goal[0], y: goal[1], yaw: heading, ..RobotState::default() };
            let docked = scene.clearance(&footprint, &at_goal);
            // 0.6 m from the goal to the back's inner face, the wheels' tips 0.485 m from the centre.
            assert!((docked - 0.115).abs() < 1e-6, "docked clearance {docked}");
            assert!(scene.clearance(&footprint, &RobotState::default()) > 0.5, "the start is clear of the bay");
            // The bay's back lies ahead of the heading, or behind it for a reverse entry.
            let (cos, sin) = (heading.cos(), heading.sin());
            let ahead = |d: f64| RobotState { x: goal[0] + d * cos, y: goal[1] + d * sin, ..at_goal };
            let back_ahead = scene.clearance(&footprint, &ahead(0.2)) == 0.0;
            let back_behind = scene.clearance(&footprint, &ahead(-0.2)) == 0.0;
            assert!(back_ahead != back_behind, "exactly one way is the back");
            reversed += back_behind as usize;
        }
        assert!((60..140).contains(&reversed), "about half entered in reverse: {reversed}");
    }

    #[test]
    fn a_pose_goal_with_a_hold_or_a_stop_ends_only_when_they_are_met() {
        // Driving through at half speed stays about 10 steps within 0.1 m: a hold of 5 is met, 50 is not.
        for (hold, reached) in [(5, true), (50, false)] {
            let mut e = env(&pose_config(|t| t.hold_steps = hold), 1);
            let o = drive_to(&mut e, 0.0);
            assert_eq!(o.success, reached, "hold {hold}: {o:?}");
        }
        // Driving through never stops: with require_stop it is not a success.
        let mut e = env(&pose_config(|t| t.require_stop = true), 1);
        let o = drive_to(&mut e, 0.0);
        assert!(!o.success && o.speed > 0.05, "{o:?}");
    }

    #[test]
    fn actuation_faults_reach_the_plant_and_a_reset_clears_them() {
        let delayed = config_with(|c| c.actuation.command_delay = 3);
        let mut e = env(&delayed, 1);
        e.reset_with_goal([1.0, 0.0]).unwrap();
        let moved: Vec<bool> = (0..5).map(|_| e.step([1.0, 0.0]).unwrap().speed > 0.0).collect();
        assert_eq!(moved, vec![false, false, false, true, true], "the first command arrives 3 steps late");
        e.reset_with_goal([1.0, 0.0]).unwrap();
        assert_eq!(e.step([1.0, 0.0]).unwrap().speed, 0.0, "a reset empties the commands in flight");
        // A steering offset turns a straight command into an arc, to the left for a positive offset.
        let offset = config_with(|c| c.actuation.steering_offset = 0.02);
        let mut e = env(&offset, 1);
        e.reset_with_goal([3.0, 0.0]).unwrap();
        let last = (0..100).map(|_| e.step([1.0, 0.0]).unwrap()).last().unwrap();
        assert!(last.obs[1] > 0.05, "y after 100 straight commands: {}", last.obs[1]);
    }

    #[test]
    fn time_limit_truncates() {
        let c = config_with(|c| c.task.max_episode_steps = 5);
        let mut e = env(&c, 3);
        e.reset();
        for k in 1..=5 {
            let o = e.step([0.0, 0.0]).unwrap();
            assert_eq!(o.truncated, k == 5);
            assert!(!o.terminated);
        }
    }

    #[test]
    fn leaving_the_workspace_truncates() {
        let c = config_with(|c| {
            c.task.workspace_half_size = 2.5;
            c.task.max_episode_steps = 10_000;
        });
        let mut e = env(&c, 3);
        e.reset_with_goal([-2.0, 0.0]).unwrap();
        let mut steps = 0;
        loop {
            steps += 1;
            let o = e.step([1.0, 0.0]).unwrap();
            if o.truncated {
                assert!(o.obs[0] > 2.5);
                break;
            }
            assert!(!o.terminated);
        }
        // 2.5 m at 0.66 m/s after a 0.5 s ramp: about 4.05 s = 162 steps.
        assert!((155..170).contains(&steps), "{steps}");
    }

    #[test]
    fn non_finite_action_is_an_error_and_step_or_zero_applies_zero() {
        let c = Config::default();
        let mut e = env(&c, 3);
        e.reset();
        for _ in 0..10 {
            e.step([1.0, 0.5]).unwrap();
        }
        let before = e.plant().state();
        let err = e.step([f32::NAN, 0.0]).unwrap_err();
        assert!(matches!(err, Error::NonFiniteAction { .. }));
        assert_eq!(
            e.plant().state(),
            before,
            "a rejected action does not move the robot"
        );
        let (o, rejected) = e.step_or_zero([0.0, f32::INFINITY]).unwrap();
        assert!(rejected.unwrap().to_string().contains("a1"));
        // Zero action: the rate limiter lowers the command by one step from its previous value.
        assert!(o.command.omega_c < 10.0 * 2.0 * std::f64::consts::PI / 40.0);
        assert!(o.obs.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn goal_outside_workspace_is_an_error() {
        let c = Config::default();
        let mut e = env(&c, 3);
        let err = e.reset_with_goal([4.5, 0.0]).unwrap_err().to_string();
        assert!(err.contains("4.5") && err.contains("workspace"), "{err}");
        assert!(e.reset_with_goal([0.0, f64::NAN]).is_err());
    }

    #[test]
    fn continual_goals_stay_inside_the_world_workspace() {
        let c = config_with(|c| c.task.mode = EpisodeMode::Continual);
        let inner = c.task.workspace_half_size - c.task.continual_wall_margin;
        let mut e = env(&c, 10);
        e.reset();
        let mut far_from_origin = false;
        for _ in 0..200 {
            // Drive forward without steering until the episode ends, then take the next continual goal.
            loop {
                let o = e.step([1.0, 0.0]).unwrap();
                if o.terminated || o.truncated {
                    break;
                }
            }
            let state = e.plant().state();
            assert!(
                state.x.abs() <= c.task.workspace_half_size + 0.02
                    && state.y.abs() <= c.task.workspace_half_size + 0.02,
                "truncation is judged in the world frame: {state:?}"
            );
            far_from_origin |= state.x.hypot(state.y) > 2.5;
            e.reset();
            let world_goal = e.episode().start_pose.point_to_outer(e.episode().goal);
            assert!(
                world_goal[0].abs() <= inner && world_goal[1].abs() <= inner,
                "goal {world_goal:?} lies outside the walls' margin"
            );
        }
        assert!(far_from_origin, "the test drove the robot near the walls");
    }

    #[test]
    fn continual_mode_reanchors_the_frame_to_the_robot() {
        let c = config_with(|c| c.task.mode = EpisodeMode::Continual);
        let mut e = env(&c, 52);
        e.reset();
        for _ in 0..60 {
            if e.step([1.0, 1.0]).unwrap().truncated {
                break;
            }
        }
        let world = e.plant().state();
        assert!(
            world.yaw.abs() > 0.1 && world.x.abs() > 0.1,
            "the robot moved and turned"
        );
        let obs = e.reset();
        // The robot is at the origin of the new episode frame, heading 0, still moving forward.
        assert_eq!(&obs[..2], &[0.0, 0.0]);
        assert_eq!(obs[12], 0.0);
        assert!(
            obs[10] > 0.0 && obs[11].abs() < 1e-6,
            "velocity along the new x axis: {obs:?}"
        );
        assert_eq!(
            e.plant().state(),
            world,
            "continual mode does not reset the plant"
        );
        assert_eq!(e.episode().start_pose, Pose2::of(&world));
        // The next goal is drawn in that frame: one step later the robot has moved about forward.
        let o = e.step([1.0, 1.0]).unwrap();
        assert!(o.obs[0] > 0.0 && o.obs[1] >= 0.0);
    }

    #[test]
    fn reset_mode_puts_the_robot_back_at_rest() {
        let c = Config::default();
        let mut e = env(&c, 52);
        e.reset();
        for _ in 0..30 {
            e.step([1.0, 1.0]).unwrap();
        }
        e.reset();
        assert_eq!(e.plant().state(), RobotState::default());
        let o = e.step([1.0, 0.0]).unwrap();
        assert!(
            (o.command.omega_c - 2.0 * std::f64::consts::PI / 40.0).abs() < 1e-12,
            "pipeline reset too"
        );
    }

    #[test]
    fn fastrlap_stuck_truncates_a_robot_that_stays_put() {
        let c = config_with(|c| c.reward.name = RewardKind::FastRlap);
        let mut e = env(&c, 7);
        e.reset_with_goal([2.0, 0.0]).unwrap();
        for k in 1..=101 {
            let o = e.step([0.0, 0.0]).unwrap();
            if k <= 100 {
                assert!(!o.truncated, "step {k}");
            } else {
                assert!(o.truncated && o.reward <= -100.0 + 1e-6);
            }
        }
    }

    #[test]
    fn sparse_reward_is_what_her_recomputes_from_the_observation() {
        let c = config_with(|c| c.reward.name = RewardKind::Sparse);
        let mut e = env(&c, 11);
        e.reset_with_goal([0.6, 0.0]).unwrap();
        let mut rewards = Vec::new();
        loop {
            let o = e.step([0.5, 0.0]).unwrap();
            let layout = e.layout();
            let her = crate::rewards::sparse(
                layout.robot_position(&o.obs),
                layout.goal_position(&o.obs),
                c.task.d_th,
            );
            assert_eq!(o.reward, her);
            rewards.push(o.reward);
            if o.terminated || o.truncated {
                assert!(o.terminated);
                break;
            }
        }
        assert_eq!(rewards.last(), Some(&0.0));
        assert!(rewards[..rewards.len() - 1].iter().all(|r| *r == -1.0));
    }

    #[test]
    fn same_seed_gives_the_same_episodes() {
        let c = Config::default();
        let run = || {
            let mut e = env(&c, 10);
            let mut out = Vec::new();
            for _ in 0..3 {
                out.push(e.reset());
                for _ in 0..50 {
                    let o = e.step([0.7, -0.4]).unwrap();
                    out.push(o.obs);
                    if o.terminated || o.truncated {
                        break;
                    }
                }
            }
            out
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn faults_are_drawn_for_episodes_that_begin_past_randomise_from() {
        let c = config_with(|c| {
            c.learner.total_steps = 1000;
            c.actuation.randomise = true;
            c.actuation.randomise_from = 0.5;
        });
        let mut e = env(&c, 1);
        e.set_run_env_steps(499);
        e.reset();
        assert_eq!(e.faults(), crate::actuation::Faults::IDEAL);
        e.set_run_env_steps(500);
        e.reset();
        assert_ne!(e.faults(), crate::actuation::Faults::IDEAL);
    }
}
