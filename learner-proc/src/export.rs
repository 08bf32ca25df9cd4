//! Policy export for deployment: the learner's side of the policy file of [`shared::policy_file`], which holds
//! the format, the writer and the loader (re-exported here).

use std::path::Path;

pub use shared::policy_file::*;
use shared::robot::RobotParams;

/// Exports an agent's current actor (its eval-mode parameters) to `path`.
pub fn export_agent(
    path: &Path,
    agent: &dyn crate::agent::Agent,
    robot: &RobotParams,
) -> Result<(), ExportError> {
    let layout = agent.policy_layout();
    let mut params = vec![0.0f32; layout.len];
    agent.write_actor_params(&mut params);
    export_policy(path, layout, &params, robot)
}
