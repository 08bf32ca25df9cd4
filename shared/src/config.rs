//! The run configuration: one TOML file with the paper's constants as defaults, overridable from the command
//! line with `--set section.key=value`, checked once, and written back into the run directory.
//!
//! Every process parses its configuration through [`Config::load`], and takes it from the command line with
//! [`ConfigArgs`] (`--config FILE`, `--set section.key=value`), so a file, an override and a default are given
//! and checked the same way everywhere. Errors name the key path (`task.d_th`) and say what is allowed: an unknown key
//! and a wrong type are reported by the parser with their path, a value out of range by [`Config::validate`].

use std::path::{Path, PathBuf};

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::actuation::ActuationConfig;
use crate::error::Error;
use crate::features::InputFeatures;
use crate::rewards::{RewardConfig, RewardKind};
use crate::robot::{CentreCommand, RobotParams, double_ackermann};
use crate::scene::SceneConfig;
use crate::task::{GoalKind, TaskConfig};

/// The whole configuration of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub robot: RobotParams,
    pub task: TaskConfig,
    pub reward: RewardConfig,
    pub physics: PhysicsConfig,
    pub learner: LearnerConfig,
    pub pipeline: PipelineConfig,
    pub eval: EvalConfig,
    pub classical: ClassicalConfig,
    pub actuation: ActuationConfig,
    pub scene: SceneConfig,
    pub shield: crate::shield::ShieldConfig,
    pub gateway: GatewayConfig,
}

/// The physics backend's model of the RR100 (the authors' URDF and PyBullet settings).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Physics time step (s).
    pub timestep: f64,
    /// Sub-steps per physics step (PyBullet's numSubSteps).
    pub substeps: u32,
    /// Physics steps per action; steps_per_action * timestep must equal robot.dt.
    pub steps_per_action: u32,
    /// Longitudinal position of the front axle from the chassis origin (m).
    pub front_axle_x: f64,
    /// Longitudinal position of the rear axle from the chassis origin (m).
    pub rear_axle_x: f64,
    /// Lateral distance between left and right wheel centres (m).
    pub track: f64,
    /// Height of the wheel centres above the ground (m).
    pub wheel_centre_height: f64,
    /// Chassis box: length, width, height (m).
    pub chassis_size: [f64; 3],
    /// Mass of the chassis body (kg).
    pub chassis_mass: f64,
    /// Diagonal inertia of the chassis (kg m^2).
    pub chassis_inertia: [f64; 3],
    /// Mass of each steering knuckle (kg).
    pub knuckle_mass: f64,
    /// Mass of each wheel (kg).
    pub wheel_mass: f64,
    /// Maximum torque of each steering position servo (N m).
    pub steer_servo_force: f64,
    /// Damping of each steering joint.
    pub steer_damping: f64,
    /// Maximum torque of each wheel velocity servo (N m).
    pub wheel_servo_force: f64,
    /// Lateral friction coefficient of the ground.
    pub ground_friction: f64,
    /// Lateral friction coefficient of the wheels (PyBullet multiplies it with the ground's).
    pub wheel_friction: f64,
    /// Gravity (m/s^2).
    pub gravity: f64,
    /// Which plant moves the robot in the simulator.
    pub backend: Backend,
    /// Settings of the rapier3d backend that the authors' model does not fix.
    pub rapier: RapierTuning,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            timestep: 1.0 / 240.0,
            substeps: 10,
            steps_per_action: 6,
            front_axle_x: 0.30,
            rear_axle_x: -0.25,
            track: 0.558,
            wheel_centre_height: 0.21,
            chassis_size: [0.90, 0.65, 0.80],
            chassis_mass: 120.0,
            chassis_inertia: [2.56, 9.17, 8.18],
            knuckle_mass: 5.0,
            wheel_mass: 0.1,
            steer_servo_force: 10.0,
            steer_damping: 0.7,
            wheel_servo_force: 20.0,
            ground_friction: 3.0,
            wheel_friction: 0.5,
            gravity: 9.81,
            backend: Backend::Rapier,
            rapier: RapierTuning::default(),
        }
    }
}

/// Which plant moves the robot (`physics.backend`, and `--backend` of the simulator's subcommands).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// rapier3d rigid-body physics.
    Rapier,
    /// `shared`'s ideal kinematic model.
    Kinematic,
}

impl Backend {
    pub const ALL: [Backend; 2] = [Backend::Rapier, Backend::Kinematic];

    pub fn name(self) -> &'static str {
        match self {
            Backend::Rapier => "rapier",
            Backend::Kinematic => "kinematic",
        }
    }

    /// The backend of a name, or an error naming the value and the valid names.
    pub fn from_name(name: &str) -> Result<Self, Error> {
        Self::ALL
            .into_iter()
            .find(|b| b.name() == name)
            .ok_or_else(|| {
                Error::config(
                    "physics.backend",
                    format!("{name:?} is not one of \"rapier\", \"kinematic\""),
                )
            })
    }
}

/// Collision shape of a wheel in the rapier3d backend.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WheelShape {
    /// A sphere of the wheel radius: the same contact point and rolling radius on flat ground, stable contact.
    Sphere,
    /// The URDF's cylinder of the wheel radius and `wheel_width`.
    Cylinder,
}

/// Settings of the rapier3d backend that the authors' model does not fix (`[physics.rapier]`); each default is a
/// documented choice.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RapierTuning {
    /// rapier's solver iterations (TGS-soft substeps) per physics step. 2 is the default: 4 changed the top
    /// speed, the full-lock radius and the gap to the kinematic model by under 0.1 %, under 1 mm and 5 mm
    /// (measured with the one-body chassis, `docs/RESULTS.md`) at 40 % fewer actions per second. PyBullet's
    /// `physics.substeps` is a different solver's setting and is not used here.
    pub solver_iterations: usize,
    /// Shape through which each wheel touches the world (see the `rapier_plant` module doc for why a sphere).
    pub wheel_shape: WheelShape,
    /// Wheel width (m) when the wheel is a cylinder.
    pub wheel_width: f64,
    /// Share of each corner's mass (the authors' knuckle + wheel) carried by the wheel body. Their 0.1 kg wheel
    /// under a 35 kg load sinks 2.4 cm into the ground because rapier's contact softness scales with the
    /// contact body's own mass; an even split sinks 1.1 mm.
    pub wheel_mass_share: f64,
    /// Principal inertia of one steering knuckle, [xx, yy, zz] (kg m^2): a 2.5 kg part the size of a hub.
    pub knuckle_inertia: [f64; 3],
    /// Chassis centre of mass height above the chassis origin (wheel-centre height) (m): the URDF's
    /// inertial origin is taken at the link origin.
    pub chassis_com_height: f64,
    /// Height of the chassis box's underside above the ground (m); it matters only for walls and tipping.
    pub chassis_ground_clearance: f64,
    /// Proportional gain of the steering servo (1/s): rate command = gain * angle error, clipped to the
    /// maximum steering rate.
    pub steer_position_gain: f64,
    /// Stiffness of the velocity servos' tracking (rapier acceleration-based motor damping, 1/s). At 2 000 the
    /// wheels lagged their targets by 1.5 % at half speed (gentle-maneuver gap 0.064 m); 10 000 gives 0.047 m,
    /// and more gains nothing (100 000: 0.052 m).
    pub servo_velocity_gain: f64,
    /// Lateral friction of the walls and the chassis box (PyBullet's default body friction).
    pub wall_friction: f64,
    /// Wall thickness (m).
    pub wall_thickness: f64,
    /// Wall height (m).
    pub wall_height: f64,
    /// Physics steps at zero command after building the world, so that reset starts from a robot resting on
    /// its wheels rather than one dropped onto them.
    pub settle_steps: usize,
    /// Factor on the physical wheel radius of the simulated robot only (robustness runs: a worn or inflated
    /// tyre). The action pipeline and every controller keep `robot.r`, so with a factor above 1 the wheels
    /// roll farther than the controller's model says. Default 1 (neutral); allowed [0.5, 2].
    pub wheel_radius_scale: f64,
    /// Factor on the simulated chassis' mass and inertia together (a load of the same distribution; the
    /// controller's model has no mass). Default 1 (neutral); allowed [0.25, 4].
    pub chassis_mass_scale: f64,
}

impl Default for RapierTuning {
    fn default() -> Self {
        Self {
            solver_iterations: 2,
            wheel_shape: WheelShape::Sphere,
            wheel_width: 0.1,
            wheel_mass_share: 0.5,
            knuckle_inertia: [0.01, 0.01, 0.01],
            chassis_com_height: 0.0,
            chassis_ground_clearance: 0.25,
            steer_position_gain: 40.0,
            servo_velocity_gain: 10000.0,
            wall_friction: 0.5,
            wall_thickness: 0.05,
            wall_height: 1.0,
            settle_steps: 480,
            wheel_radius_scale: 1.0,
            chassis_mass_scale: 1.0,
        }
    }
}

/// The precision of the learner's wide matrix products. Master weights, optimiser state, BatchRenorm statistics
/// and all reductions stay f32 whichever is chosen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum MatMul {
    /// bf16 operands with f32 accumulation where the CPU has AVX512-BF16, else f32.
    #[default]
    #[serde(rename = "auto")]
    Auto,
    /// f32 everywhere: the portable reference.
    #[serde(rename = "f32")]
    F32,
    /// bf16 operands with f32 accumulation (falls back to f32 on a CPU without AVX512-BF16).
    #[serde(rename = "bf16")]
    Bf16,
}

impl MatMul {
    /// The name the config and the learner's command line use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
        }
    }
}

impl std::str::FromStr for MatMul {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "f32" => Ok(Self::F32),
            "bf16" => Ok(Self::Bf16),
            other => Err(format!(
                "matmul backend {other:?} is not one of \"auto\", \"f32\", \"bf16\""
            )),
        }
    }
}

/// Which learning algorithm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Algo {
    /// SAC with CrossQ (ManeuverNet).
    #[serde(rename = "crossq")]
    CrossQ,
    /// Plain SAC with target networks (the "standard DRL" baseline).
    #[serde(rename = "sac")]
    Sac,
}

