//! The RR100 as a rigid multi-body in rapier3d physics, behind `shared`'s [`Plant`] interface.
//!
//! Ten bodies: the chassis as two coincident welded halves, four steering knuckles on revolute joints about
//! the chassis' vertical axis (the left ones on the left half, the right ones on the right half) and four
//! wheels on revolute joints about the knuckles' lateral axis, on a flat ground with thin walls around the
//! arena. World z is up; the robot faces +x at reset.
//!
//! Joints are *impulse* joints, not reduced-coordinate multibody joints: an impulse-joint car steps several
//! times faster than a multibody one, and at 6 physics steps per action only the impulse version reaches
//! thousands of actions per second on one core (the measured figures: README, "Simulator throughput"). The
//! price is a little joint compliance between the 120 kg chassis and the light wheels; the tests bound its
//! effect on what the task sees (top speed, turning radius, drift at rest, agreement with the kinematic model).
//!
//! Why two chassis halves: rapier solves joints by Gauss-Seidel sweeps in a fixed order, and with 2 solver
//! iterations the 5 kg knuckles' joints to the 120 kg chassis do not converge, so whichever joint is solved
//! first transmits less force. With all four knuckles on one chassis body the left ones came first, and a
//! sustained left turn ran about 6 % slower in yaw rate than the mirrored right turn (0.24 m apart after 300
//! full-lock steps). Hung on two halves, a left and a right knuckle share no body, so rapier puts each mirror
//! pair into one colour, where neither sees the other's impulse; the weld, solved after them, then makes the
//! halves agree. Mirrored actions now drive mirrored paths to within micrometres
//! (`tests/mirror_symmetry.rs`), and a full-lock turn is within 0.3 % of the converged solution (32
//! iterations).
//!
//! Wheel contact: by default each wheel touches the ground through a sphere of the wheel radius, not the URDF's
//! cylinder (selectable: `physics.rapier.wheel_shape = "cylinder"`). On flat ground a sphere touches at the same
//! point below the axle as a thin cylinder and rolls with the same radius; parry's cylinder-box contact, in contrast, jumps
//! between contact points: measured at zero command, the robot on cylinders wandered 1 to 9 cm within 1.5 s
//! (wheels of 0.1 to 5 kg, 4 to 16 solver iterations), while on spheres it stays within a tenth of a millimetre.
//! A sphere is as wide as the wheel is tall, though (0.42 m against 0.10 m): among the scene's obstacles it would
//! hold the robot 16 cm further out than its footprint (`shared::scene::Footprint`) says, and a 0.95 m charger
//! bay would be too narrow for it. So the spheres touch only the ground and the workspace walls, and each wheel
//! carries a massless cylinder of the URDF's size that touches only the obstacles (the chassis touches both).
//! The authors' per-corner mass (knuckle 5 kg + wheel 0.1 kg) is split evenly between knuckle and wheel body
//! by default (`physics.rapier.wheel_mass_share`): rapier's contact softness scales with the contact body's
//! own mass, and a 0.1 kg wheel under a 35 kg load sank 2.4 cm into the ground (1.1 mm with 2.55 kg).
//!
//! Servos, as in the authors' PyBullet env:
//! - wheels: velocity servo (rapier velocity motor) capped at the wheel torque limit;
//! - steering: position servo with a rate limit: each physics step the commanded joint rate is the angle error
//!   times a gain, clipped to the maximum steering rate, and tracked by a velocity motor capped at the steering
//!   torque limit; the joint's travel is also a hard joint limit. The joint's passive damping is applied as a
//!   torque pair between chassis and knuckle.
//!
//! Reset is cheap and exact: the world is built once, settled on its wheels under a zero command, and kept
//! as a template; reset clones the template's state (bodies, contacts, islands, joints) into the live world
//! with fresh solver workspaces, which rapier guarantees replays bit for bit (its snapshot contract).

use rapier3d::prelude::*;
use shared::robot::{CentreCommand, Plant, RobotParams, RobotState, WheelTargets};
use shared::scene::Obstacle;

use crate::physics_params::{BadParam, RapierParams, WheelShape};

