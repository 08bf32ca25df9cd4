//! Physical behaviour of the rapier3d RR100 against the robot's facts: top speed, turning radius, rest,
//! stability under random legal actions, walls, steering travel, and agreement with the kinematic model.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::robot::{
    ActionPipeline, CentreCommand, KinematicPlant, Plant, RobotParams, RobotState, WheelTargets,
    double_ackermann,
};
use sim_proc::physics_params::RapierParams;
use sim_proc::rapier_plant::RapierPlant;

fn plant() -> RapierPlant {
    RapierPlant::new(RobotParams::default(), RapierParams::default()).unwrap()
}

/// Drives a plant through the action pipeline, calling `watch` after every step.
fn drive<P: Plant>(
    plant: &mut P,
    actions: impl IntoIterator<Item = [f32; 2]>,
    mut watch: impl FnMut(&P),
) {
    let mut pipeline = ActionPipeline::new(RobotParams::default());
    plant.reset();
    for action in actions {
        let cmd = pipeline.apply(action).unwrap();
        let targets = double_ackermann(pipeline.params(), &cmd);
        plant.step(&cmd, &targets);
        watch(plant);
    }
}

fn hold(action: [f32; 2], steps: usize) -> impl Iterator<Item = [f32; 2]> {
    std::iter::repeat_n(action, steps)
}

fn speed(s: &RobotState) -> f64 {
    s.vx.hypot(s.vy)
}

/// Least-squares circle through points (Kasa fit): returns the radius.
fn circle_radius(points: &[[f64; 2]]) -> f64 {
    // Solve x^2 + y^2 = 2 a x + 2 b y + c in the least-squares sense via the 3x3 normal equations.
    let mut m = [[0.0f64; 3]; 3];
    let mut v = [0.0f64; 3];
    for p in points {
        let row = [2.0 * p[0], 2.0 * p[1], 1.0];
        let rhs = p[0] * p[0] + p[1] * p[1];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += row[i] * row[j];
            }
            v[i] += row[i] * rhs;
        }
    }
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    let mut sol = [0.0; 3];
    for k in 0..3 {
        let mut mk = m;
        for i in 0..3 {
            mk[i][k] = v[i];
        }
        sol[k] = det(&mk) / d;
    }
    (sol[2] + sol[0] * sol[0] + sol[1] * sol[1]).sqrt()
}

#[test]
fn circle_fit_recovers_a_known_radius() {
    let points: Vec<[f64; 2]> = (0..50)
        .map(|k| {
            let t = k as f64 * 0.05;
            [1.0 + 0.7 * t.cos(), -2.0 + 0.7 * t.sin()]
        })
        .collect();
    assert!((circle_radius(&points) - 0.7).abs() < 1e-9);
}

#[test]
fn full_forward_and_reverse_settle_at_top_speed() {
    let mut plant = plant();
    for a0 in [1.0f32, -1.0] {
        let mut speeds = Vec::new();
        let mut k = 0;
        drive(&mut plant, hold([a0, 0.0], 160), |p| {
            k += 1;
            if k > 120 {
                speeds.push(p.state().vx);
            }
        });
        let mean = speeds.iter().sum::<f64>() / speeds.len() as f64;
        eprintln!("a0 {a0}: mean vx {mean}, final {:?}", plant.state());
        assert!(
            (mean - 0.66 * a0 as f64).abs() < 0.03,
            "a0 {a0}: mean vx {mean}"
        );
    }
}

#[test]
fn full_lock_circle_has_the_minimum_turning_radius() {
    let mut plant = plant();
    for action in [[1.0f32, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]] {
        let mut points = Vec::new();
        let mut k = 0;
        drive(&mut plant, hold(action, 280), |p| {
            k += 1;
            if k > 120 {
                let s = p.state();
                points.push([s.x, s.y]);
            }
        });
        let radius = circle_radius(&points);
        eprintln!("{action:?}: radius {radius} state {:?}", plant.state());
        assert!((radius - 0.691).abs() < 0.05, "{action:?}: radius {radius}");
    }
}