/// What a relabelled HER transition's reward and termination become.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HerRelabel {
    /// SB3 (the paper's HER): the sparse reward recomputed for the new goal, the stored done flag kept.
    Sparse,
    /// The run's own reward (any but FastRLap, which needs the motion history) recomputed for the new goal from
    /// the robot pose after the step, and the row terminated when the new goal was reached, as the env would
    /// have ended the episode there.
    Task,
}

/// HER goal selection strategy. Only SB3's "future" is used by the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HerStrategy {
    Future,
}

/// Learning hyperparameters shared by both algorithms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    pub algo: Algo,
    /// Environment steps of a training run.
    pub total_steps: u64,
    pub batch_size: usize,
    /// Discount gamma.
    pub gamma: f64,
    pub buffer_size: usize,
    /// Random actions and no updates before this many env steps (SBX 100, CrossQ paper code 5000).
    pub learning_starts: u64,
    /// Gradient steps per env step (UTD ratio).
    pub utd: u32,
    /// Where the learning rates of actor and critics start to fall, as a fraction of `total_steps`: from there
    /// they fall linearly to `lr_final_scale` times their configured value at `total_steps` (see
    /// [`Schedules`]). 1.0, the default, keeps them constant, as the paper and SBX do. The
    /// temperature's rate stays constant: alpha must keep tracking the target entropy.
    pub lr_decay_from: f64,
    /// The learning rates' share of their configured value at `total_steps` when they decay.
    pub lr_final_scale: f64,
    /// Target entropy H_target of the temperature loss.
    pub target_entropy: f64,
    /// Where the target entropy starts to fall, as a fraction of `total_steps`: from there it falls linearly to
    /// `target_entropy_final` at `entropy_decay_until`. 1.0, the default, keeps it constant. A lower target late
    /// in training makes the policy's mean action, which the evaluation drives with, do what its noise did.
    pub entropy_decay_from: f64,
    /// Where the fall ends, as a fraction of `total_steps` (1.0, the default: at the end of the run); the target
    /// is held at `target_entropy_final` from there, so that a last stretch of the run (under randomised
    /// actuation faults, say) trains at the settled target.
    pub entropy_decay_until: f64,
    /// The target entropy at the end of its fall.
    pub target_entropy_final: f64,
    /// The share of training episodes acted with the mean action tanh(mean), as the evaluation acts, instead of a
    /// sample of the policy (0, the default: none). The deterministic pose policy stops short of the pose at
    /// rest, at fixed points of its mean action that the sampled episodes never stay in; episodes driven by the
    /// mean put those states, and the time their standing still costs, into the replay buffer. Which episodes is
    /// [`MeanActionEpisodes`]: the same in the three processes and the serial loop.
    pub deterministic_episodes: f64,
    /// Where the episodes acted with the mean action begin, as a share of `total_steps` (0, the default: from
    /// the first policy action). Early on the mean action explores nothing; the fixed points it is for appear
    /// once the target entropy falls.
    pub deterministic_episodes_from: f64,
    /// Temperature alpha at the start.
    pub initial_alpha: f64,
    /// log_std of the squashed Gaussian is clipped to [log_std_min, log_std_max].
    pub log_std_min: f64,
    pub log_std_max: f64,
    /// Seed of network initialisation, exploration and batch sampling.
    pub seed: u64,
    /// Precision of the wide matrix products: "auto", "f32" or "bf16".
    pub matmul: MatMul,
    /// What the networks see of an observation: "raw" (the paper), "egocentric" or "egocentric_near" (see
    /// `shared::features`).
    pub input_features: InputFeatures,
    pub crossq: CrossQConfig,
    pub sac: SacConfig,
    pub her: HerConfig,
}

impl LearnerConfig {
    /// Which training episodes are acted with the mean action (`deterministic_episodes`, from
    /// `deterministic_episodes_from`).
    pub fn mean_action_episodes(&self) -> MeanActionEpisodes {
        MeanActionEpisodes {
            seed: self.seed,
            share: self.deterministic_episodes,
            from_step: (self.deterministic_episodes_from * self.total_steps as f64).ceil() as u64,
        }
    }
}

/// The training episodes acted with the mean action: the one rule that the sims and the serial loop follow.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeanActionEpisodes {
    pub seed: u64,
    pub share: f64,
    /// The run env step from which they begin.
    pub from_step: u64,
}

impl MeanActionEpisodes {
    /// Whether run env step `run_env_step`, in episode `episode` (counted from 0) of env `env_id`, is acted with
    /// the mean action.
    pub fn acts_with_mean(&self, run_env_step: u64, env_id: u32, episode: u64) -> bool {
        self.share > 0.0
            && run_env_step >= self.from_step
            && deterministic_episode(self.seed, self.share, env_id, episode)
    }
}

/// Whether episode `episode` of env `env_id` is one of the `share` acted with the mean action: a draw below
/// `share` from a ChaCha8 stream keyed by the learner seed, the env and the episode, so that a sim and the serial
/// loop choose the same episodes without sharing any state.
pub fn deterministic_episode(seed: u64, share: f64, env_id: u32, episode: u64) -> bool {
    if share <= 0.0 {
        return false;
    }
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..12].copy_from_slice(&env_id.to_le_bytes());
    key[16..24].copy_from_slice(&episode.to_le_bytes());
    key[24..].copy_from_slice(b"determin");
    crate::task::unit_interval(ChaCha8Rng::from_seed(key).next_u64()) < share
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            algo: Algo::CrossQ,
            total_steps: 600_000,
            batch_size: 256,
            gamma: 0.99,
            buffer_size: 1_000_000,
            learning_starts: 100,
            utd: 1,
            lr_decay_from: 1.0,
            lr_final_scale: 0.1,
            target_entropy: -2.0,
            entropy_decay_from: 1.0,
            entropy_decay_until: 1.0,
            target_entropy_final: -6.0,
            deterministic_episodes: 0.0,
            deterministic_episodes_from: 0.0,
            initial_alpha: 1.0,
            log_std_min: -20.0,
            log_std_max: 2.0,
            seed: 9527,
            matmul: MatMul::Auto,
            input_features: InputFeatures::Raw,
            crossq: CrossQConfig::default(),
            sac: SacConfig::default(),
            her: HerConfig::default(),
        }
    }
}

impl LearnerConfig {
    /// The run's schedules of learning rate and target entropy.
    pub fn schedules(&self) -> Schedules {
        Schedules {
            lr_scale: LinearDecay {
                total_steps: self.total_steps,
                from: self.lr_decay_from,
                until: 1.0,
                start: 1.0,
                end: self.lr_final_scale,
            },
            target_entropy: LinearDecay {
                total_steps: self.total_steps,
                from: self.entropy_decay_from,
                until: self.entropy_decay_until,
                start: self.target_entropy,
                end: self.target_entropy_final,
            },
        }
    }
}

/// A value by env step: `start` up to `from * total_steps`, then linear to `end` at `until * total_steps`, and
/// held there beyond. `from = 1` keeps it at `start`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearDecay {
    pub total_steps: u64,
    pub from: f64,
    pub until: f64,
    pub start: f64,
    pub end: f64,
}

impl LinearDecay {
    /// The value after `env_steps` env steps.
    pub fn at(&self, env_steps: u64) -> f64 {
        let total = self.total_steps as f64;
        let begin = self.from * total;
        let end = self.until.clamp(self.from, 1.0) * total;
        let t = env_steps as f64;
        if self.from >= 1.0 || t <= begin {
            return self.start;
        }
        let progress = ((t - begin) / (end - begin)).min(1.0);
        self.start + progress * (self.end - self.start)
    }
}

/// What changes over a run: the factor on the configured learning rates of actor and critics (a late decay keeps
/// the last updates from swinging the exported policy) and the temperature's target entropy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Schedules {
    pub lr_scale: LinearDecay,
    pub target_entropy: LinearDecay,
}

/// The schedules' values for one update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScheduleAt {
    pub lr_scale: f64,
    pub target_entropy: f64,
}

impl Schedules {
    pub fn at(&self, env_steps: u64) -> ScheduleAt {
        ScheduleAt {
            lr_scale: self.lr_scale.at(env_steps),
            target_entropy: self.target_entropy.at(env_steps),
        }
    }
}

/// CrossQ (SBX 0.20.0 semantics).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CrossQConfig {
    pub actor_width: usize,
    pub actor_layers: usize,
    /// One of 256, 512, 1024, 2048 (the CrossQ paper used 2048).
    pub critic_width: usize,
    pub critic_layers: usize,
    pub n_critics: usize,
    /// Adam learning rate of actor, critics and temperature.
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub adam_eps: f64,
    /// beta1 of the temperature's Adam.
    pub alpha_beta1: f64,
    /// Actor and temperature update once every policy_delay critic updates.
    pub policy_delay: u32,
    pub brn_momentum: f64,
    pub brn_eps: f64,
    pub brn_r_max: f64,
    pub brn_d_max: f64,
    /// Train-mode calls of each BatchRenorm layer that use plain BatchNorm before renormalisation starts.
    pub brn_warmup_steps: u64,
}

impl Default for CrossQConfig {
    fn default() -> Self {
        Self {
            actor_width: 256,
            actor_layers: 2,
            critic_width: 1024,
            critic_layers: 2,
            n_critics: 2,
            lr: 1e-3,
            beta1: 0.5,
            beta2: 0.999,
            adam_eps: 1e-8,
            alpha_beta1: 0.9,
            policy_delay: 3,
            brn_momentum: 0.99,
            brn_eps: 1e-3,
            brn_r_max: 3.0,
            brn_d_max: 5.0,
            brn_warmup_steps: 100_000,
        }
    }
}

/// SAC (SBX defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    pub actor_width: usize,
    pub actor_layers: usize,
    /// One of 256, 512, 1024, 2048.
    pub critic_width: usize,
    pub critic_layers: usize,
    pub n_critics: usize,
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub adam_eps: f64,
    /// Polyak factor of the target networks, applied after every critic step.
    pub tau: f64,
    pub policy_delay: u32,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            actor_width: 256,
            actor_layers: 2,
            critic_width: 256,
            critic_layers: 2,
            n_critics: 2,
            lr: 3e-4,
            beta1: 0.9,
            beta2: 0.999,
            adam_eps: 1e-8,
            tau: 0.005,
            policy_delay: 1,
        }
    }
}