/// Left/right sign of each wheel in wheel order [FL, FR, RL, RR] (+1 = left, y > 0).
const SIDE: [f64; 4] = [1.0, -1.0, 1.0, -1.0];
/// Whether each wheel is on the front axle, in wheel order.
const IS_FRONT: [bool; 4] = [true, true, false, false];
/// The chassis half that carries each wheel's knuckle, in wheel order: 0 = left, 1 = right.
const HALF: [usize; 4] = [0, 1, 0, 1];

/// How close to its end stop (rad) a steering joint gets its travel limit as a solver row: four physics steps
/// at the steering servo's top rate.
const LIMIT_ROW_MARGIN: f64 = 0.06;

/// Collision group of the static environment (ground and walls).
const ENVIRONMENT: Group = Group::GROUP_1;
/// Collision group of the robot's parts; they never collide with each other.
const ROBOT: Group = Group::GROUP_2;
/// Collision group of the scene's obstacles.
const OBSTACLE: Group = Group::GROUP_3;
/// Collision group of the robot's outline among obstacles: the chassis and the wheels' cylinders.
const OUTLINE: Group = Group::GROUP_4;

/// Handles of the robot's bodies and joints in the world.
#[derive(Clone, Copy, Debug)]
struct RobotHandles {
    /// The chassis as two coincident halves, [left, right], welded together (see the module doc).
    chassis: [RigidBodyHandle; 2],
    knuckles: [RigidBodyHandle; 4],
    wheels: [RigidBodyHandle; 4],
    steer_joints: [ImpulseJointHandle; 4],
    wheel_joints: [ImpulseJointHandle; 4],
}

/// The pose of the centre at reset, which defines the world frame of every reported state.
#[derive(Clone, Copy, Debug)]
struct ResetFrame {
    x: f64,
    y: f64,
    yaw: f64,
}

/// rapier3d physics model of the RR100.
pub struct RapierPlant {
    robot: RobotParams,
    params: RapierParams,
    world: PhysicsWorld,
    template: PhysicsWorld,
    handles: RobotHandles,
    reset_frame: ResetFrame,
    targets: WheelTargets,
    /// The colliders of this episode's own obstacles in `world` (none in `template`).
    episode_obstacles: Vec<ColliderHandle>,
}

impl RapierPlant {
    /// Builds and settles the world. Fails with the offending key on a parameter that cannot build it, or when
    /// the physics steps of one action do not add up to the robot's control period.
    pub fn new(robot: RobotParams, params: RapierParams) -> Result<Self, BadParam> {
        params.validate()?;
        let period = params.action_period();
        if (period - robot.dt).abs() > 1e-9 * robot.dt.abs().max(1.0) {
            return Err(BadParam {
                key: "physics.steps_per_action",
                value: format!(
                    "{} x {} steps = {period} s, robot dt = {} s",
                    params.physics_dt, params.steps_per_action, robot.dt
                ),
                reason: "physics_dt * steps_per_action must equal the control period",
            });
        }
        for (key, value) in [
            ("robot.r", robot.r),
            ("robot.steering_travel", robot.steering_travel),
            ("robot.steering_max_rate", robot.steering_max_rate),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(BadParam {
                    key,
                    value: value.to_string(),
                    reason: "must be finite and > 0",
                });
            }
        }
        let (mut world, handles) = build_world(&robot, &params);
        let mut plant = Self {
            robot,
            reset_frame: ResetFrame {
                x: 0.0,
                y: 0.0,
                yaw: 0.0,
            },
            template: PhysicsWorld::new(),
            params,
            handles,
            targets: WheelTargets::default(),
            world: PhysicsWorld::new(),
            episode_obstacles: Vec::new(),
        };
        for _ in 0..plant.params.tuning.settle_steps {
            physics_step(
                &mut world,
                &plant.robot,
                &plant.handles,
                &plant.targets,
                &plant.params,
            );
        }
        plant.template = clone_world(&world);
        plant.world = world;
        let (x, y, yaw) = plant.raw_centre_pose(&plant.chassis_pose());
        plant.reset_frame = ResetFrame { x, y, yaw };
        Ok(plant)
    }

    /// The parameters the world was built with.
    pub fn params(&self) -> &RapierParams {
        &self.params
    }

    /// The robot parameters the world was built with.
    pub fn robot(&self) -> &RobotParams {
        &self.robot
    }

    /// Height of the chassis origin above the ground (m): about the wheel radius while the robot stands on
    /// its wheels.
    pub fn chassis_height(&self) -> f64 {
        self.chassis_pose().translation.z as f64
    }

    /// z component of the chassis' up axis in the world: 1 upright, 0 on its side.
    pub fn chassis_up_z(&self) -> f64 {
        (self.chassis_pose().rotation * Vector::Z).z as f64
    }

    /// The chassis' pose: the mean of its two welded halves, so that left and right count alike.
    fn chassis_pose(&self) -> Pose {
        let [left, right] = self
            .handles
            .chassis
            .map(|h| *self.world.bodies[h].position());
        Pose::from_parts(
            0.5 * (left.translation + right.translation),
            left.rotation.slerp(right.rotation, 0.5),
        )
    }

    /// Centre pose in the physics world's own frame, before expressing it in the reset frame.
    fn raw_centre_pose(&self, chassis: &Pose) -> (f64, f64, f64) {
        let centre = chassis.transform_point(self.centre_local());
        let forward = chassis.rotation * Vector::X;
        (
            centre.x as f64,
            centre.y as f64,
            (forward.y as f64).atan2(forward.x as f64),
        )
    }

    fn centre_local(&self) -> Vector {
        Vector::new(self.params.centre_x() as f32, 0.0, 0.0)
    }
}

