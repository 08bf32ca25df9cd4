//! Open-loop replay: a fixed action sequence applied from reset, the episode recorded step by step.
//!
//! Replay is for inspecting and comparing the backends, not for scoring a policy: there is no goal termination
//! and no time limit, the episode lasts exactly as many steps as there are actions. The goal (given, or the
//! first one the task's seed draws) is only used for the recorded distance and reward.

use shared::Error;
use shared::config::Config;
use shared::rewards::{Reward, RewardInput};
use shared::robot::{ActionPipeline, CentreCommand, Plant, double_ackermann};
use shared::task::{GoalSampler, Pose2, goal_in_robot_frame, is_success};

use crate::recorder::StepRecord;

/// The goal a replay without an explicit goal uses: the first goal of the task's seed.
pub fn default_goal(config: &Config) -> Result<[f64; 2], Error> {
    Ok(GoalSampler::new(
        config.task.seed,
        config.task.goal_half_size,
        config.task.d_th,
    )?
    .next_goal())
}

/// Resets `plant`, applies `actions` in order and returns one record per step, starting with the state after
/// reset (t = 0). Actions must be finite (the action file guarantees it); a non-finite one is an error naming
/// its step.
pub fn replay<P: Plant>(
    plant: &mut P,
    config: &Config,
    actions: &[[f32; 2]],
    goal: [f64; 2],
) -> Result<Vec<StepRecord>, Error> {
    let mut pipeline = ActionPipeline::new(config.robot);
    let mut reward = Reward::for_run(config);
    let d_th = config.task.d_th;
    plant.reset();
    let mut records = Vec::with_capacity(actions.len() + 1);
    let start = plant.state();
    let [dx, dy] = goal_in_robot_frame(&start, goal);
    records.push(StepRecord::new(
        0,
        &start,
        None,
        CentreCommand::default(),
        goal,
        dx.hypot(dy),
        None,
    ));
    for (k, &action) in actions.iter().enumerate() {
        let command = pipeline.apply(action).map_err(|e| Error::Invalid {
            what: format!("action {}", k + 1),
            message: e.to_string(),
        })?;
        let previous = Pose2::of(&plant.state());
        plant.step(&command, &double_ackermann(pipeline.params(), &command));
        let state = plant.state();
        let [dx, dy] = goal_in_robot_frame(&state, goal);
        let distance = dx.hypot(dy);
        let judged = reward.evaluate(&RewardInput {
            dx,
            dy,
            d_th,
            position: [state.x, state.y],
            velocity: [state.vx, state.vy],
            goal,
            success: is_success(distance, d_th),
            previous,
            pose: Pose2::of(&state),
            goal_pose: Pose2::at(goal),
        });
        let t = (k + 1) as u32;
        records.push(StepRecord::new(
            t,
            &state,
            Some(action),
            command,
            goal,
            distance,
            Some(judged.reward as f32),
        ));
    }
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::robot::KinematicPlant;

    #[test]
    fn replay_lasts_as_many_steps_as_actions_and_passes_the_goal_without_stopping() {
        let config = Config::default();
        let mut plant = KinematicPlant::new(config.robot);
        // Straight through a goal 1 m ahead: no termination at the goal.
        let actions = vec![[1.0, 0.0]; 200];
        let records = replay(&mut plant, &config, &actions, [1.0, 0.0]).unwrap();
        assert_eq!(records.len(), 201);
        assert_eq!(records[0].t, 0);
        assert!(records[0].action.is_none() && records[0].reward.is_none());
        assert_eq!(records[0].distance, 1.0);
        assert_eq!(records[200].action, Some([1.0, 0.0]));
        let closest = records.iter().map(|r| r.distance).fold(f64::MAX, f64::min);
        assert!(closest < 0.02, "passed close to the goal: {closest}");
        assert!(
            records[200].x > 2.0,
            "and drove on past it: {}",
            records[200].x
        );
        // The reward is the configured one (hourglass by default): zero at the goal, negative elsewhere.
        assert!(records[200].reward.unwrap() < 0.0);
    }

    #[test]
    fn the_default_goal_is_the_first_goal_of_the_seed() {
        let config = Config::default();
        let a = default_goal(&config).unwrap();
        assert_eq!(a, default_goal(&config).unwrap());
        assert!(a[0].abs() <= 2.0 && a[1].abs() <= 2.0);
    }
}