/// Hindsight Experience Replay: SB3 semantics with the sparse reward, or relabelling with the run's own reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HerConfig {
    /// Relabel with HER; with `relabel = "sparse"` it requires reward.name = "sparse".
    pub enabled: bool,
    /// `sparse` (SB3, the paper) or `task` (the run's reward, termination at a reached goal).
    pub relabel: HerRelabel,
    /// Virtual goals per real one: a fraction n/(n+1) of each batch is relabelled.
    pub n_sampled_goal: u32,
    pub strategy: HerStrategy,
}

impl Default for HerConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            relabel: HerRelabel::Sparse,
            n_sampled_goal: 4,
            strategy: HerStrategy::Future,
        }
    }
}

/// How the sim, actor and learner are paced against each other.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TimingMode {
    /// The sim steps only when the learner has done the updates owed (same seeds, same run).
    Lockstep,
    /// The sim runs ahead with slightly stale weights, bounded by the learner's replay-ratio limiter.
    FreeRunning,
    /// Paced at 1/robot.dt from the robot's clock.
    RealTime,
}

/// The largest `pipeline.realtime_priority` accepted (SCHED_FIFO's range is 1..=99; above 50 are the kernel's
/// own threads).
pub const MAX_REALTIME_PRIORITY: u8 = 49;

/// The multi-process pipeline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    pub timing: TimingMode,
    /// Envs stepped by one sim process.
    pub num_envs: usize,
    /// Sim processes feeding the run, with sim ids `0..num_sims` (more than one: free-running only). Sim `s`
    /// steps the envs `s * num_envs .. (s + 1) * num_envs` of the learner's replay buffer.
    pub num_sims: usize,
    /// Env steps between checkpoints.
    pub checkpoint_interval: u64,
    /// Training metrics are logged every this many episodes...
    pub log_interval_episodes: u32,
    /// ...over a sliding window of this many episodes.
    pub log_window_episodes: u32,
    /// Prefix of the iceoryx2 service names; a run's services live under `<service_root>/<run>/`.
    pub service_root: String,
    /// Free-running mode: the most env steps the sim may be ahead of the updates owed.
    pub max_lead_steps: u64,
    /// SCHED_FIFO priority of `sim-proc train` and the actor (1-49), for a short round-trip tail on a busy machine or
    /// the robot; 0: the default scheduler. Lockstep only. Needs CAP_SYS_NICE or an rtprio limit (see
    /// `protocol::process`).
    pub realtime_priority: u8,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            timing: TimingMode::Lockstep,
            num_envs: 1,
            num_sims: 1,
            checkpoint_interval: 50_000,
            log_interval_episodes: 10,
            log_window_episodes: 100,
            service_root: "maneuver".to_string(),
            max_lead_steps: 1_000,
            realtime_priority: 0,
        }
    }
}

/// A run across hosts (`gateway-proc`, `docs/hosts.md`): the learner host's gateway listens on `endpoint`, each
/// sim or robot host's gateway connects to it, over zenoh with scouting off (nothing is discovered or announced on
/// the network; only these endpoints are used).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GatewayConfig {
    /// The zenoh endpoint of the learner host: "tcp/10.0.0.1:7447", or "tls/10.0.0.1:7447" for links encrypted
    /// with TLS (then the `tls_*` keys; the learner host's certificate must name that address).
    pub endpoint: String,
    /// With a "tls/" endpoint: the PEM file of the certificate authority every host trusts (it signed the learner
    /// host's certificate, and with `tls_mutual` every host's).
    pub tls_root_ca: String,
    /// With a "tls/" endpoint: this host's certificate and private key (PEM files). The learner host's gateway
    /// presents them to every host that connects; the others present theirs only with `tls_mutual`. The same
    /// paths on every host (the hosts compare their configs), each holding that host's own files.
    pub tls_certificate: String,
    pub tls_private_key: String,
    /// The learner host also checks the certificate of every host that connects (mutual TLS): only hosts with a
    /// certificate of `tls_root_ca` can join the run.
    pub tls_mutual: bool,
    /// A zenoh JSON5 config file (interfaces, timeouts, queues) read before the endpoint and scouting are set;
    /// empty: zenoh's defaults.
    pub zenoh_config: String,
    /// Every host tells the others its state this often (ms).
    pub heartbeat_ms: u64,
    /// A host not heard from for this long is reported lost (ms); its share of the run waits for it.
    pub host_timeout_ms: u64,
    /// A sim host resends the transitions the learner has not acknowledged after this long without progress (ms).
    /// The acknowledgements ride on the learner's control records, which come as its budgets grow (a few per
    /// second): much less than a second would resend what arrived.
    pub resend_ms: u64,
    /// zenoh's link lease (ms): a link silent for this long is closed (what was in flight on it is lost, and
    /// resent after the reconnection). Longer rides out short cuts without a loss; shorter notices a dead link
    /// sooner.
    pub lease_ms: u64,
}

impl Default for GatewayConfig {
    fn default() -> Self {
        Self {
            endpoint: "tcp/127.0.0.1:7447".to_string(),
            tls_root_ca: String::new(),
            tls_certificate: String::new(),
            tls_private_key: String::new(),
            tls_mutual: false,
            zenoh_config: String::new(),
            heartbeat_ms: 100,
            host_timeout_ms: 3000,
            resend_ms: 1000,
            lease_ms: 10_000,
        }
    }
}

/// The paper's evaluation protocol (its section V, table IV; `docs/evaluation.md`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// The training seed, evaluated as "seen".
    pub seen_seeds: Vec<u64>,
    pub unseen_seeds: Vec<u64>,
    /// Success radii of the test settings (m): the first is the one of settings i, ii, iv and the benchmark,
    /// every further one is a precision setting iii over all seen, unseen, table and benchmark seeds.
    pub d_th_values: Vec<f64>,
    /// Time limit of settings i-iii (steps).
    pub max_episode_steps: u32,
    /// Time limit of the continual setting iv (steps).
    pub continual_max_episode_steps: u32,
    /// Env steps per setting.
    pub steps_per_setting: u64,
    /// The unseen seeds of table III's columns "Unseen 1", "Unseen 2", ... (setting ii), none of them a seen
    /// seed. The paper does not say which of its test seeds these are; 10 is its table II seed.
    pub table_unseen_seeds: Vec<u64>,
    /// The unseen seed of the table II benchmark (continual goals at the first of `d_th_values`), not a seen seed.
    pub benchmark_seed: u64,
    /// Trajectories kept per evaluated seed and setting, for the figures (the first goals of each).
    pub trajectories_per_run: usize,
    /// Pose goals: the heading thresholds (rad) of the ladder on which settings i-iii run, besides position
    /// only; the first is also that of the continual setting and the benchmark.
    pub heading_th_values: Vec<f64>,
    /// Pose goals: whether settings i-iii also run position only (the paper's success test), after the rungs
    /// of `heading_th_values`. The robustness table, which reads the first rung, turns it off.
    pub position_only_rung: bool,
    /// Pose goals: the time limit of every setting (steps). A Reeds-Shepp path to a pose is longer than to a
    /// point and has more cusps: the classical controller needs up to about 20 s for the goals of the seen seed.
    pub pose_max_episode_steps: u32,
    /// The goal seed on which `scripts/select.sh` compares a run's snapshots. It must be none of the protocol's
    /// seeds, so that choosing a snapshot does not look at the goals it is then evaluated on; the selection
    /// checks that (its validation evaluation runs setting (i) with this seed as the seen one).
    pub validation_seed: u64,
}

impl EvalConfig {
    /// Every goal seed the protocol evaluates on.
    pub fn protocol_seeds(&self) -> impl Iterator<Item = u64> + '_ {
        self.seen_seeds
            .iter()
            .chain(&self.unseen_seeds)
            .chain(&self.table_unseen_seeds)
            .copied()
            .chain(std::iter::once(self.benchmark_seed))
    }
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            seen_seeds: vec![9527],
            unseen_seeds: vec![10, 52, 1234],
            d_th_values: vec![0.15, 0.10],
            max_episode_steps: 300,
            continual_max_episode_steps: 500,
            steps_per_setting: 100_000,
            table_unseen_seeds: vec![52, 1234],
            benchmark_seed: 10,
            trajectories_per_run: 6,
            heading_th_values: vec![0.2, 5f64.to_radians()],
            position_only_rung: true,
            pose_max_episode_steps: 800,
            validation_seed: 2718,
        }
    }
}

/// The classical reference controller: Reeds-Shepp shortest path to the goal position, tracked by pure pursuit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClassicalConfig {
    /// Planning turning radius as a multiple of R_min, so the tracker has curvature left to correct errors.
    pub turning_radius_factor: f64,
    /// Free final headings tried by the planner before golden-section refinement.
    pub heading_grid: usize,
    /// Extra cost of each cusp when choosing among paths (m): stopping and restarting takes time.
    pub cusp_penalty: f64,
    /// Spacing of the tracked path's points (m).
    pub path_resolution: f64,
    /// Pure-pursuit lookahead distance (m).
    pub lookahead: f64,
    /// A leg counts as done this close to its end (m); the planner replans there.
    pub cusp_tolerance: f64,
    /// Distance from the path that triggers a replan (m).
    pub replan_error: f64,
    /// Fewest steps between two replans caused by tracking error.
    pub replan_interval: u32,
    /// Fraction of the rate-limited deceleration r * robot.max_omega_c_accel the speed plan uses.
    pub deceleration_fraction: f64,
    /// Slowest commanded speed while a leg is not done, as a fraction of the top speed.
    pub min_speed_fraction: f64,
    /// Speed aimed at when reaching the goal (m/s).
    pub goal_speed: f64,
    /// The Hybrid A* search that replaces the free-space path when the scan shows obstacles in its way.
    pub search: crate::hybrid_astar::SearchConfig,
}