impl Plant for RapierPlant {
    fn reset(&mut self) {
        self.world = clone_world(&self.template);
        self.targets = WheelTargets::default();
        self.episode_obstacles.clear();
    }

    fn set_episode_obstacles(&mut self, obstacles: &[Obstacle]) {
        for handle in self.episode_obstacles.drain(..) {
            self.world.remove_collider(handle);
        }
        self.episode_obstacles = insert_obstacles(&mut self.world, &self.params, obstacles);
    }

    fn step(&mut self, _cmd: &CentreCommand, targets: &WheelTargets) {
        // A non-finite target would poison the solver state for the rest of the episode; the action pipeline
        // rejects such actions before they get here, and this keeps the physics sound regardless.
        let finite = targets
            .speed
            .iter()
            .chain(&targets.steer)
            .all(|v| v.is_finite());
        self.targets = if finite {
            *targets
        } else {
            WheelTargets::default()
        };
        set_wheel_speed_targets(&mut self.world, &self.handles, &self.targets);
        for _ in 0..self.params.steps_per_action {
            physics_step(
                &mut self.world,
                &self.robot,
                &self.handles,
                &self.targets,
                &self.params,
            );
        }
    }

    fn state(&self) -> RobotState {
        let bodies = &self.world.bodies;
        let halves = self.handles.chassis.map(|h| &bodies[h]);
        let chassis = self.chassis_pose();
        let (raw_x, raw_y, raw_yaw) = self.raw_centre_pose(&chassis);
        let frame = self.reset_frame;
        let (sin0, cos0) = frame.yaw.sin_cos();
        let (dx, dy) = (raw_x - frame.x, raw_y - frame.y);
        let centre_world = chassis.transform_point(self.centre_local());
        let velocity = 0.5
            * (halves[0].velocity_at_point(centre_world)
                + halves[1].velocity_at_point(centre_world));
        let angvel = 0.5 * (halves[0].angvel() + halves[1].angvel());
        let (vx, vy) = (velocity.x as f64, velocity.y as f64);
        let up = chassis.rotation * Vector::Z;
        let mut state = RobotState {
            x: cos0 * dx + sin0 * dy,
            y: -sin0 * dx + cos0 * dy,
            yaw: wrap_angle_rem_euclid(raw_yaw - frame.yaw),
            vx: cos0 * vx + sin0 * vy,
            vy: -sin0 * vx + cos0 * vy,
            yaw_rate: angvel.dot(up) as f64,
            ..RobotState::default()
        };
        for i in 0..4 {
            let knuckle = &bodies[self.handles.knuckles[i]];
            let wheel = &bodies[self.handles.wheels[i]];
            let half = halves[HALF[i]];
            let relative = half.rotation().inverse() * *knuckle.rotation();
            state.steer[i] = twist_about_z(relative);
            state.steer_rate[i] = (knuckle.angvel() - half.angvel()).dot(up) as f64;
            let axle = *knuckle.rotation() * Vector::Y;
            state.wheel_speed[i] = (wheel.angvel() - knuckle.angvel()).dot(axle) as f64;
        }
        state
    }
}