#[test]
fn zero_command_after_reset_drifts_less_than_a_millimetre_in_10_s() {
    let mut plant = plant();
    drive(&mut plant, hold([1.0, 1.0], 40), |_| {});
    drive(&mut plant, hold([0.0, 0.0], 400), |_| {});
    let s = plant.state();
    eprintln!("rest after 10 s: {s:?}");
    assert!(s.x.hypot(s.y) < 1e-3 && s.yaw.abs() < 1e-3, "{s:?}");
}

#[test]
fn random_legal_actions_never_tip_sink_or_overrun_the_steering_travel() {
    let mut plant = plant();
    let robot = RobotParams::default();
    let mut rng = ChaCha8Rng::seed_from_u64(20);
    let (mut min_up, mut min_h, mut max_h, mut max_steer) = (1.0f64, f64::MAX, f64::MIN, 0.0f64);
    for _episode in 0..4 {
        let mut actions = Vec::new();
        while actions.len() < 300 {
            // Extremes are where the robot is most likely to tip or a joint to overrun: draw them often.
            let mut component = || {
                if rng.random_bool(0.3) {
                    if rng.random_bool(0.5) { 1.0 } else { -1.0 }
                } else {
                    rng.random_range(-1.0f32..=1.0)
                }
            };
            let action = [component(), component()];
            let duration = rng.random_range(1..30);
            actions.extend(hold(action, duration));
        }
        drive(&mut plant, actions, |p| {
            let s = p.state();
            min_up = min_up.min(p.chassis_up_z());
            min_h = min_h.min(p.chassis_height());
            max_h = max_h.max(p.chassis_height());
            max_steer = s.steer.iter().fold(max_steer, |m, a| m.max(a.abs()));
        });
    }
    eprintln!("up {min_up} height [{min_h}, {max_h}] steer {max_steer}");
    assert!(min_up > 0.95, "chassis tilted: up.z = {min_up}");
    assert!(
        min_h > robot.r - 0.005 && max_h < robot.r + 0.02,
        "chassis height in [{min_h}, {max_h}]"
    );
    assert!(
        max_steer <= robot.steering_travel + 2e-3,
        "steering reached {max_steer}"
    );
}

#[test]
fn a_wall_stops_the_robot() {
    let mut plant = plant();
    let params = plant.params().clone();
    let mut max_x = f64::MIN;
    drive(&mut plant, hold([1.0, 0.0], 600), |p| {
        max_x = max_x.max(p.state().x)
    });
    let s = plant.state();
    // The front wheels' leading edge reaches the wall first.
    let reach = params.front_axle_x - params.centre_x() + RobotParams::default().r;
    eprintln!("max x {max_x}, final {s:?}, up {}", plant.chassis_up_z());
    assert!(
        max_x < params.wall_distance - reach + 0.02,
        "drove to x = {max_x}"
    );
    assert!(
        max_x > params.wall_distance - reach - 0.05,
        "stopped early at x = {max_x}"
    );
    assert!(s.vx.abs() < 0.05, "still moving at {}", s.vx);
    assert!(plant.chassis_up_z() > 0.95);
}

#[test]
fn every_obstacle_shape_stops_the_robot_where_the_scene_geometry_says_it_touches() {
    use shared::config::Config;
    use shared::scene::{Footprint, Obstacle, Scene};
    let shapes = [
        Obstacle::Box { at: [2.0, 0.0], size: [0.4, 1.0], yaw: 0.3 },
        Obstacle::Circle { at: [2.0, 0.1], radius: 0.25 },
        Obstacle::Ellipse { at: [2.0, -0.1], radii: [0.2, 0.5], yaw: 0.0 },
        Obstacle::Wall { from: [1.8, -1.0], to: [1.8, 1.0], thickness: 0.05 },
    ];
    let footprint = Footprint::default();
    for obstacle in shapes {
        let mut config = Config::default();
        config.scene.obstacles = vec![obstacle.clone()];
        let params = RapierParams::from_config(&config, &config.physics.rapier);
        let mut plant = RapierPlant::new(RobotParams::default(), params).unwrap();
        let scene = Scene { obstacles: vec![obstacle.clone()] };
        let mut closest = f64::INFINITY;
        drive(&mut plant, hold([1.0, 0.0], 400), |p| {
            closest = closest.min(scene.clearance(&footprint, &p.state()))
        });
        let s = plant.state();
        // The robot presses against the obstacle: the scene's footprint touches it within the contact's give,
        // and it does not get through.
        assert!(closest < 0.02, "{obstacle:?}: never nearer than {closest} m");
        assert!(s.x < 1.8 && s.vx.abs() < 0.05, "{obstacle:?}: drove on to {s:?}");
        assert!(plant.chassis_up_z() > 0.95, "{obstacle:?}: tipped");
    }
}