impl Default for ClassicalConfig {
    fn default() -> Self {
        Self {
            turning_radius_factor: 1.1,
            heading_grid: 72,
            cusp_penalty: 0.3,
            path_resolution: 0.01,
            lookahead: 0.3,
            cusp_tolerance: 0.02,
            replan_error: 0.1,
            replan_interval: 10,
            deceleration_fraction: 0.6,
            min_speed_fraction: 0.08,
            goal_speed: 0.3,
            search: crate::hybrid_astar::SearchConfig::default(),
        }
    }
}

/// How every process gets its configuration from the command line: defaults, then a TOML file, then `--set`
/// overrides ([`Config::load`]). Each process flattens it into its own flags.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct ConfigArgs {
    /// TOML configuration file; missing keys take their defaults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. `--set task.d_th=0.1` (repeatable; applied after the file).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigArgs {
    pub fn load(&self) -> Result<Config, Error> {
        Config::load(self.config.as_deref(), &self.set)
    }

    /// Neither a file nor an override: the process may take its settings from its own flags.
    pub fn is_empty(&self) -> bool {
        self.config.is_none() && self.set.is_empty()
    }
}

/// Allowed critic widths.
pub const CRITIC_WIDTHS: [usize; 4] = [256, 512, 1024, 2048];