/// Stands the obstacles of `[scene]` on the ground, as tall as the walls. They are given in the frame the plant
/// reports, whose origin is the resting robot's centre, `centre_x` ahead of the world origin; an ellipse is the
/// prism over the polygon that `shared::scene` measures clearances against, so both agree on contact.
fn insert_obstacles(world: &mut PhysicsWorld, params: &RapierParams, obstacles: &[Obstacle]) -> Vec<ColliderHandle> {
    let groups = InteractionGroups::new(OBSTACLE, OUTLINE, InteractionTestMode::And);
    let h = params.tuning.wall_height as f32;
    let shift = params.centre_x() as f32;
    let mut handles = Vec::with_capacity(obstacles.len());
    for obstacle in obstacles {
        let builder = match *obstacle {
            Obstacle::Circle { at, radius } => ColliderBuilder::cylinder(h / 2.0, radius as f32)
                // rapier's cylinders stand along y; a quarter turn about x stands them on the ground.
                .rotation(Vector::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0))
                .translation(Vector::new(at[0] as f32 + shift, at[1] as f32, h / 2.0)),
            Obstacle::Ellipse { .. } => {
                let outline = obstacle.polygon();
                let prism: Vec<Vector> = outline
                    .vertices
                    .iter()
                    .flat_map(|p| [0.0, h].map(|z| Vector::new(p[0] as f32 + shift, p[1] as f32, z)))
                    .collect();
                ColliderBuilder::convex_hull(&prism).expect("an ellipse's prism has a volume (validated radii)")
            }
            Obstacle::Box { .. } | Obstacle::Wall { .. } => {
                let (at, yaw, size) = obstacle.as_box().expect("a box or a wall is a box");
                ColliderBuilder::cuboid(size[0] as f32 / 2.0, size[1] as f32 / 2.0, h / 2.0)
                    .rotation(Vector::new(0.0, 0.0, yaw as f32))
                    .translation(Vector::new(at[0] as f32 + shift, at[1] as f32, h / 2.0))
            }
        };
        handles.push(world.insert_collider(
            builder
                .friction(params.tuning.wall_friction as f32)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .collision_groups(groups),
            None,
        ));
    }
    handles
}