#[test]
fn the_robot_drives_into_a_bay_as_wide_as_its_footprint_allows_and_stops_at_the_back_wall() {
    use shared::config::Config;
    use shared::scene::{ChargerBayConfig, Footprint, Scene};
    // The default bay, 0.95 m inside, leaves 0.146 m beside the footprint's wheels (0.658 m over them); the
    // wheels' spheres (0.42 m wide each) would not fit, so only their cylinders meet the obstacles.
    let walls = ChargerBayConfig::default().walls([2.0, 0.0], 0.0).to_vec();
    let mut config = Config::default();
    config.scene.obstacles = walls.clone();
    let params = RapierParams::from_config(&config, &config.physics.rapier);
    let mut plant = RapierPlant::new(RobotParams::default(), params).unwrap();
    let scene = Scene { obstacles: walls };
    let footprint = Footprint::default();
    let mut closest = f64::INFINITY;
    drive(&mut plant, hold([1.0, 0.0], 400), |p| closest = closest.min(scene.clearance(&footprint, &p.state())));
    let s = plant.state();
    // The back wall's inner face stands 0.6 m beyond the bay's middle; the front wheels reach 0.485 m ahead.
    assert!((s.x - (2.6 - 0.485)).abs() < 0.02 && s.y.abs() < 0.02, "stopped at {s:?}");
    assert!(closest < 0.02, "pressed against the back wall: never nearer than {closest} m");
}

#[test]
fn an_episodes_obstacle_stands_until_the_next_reset_and_only_then() {
    use shared::scene::Obstacle;
    let post = [Obstacle::Circle { at: [1.5, 0.0], radius: 0.25 }];
    let mut plant = plant();
    let run = |plant: &mut RapierPlant, obstacles: &[Obstacle]| {
        let mut max_x = f64::MIN;
        plant.reset();
        plant.set_episode_obstacles(obstacles);
        let mut pipeline = ActionPipeline::new(RobotParams::default());
        for _ in 0..200 {
            let cmd = pipeline.apply([1.0, 0.0]).unwrap();
            plant.step(&cmd, &double_ackermann(pipeline.params(), &cmd));
            max_x = max_x.max(plant.state().x);
        }
        max_x
    };
    let blocked = run(&mut plant, &post);
    // The post passes between the front wheels; the chassis front, 0.425 m ahead of the centre, meets its face.
    assert!((blocked - (1.25 - 0.425)).abs() < 0.02, "the post 1.5 m ahead stops the chassis: x = {blocked}");
    // The next episode has none: the robot drives on past where the post stood.
    assert!(run(&mut plant, &[]) > 2.0);
    // Replacing an episode's obstacles without a reset (continual goals) removes the old ones too.
    plant.reset();
    plant.set_episode_obstacles(&post);
    plant.set_episode_obstacles(&[]);
    let mut pipeline = ActionPipeline::new(RobotParams::default());
    for _ in 0..200 {
        let cmd = pipeline.apply([1.0, 0.0]).unwrap();
        plant.step(&cmd, &double_ackermann(pipeline.params(), &cmd));
    }
    assert!(plant.state().x > 2.0, "{:?}", plant.state());
}