impl Config {
    /// The configuration of an optional TOML file with `--set` overrides applied on top, validated.
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Self, Error> {
        let mut table = match path {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|e| Error::invalid("config file", format!("{}: {e}", p.display())))?;
                parse_table(&text)?
            }
            None => toml::Table::new(),
        };
        for o in overrides {
            apply_override(&mut table, o)?;
        }
        from_table(table)
    }

    /// Parses and validates a TOML document. Missing keys take their defaults.
    pub fn from_toml_str(text: &str) -> Result<Self, Error> {
        from_table(parse_table(text)?)
    }

    /// Applies `section.key=value` overrides with the same checks as a file; on error nothing changes.
    pub fn apply_overrides(&mut self, overrides: &[String]) -> Result<(), Error> {
        let mut table =
            toml::Table::try_from(&*self).map_err(|e| Error::config("(config)", e.to_string()))?;
        for o in overrides {
            apply_override(&mut table, o)?;
        }
        *self = from_table(table)?;
        Ok(())
    }

    /// The resolved configuration as TOML, to be written into the run directory; parsing it gives `self` back.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("every config field is representable in TOML")
    }

    /// The config's hash, 16 hex digits of FNV-1a 64 over [`Config::to_toml`]: what every process of a run logs
    /// and the pipeline compares, so that two processes are told apart when they resolved different configs,
    /// whatever file or overrides each was given.
    pub fn hash(&self) -> String {
        format!("{:016x}", crate::policy::fnv1a64(self.to_toml().as_bytes()))
    }

    /// Checks every value against its allowed range, and the cross-section consistency rules.
    pub fn validate(&self) -> Result<(), Error> {
        self.validate_robot()?;
        self.validate_task()?;
        self.validate_reward()?;
        self.validate_physics()?;
        self.validate_learner()?;
        self.validate_pipeline()?;
        self.validate_gateway()?;
        self.validate_eval()?;
        self.actuation.validate()?;
        self.scene.validate()?;
        self.shield.validate()?;
        self.validate_classical()
    }

    fn validate_robot(&self) -> Result<(), Error> {
        let r = &self.robot;
        for (key, v) in [
            ("robot.l", r.l),
            ("robot.w", r.w),
            ("robot.r", r.r),
            ("robot.max_omega_c", r.max_omega_c),
            ("robot.max_omega_c_accel", r.max_omega_c_accel),
            ("robot.max_phi_c_rate", r.max_phi_c_rate),
            ("robot.dt", r.dt),
            ("robot.steering_travel", r.steering_travel),
            ("robot.steering_max_rate", r.steering_max_rate),
        ] {
            positive(key, v)?;
        }
        in_open(
            "robot.max_phi_c",
            r.max_phi_c,
            0.0,
            std::f64::consts::FRAC_PI_2,
        )?;
        let full_lock = double_ackermann(
            r,
            &CentreCommand {
                omega_c: 1.0,
                phi_c: r.max_phi_c,
            },
        );
        let inner = full_lock.steer[crate::robot::FL];
        if inner > r.steering_travel {
            return Err(Error::config(
                "robot.max_phi_c",
                format!(
                    "{} puts the inner wheel at {inner:.4} rad, beyond robot.steering_travel = {}",
                    r.max_phi_c, r.steering_travel
                ),
            ));
        }
        Ok(())
    }

    fn validate_task(&self) -> Result<(), Error> {
        let t = &self.task;
        positive("task.d_th", t.d_th)?;
        positive("task.goal_half_size", t.goal_half_size)?;
        positive("task.workspace_half_size", t.workspace_half_size)?;
        if !(t.continual_wall_margin >= 0.0
            && t.continual_wall_margin < t.workspace_half_size - t.d_th)
        {
            return Err(Error::invalid(
                "task.continual_wall_margin",
                format!(
                    "{} must be in [0, task.workspace_half_size - task.d_th) = [0, {})",
                    t.continual_wall_margin,
                    t.workspace_half_size - t.d_th
                ),
            ));
        }
        if t.d_th >= t.goal_half_size {
            return Err(Error::config(
                "task.d_th",
                format!(
                    "{} must be smaller than task.goal_half_size = {}",
                    t.d_th, t.goal_half_size
                ),
            ));
        }
        if t.goal_half_size > t.workspace_half_size {
            return Err(Error::config(
                "task.goal_half_size",
                format!(
                    "{} must be at most task.workspace_half_size = {}",
                    t.goal_half_size, t.workspace_half_size
                ),
            ));
        }
        at_least("task.max_episode_steps", t.max_episode_steps as f64, 1.0)?;
        if !(t.heading_th > 0.0 && t.heading_th <= std::f64::consts::PI) {
            return Err(out_of_range("task.heading_th", t.heading_th, "in (0, pi]"));
        }
        positive("task.stop_speed", t.stop_speed)?;
        at_least("task.hold_steps", t.hold_steps as f64, 1.0)?;
        let near = &t.near_goals;
        if !(near.share.is_finite() && (0.0..=1.0).contains(&near.share)) {
            return Err(out_of_range("task.near_goals.share", near.share, "in [0, 1]"));
        }
        // The radius matters only with a share: an evaluation at a wider d_th turns the share off.
        if near.share > 0.0 && !(near.radius.is_finite() && near.radius > t.d_th && near.radius <= t.goal_half_size)
        {
            return Err(out_of_range(
                "task.near_goals.radius",
                near.radius,
                &format!("above task.d_th = {} and at most task.goal_half_size = {}", t.d_th, t.goal_half_size),
            ));
        }
        if !(near.heading.is_finite() && (0.0..=std::f64::consts::PI).contains(&near.heading)) {
            return Err(out_of_range("task.near_goals.heading", near.heading, "in [0, pi]"));
        }
        let has_heading = t.observation.goal_heading().is_some();
        match t.goal {
            GoalKind::Pose if !has_heading => Err(Error::config(
                "task.observation",
                format!(
                    "{} has no `goal_heading`, which a pose goal (task.goal = \"pose\") needs: use \"pose\" or \
                     list the field",
                    t.observation.describe()
                ),
            )),
            GoalKind::Position if has_heading => Err(Error::config(
                "task.observation",
                "lists `goal_heading`, but task.goal = \"position\" has no heading: set task.goal = \"pose\" \
                 or drop the field",
            )),
            _ => Ok(()),
        }
    }

    fn validate_reward(&self) -> Result<(), Error> {
        let r = &self.reward;
        for (key, v) in [
            ("reward.hs_c", r.hs_c),
            ("reward.es_c", r.es_c),
            ("reward.cl_c", r.cl_c),
            ("reward.exp_k", r.exp_k),
            ("reward.car_scale", r.car_scale),
            ("reward.fastrlap_stuck_norm", r.fastrlap_stuck_norm),
            ("reward.rs_scale", r.rs_scale),
            ("reward.parking_p", r.parking_p),
        ] {
            positive(key, v)?;
        }
        at_least("reward.hs_heading_w", r.hs_heading_w, 0.0)?;
        at_least("reward.parking_heading_w", r.parking_heading_w, 0.0)?;
        at_least("reward.pose_step_cost", r.pose_step_cost, 0.0)?;
        if r.name.needs_pose() && self.task.goal != GoalKind::Pose {
            return Err(Error::config(
                "reward.name",
                format!(
                    "\"{}\" rewards a goal heading, but task.goal = \"position\" has none: set task.goal = \"pose\" \
                     (and task.observation = \"pose\")",
                    r.name.name()
                ),
            ));
        }
        for (key, v) in [
            ("reward.exp_lambda_d", r.exp_lambda_d),
            ("reward.exp_lambda_t", r.exp_lambda_t),
            ("reward.car_c1", r.car_c1),
            ("reward.car_c2", r.car_c2),
            ("reward.fastrlap_success_bonus", r.fastrlap_success_bonus),
            ("reward.fastrlap_stuck_penalty", r.fastrlap_stuck_penalty),
        ] {
            at_least(key, v, 0.0)?;
        }
        at_least(
            "reward.fastrlap_stuck_window",
            r.fastrlap_stuck_window as f64,
            1.0,
        )
    }

    fn validate_physics(&self) -> Result<(), Error> {
        let p = &self.physics;
        positive("physics.timestep", p.timestep)?;
        at_least("physics.substeps", p.substeps as f64, 1.0)?;
        at_least("physics.steps_per_action", p.steps_per_action as f64, 1.0)?;
        let period = p.timestep * p.steps_per_action as f64;
        if (period - self.robot.dt).abs() > 1e-9 * self.robot.dt {
            return Err(Error::config(
                "physics.steps_per_action",
                format!(
                    "{} x physics.timestep {} = {period} s must equal robot.dt = {} s",
                    p.steps_per_action, p.timestep, self.robot.dt
                ),
            ));
        }
        positive("physics.front_axle_x", p.front_axle_x)?;
        positive("physics.rear_axle_x (negated)", -p.rear_axle_x)?;
        for (key, v) in [
            ("physics.track", p.track),
            ("physics.wheel_centre_height", p.wheel_centre_height),
            ("physics.chassis_mass", p.chassis_mass),
            ("physics.knuckle_mass", p.knuckle_mass),
            ("physics.wheel_mass", p.wheel_mass),
            ("physics.steer_servo_force", p.steer_servo_force),
            ("physics.wheel_servo_force", p.wheel_servo_force),
            ("physics.ground_friction", p.ground_friction),
            ("physics.wheel_friction", p.wheel_friction),
        ] {
            positive(key, v)?;
        }
        for (i, v) in p.chassis_size.iter().enumerate() {
            positive(&format!("physics.chassis_size[{i}]"), *v)?;
        }
        for (i, v) in p.chassis_inertia.iter().enumerate() {
            positive(&format!("physics.chassis_inertia[{i}]"), *v)?;
        }
        at_least("physics.steer_damping", p.steer_damping, 0.0)?;
        at_least("physics.gravity", p.gravity, 0.0)?;
        self.validate_rapier()
    }

    fn validate_rapier(&self) -> Result<(), Error> {
        let t = &self.physics.rapier;
        in_open(
            "physics.rapier.wheel_mass_share",
            t.wheel_mass_share,
            0.0,
            1.0,
        )?;
        for (key, v) in [
            ("physics.rapier.wheel_width", t.wheel_width),
            ("physics.rapier.steer_position_gain", t.steer_position_gain),
            ("physics.rapier.servo_velocity_gain", t.servo_velocity_gain),
            ("physics.rapier.wall_thickness", t.wall_thickness),
        ] {
            positive(key, v)?;
        }
        for (key, v) in [
            ("physics.rapier.wall_friction", t.wall_friction),
            ("physics.rapier.wall_height", t.wall_height),
            (
                "physics.rapier.chassis_ground_clearance",
                t.chassis_ground_clearance,
            ),
        ] {
            at_least(key, v, 0.0)?;
        }
        for (i, v) in t.knuckle_inertia.iter().enumerate() {
            at_least(&format!("physics.rapier.knuckle_inertia[{i}]"), *v, 0.0)?;
        }
        finite("physics.rapier.chassis_com_height", t.chassis_com_height)?;
        // Bounded rather than merely positive: these are perturbations of the nominal robot, and a factor far
        // outside them is a typo (a percentage, say) rather than a robot.
        in_closed(
            "physics.rapier.wheel_radius_scale",
            t.wheel_radius_scale,
            0.5,
            2.0,
        )?;
        in_closed(
            "physics.rapier.chassis_mass_scale",
            t.chassis_mass_scale,
            0.25,
            4.0,
        )?;
        if t.chassis_ground_clearance >= self.physics.chassis_size[2] {
            return Err(Error::config(
                "physics.rapier.chassis_ground_clearance",
                format!(
                    "{} must be below the chassis height physics.chassis_size[2] = {}",
                    t.chassis_ground_clearance, self.physics.chassis_size[2]
                ),
            ));
        }
        at_least(
            "physics.rapier.solver_iterations",
            t.solver_iterations as f64,
            1.0,
        )
    }

    fn validate_learner(&self) -> Result<(), Error> {
        let l = &self.learner;
        at_least("learner.total_steps", l.total_steps as f64, 1.0)?;
        at_least("learner.batch_size", l.batch_size as f64, 1.0)?;
        in_half_open("learner.gamma", l.gamma, 0.0, 1.0)?;
        at_least(
            "learner.buffer_size",
            l.buffer_size as f64,
            l.batch_size as f64,
        )?;
        // The replay buffer's episode bookkeeping holds slots as u32. Whether a buffer fits the machine's memory
        // is the learner's check at start (`learner_proc::memory`), which knows the networks and the machine.
        in_closed(
            "learner.buffer_size",
            l.buffer_size as f64,
            l.batch_size as f64,
            MAX_BUFFER_SIZE as f64,
        )?;
        at_least("learner.utd", l.utd as f64, 1.0)?;
        in_closed("learner.lr_decay_from", l.lr_decay_from, 0.0, 1.0)?;
        in_closed("learner.entropy_decay_from", l.entropy_decay_from, 0.0, 1.0)?;
        in_closed("learner.entropy_decay_until", l.entropy_decay_until, 0.0, 1.0)?;
        if l.entropy_decay_from < 1.0 && l.entropy_decay_until <= l.entropy_decay_from {
            return Err(Error::config(
                "learner.entropy_decay_until",
                format!(
                    "{} is not after learner.entropy_decay_from ({}): the target entropy's fall must end after it \
                     begins",
                    l.entropy_decay_until, l.entropy_decay_from
                ),
            ));
        }
        finite("learner.target_entropy_final", l.target_entropy_final)?;
        if !(l.deterministic_episodes.is_finite() && (0.0..1.0).contains(&l.deterministic_episodes)) {
            return Err(out_of_range("learner.deterministic_episodes", l.deterministic_episodes, "in [0, 1)"));
        }
        if !(l.deterministic_episodes_from.is_finite() && (0.0..1.0).contains(&l.deterministic_episodes_from)) {
            return Err(out_of_range(
                "learner.deterministic_episodes_from",
                l.deterministic_episodes_from,
                "in [0, 1) (a share of learner.total_steps)",
            ));
        }
        if l.deterministic_episodes > 0.0 && self.pipeline.num_envs > 1 {
            return Err(Error::config(
                "learner.deterministic_episodes",
                format!(
                    "needs pipeline.num_envs = 1 (got {}): a sim asks the actor for the mean action per batch of \
                     its envs, whose episodes do not begin together; run more sims of one env instead",
                    self.pipeline.num_envs
                ),
            ));
        }
        if !(l.lr_final_scale > 0.0 && l.lr_final_scale <= 1.0) {
            return Err(out_of_range(
                "learner.lr_final_scale",
                l.lr_final_scale,
                "in (0, 1]: the share of the configured learning rate left at total_steps",
            ));
        }
        finite("learner.target_entropy", l.target_entropy)?;
        positive("learner.initial_alpha", l.initial_alpha)?;
        finite("learner.log_std_min", l.log_std_min)?;
        finite("learner.log_std_max", l.log_std_max)?;
        if l.learning_starts >= l.total_steps {
            return Err(Error::config(
                "learner.learning_starts",
                format!(
                    "{} must be below learner.total_steps = {}: updates begin after learning_starts env \
                     steps, so this run would train nothing",
                    l.learning_starts, l.total_steps
                ),
            ));
        }
        if l.log_std_min >= l.log_std_max {
            return Err(Error::config(
                "learner.log_std_min",
                format!(
                    "{} must be below learner.log_std_max = {}",
                    l.log_std_min, l.log_std_max
                ),
            ));
        }
        let c = &l.crossq;
        at_least("learner.crossq.actor_width", c.actor_width as f64, 1.0)?;
        at_least("learner.crossq.actor_layers", c.actor_layers as f64, 1.0)?;
        critic_width("learner.crossq.critic_width", c.critic_width)?;
        at_least("learner.crossq.critic_layers", c.critic_layers as f64, 1.0)?;
        at_least("learner.crossq.n_critics", c.n_critics as f64, 1.0)?;
        adam("learner.crossq", c.lr, c.beta1, c.beta2, c.adam_eps)?;
        in_half_open("learner.crossq.alpha_beta1", c.alpha_beta1, 0.0, 1.0)?;
        at_least("learner.crossq.policy_delay", c.policy_delay as f64, 1.0)?;
        in_half_open("learner.crossq.brn_momentum", c.brn_momentum, 0.0, 1.0)?;
        positive("learner.crossq.brn_eps", c.brn_eps)?;
        at_least("learner.crossq.brn_r_max", c.brn_r_max, 1.0)?;
        at_least("learner.crossq.brn_d_max", c.brn_d_max, 0.0)?;
        let s = &l.sac;
        at_least("learner.sac.actor_width", s.actor_width as f64, 1.0)?;
        at_least("learner.sac.actor_layers", s.actor_layers as f64, 1.0)?;
        critic_width("learner.sac.critic_width", s.critic_width)?;
        at_least("learner.sac.critic_layers", s.critic_layers as f64, 1.0)?;
        at_least("learner.sac.n_critics", s.n_critics as f64, 1.0)?;
        adam("learner.sac", s.lr, s.beta1, s.beta2, s.adam_eps)?;
        if !(s.tau > 0.0 && s.tau <= 1.0) {
            return Err(out_of_range("learner.sac.tau", s.tau, "in (0, 1]"));
        }
        at_least("learner.sac.policy_delay", s.policy_delay as f64, 1.0)?;
        let h = &l.her;
        at_least("learner.her.n_sampled_goal", h.n_sampled_goal as f64, 1.0)?;
        if h.enabled && h.relabel == HerRelabel::Sparse && self.reward.name != RewardKind::Sparse {
            return Err(Error::config(
                "learner.her.enabled",
                format!(
                    "HER with relabel = \"sparse\" needs reward.name = \"sparse\", got \"{}\"; set \
                     learner.her.relabel = \"task\" to relabel with the run's own reward",
                    self.reward.name.name()
                ),
            ));
        }
        if h.enabled && h.relabel == HerRelabel::Task && self.reward.name == RewardKind::FastRlap {
            return Err(Error::config(
                "learner.her.relabel",
                "\"task\" cannot recompute the fastrlap reward: it depends on the motion history, not on the \
                 goal alone",
            ));
        }
        Ok(())
    }

    fn validate_gateway(&self) -> Result<(), Error> {
        let g = &self.gateway;
        let (scheme, address) = g.endpoint.split_once('/').unwrap_or(("", ""));
        if !matches!(scheme, "tcp" | "tls") || !address.contains(':') {
            return Err(Error::config(
                "gateway.endpoint",
                format!(
                    "{:?} is not a TCP or TLS endpoint such as \"tcp/10.0.0.1:7447\" or \"tls/10.0.0.1:7447\" \
                     (zenoh is built with these two transports only)",
                    g.endpoint
                ),
            ));
        }
        let tls_files = [
            ("gateway.tls_root_ca", &g.tls_root_ca),
            ("gateway.tls_certificate", &g.tls_certificate),
            ("gateway.tls_private_key", &g.tls_private_key),
        ];
        for (key, path) in tls_files {
            if scheme == "tls" && path.is_empty() {
                return Err(Error::config(
                    key,
                    format!(
                        "the endpoint {:?} is TLS: give the PEM file (docs/hosts.md, \"Encrypted links\")",
                        g.endpoint
                    ),
                ));
            }
            if scheme == "tcp" && !path.is_empty() {
                return Err(Error::config(
                    key,
                    format!(
                        "is set, but the endpoint {:?} is plain TCP: use a \"tls/\" endpoint to encrypt",
                        g.endpoint
                    ),
                ));
            }
        }
        if scheme == "tcp" && g.tls_mutual {
            return Err(Error::config(
                "gateway.tls_mutual",
                format!("is set, but the endpoint {:?} is plain TCP: use a \"tls/\" endpoint", g.endpoint),
            ));
        }
        at_least("gateway.heartbeat_ms", g.heartbeat_ms as f64, 1.0)?;
        at_least("gateway.resend_ms", g.resend_ms as f64, 1.0)?;
        at_least("gateway.lease_ms", g.lease_ms as f64, 100.0)?;
        if g.host_timeout_ms < 3 * g.heartbeat_ms {
            return Err(Error::config(
                "gateway.host_timeout_ms",
                format!(
                    "{} ms is under three heartbeats ({} ms each): a host would be reported lost between two of them",
                    g.host_timeout_ms, g.heartbeat_ms
                ),
            ));
        }
        Ok(())
    }

    fn validate_pipeline(&self) -> Result<(), Error> {
        let p = &self.pipeline;
        at_least("pipeline.num_envs", p.num_envs as f64, 1.0)?;
        at_least("pipeline.num_sims", p.num_sims as f64, 1.0)?;
        if p.num_sims > 1 && p.timing == TimingMode::Lockstep {
            return Err(Error::config(
                "pipeline.num_sims",
                format!(
                    "{} sims need pipeline.timing = \"free-running\": lockstep serialises one sim with the learner",
                    p.num_sims
                ),
            ));
        }
        at_least(
            "pipeline.checkpoint_interval",
            p.checkpoint_interval as f64,
            1.0,
        )?;
        at_least(
            "pipeline.log_interval_episodes",
            p.log_interval_episodes as f64,
            1.0,
        )?;
        at_least(
            "pipeline.log_window_episodes",
            p.log_window_episodes as f64,
            1.0,
        )?;
        at_least("pipeline.max_lead_steps", p.max_lead_steps as f64, 1.0)?;
        in_closed(
            "pipeline.realtime_priority",
            f64::from(p.realtime_priority),
            0.0,
            f64::from(MAX_REALTIME_PRIORITY),
        )?;
        if p.realtime_priority > 0 && p.timing == TimingMode::FreeRunning {
            return Err(Error::config(
                "pipeline.realtime_priority",
                format!(
                    "{} needs pipeline.timing = \"lockstep\": free-running, the sim and the actor step as fast as \
                     they can and at a real-time priority would starve the learner; set it to 0",
                    p.realtime_priority
                ),
            ));
        }
        let valid_name = !p.service_root.is_empty()
            && p.service_root
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || "_-/".contains(ch));
        if !valid_name {
            return Err(Error::config(
                "pipeline.service_root",
                format!(
                    "{:?} must be non-empty ASCII letters, digits, '_', '-' or '/'",
                    p.service_root
                ),
            ));
        }
        Ok(())
    }

    fn validate_eval(&self) -> Result<(), Error> {
        let e = &self.eval;
        for (i, d) in e.d_th_values.iter().enumerate() {
            positive(&format!("eval.d_th_values[{i}]"), *d)?;
            if *d >= self.task.goal_half_size {
                return Err(out_of_range(
                    &format!("eval.d_th_values[{i}]"),
                    *d,
                    "below task.goal_half_size",
                ));
            }
        }
        if e.heading_th_values.is_empty() {
            return Err(Error::config("eval.heading_th_values", "needs at least one heading threshold"));
        }
        for (i, h) in e.heading_th_values.iter().enumerate() {
            if !(*h > 0.0 && *h <= std::f64::consts::PI) {
                return Err(out_of_range(&format!("eval.heading_th_values[{i}]"), *h, "in (0, pi]"));
            }
        }
        at_least("eval.max_episode_steps", e.max_episode_steps as f64, 1.0)?;
        at_least("eval.pose_max_episode_steps", e.pose_max_episode_steps as f64, 1.0)?;
        at_least(
            "eval.continual_max_episode_steps",
            e.continual_max_episode_steps as f64,
            1.0,
        )?;
        at_least("eval.steps_per_setting", e.steps_per_setting as f64, 1.0)?;
        if e.d_th_values.is_empty() {
            return Err(Error::config(
                "eval.d_th_values",
                "needs at least one success radius",
            ));
        }
        // Unseen means not trained on: a table or benchmark seed that is also a seen seed is a mistake.
        for (i, seed) in e.table_unseen_seeds.iter().enumerate() {
            if e.seen_seeds.contains(seed) {
                return Err(Error::config(
                    format!("eval.table_unseen_seeds[{i}]"),
                    format!("{seed} is one of eval.seen_seeds {:?}", e.seen_seeds),
                ));
            }
        }
        if e.seen_seeds.contains(&e.benchmark_seed) {
            return Err(Error::config(
                "eval.benchmark_seed",
                format!(
                    "{} is one of eval.seen_seeds {:?}",
                    e.benchmark_seed, e.seen_seeds
                ),
            ));
        }
        Ok(())
    }

    fn validate_classical(&self) -> Result<(), Error> {
        let c = &self.classical;
        at_least(
            "classical.turning_radius_factor",
            c.turning_radius_factor,
            1.0,
        )?;
        at_least("classical.heading_grid", c.heading_grid as f64, 4.0)?;
        at_least("classical.cusp_penalty", c.cusp_penalty, 0.0)?;
        for (key, v) in [
            ("classical.path_resolution", c.path_resolution),
            ("classical.lookahead", c.lookahead),
            ("classical.cusp_tolerance", c.cusp_tolerance),
            ("classical.replan_error", c.replan_error),
            ("classical.goal_speed", c.goal_speed),
        ] {
            positive(key, v)?;
        }
        if c.path_resolution >= c.lookahead {
            return Err(Error::config(
                "classical.path_resolution",
                format!(
                    "{} must be below classical.lookahead = {}",
                    c.path_resolution, c.lookahead
                ),
            ));
        }
        at_least("classical.replan_interval", c.replan_interval as f64, 1.0)?;
        if !(c.deceleration_fraction > 0.0 && c.deceleration_fraction <= 1.0) {
            return Err(out_of_range(
                "classical.deceleration_fraction",
                c.deceleration_fraction,
                "in (0, 1]",
            ));
        }
        in_open(
            "classical.min_speed_fraction",
            c.min_speed_fraction,
            0.0,
            1.0,
        )?;
        c.search.validate()
    }
}