/// Builds ground, walls and robot; the robot stands at the origin facing +x with its wheels on the ground.
fn build_world(robot: &RobotParams, params: &RapierParams) -> (PhysicsWorld, RobotHandles) {
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0, -params.gravity as f32);
    world.integration_parameters.dt = params.physics_dt as f32;
    world.integration_parameters.num_solver_iterations = params.tuning.solver_iterations;
    // Nothing here moves fast enough to tunnel (the robot covers 3 mm per physics step); rapier's CCD pass
    // would only cost time.
    world.integration_parameters.max_ccd_substeps = 0;

    let environment = InteractionGroups::new(ENVIRONMENT, ROBOT, InteractionTestMode::And);
    let robot_parts = InteractionGroups::new(ROBOT, ENVIRONMENT, InteractionTestMode::And);
    let chassis_parts = InteractionGroups::new(ROBOT | OUTLINE, ENVIRONMENT | OBSTACLE, InteractionTestMode::And);
    let wheel_outline = InteractionGroups::new(OUTLINE, OBSTACLE, InteractionTestMode::And);
    let ground_half = (params.wall_distance + 2.0 * params.tuning.wall_thickness) as f32 + 1.0;
    world.insert_collider(
        ColliderBuilder::cuboid(ground_half, ground_half, 0.5)
            .translation(Vector::new(0.0, 0.0, -0.5))
            .friction(params.ground_friction as f32)
            .friction_combine_rule(CoefficientCombineRule::Multiply)
            .collision_groups(environment),
        None,
    );
    let (d, t, h) = (
        params.wall_distance as f32,
        params.tuning.wall_thickness as f32,
        params.tuning.wall_height as f32,
    );
    let long = d + 2.0 * t;
    for (centre, half) in [
        (
            Vector::new(d + t / 2.0, 0.0, h / 2.0),
            Vector::new(t / 2.0, long, h / 2.0),
        ),
        (
            Vector::new(-d - t / 2.0, 0.0, h / 2.0),
            Vector::new(t / 2.0, long, h / 2.0),
        ),
        (
            Vector::new(0.0, d + t / 2.0, h / 2.0),
            Vector::new(long, t / 2.0, h / 2.0),
        ),
        (
            Vector::new(0.0, -d - t / 2.0, h / 2.0),
            Vector::new(long, t / 2.0, h / 2.0),
        ),
    ] {
        world.insert_collider(
            ColliderBuilder::cuboid(half.x, half.y, half.z)
                .translation(centre)
                .friction(params.tuning.wall_friction as f32)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .collision_groups(environment),
            None,
        );
    }

    insert_obstacles(&mut world, params, &params.obstacles);

    // The physical radius, which a robustness run may perturb; the wheel speed targets arrive computed with
    // the controller's nominal `robot.r`, so a larger wheel rolls farther than commanded, as a real one would.
    let r = params.physical_wheel_radius(robot.r) as f32;
    let [length, width, height] = params.chassis_size.map(|v| v as f32);
    let box_bottom = params.tuning.chassis_ground_clearance as f32 - r;
    let box_half_height = 0.5 * (height - params.tuning.chassis_ground_clearance as f32);
    // Two coincident halves, each with half the mass and inertia and the box on its own side, welded into
    // one rigid chassis. The left knuckles hang on the left half and the right ones on the right half.
    let chassis = [1.0f32, -1.0].map(|side| {
        let half = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(0.0, 0.0, r))
                .additional_mass_properties(MassProperties::new(
                    Vector::new(0.0, 0.0, params.tuning.chassis_com_height as f32),
                    0.5 * params.chassis_mass as f32,
                    Vector::from(params.chassis_inertia.map(|v| 0.5 * v as f32)),
                ))
                .can_sleep(false),
        );
        world.insert_collider(
            ColliderBuilder::cuboid(0.5 * length, 0.25 * width, box_half_height)
                .translation(Vector::new(
                    0.0,
                    side * 0.25 * width,
                    box_bottom + box_half_height,
                ))
                .density(0.0)
                .friction(params.tuning.wall_friction as f32)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .collision_groups(chassis_parts),
            Some(half),
        );
        half
    });

    let mut knuckles = [chassis[0]; 4];
    let mut wheels = [chassis[0]; 4];
    let mut steer_builders = Vec::new();
    let mut spin_builders = Vec::new();
    for i in 0..4 {
        let axle_x = if IS_FRONT[i] {
            params.front_axle_x
        } else {
            params.rear_axle_x
        } as f32;
        let mount = Vector::new(axle_x, (SIDE[i] * 0.5 * params.physical_track) as f32, 0.0);
        knuckles[i] = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(mount + Vector::new(0.0, 0.0, r))
                .additional_mass_properties(MassProperties::new(
                    Vector::ZERO,
                    params.knuckle_mass as f32,
                    Vector::from(params.tuning.knuckle_inertia.map(|v| v as f32)),
                ))
                .can_sleep(false),
        );
        wheels[i] = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(mount + Vector::new(0.0, 0.0, r))
                .can_sleep(false),
        );
        // rapier's cylinder axis is local y: the wheel's axle (a sphere has no axis to orient).
        world.insert_collider(
            match params.tuning.wheel_shape {
                WheelShape::Sphere => ColliderBuilder::ball(r),
                WheelShape::Cylinder => {
                    ColliderBuilder::cylinder(0.5 * params.tuning.wheel_width as f32, r)
                }
            }
            .mass(params.wheel_mass as f32)
            .friction(params.wheel_friction as f32)
            .friction_combine_rule(CoefficientCombineRule::Multiply)
            .collision_groups(robot_parts),
            Some(wheels[i]),
        );
        world.insert_collider(
            ColliderBuilder::cylinder(0.5 * params.tuning.wheel_width as f32, r)
                .density(0.0)
                .friction(params.tuning.wall_friction as f32)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .collision_groups(wheel_outline),
            Some(wheels[i]),
        );
        let limit = robot.steering_travel as f32;
        let steer = RevoluteJointBuilder::new(Vector::Z)
            .local_anchor1(mount)
            .local_anchor2(Vector::ZERO)
            .limits([-limit, limit])
            .motor_velocity(0.0, params.tuning.servo_velocity_gain as f32)
            .motor_max_force(params.steer_max_torque as f32)
            .contacts_enabled(false);
        steer_builders.push(steer);
        let spin = RevoluteJointBuilder::new(Vector::Y)
            .local_anchor1(Vector::ZERO)
            .local_anchor2(Vector::ZERO)
            .motor_velocity(0.0, params.tuning.servo_velocity_gain as f32)
            .motor_max_force(params.wheel_max_torque as f32)
            .contacts_enabled(false);
        spin_builders.push(spin);
    }
    // The order of insertion is the order in which rapier colours the joints for its Gauss-Seidel sweeps.
    // The steering joints go in mirror pairs (RL and RR, then FL and FR): the two of a pair share no body,
    // so they fall into one colour and neither sees the other's impulse, which keeps left and right alike.
    // The weld follows them so that each sweep makes the halves agree after all four knuckles have pushed on
    // them; with the weld first, a full-lock turn came out 4 % slower than the converged solution (32
    // iterations), with it here 0.3 %.
    let mut steer_joints = [None; 4];
    for i in [2, 3, 0, 1] {
        steer_joints[i] =
            Some(world.insert_impulse_joint(chassis[HALF[i]], knuckles[i], steer_builders[i]));
    }
    world.insert_impulse_joint(
        chassis[0],
        chassis[1],
        FixedJointBuilder::new().contacts_enabled(false),
    );
    let wheel_joints = std::array::from_fn(|i| {
        world.insert_impulse_joint(knuckles[i], wheels[i], spin_builders[i])
    });
    let handles = RobotHandles {
        chassis,
        knuckles,
        wheels,
        steer_joints: steer_joints.map(|joint| joint.expect("every steering joint was inserted")),
        wheel_joints,
    };
    (world, handles)
}