#[test]
fn steering_servos_hold_the_rate_limit_and_reach_their_target() {
    // A step of the steering targets straight to near full travel, bypassing the action pipeline's own (much
    // slower) rate limit: only the servo's limit stands between the command and the joint.
    let mut plant = plant();
    let robot = RobotParams::default();
    let target = 0.5;
    let targets = WheelTargets {
        speed: [1.0; 4],
        steer: [target, target, -target, -target],
    };
    plant.reset();
    let (mut max_rate, mut reached_after) = (0.0f64, None);
    for k in 1..=40 {
        plant.step(&CentreCommand::default(), &targets);
        let s = plant.state();
        max_rate = s.steer_rate.iter().fold(max_rate, |m, r| m.max(r.abs()));
        if reached_after.is_none()
            && s.steer
                .iter()
                .zip(&targets.steer)
                .all(|(a, t)| (a - t).abs() < 0.01)
        {
            reached_after = Some(k);
        }
    }
    eprintln!("max steering rate {max_rate}, reached after {reached_after:?} actions");
    assert!(
        max_rate <= robot.steering_max_rate * 1.02,
        "steering rate {max_rate}"
    );
    // 0.5 rad at 3.14 rad/s takes 0.16 s = 6.4 actions; the servo's final approach adds a little.
    let reached = reached_after.expect("the servos reach their targets");
    assert!(
        (7..=12).contains(&reached),
        "reached after {reached} actions"
    );
}

/// Tolerance: 0.1 m of position and 0.1 rad of yaw over this 5 s, 1.5 m maneuver (measured: 0.047 m, 0.03 rad).
/// The two models differ on purpose: the physics has the URDF's axles (+0.30 / -0.25 m, track 0.558 m) while the
/// steering mapping assumes +-0.25 m and 0.60 m, so the wheels' axes miss a common centre of rotation and the
/// tyres slip (the full-lock circle is 0.709 m instead of 0.691 m, 2.6 % wider), and its servos lag the commands
/// the kinematic model applies at once. 0.1 m stays below the 0.15 m success radius, so the models do not
/// disagree about reaching a goal on such a path by more than the slip explains.
#[test]
fn physics_and_kinematic_models_agree_on_a_gentle_maneuver() {
    let maneuver: Vec<[f32; 2]> = hold([0.5, 0.0], 40)
        .chain(hold([0.5, 0.5], 80))
        .chain(hold([0.5, -0.3], 80))
        .collect();
    let mut physics = plant();
    let mut kinematic = KinematicPlant::new(RobotParams::default());
    let mut worst = 0.0f64;
    let mut trace_p = Vec::new();
    drive(&mut physics, maneuver.iter().copied(), |p| {
        trace_p.push(p.state())
    });
    let mut k = 0;
    drive(&mut kinematic, maneuver.iter().copied(), |p| {
        let (a, b) = (p.state(), trace_p[k]);
        worst = worst.max((a.x - b.x).hypot(a.y - b.y));
        k += 1;
    });
    let (a, b) = (kinematic.state(), physics.state());
    eprintln!("kinematic {a:?}\nphysics {b:?}\nworst {worst}");
    assert!(worst < 0.1, "position gap {worst}");
    assert!((a.yaw - b.yaw).abs() < 0.1, "yaw gap {}", a.yaw - b.yaw);
    let _ = speed(&a);
}

#[test]
fn the_cylinder_wheel_option_drives_too() {
    // The URDF's cylinders stay selectable; their contact is jittery (see the rapier_plant module doc) but the
    // robot must still stand and drive on them.
    let mut params = RapierParams::default();
    params.tuning.wheel_shape = sim_proc::physics_params::WheelShape::Cylinder;
    let mut plant = RapierPlant::new(RobotParams::default(), params).unwrap();
    let mut min_up = 1.0f64;
    drive(&mut plant, hold([1.0, 0.0], 120), |p| {
        min_up = min_up.min(p.chassis_up_z())
    });
    let s = plant.state();
    assert!(min_up > 0.95, "tilted: {min_up}");
    assert!(s.x > 1.0 && (s.vx - 0.66).abs() < 0.1, "{s:?}");
}