fn out_of_range(key: &str, value: impl std::fmt::Display, allowed: &str) -> Error {
    Error::config(key, format!("{value} is out of range: must be {allowed}"))
}

fn finite(key: &str, v: f64) -> Result<(), Error> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(out_of_range(key, v, "finite"))
    }
}

fn positive(key: &str, v: f64) -> Result<(), Error> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(out_of_range(key, v, "finite and > 0"))
    }
}

/// The largest replay buffer: its slots are indexed by u32.
pub const MAX_BUFFER_SIZE: usize = u32::MAX as usize - 1;

fn at_least(key: &str, v: f64, lo: f64) -> Result<(), Error> {
    if v >= lo && v.is_finite() {
        Ok(())
    } else {
        Err(out_of_range(key, v, &format!("finite and >= {lo}")))
    }
}

fn in_open(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), Error> {
    if v > lo && v < hi {
        Ok(())
    } else {
        Err(out_of_range(key, v, &format!("in ({lo}, {hi})")))
    }
}

fn in_closed(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), Error> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(out_of_range(key, v, &format!("in [{lo}, {hi}]")))
    }
}

fn in_half_open(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), Error> {
    if v >= lo && v < hi {
        Ok(())
    } else {
        Err(out_of_range(key, v, &format!("in [{lo}, {hi})")))
    }
}

fn critic_width(key: &str, w: usize) -> Result<(), Error> {
    if CRITIC_WIDTHS.contains(&w) {
        Ok(())
    } else {
        Err(out_of_range(key, w, "one of 256, 512, 1024, 2048"))
    }
}

fn adam(section: &str, lr: f64, beta1: f64, beta2: f64, eps: f64) -> Result<(), Error> {
    positive(&format!("{section}.lr"), lr)?;
    in_half_open(&format!("{section}.beta1"), beta1, 0.0, 1.0)?;
    in_half_open(&format!("{section}.beta2"), beta2, 0.0, 1.0)?;
    positive(&format!("{section}.adam_eps"), eps)
}

fn parse_table(text: &str) -> Result<toml::Table, Error> {
    toml::from_str::<toml::Table>(text).map_err(|e| Error::config("(toml syntax)", e.to_string()))
}

/// Deserialises with the key path of any unknown key or wrong type, then validates.
fn from_table(table: toml::Table) -> Result<Config, Error> {
    let config: Config =
        serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
            let key = e.path().to_string();
            Error::config(
                key,
                e.into_inner().to_string().trim_end().replace('\n', " "),
            )
        })?;
    config.validate()?;
    Ok(config)
}