/// Sets the wheel velocity servos' targets; they hold for the whole action.
fn set_wheel_speed_targets(
    world: &mut PhysicsWorld,
    handles: &RobotHandles,
    targets: &WheelTargets,
) {
    for i in 0..4 {
        if let Some(joint) = world.impulse_joints.get_mut(handles.wheel_joints[i], false) {
            let gain = joint.data.motor(JointAxis::AngX).map_or(0.0, |m| m.damping);
            joint
                .data
                .set_motor_velocity(JointAxis::AngX, targets.speed[i] as f32, gain);
        }
    }
}

/// One physics step: the steering servos' rate commands and passive damping, then rapier's step.
fn physics_step(
    world: &mut PhysicsWorld,
    robot: &RobotParams,
    handles: &RobotHandles,
    targets: &WheelTargets,
    params: &RapierParams,
) {
    let limit = robot.steering_travel;
    let max_rate = robot.steering_max_rate;
    let mut reaction = [Vector::ZERO; 2];
    for i in 0..4 {
        let half = &world.bodies[handles.chassis[HALF[i]]];
        let (half_rotation, half_angvel) = (*half.rotation(), half.angvel());
        let up = half_rotation * Vector::Z;
        let knuckle = &world.bodies[handles.knuckles[i]];
        let steer = twist_about_z(half_rotation.inverse() * *knuckle.rotation());
        let steer_rate = (knuckle.angvel() - half_angvel).dot(up);
        let target = targets.steer[i].clamp(-limit, limit);
        let rate_command =
            (params.tuning.steer_position_gain * (target - steer)).clamp(-max_rate, max_rate);
        if let Some(joint) = world.impulse_joints.get_mut(handles.steer_joints[i], false) {
            let gain = joint.data.motor(JointAxis::AngX).map_or(0.0, |m| m.damping);
            joint
                .data
                .set_motor_velocity(JointAxis::AngX, rate_command as f32, gain);
            // The travel limit is a solver row only near the end stop: a limit that is not reached acts with
            // zero impulse, and rapier would still solve its row every iteration.
            if steer.abs() > limit - LIMIT_ROW_MARGIN {
                joint
                    .data
                    .set_limits(JointAxis::AngX, [-limit as f32, limit as f32]);
            } else {
                joint.data.limit_axes.remove(JointAxesMask::ANG_X);
            }
        }
        let damping_torque = up * (-(params.steer_joint_damping as f32) * steer_rate);
        let knuckle = &mut world.bodies[handles.knuckles[i]];
        knuckle.reset_torques(false);
        knuckle.add_torque(damping_torque, false);
        reaction[HALF[i]] -= damping_torque;
    }
    for (half, torque) in handles.chassis.into_iter().zip(reaction) {
        let half = &mut world.bodies[half];
        half.reset_torques(false);
        half.add_torque(torque, false);
    }
    world.step();
}

