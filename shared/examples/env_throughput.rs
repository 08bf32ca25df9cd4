//! Benchmark: steps per second of `Env<KinematicPlant>` with random actions (the learner's in-process loop
//! without the learning), and of the free-heading Reeds-Shepp length used by SPL_RS.
//!
//! `cargo run --release -p shared --example env_throughput [steps]`

use std::time::Instant;

use shared::config::Config;
use shared::env::Env;
use shared::reeds_shepp::shortest_length_to_point;
use shared::robot::KinematicPlant;
use shared::task::GoalSampler;

fn main() {
    let steps: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("steps must be an integer"))
        .unwrap_or(2_000_000);
    let config = Config::default();
    let mut env = Env::new(KinematicPlant::new(config.robot), &config, 9527)
        .expect("default config is valid");
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut random = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    };
    env.reset();
    let (mut episodes, mut checksum) = (0u64, 0.0f64);
    let start = Instant::now();
    for _ in 0..steps {
        let o = env.step([random(), random()]).expect("finite actions");
        checksum += o.reward as f64;
        if o.terminated || o.truncated {
            env.reset();
            episodes += 1;
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "env (kinematic, hs reward): {steps} steps in {secs:.3} s = {:.0} steps/s, {episodes} episodes (checksum {checksum:.1})",
        steps as f64 / secs
    );

    let radius = config.robot.min_turning_radius();
    let mut goals =
        GoalSampler::new(10, config.task.goal_half_size, config.task.d_th).expect("valid");
    let n = 200;
    let start = Instant::now();
    let mut total = 0.0;
    for _ in 0..n {
        let [x, y] = goals.next_goal();
        total += shortest_length_to_point(x, y, radius);
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "Reeds-Shepp to a point (free heading): {n} goals in {secs:.3} s = {:.0} us/goal (mean length {:.3} m)",
        secs * 1e6 / n as f64,
        total / n as f64
    );
}
