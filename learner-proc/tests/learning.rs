//! CrossQ learns: on the kinematic env with an easy goal distribution, a short training run reaches goals far
//! more often than a uniformly random policy does on the same goals. Both rates are measured here.
//!
//! The easy task (chosen for a test that takes well under a minute in release mode): goals uniform in the box
//! x in [0.6, 1.2] m, y in [-0.25, 0.25] m ahead of the robot, success radius d_th = 0.2 m, 150-step episodes
//! (3.75 s), the dense Euclid reward -d. Small networks (actor 2 x 64, critics 2 x 256), batch 128, the paper's
//! CrossQ settings otherwise (lr 1e-3, beta1 0.5, policy delay 3, BatchRenorm). The second test trains on the
//! sparse reward -[d > d_th] with HER (SB3 "future", 4 sampled goals) on the same goals.

use learner_proc::sac::{CrossQ, CrossQParams};
use learner_proc::replay::ACTION_DIM;
use learner_proc::train_loop::{GoalSource, LoopSettings, TrainLoop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::config::Config;
use shared::env::Env;
use shared::rewards::RewardKind;
use shared::robot::KinematicPlant;
use shared::task::unit_interval;

/// The paper's observation.
const OBS_DIM: usize = 14;

const TRAIN_STEPS: u64 = 12_000;
const EVAL_EPISODES: u32 = 50;
const EVAL_SEED: u64 = 10;

fn goals() -> GoalSource {
    GoalSource::Box {
        x: [0.6, 1.2],
        y: [-0.25, 0.25],
    }
}

fn config() -> Config {
    let mut c = Config::default();
    c.task.d_th = 0.2;
    c.task.max_episode_steps = 150;
    c.reward.name = RewardKind::Euclid;
    c.learner.learning_starts = 500;
    c.learner.batch_size = 128;
    c.learner.buffer_size = TRAIN_STEPS as usize;
    c.learner.crossq.actor_width = 64;
    c.learner.crossq.critic_width = 256;
    c
}

/// Success rate of uniform random actions over the evaluation goals.
fn random_policy_success(c: &Config) -> f64 {
    let mut env = Env::new(KinematicPlant::new(c.robot), c, EVAL_SEED).unwrap();
    let mut goal_rng = ChaCha8Rng::seed_from_u64(EVAL_SEED);
    let mut action_rng = ChaCha8Rng::seed_from_u64(EVAL_SEED + 1);
    let uniform =
        |rng: &mut ChaCha8Rng, lo: f64, hi: f64| lo + (hi - lo) * unit_interval(rng.next_u64());
    let mut successes = 0;
    for _ in 0..EVAL_EPISODES {
        let goal = [
            uniform(&mut goal_rng, 0.6, 1.2),
            uniform(&mut goal_rng, -0.25, 0.25),
        ];
        env.reset_with_goal(goal).unwrap();
        loop {
            let action = [
                uniform(&mut action_rng, -1.0, 1.0) as f32,
                uniform(&mut action_rng, -1.0, 1.0) as f32,
            ];
            let o = env.step(action).unwrap();
            if o.terminated || o.truncated {
                successes += o.success as u32;
                break;
            }
        }
    }
    successes as f64 / EVAL_EPISODES as f64
}

#[test]
fn crossq_learns_to_reach_goals_ahead() {
    let c = config();
    let random = random_policy_success(&c);

    let env = Env::new(KinematicPlant::new(c.robot), &c, c.learner.seed).unwrap();
    let agent = CrossQ::new(CrossQParams::from_config(&c.learner, OBS_DIM, ACTION_DIM));
    let mut run = TrainLoop::new(env, agent, LoopSettings::from_config(&c), goals()).unwrap();
    run.verbose = std::env::var_os("MANEUVERNET_VERBOSE").is_some();
    let start = std::time::Instant::now();
    run.run_until(TRAIN_STEPS).unwrap();
    let train_s = start.elapsed().as_secs_f64();

    let mut eval_env = Env::new(KinematicPlant::new(c.robot), &c, EVAL_SEED).unwrap();
    let trained = run
        .evaluate(&mut eval_env, &goals(), EVAL_EPISODES, EVAL_SEED)
        .unwrap();
    eprintln!(
        "random policy success {random:.2}; CrossQ after {TRAIN_STEPS} steps ({train_s:.1} s, {} episodes): \
         success {:.2}, mean return {:.1}, mean length {:.1}; training window success {:.2}",
        run.episodes(),
        trained.success_rate,
        trained.mean_return,
        trained.mean_length,
        run.summary().success_rate
    );
    assert!(
        random < 0.3,
        "the task must be hard for a random policy (success {random})"
    );
    assert!(
        trained.success_rate >= 0.7,
        "CrossQ success {} after training",
        trained.success_rate
    );
    assert!(trained.success_rate >= random + 0.4);
}

#[test]
fn crossq_with_her_learns_from_the_sparse_reward() {
    let mut c = config();
    c.reward.name = RewardKind::Sparse;
    c.learner.her.enabled = true;
    let random = random_policy_success(&c);
    let env = Env::new(KinematicPlant::new(c.robot), &c, c.learner.seed).unwrap();
    let agent = CrossQ::new(CrossQParams::from_config(&c.learner, OBS_DIM, ACTION_DIM));
    let mut run = TrainLoop::new(env, agent, LoopSettings::from_config(&c), goals()).unwrap();
    run.verbose = std::env::var_os("MANEUVERNET_VERBOSE").is_some();
    let start = std::time::Instant::now();
    run.run_until(TRAIN_STEPS).unwrap();
    let train_s = start.elapsed().as_secs_f64();
    let mut eval_env = Env::new(KinematicPlant::new(c.robot), &c, EVAL_SEED).unwrap();
    let trained = run
        .evaluate(&mut eval_env, &goals(), EVAL_EPISODES, EVAL_SEED)
        .unwrap();
    eprintln!(
        "HER: random policy success {random:.2}; CrossQ + HER after {TRAIN_STEPS} steps ({train_s:.1} s): success {:.2}",
        trained.success_rate
    );
    assert!(
        trained.success_rate >= 0.7,
        "CrossQ + HER success {}",
        trained.success_rate
    );
    assert!(trained.success_rate >= random + 0.4);
}