/// A copy of a world's simulation state with fresh solver workspaces, as a snapshot restore makes.
fn clone_world(world: &PhysicsWorld) -> PhysicsWorld {
    PhysicsWorld {
        gravity: world.gravity,
        integration_parameters: world.integration_parameters,
        physics_pipeline: PhysicsPipeline::new(),
        collision_pipeline: CollisionPipeline::new(),
        islands: world.islands.clone(),
        broad_phase: world.broad_phase.clone(),
        narrow_phase: world.narrow_phase.clone(),
        bodies: world.bodies.clone(),
        colliders: world.colliders.clone(),
        impulse_joints: world.impulse_joints.clone(),
        multibody_joints: world.multibody_joints.clone(),
        soft_bodies: world.soft_bodies.clone(),
        ccd_solver: CCDSolver::new(),
    }
}

/// Rotation angle about z of a rotation that is (nearly) a pure z rotation: its twist component.
fn twist_about_z(rotation: Rotation) -> f64 {
    wrap_angle_rem_euclid(2.0 * (rotation.z as f64).atan2(rotation.w as f64))
}

/// An angle mapped to (-pi, pi] through [0, 2 pi). Not `shared::task::wrap_angle`: a small negative angle comes
/// back here rounded through 2 pi - |a| (-0.3 gives -0.2999999999999998) where shared's returns it unchanged,
/// and the plant's states, hence every training run on rapier, depend on these bits.
fn wrap_angle_rem_euclid(angle: f64) -> f64 {
    let wrapped = angle.rem_euclid(std::f64::consts::TAU);
    if wrapped > std::f64::consts::PI {
        wrapped - std::f64::consts::TAU
    } else {
        wrapped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_keeps_angles_in_range() {
        assert!(
            (wrap_angle_rem_euclid(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs()
                < 1e-12
        );
        assert!((wrap_angle_rem_euclid(-0.5) + 0.5).abs() < 1e-12);
        assert!((wrap_angle_rem_euclid(std::f64::consts::TAU + 0.25) - 0.25).abs() < 1e-12);
    }

    #[test]
    fn twist_reads_a_z_rotation() {
        let rotation = Rotation::from_rotation_z(0.4);
        assert!((twist_about_z(rotation) - 0.4).abs() < 1e-6);
        assert!((twist_about_z(Rotation::from_rotation_z(-0.57)) + 0.57).abs() < 1e-6);
    }

    #[test]
    fn reset_state_is_the_origin_at_rest() {
        let mut plant = RapierPlant::new(RobotParams::default(), RapierParams::default()).unwrap();
        plant.reset();
        let state = plant.state();
        assert!(
            state.x.abs() < 1e-9 && state.y.abs() < 1e-9 && state.yaw.abs() < 1e-9,
            "{state:?}"
        );
        assert!(state.vx.abs() < 1e-3 && state.vy.abs() < 1e-3, "{state:?}");
        assert!((plant.chassis_height() - plant.robot().r).abs() < 0.02);
    }

    #[test]
    fn reset_replays_bit_for_bit() {
        let mut plant = RapierPlant::new(RobotParams::default(), RapierParams::default()).unwrap();
        let targets = WheelTargets {
            speed: [2.0, 2.5, 2.0, 2.5],
            steer: [0.2, 0.1, -0.2, -0.1],
        };
        let run = |plant: &mut RapierPlant| {
            plant.reset();
            for _ in 0..40 {
                plant.step(&CentreCommand::default(), &targets);
            }
            plant.state()
        };
        let fresh = RapierPlant::new(RobotParams::default(), RapierParams::default())
            .unwrap()
            .state();
        let first = run(&mut plant);
        let second = run(&mut plant);
        assert_eq!(first, second);
        assert!(first.x > 0.1, "the robot should have moved: {first:?}");
        plant.reset();
        assert_eq!(
            plant.state(),
            fresh,
            "reset returns to exactly the rest state of a new world"
        );
    }
}