/// Sets `section.key=value` in a raw table. The value is read as a TOML value (number, bool, string in quotes,
/// array...); anything that does not parse as one is taken as a bare string, so `--set reward.name=hs` works.
fn apply_override(table: &mut toml::Table, assignment: &str) -> Result<(), Error> {
    let (path, raw) = assignment.split_once('=').ok_or_else(|| {
        Error::invalid(
            "override",
            format!("{assignment:?} is not of the form section.key=value"),
        )
    })?;
    let path = path.trim();
    let raw = raw.trim();
    let keys: Vec<&str> = path.split('.').collect();
    if keys.len() < 2 || keys.iter().any(|k| k.is_empty()) {
        return Err(Error::invalid(
            "override",
            format!("{path:?} is not a key path of the form section.key"),
        ));
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").expect("the document defines v"),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let mut node = table;
    for (depth, key) in keys[..keys.len() - 1].iter().enumerate() {
        let entry = node
            .entry(key.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry.as_table_mut().ok_or_else(|| {
            Error::config(
                keys[..=depth].join("."),
                "is a value, not a section: cannot set a key inside it",
            )
        })?;
    }
    node.insert(keys[keys.len() - 1].to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        Config::from_toml_str(text).unwrap_err().to_string()
    }

    fn err_set(sets: &[&str]) -> String {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::load(None, &sets).unwrap_err().to_string()
    }

    #[test]
    fn defaults_are_valid_and_match_spec() {
        let c = Config::default();
        c.validate().unwrap();
        assert_eq!(c.task.d_th, 0.15);
        assert_eq!(c.learner.crossq.critic_width, 1024);
        assert_eq!(c.learner.crossq.policy_delay, 3);
        assert_eq!(c.physics.steps_per_action, 6);
        assert_eq!(Config::from_toml_str("").unwrap(), c);
    }

    #[test]
    fn learning_starts_must_leave_steps_to_train() {
        let e = err_set(&["learner.total_steps=1000", "learner.learning_starts=1000"]);
        assert!(
            e.contains("learner.learning_starts") && e.contains("train nothing"),
            "{e}"
        );
        Config::load(
            None,
            &["learner.total_steps=1000".into(), "learner.learning_starts=999".into()],
        )
        .unwrap();
    }

    #[test]
    fn to_toml_round_trips() {
        let mut c = Config::default();
        c.task.d_th = 0.1;
        c.learner.algo = Algo::Sac;
        c.pipeline.timing = TimingMode::FreeRunning;
        let text = c.to_toml();
        assert!(
            text.contains("[learner.crossq]") && text.contains("timing = \"free-running\""),
            "{text}"
        );
        assert_eq!(Config::from_toml_str(&text).unwrap(), c);
    }

    #[test]
    fn every_preset_loads_and_the_pose_preset_is_its_measured_recipe() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut presets = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                Config::load(Some(&path), &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                presets += 1;
            }
        }
        assert!(presets >= 4, "{presets} presets in {}", dir.display());
        let pose = Config::load(Some(&dir.join("pose.toml")), &[]).unwrap();
        assert_eq!(pose.task.goal, crate::task::GoalKind::Pose);
        // Trained at a tighter test than the protocol's 0.10 m and 0.2 rad, with the near features.
        assert_eq!((pose.task.d_th, pose.task.heading_th), (0.08, 0.15));
        assert_eq!((pose.eval.d_th_values[1], pose.eval.heading_th_values[0]), (0.10, 0.2));
        assert_eq!(pose.learner.input_features, InputFeatures::EgocentricNear);
        assert_eq!((pose.learner.entropy_decay_from, pose.learner.target_entropy_final), (0.7, -4.0));
        assert!(!pose.actuation.randomise);
    }

    #[test]
    fn the_hash_is_the_resolved_configs() {
        let mut c = Config::default();
        let hash = c.hash();
        assert_eq!(hash.len(), 16, "{hash}");
        // The same config however it was given: its TOML read back, or a file with the defaults left out.
        assert_eq!(Config::from_toml_str(&c.to_toml()).unwrap().hash(), hash);
        assert_eq!(Config::from_toml_str("[task]\n").unwrap().hash(), hash);
        c.task.d_th = 0.1;
        assert_ne!(c.hash(), hash);
    }

    #[test]
    fn partial_file_keeps_other_defaults() {
        let c = Config::from_toml_str(
            "[task]\nd_th = 0.1\nmode = \"continual\"\n[learner.crossq]\ncritic_width = 2048\n",
        )
        .unwrap();
        assert_eq!(c.task.d_th, 0.1);
        assert_eq!(c.task.mode, crate::task::EpisodeMode::Continual);
        assert_eq!(c.task.max_episode_steps, 800);
        assert_eq!(c.learner.crossq.critic_width, 2048);
        // An integer where a float is expected is accepted.
        assert_eq!(
            Config::from_toml_str("[task]\nworkspace_half_size = 3\n")
                .unwrap()
                .task
                .workspace_half_size,
            3.0
        );
    }

    #[test]
    fn unknown_key_is_an_error_naming_it() {
        let e = err("[task]\nd_threshold = 0.1\n");
        assert!(e.contains("task") && e.contains("d_threshold"), "{e}");
        let e = err("[tsak]\nd_th = 0.1\n");
        assert!(e.contains("tsak"), "{e}");
        let e = err("[learner.crossq]\nwidth = 3\n");
        assert!(e.contains("learner.crossq") && e.contains("width"), "{e}");
    }

    #[test]
    fn matmul_precision_is_a_named_choice() {
        assert_eq!(Config::default().learner.matmul, MatMul::Auto);
        let c = Config::from_toml_str("[learner]\nmatmul = \"f32\"\n").unwrap();
        assert_eq!(c.learner.matmul, MatMul::F32);
        let e = err("[learner]\nmatmul = \"bf17\"\n");
        assert!(e.contains("learner.matmul") && e.contains("bf16"), "{e}");
    }

    #[test]
    fn input_features_are_a_named_choice() {
        assert_eq!(Config::default().learner.input_features, InputFeatures::Raw);
        let c = Config::from_toml_str("[learner]\ninput_features = \"egocentric\"\n").unwrap();
        assert_eq!(c.learner.input_features, InputFeatures::Egocentric);
        let e = err("[learner]\ninput_features = \"ego\"\n");
        assert!(
            e.contains("learner.input_features") && e.contains("egocentric"),
            "{e}"
        );
    }

    #[test]
    fn wrong_type_is_an_error_naming_the_key() {
        let e = err("[task]\nd_th = \"small\"\n");
        assert!(e.contains("task.d_th"), "{e}");
        let e = err("[learner]\nbatch_size = 2.5\n");
        assert!(e.contains("learner.batch_size"), "{e}");
        let e = err("[learner]\nbuffer_size = 5000000000\n");
        assert!(e.starts_with("config key `learner.buffer_size`") && e.contains("4294967294]"), "{e}");
        let e = err("[task]\nmode = \"sometimes\"\n");
        assert!(e.contains("task.mode") && e.contains("continual"), "{e}");
        let e = err("task = 3\n");
        assert!(e.contains("task"), "{e}");
    }

    #[test]
    fn mean_action_episodes_are_their_share_and_the_same_for_every_process() {
        let l = LearnerConfig { deterministic_episodes: 0.25, ..LearnerConfig::default() }.mean_action_episodes();
        let picked = (0..4000u64).filter(|&e| l.acts_with_mean(0, 3, e)).count();
        assert!((900..1100).contains(&picked), "{picked}");
        for e in 0..50u64 {
            assert_eq!(l.acts_with_mean(0, 3, e), deterministic_episode(l.seed, 0.25, 3, e));
        }
        let other_env = (0..200u64).filter(|&e| l.acts_with_mean(0, 3, e) != l.acts_with_mean(0, 4, e));
        assert!(other_env.count() > 50, "envs draw apart");
        let none = LearnerConfig::default().mean_action_episodes();
        assert!(!(0..200u64).any(|e| none.acts_with_mean(0, 0, e)));
        for (text, needle) in [
            ("[learner]\ndeterministic_episodes = 1.0\n", "learner.deterministic_episodes"),
            ("[learner]\ndeterministic_episodes = -0.1\n", "in [0, 1)"),
            ("[learner]\ndeterministic_episodes_from = 1.0\n", "learner.deterministic_episodes_from"),
            ("[learner]\ndeterministic_episodes = 0.2\n[pipeline]\nnum_envs = 4\n", "num_envs = 1"),
        ] {
            let e = Config::from_toml_str(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }

    #[test]
    fn pose_settings_are_checked_against_each_other() {
        let pose = "[task]\ngoal = \"pose\"\nobservation = \"pose\"\n";
        let c = Config::from_toml_str(&format!("{pose}[reward]\nname = \"rs_potential\"\n")).unwrap();
        assert_eq!(c.task.goal, GoalKind::Pose);
        assert_eq!(c.task.observation.len(), 15);
        for (text, needle) in [
            ("[task]\ngoal = \"pose\"\n", "has no `goal_heading`"),
            ("[task]\nobservation = \"pose\"\n", "task.goal = \"position\" has no heading"),
            ("[reward]\nname = \"hs_pose\"\n", "rewards a goal heading"),
            (&format!("{pose}heading_th = 0.0\n"), "task.heading_th"),
            (&format!("{pose}hold_steps = 0\n"), "task.hold_steps"),
            (&format!("{pose}stop_speed = -1\n"), "task.stop_speed"),
            (&format!("{pose}[task.near_goals]\nshare = 1.5\n"), "task.near_goals.share"),
            (&format!("{pose}[task.near_goals]\nshare = 0.2\nradius = 0.05\n"), "task.near_goals.radius"),
            (&format!("{pose}[task.near_goals]\nheading = -0.1\n"), "task.near_goals.heading"),
            ("[task]\ngoal = \"heading\"\n", "goal"),
        ] {
            let e = Config::from_toml_str(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }

    #[test]
    fn learning_rate_and_target_entropy_are_constant_by_default_and_decay_linearly_when_asked() {
        let mut l = LearnerConfig {
            total_steps: 1000,
            ..LearnerConfig::default()
        };
        assert_eq!(l.schedules().lr_scale.at(0), 1.0);
        assert_eq!(l.schedules().lr_scale.at(1000), 1.0);
        l.lr_decay_from = 0.6;
        l.lr_final_scale = 0.2;
        assert_eq!(l.schedules().lr_scale.at(600), 1.0);
        assert!((l.schedules().lr_scale.at(800) - 0.6).abs() < 1e-12);
        assert!((l.schedules().lr_scale.at(1000) - 0.2).abs() < 1e-12);
        assert!((l.schedules().lr_scale.at(5000) - 0.2).abs() < 1e-12, "held beyond total_steps");
        l.lr_decay_from = 0.0;
        assert!((l.schedules().lr_scale.at(500) - 0.6).abs() < 1e-12);
        let h = LearnerConfig {
            total_steps: 1000,
            entropy_decay_from: 0.5,
            target_entropy_final: -4.0,
            ..LearnerConfig::default()
        }
        .schedules();
        assert_eq!(h.at(400).target_entropy, -2.0);
        assert!((h.at(750).target_entropy + 3.0).abs() < 1e-12);
        assert_eq!(h.at(1000), ScheduleAt { lr_scale: 1.0, target_entropy: -4.0 });
        let settled = LearnerConfig {
            total_steps: 1000,
            entropy_decay_from: 0.5,
            entropy_decay_until: 0.7,
            target_entropy_final: -4.0,
            ..LearnerConfig::default()
        }
        .schedules();
        assert!((settled.at(600).target_entropy + 3.0).abs() < 1e-12);
        assert_eq!(settled.at(700).target_entropy, -4.0);
        assert_eq!(settled.at(900).target_entropy, -4.0, "held after the fall ends");
        let e = err_set(&["learner.entropy_decay_from=0.7", "learner.entropy_decay_until=0.7"]);
        assert!(e.contains("learner.entropy_decay_until") && e.contains("not after"), "{e}");
        let e = err_set(&["learner.lr_final_scale=0"]);
        assert!(e.contains("learner.lr_final_scale") && e.contains("(0, 1]"), "{e}");
        let e = err_set(&["learner.lr_decay_from=1.5"]);
        assert!(e.contains("learner.lr_decay_from"), "{e}");
    }

    #[test]
    fn out_of_range_is_an_error_naming_key_and_range() {
        let e = err("[task]\nd_th = 0.0\n");
        assert!(e.contains("task.d_th") && e.contains("> 0"), "{e}");
        let e = err("[task]\nd_th = -0.1\n");
        assert!(e.contains("task.d_th"), "{e}");
        let e = err("[task]\nd_th = nan\n");
        assert!(e.contains("task.d_th"), "{e}");
        let e = err("[learner.crossq]\ncritic_width = 768\n");
        assert!(
            e.contains("learner.crossq.critic_width") && e.contains("256, 512, 1024, 2048"),
            "{e}"
        );
        let e = err("[learner]\ngamma = 1.0\n");
        assert!(e.contains("learner.gamma") && e.contains("[0, 1)"), "{e}");
        let e = err("[physics]\nsteps_per_action = 5\n");
        assert!(
            e.contains("physics.steps_per_action") && e.contains("robot.dt"),
            "{e}"
        );
        let e = err("[robot]\nmax_phi_c = 0.5\n");
        assert!(
            e.contains("robot.max_phi_c") && e.contains("steering_travel"),
            "{e}"
        );
    }

    #[test]
    fn the_backend_and_rapier_tuning_are_config_keys() {
        let c = Config::default();
        assert_eq!(c.physics.backend, Backend::Rapier);
        assert_eq!(c.physics.rapier.solver_iterations, 2);
        let c = Config::from_toml_str(
            "[physics]\nbackend = \"kinematic\"\n[physics.rapier]\nwheel_shape = \"cylinder\"\n",
        )
        .unwrap();
        assert_eq!(c.physics.backend, Backend::Kinematic);
        assert_eq!(c.physics.rapier.wheel_shape, WheelShape::Cylinder);
        assert_eq!(Config::from_toml_str(&c.to_toml()).unwrap(), c);
        let e = err("[physics]\nbackend = \"bullet\"\n");
        assert!(e.contains("physics.backend") && e.contains("bullet"), "{e}");
        let e = err("[physics.rapier]\nsolver_iteration = 3\n");
        assert!(
            e.contains("physics.rapier") && e.contains("solver_iteration"),
            "{e}"
        );
        let e = err_set(&["physics.rapier.wheel_mass_share=2"]);
        assert!(e.contains("physics.rapier.wheel_mass_share"), "{e}");
        let e = err_set(&["physics.rapier.chassis_ground_clearance=0.9"]);
        assert!(e.contains("physics.rapier.chassis_ground_clearance"), "{e}");
        let e = err_set(&["physics.rapier.solver_iterations=0"]);
        assert!(e.contains("physics.rapier.solver_iterations"), "{e}");
        assert_eq!(Backend::from_name("kinematic").unwrap(), Backend::Kinematic);
        assert!(
            Backend::from_name("ode")
                .unwrap_err()
                .to_string()
                .contains("ode")
        );
    }

    #[test]
    fn unknown_reward_name_lists_the_valid_names() {
        let e = err("[reward]\nname = \"hourglass\"\n");
        assert!(
            e.contains("reward.name")
                && e.contains("hs, es, ch, cl, euclid, exp, car, fastrlap, sparse"),
            "{e}"
        );
    }

    #[test]
    fn her_needs_the_sparse_reward() {
        let e = err("[learner.her]\nenabled = true\n");
        assert!(e.contains("learner.her.enabled"), "{e}");
        let e = err(
            "[reward]\nname = \"fastrlap\"\n[learner.her]\nenabled = true\nrelabel = \"task\"\n",
        );
        assert!(e.contains("learner.her.relabel"), "{e}");
        Config::from_toml_str(
            "[reward]\nname = \"hs\"\n[learner.her]\nenabled = true\nrelabel = \"task\"\n",
        )
        .unwrap();
        Config::from_toml_str("[reward]\nname = \"sparse\"\n[learner.her]\nenabled = true\n")
            .unwrap();
    }

    #[test]
    fn overrides_apply_with_the_same_checks() {
        let sets = [
            "task.d_th=0.1",
            "reward.name=es",
            "learner.crossq.critic_width=2048",
            "pipeline.timing=real-time",
        ]
        .map(String::from);
        let c = Config::load(None, &sets).unwrap();
        assert_eq!(c.task.d_th, 0.1);
        assert_eq!(c.reward.name, RewardKind::Es);
        assert_eq!(c.learner.crossq.critic_width, 2048);
        assert_eq!(c.pipeline.timing, TimingMode::RealTime);
        let e = err_set(&["task.d_th=0"]);
        assert!(e.contains("task.d_th"), "{e}");
        let e = err_set(&["task.dth=0.2"]);
        assert!(e.contains("dth"), "{e}");
        let e = err_set(&["task.d_th=abc"]);
        assert!(e.contains("task.d_th"), "{e}");
        let e = err_set(&["task.d_th"]);
        assert!(e.contains("section.key=value"), "{e}");
        let e = err_set(&["d_th=0.1"]);
        assert!(e.contains("d_th"), "{e}");
        let e = err_set(&["task.d_th.x=1"]);
        assert!(e.contains("task.d_th"), "{e}");
        let mut c = Config::default();
        assert!(c.apply_overrides(&["learner.gamma=2".to_string()]).is_err());
        assert_eq!(c, Config::default(), "a failed override changes nothing");
        c.apply_overrides(&["eval.unseen_seeds=[10, 52]".to_string()])
            .unwrap();
        assert_eq!(c.eval.unseen_seeds, vec![10, 52]);
    }

    #[test]
    fn load_reads_a_file_then_overrides() {
        let dir =
            std::env::temp_dir().join(format!("maneuvernet-config-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.toml");
        std::fs::write(&path, "[task]\nd_th = 0.1\nmax_episode_steps = 300\n").unwrap();
        let c = Config::load(Some(&path), &["task.d_th=0.12".to_string()]).unwrap();
        assert_eq!((c.task.d_th, c.task.max_episode_steps), (0.12, 300));
        let missing = Config::load(Some(&dir.join("none.toml")), &[])
            .unwrap_err()
            .to_string();
        assert!(missing.contains("none.toml"), "{missing}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_gateway_needs_a_tcp_or_tls_endpoint_and_a_host_timeout_of_several_heartbeats() {
        let refused = |set: &str| {
            Config::default()
                .apply_overrides(&[set.to_string()])
                .unwrap_err()
                .to_string()
        };
        let err = refused("gateway.endpoint=\"udp/10.0.0.1:7447\"");
        assert!(err.contains("gateway.endpoint") && err.contains("TCP or TLS"), "{err}");
        let err = refused("gateway.endpoint=\"tls/10.0.0.1:7447\"");
        assert!(err.contains("gateway.tls_root_ca") && err.contains("PEM"), "{err}");
        let err = refused("gateway.tls_mutual=true");
        assert!(err.contains("gateway.tls_mutual") && err.contains("plain TCP"), "{err}");
        let err = refused("gateway.endpoint=\"tcp/nowhere\"");
        assert!(err.contains("gateway.endpoint"), "{err}");
        let err = refused("gateway.host_timeout_ms=200");
        assert!(err.contains("gateway.host_timeout_ms") && err.contains("three heartbeats"), "{err}");
        let mut c = Config::default();
        c.apply_overrides(&["gateway.endpoint=\"tcp/10.0.0.1:7447\"".to_string()])
            .unwrap();
        assert_eq!(c.gateway.endpoint, "tcp/10.0.0.1:7447");
        let tls = ["gateway.endpoint=\"tls/10.0.0.1:7447\"", "gateway.tls_root_ca=\"ca.pem\"",
                   "gateway.tls_certificate=\"host.pem\"", "gateway.tls_private_key=\"host.key\"",
                   "gateway.tls_mutual=true"];
        c.apply_overrides(&tls.map(String::from)).unwrap();
        assert!(c.gateway.tls_mutual && c.gateway.tls_root_ca == "ca.pem");
    }

    #[test]
    fn a_realtime_priority_is_a_lockstep_setting_within_range() {
        let mut c = Config::default();
        c.apply_overrides(&["pipeline.realtime_priority=10".to_string()])
            .unwrap();
        assert_eq!(c.pipeline.realtime_priority, 10);
        let too_high = Config::default()
            .apply_overrides(&["pipeline.realtime_priority=60".to_string()])
            .unwrap_err()
            .to_string();
        assert!(
            too_high.contains("pipeline.realtime_priority"),
            "{too_high}"
        );
        let free = Config::default()
            .apply_overrides(&[
                "pipeline.timing=\"free-running\"".to_string(),
                "pipeline.realtime_priority=10".to_string(),
            ])
            .unwrap_err()
            .to_string();
        assert!(
            free.contains("pipeline.realtime_priority") && free.contains("lockstep"),
            "{free}"
        );
    }
}
