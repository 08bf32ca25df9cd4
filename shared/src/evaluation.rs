//! The paper's evaluation protocol (its section V) as data and code: which seeds, success radii, time limits
//! and episode modes make up each setting, a runner that drives any [`Controller`] over any [`Env`], and the
//! writers of its results (a Markdown table shaped like the paper's table III and a JSON file with every goal).
//!
//! The protocol, from the paper's section V and table IV:
//!
//! - (i) "seen": the training seed (9527) at the training success radius d_th = 0.15 m, 300-step limit;
//! - (ii) "unseen": two test seeds never used in training at d_th = 0.15 m, 300-step limit. The paper lists the
//!   test seeds 10, 52, 1234 and 9527 (table IV) and names table III's columns "Seen", "Unseen 1", "Unseen 2"
//!   without saying which seed is which column; seed 10 is the one of table II, so the columns are taken as
//!   Unseen 1 = 52 and Unseen 2 = 1234 (`eval.table_unseen_seeds`);
//! - (iii) "precision": all four seeds at d_th = 0.10 m, 300-step limit;
//! - (iv) "continual": goals follow each other without a reset, each drawn in the robot's current frame,
//!   500-step limit, on the seen and table III unseen seeds at d_th = 0.15 m;
//! - the table II benchmark: unseen seed 10, continual, d_th = 0.15 m, 500-step limit.
//!
//! Pose goals (`task.goal = "pose"`, `docs/pose.md`) run settings i-iii once per rung of the heading ladder:
//! each of `eval.heading_th_values` (0.2 rad, the authors'; 0.087 rad, 5 degrees, parking practice) and
//! position only (any heading; the paper's test), so each d_th of the protocol has all three. The continual
//! setting and the benchmark use the first rung, and every setting has the time limit
//! `eval.pose_max_episode_steps` (800 steps, 20 s). A rung is a run of its own: the episode ends when the pose is
//! reached at that rung's threshold, as it would in a task of that threshold.
//!
//! Each (setting, seed) pair is one [`EvalRun`] of `eval.steps_per_setting` env steps (100 000 in the paper).
//! A new goal is drawn after a success or a truncation. The goal in progress when the step budget runs out is
//! not counted: only finished goals have a success, a final distance and a path length.
//!
//! The runner calls [`Controller::reset`] at every new goal. A controller in another process (the actor or the
//! classical controller behind iceoryx2, or on the robot behind the bridge) sees only the observations, so
//! [`ResetOnNewGoal`] gives it the same resets from the goal in the observation.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::env::Env;
use crate::error::Error;
use crate::metrics::{EpisodeRecord, Misses, STOPPED_SPEED, Summary, summarise};
use crate::policy::Policy;
use crate::robot::Plant;
use crate::scene::Obstacle;
use crate::observation::ObservationLayout;
use crate::task::{EpisodeMode, GoalKind};

/// Anything that drives the robot from observations: a learned policy or the classical controller.
pub trait Controller {
    /// Called before the first step of every goal, with the episode's first observation. In continual mode the
    /// robot may still be moving.
    fn reset(&mut self, obs: &[f32]);
    /// The normalised action (a0, a1) in [-1, 1]^2 for an observation.
    fn act(&mut self, obs: &[f32]) -> Result<[f32; 2], Error>;
}

/// A controller that learns of a new goal only from the observations: it resets the inner controller whenever
/// the goal (the layout's goal position, fixed in the episode frame for the whole episode) changes. In reset
/// and continual mode alike every goal is a new draw, so its coordinates differ from the previous goal's.
pub struct ResetOnNewGoal<C> {
    inner: C,
    layout: ObservationLayout,
    goal: Option<[f32; 2]>,
    goals: u64,
}

/// Goals closer than this (m) count as the same goal: a bridge that recomputes the goal in the episode frame
/// every step may jitter it in the last bits.
const SAME_GOAL: f32 = 1e-4;

impl<C: Controller> ResetOnNewGoal<C> {
    /// Watches the goal of observations of `layout`.
    pub fn new(inner: C, layout: &ObservationLayout) -> Self {
        Self {
            inner,
            layout: layout.clone(),
            goal: None,
            goals: 0,
        }
    }

    /// Goals seen so far.
    pub fn goals(&self) -> u64 {
        self.goals
    }

    pub fn inner(&self) -> &C {
        &self.inner
    }

    /// The action for `obs`, after a reset of the inner controller when `obs` carries a new goal.
    pub fn act(&mut self, obs: &[f32]) -> Result<[f32; 2], Error> {
        let goal = self.layout.goal_position(obs);
        let new_goal = self.goal.is_none_or(|g| {
            (g[0] - goal[0]).abs() > SAME_GOAL || (g[1] - goal[1]).abs() > SAME_GOAL
        });
        if new_goal {
            self.goal = Some(goal);
            self.goals += 1;
            self.inner.reset(obs);
        }
        self.inner.act(obs)
    }
}

/// The test-time policy: tanh(mean) of the actor in eval mode, from a flat parameter vector.
pub struct DeterministicPolicy {
    policy: Policy,
    params: Vec<f32>,
}

impl DeterministicPolicy {
    /// A deterministic controller from an actor and its parameters; a parameter vector that does not fit the
    /// layout is refused here rather than at the first step.
    pub fn new(policy: Policy, params: Vec<f32>) -> Result<Self, Error> {
        policy
            .layout()
            .check_params(&params)
            .map_err(|e| Error::invalid("policy parameters", e.to_string()))?;
        Ok(Self { policy, params })
    }
}

impl Controller for DeterministicPolicy {
    fn reset(&mut self, _obs: &[f32]) {}

    fn act(&mut self, obs: &[f32]) -> Result<[f32; 2], Error> {
        let mut action = [0f32; 2];
        self.policy
            .act(&self.params, obs, 1, None, &mut action)
            .map_err(|e| Error::invalid("policy inference", e.to_string()))?;
        Ok(action)
    }
}

/// The settings of the protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Setting {
    /// (i) the training seed at the training success radius.
    Seen,
    /// (ii) unseen seeds at the training success radius.
    Unseen,
    /// (iii) every seed at a smaller success radius.
    Precision,
    /// (iv) continual goals without reset.
    Continual,
    /// Table II: one unseen seed, continual goals.
    Benchmark,
}

impl Setting {
    pub const ALL: [Setting; 5] = [
        Setting::Seen,
        Setting::Unseen,
        Setting::Precision,
        Setting::Continual,
        Setting::Benchmark,
    ];

    /// The setting a command line names: the paper's numeral (`i`, `ii`, `iii`, `iv`), `benchmark`, or the
    /// setting's name (`seen`, `unseen`, `precision`, `continual`).
    pub fn parse(text: &str) -> Result<Setting, Error> {
        let t = text.trim().to_ascii_lowercase();
        match t.as_str() {
            "i" | "seen" => Ok(Setting::Seen),
            "ii" | "unseen" => Ok(Setting::Unseen),
            "iii" | "precision" => Ok(Setting::Precision),
            "iv" | "continual" => Ok(Setting::Continual),
            "benchmark" | "table2" | "table-ii" => Ok(Setting::Benchmark),
            _ => Err(Error::invalid(
                "setting",
                format!(
                    "{text:?}: use i, ii, iii, iv or benchmark (or seen, unseen, precision, continual)"
                ),
            )),
        }
    }

    /// The paper's label of the setting.
    pub fn label(&self) -> &'static str {
        match self {
            Setting::Seen => "(i) seen",
            Setting::Unseen => "(ii) unseen",
            Setting::Precision => "(iii) precision",
            Setting::Continual => "(iv) continual",
            Setting::Benchmark => "table II benchmark",
        }
    }
}

/// One seed of one setting: everything needed to run it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRun {
    pub setting: Setting,
    /// Table III's column: "Seen", "Unseen 1", "Unseen 2", or the seed for seeds outside the table.
    pub column: String,
    pub seed: u64,
    /// Success radius (m).
    pub d_th: f64,
    pub mode: EpisodeMode,
    pub max_episode_steps: u32,
    /// Env steps of the run.
    pub steps: u64,
    /// Stop after this many finished goals, even with steps left (reduced runs in tests).
    #[serde(default)]
    pub max_goals: Option<usize>,
    /// Pose goals: the heading threshold of this run (rad), `None` for position only (any heading). Always
    /// `None` for position goals.
    #[serde(default)]
    pub heading_th: Option<f64>,
}

impl EvalRun {
    /// The heading rung's label: "0.20 rad (11 deg)", "0.09 rad (5 deg)", "position only", or "" for a position
    /// task's run.
    pub fn heading_label(&self, pose: bool) -> String {
        heading_label(pose, self.heading_th)
    }
}

/// The label of a heading rung (see [`EvalRun::heading_label`]).
fn heading_label(pose: bool, heading_th: Option<f64>) -> String {
    match (pose, heading_th) {
        (false, _) => String::new(),
        (true, Some(h)) => format!("{h:.2} rad ({:.0} deg)", h.to_degrees()),
        (true, None) => "position only".to_string(),
    }
}

/// The column of a seed in table III.
fn column_of(seed: u64, config: &Config) -> String {
    let e = &config.eval;
    if e.seen_seeds.contains(&seed) {
        return "Seen".to_string();
    }
    match e.table_unseen_seeds.iter().position(|s| *s == seed) {
        Some(i) => format!("Unseen {}", i + 1),
        None => format!("seed {seed}"),
    }
}

/// Every run of the protocol, from `config.eval`, in the order of the paper.
pub fn protocol(config: &Config) -> Vec<EvalRun> {
    let e = &config.eval;
    let steps = e.steps_per_setting;
    let standard_d_th = e.d_th_values[0];
    let run = |setting, seed, d_th, mode, max_episode_steps| EvalRun {
        setting,
        column: column_of(seed, config),
        seed,
        d_th,
        mode,
        max_episode_steps,
        steps,
        max_goals: None,
        heading_th: None,
    };
    let table_seeds: Vec<u64> = e
        .seen_seeds
        .iter()
        .chain(e.table_unseen_seeds.iter())
        .copied()
        .collect();
    let mut runs = Vec::new();
    for &seed in &e.seen_seeds {
        runs.push(run(
            Setting::Seen,
            seed,
            standard_d_th,
            EpisodeMode::Reset,
            e.max_episode_steps,
        ));
    }
    for &seed in &e.table_unseen_seeds {
        runs.push(run(
            Setting::Unseen,
            seed,
            standard_d_th,
            EpisodeMode::Reset,
            e.max_episode_steps,
        ));
    }
    let mut all_seeds: Vec<u64> = Vec::new();
    for &seed in e
        .seen_seeds
        .iter()
        .chain(&e.unseen_seeds)
        .chain(&e.table_unseen_seeds)
        .chain([&e.benchmark_seed])
    {
        if !all_seeds.contains(&seed) {
            all_seeds.push(seed);
        }
    }
    for &d_th in &e.d_th_values[1..] {
        for &seed in &all_seeds {
            runs.push(run(
                Setting::Precision,
                seed,
                d_th,
                EpisodeMode::Reset,
                e.max_episode_steps,
            ));
        }
    }
    for &seed in &table_seeds {
        runs.push(run(
            Setting::Continual,
            seed,
            standard_d_th,
            EpisodeMode::Continual,
            e.continual_max_episode_steps,
        ));
    }
    runs.push(run(
        Setting::Benchmark,
        e.benchmark_seed,
        standard_d_th,
        EpisodeMode::Continual,
        e.continual_max_episode_steps,
    ));
    if config.task.goal == GoalKind::Pose {
        runs = on_the_heading_ladder(runs, &e.heading_th_values, e.position_only_rung);
        for run in &mut runs {
            run.max_episode_steps = e.pose_max_episode_steps;
        }
    }
    runs
}

/// A pose task's runs: settings i-iii once per heading rung and (with `position_only`) position only, the
/// others at the first rung.
fn on_the_heading_ladder(runs: Vec<EvalRun>, rungs: &[f64], position_only: bool) -> Vec<EvalRun> {
    let first = rungs.first().copied();
    let position_only = position_only.then_some(None);
    runs.into_iter()
        .flat_map(|run| {
            let ladder: Vec<Option<f64>> = match run.mode {
                EpisodeMode::Reset => rungs.iter().copied().map(Some).chain(position_only).collect(),
                EpisodeMode::Continual => vec![first],
            };
            ladder.into_iter().map(move |heading_th| EvalRun {
                heading_th,
                ..run.clone()
            })
        })
        .collect()
}

/// One goal of a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalRecord {
    pub seed: u64,
    pub setting: Setting,
    /// Index of the goal within its run.
    pub index: usize,
    /// The robot's pose when the goal was drawn, in the plant's world frame (x, y in m, yaw in rad). The goal,
    /// path and distances are in the episode frame anchored at this pose.
    pub start_pose: [f64; 3],
    /// Success, final distance, path length, straight and Reeds-Shepp lengths, steps and goal.
    #[serde(flatten)]
    pub metrics: EpisodeRecord,
}

/// The centre's poses (x, y, yaw in the episode frame) of one goal, from its start to its last step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// Index of the goal within its run.
    pub index: usize,
    pub goal: [f64; 2],
    /// A pose goal's heading (rad, episode frame).
    #[serde(default)]
    pub goal_heading: Option<f64>,
    pub success: bool,
    pub poses: Vec<[f64; 3]>,
    /// The episode's obstacles but the workspace walls (world frame), when the run has a scene.
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// The robot's outline when the episode ended: chassis and wheels, world frame (a scene's runs only).
    #[serde(default)]
    pub final_outline: Vec<Vec<[f64; 2]>>,
    /// Where the scan's beams ended when the episode ended, world frame (a layout with a scan only).
    #[serde(default)]
    pub final_scan: Vec<[f64; 2]>,
}

/// What one run produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub run: EvalRun,
    pub summary: Summary,
    pub records: Vec<GoalRecord>,
    /// The first goals' trajectories (`eval.trajectories_per_run`).
    pub trajectories: Vec<Trajectory>,
}

/// A whole evaluation: one controller over a list of runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvaluationReport {
    /// What was evaluated, e.g. "classical" or a policy file's name.
    pub controller: String,
    pub runs: Vec<RunResult>,
    /// The runs had obstacles besides the walls: the report shows each run's collision rate.
    #[serde(default)]
    pub obstacles: bool,
    /// The runs had the shield on (`[shield]`): the report shows the share of steps it changed.
    #[serde(default)]
    pub shield: bool,
}

/// The config of the env of one run: the base config with the run's seed-independent task keys.
fn run_config(config: &Config, run: &EvalRun) -> Config {
    let mut c = config.clone();
    c.task.d_th = run.d_th;
    c.task.mode = run.mode;
    c.task.max_episode_steps = run.max_episode_steps;
    c.task.seed = run.seed;
    // Position only: every heading error is below pi but the exactly opposite one, a set of measure zero.
    c.task.heading_th = run.heading_th.unwrap_or(std::f64::consts::PI);
    // A run measures one actuation, the config's fixed faults: faults drawn anew per episode are for training,
    // and a run trained with them is evaluated on the nominal actuators (or a robustness condition's).
    c.actuation.randomise = false;
    // Likewise goals drawn near the robot: every run draws the paper's goals.
    c.task.near_goals.share = 0.0;
    c
}

/// Where an evaluation stands, handed to a progress callback after every finished goal.
#[derive(Clone, Copy, Debug)]
pub struct Progress<'a> {
    pub run: &'a EvalRun,
    /// Index of the run in the evaluation, and the number of runs.
    pub run_index: usize,
    pub runs: usize,
    /// Env steps taken in this run so far.
    pub steps_done: u64,
    /// The goals this run finished so far.
    pub records: &'a [GoalRecord],
}

impl Progress<'_> {
    /// Success rate of the goals finished so far (fraction; 0 before the first goal).
    pub fn success_rate(&self) -> f64 {
        let reached = self.records.iter().filter(|r| r.metrics.success).count();
        reached as f64 / self.records.len().max(1) as f64
    }
}

/// Drives `controller` over one run on `plant` and returns its goals, aggregates and first trajectories.
///
/// A run that finishes no goal within its steps is an error naming the run, since it has no aggregates.
pub fn run_one<P: Plant, C: Controller + ?Sized>(
    plant: P,
    config: &Config,
    run: &EvalRun,
    controller: &mut C,
) -> Result<RunResult, Error> {
    run_one_with_progress(plant, config, run, controller, &mut |_| {}, (0, 1))
}

/// [`run_one`] with `progress` called after every finished goal; `(index, runs)` places the run in its
/// evaluation for the callback.
pub fn run_one_with_progress<P: Plant, C: Controller + ?Sized>(
    plant: P,
    config: &Config,
    run: &EvalRun,
    controller: &mut C,
    progress: &mut dyn FnMut(&Progress),
    (run_index, runs): (usize, usize),
) -> Result<RunResult, Error> {
    let env_config = run_config(config, run);
    let turning_radius = config.robot.min_turning_radius();
    let keep = config.eval.trajectories_per_run;
    let mut env = Env::new(plant, &env_config, run.seed)?;
    let mut records = Vec::new();
    let mut trajectories = Vec::new();
    let mut steps_done = 0u64;
    while steps_done < run.steps && run.max_goals.is_none_or(|n| records.len() < n) {
        let index = records.len();
        let mut obs = env.reset();
        let start = env.episode().start_pose;
        controller.reset(&obs);
        let mut poses = (index < keep).then(|| vec![[0.0, 0.0, 0.0]]);
        let mut finished = None;
        while steps_done < run.steps {
            let action = controller.act(&obs)?;
            let outcome = env.step(action).map_err(|e| {
                Error::invalid(
                    format!("{} seed {} goal {index}", run.setting.label(), run.seed),
                    e.to_string(),
                )
            })?;
            steps_done += 1;
            obs.clone_from(&outcome.obs);
            if let Some(p) = poses.as_mut() {
                let layout = env.layout();
                let [x, y] = layout.robot_position(&obs);
                p.push([x as f64, y as f64, obs[layout.yaw()] as f64]);
            }
            if outcome.terminated || outcome.truncated {
                finished = Some(outcome);
                break;
            }
        }
        let Some(last) = finished else { break };
        let metrics = EpisodeRecord::from_final_step(&last, turning_radius);
        if let Some(poses) = poses {
            let (obstacles, (final_outline, final_scan)) = if config.scene.has_obstacles() {
                let sensors = env.sensors();
                (sensors.obstacles_within_walls().cloned().collect(), sensors.outline_and_scan(&env.world_state()))
            } else {
                (Vec::new(), (Vec::new(), Vec::new()))
            };
            trajectories.push(Trajectory {
                index,
                goal: metrics.goal,
                goal_heading: metrics.goal_heading,
                success: metrics.success,
                poses,
                obstacles,
                final_outline,
                final_scan,
            });
        }
        records.push(GoalRecord {
            seed: run.seed,
            setting: run.setting,
            index,
            start_pose: [start.x, start.y, start.yaw],
            metrics,
        });
        progress(&Progress {
            run,
            run_index,
            runs,
            steps_done,
            records: &records,
        });
    }
    let metrics: Vec<EpisodeRecord> = records.iter().map(|r| r.metrics).collect();
    let summary = summarise(&metrics).map_err(|_| {
        Error::invalid(
            format!("{} seed {}", run.setting.label(), run.seed),
            format!(
                "no goal finished within {} steps (eval.steps_per_setting)",
                run.steps
            ),
        )
    })?;
    Ok(RunResult {
        run: run.clone(),
        summary,
        records,
        trajectories,
    })
}

/// Drives `controller` over every run, with a fresh plant from `make_plant` for each.
pub fn evaluate<P: Plant, C: Controller + ?Sized>(
    name: &str,
    config: &Config,
    runs: &[EvalRun],
    make_plant: impl FnMut() -> Result<P, Error>,
    controller: &mut C,
) -> Result<EvaluationReport, Error> {
    evaluate_with_progress(name, config, runs, make_plant, controller, &mut |_| {})
}

/// [`evaluate`] with `progress` called after every finished goal of every run.
pub fn evaluate_with_progress<P: Plant, C: Controller + ?Sized>(
    name: &str,
    config: &Config,
    runs: &[EvalRun],
    mut make_plant: impl FnMut() -> Result<P, Error>,
    controller: &mut C,
    progress: &mut dyn FnMut(&Progress),
) -> Result<EvaluationReport, Error> {
    let mut results = Vec::with_capacity(runs.len());
    for (i, run) in runs.iter().enumerate() {
        results.push(run_one_with_progress(
            make_plant()?,
            config,
            run,
            controller,
            progress,
            (i, runs.len()),
        )?);
    }
    Ok(EvaluationReport {
        controller: name.to_string(),
        runs: results,
        obstacles: config.scene.has_obstacles(),
        shield: crate::shield::Shield::active(config),
    })
}

/// The runs of `runs` whose setting is one of `settings`, in the protocol's order.
pub fn select(runs: Vec<EvalRun>, settings: &[Setting]) -> Vec<EvalRun> {
    runs.into_iter()
        .filter(|r| settings.contains(&r.setting))
        .collect()
}

/// The report with every run's aggregates recomputed from its goal records: what a reader of the JSON gets
/// from the records alone. Markdown written from it equals the written table when the report is honest.
pub fn recomputed(report: &EvaluationReport) -> Result<EvaluationReport, Error> {
    let mut out = report.clone();
    for run in &mut out.runs {
        let records: Vec<EpisodeRecord> = run.records.iter().map(|r| r.metrics).collect();
        run.summary = summarise(&records).map_err(|e| {
            Error::invalid(
                format!("{} seed {}", run.run.setting.label(), run.run.seed),
                format!("its records do not recompute: {e}"),
            )
        })?;
    }
    Ok(out)
}

/// One table cell group as the paper prints it: SR in percent, AE (std) in m, SPL, and SPL_RS beside it.
pub fn format_cells(s: &Summary) -> [String; 4] {
    [
        format!("{:.0}", 100.0 * s.success_rate),
        format!("{:.2} ({:.2})", s.ae_mean, s.ae_std),
        format!("{:.2}", s.spl),
        format!("{:.2}", s.spl_rs),
    ]
}

const CELL_HEADERS: [&str; 4] = ["SR %", "AE (std) m", "SPL", "SPL_RS"];

/// The Markdown report: table III (settings i-iii, rows per d_th, columns Seen / Unseen 1 / Unseen 2), then
/// every run, including those outside table III (other seeds, continual, benchmark), one line each.
pub fn markdown(report: &EvaluationReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Evaluation of {}\n", report.controller);
    let pose = report.runs.iter().any(|r| r.run.heading_th.is_some());
    let table: Vec<&RunResult> = report
        .runs
        .iter()
        .filter(|r| r.run.mode == EpisodeMode::Reset && !r.run.column.starts_with("seed"))
        .collect();
    let mut columns: Vec<String> = Vec::new();
    // Rows: (d_th, heading rung), in the order of the runs.
    let mut rows: Vec<(f64, Option<f64>)> = Vec::new();
    for r in &table {
        if !columns.contains(&r.run.column) {
            columns.push(r.run.column.clone());
        }
        if !rows.contains(&(r.run.d_th, r.run.heading_th)) {
            rows.push((r.run.d_th, r.run.heading_th));
        }
    }
    columns.sort_by_key(|c| (c != "Seen", c.clone()));
    if !table.is_empty() {
        let _ = writeln!(out, "## Table III layout (settings i-iii)\n");
        let mut header = if pose { "| d_th (cm) | heading |" } else { "| d_th (cm) |" }.to_string();
        let mut rule = if pose { "|---|---|" } else { "|---|" }.to_string();
        for c in &columns {
            for h in CELL_HEADERS {
                let _ = write!(header, " {c} {h} |");
                rule.push_str("---|");
            }
        }
        let _ = writeln!(out, "{header}\n{rule}");
        for &(d_th, heading_th) in &rows {
            let mut line = format!("| {:.0} |", 100.0 * d_th);
            if pose {
                let _ = write!(line, " {} |", heading_label(true, heading_th));
            }
            for c in &columns {
                match table.iter().find(|r| {
                    &r.run.column == c && r.run.d_th == d_th && r.run.heading_th == heading_th
                }) {
                    Some(r) => {
                        for cell in format_cells(&r.summary) {
                            let _ = write!(line, " {cell} |");
                        }
                    }
                    None => line.push_str(" - | - | - | - |"),
                }
            }
            let _ = writeln!(out, "{line}");
        }
        out.push('\n');
    }
    let _ = writeln!(out, "## Every run\n");
    let (pose_header, pose_rule) = if pose {
        (" heading | mean abs heading error rad | successes stopped % |", "---|---|---|")
    } else {
        ("", "")
    };
    let (collision_header, collision_rule) = match (report.obstacles, report.shield) {
        (true, true) => (" collisions % | shielded % of steps |", "---|---|"),
        (true, false) => (" collisions % |", "---|"),
        (false, _) => ("", ""),
    };
    let _ = writeln!(
        out,
        "| setting | seed | column | d_th (cm) | mode | limit | steps | goals | SR % | AE (std) m | SPL | SPL_RS \
         |{pose_header}{collision_header}"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|---|{pose_rule}{collision_rule}");
    for r in &report.runs {
        let [sr, ae, spl, spl_rs] = format_cells(&r.summary);
        let mut line = format!(
            "| {} | {} | {} | {:.0} | {:?} | {} | {} | {} | {sr} | {ae} | {spl} | {spl_rs} |",
            r.run.setting.label(),
            r.run.seed,
            r.run.column,
            100.0 * r.run.d_th,
            r.run.mode,
            r.run.max_episode_steps,
            r.run.steps,
            r.summary.goals,
        );
        if pose {
            let optional = |v: Option<f64>, scale: f64, digits: usize| {
                v.map_or("-".to_string(), |v| format!("{:.digits$}", scale * v))
            };
            let _ = write!(
                line,
                " {} | {} | {} |",
                r.run.heading_label(true),
                optional(r.summary.heading_error_mean, 1.0, 3),
                optional(r.summary.stopped_share, 100.0, 0),
            );
        }
        if report.obstacles {
            let _ = write!(line, " {:.1} |", 100.0 * r.summary.collision_rate);
            if report.shield {
                let _ = write!(line, " {:.1} |", 100.0 * r.summary.shielded_share);
            }
        }
        let _ = writeln!(out, "{line}");
    }
    write_misses(&mut out, report);
    out
}

/// How each run's missed goals ended ([`crate::metrics::Misses`]), for the runs that missed any.
fn write_misses(out: &mut String, report: &EvaluationReport) {
    let misses: Vec<(&RunResult, Misses)> = report
        .runs
        .iter()
        .map(|r| {
            let records = r.records.iter().map(|g| &g.metrics);
            (r, Misses::of(records, r.run.d_th, r.run.heading_th, r.run.max_episode_steps))
        })
        .filter(|(_, m)| m.missed > 0)
        .collect();
    if misses.is_empty() {
        return;
    }
    let pose = report.runs.iter().any(|r| r.run.heading_th.is_some());
    let near = if pose { "within 2 d_th (and twice the heading threshold)" } else { "within 2 d_th" };
    let _ = writeln!(
        out,
        "\n## Misses\n\nHow the missed goals ended: at the time limit {near} of the goal, stopped (|v| < \
         {STOPPED_SPEED} m/s) or moving; at the limit farther off; or before the limit (out of the workspace, or a \
         collision that ends the episode).\n"
    );
    let (heading_header, heading_rule) = if pose { (" heading |", "---|") } else { ("", "") };
    let _ = writeln!(
        out,
        "| setting | seed | d_th (cm) |{heading_header} missed | near, stopped | near, moving | farther | ended early |"
    );
    let _ = writeln!(out, "|---|---|---|{heading_rule}---|---|---|---|---|");
    for (r, m) in misses {
        let heading = if pose { format!(" {} |", r.run.heading_label(true)) } else { String::new() };
        let _ = writeln!(
            out,
            "| {} | {} | {:.0} |{heading} {} | {} | {} | {} | {} |",
            r.run.setting.label(),
            r.run.seed,
            100.0 * r.run.d_th,
            m.missed,
            m.near_stopped,
            m.near_moving,
            m.far,
            m.ended_early
        );
    }
}

/// The JSON report: every run's description, aggregates, goal records and kept trajectories.
pub fn to_json(report: &EvaluationReport) -> String {
    serde_json::to_string_pretty(report).expect("the report holds only finite numbers and strings")
}

/// Reads a JSON report back.
pub fn from_json(text: &str) -> Result<EvaluationReport, Error> {
    serde_json::from_str(text).map_err(|e| Error::invalid("evaluation JSON", e.to_string()))
}

/// Writes `<stem>.md` and `<stem>.json` into `dir` and returns their paths.
pub fn write_report(
    report: &EvaluationReport,
    dir: &std::path::Path,
    stem: &str,
) -> Result<(std::path::PathBuf, std::path::PathBuf), Error> {
    write_markdown_and_json(dir, stem, &markdown(report), &to_json(report))
}

/// Writes a report's two forms, `<stem>.md` and `<stem>.json`, into `dir` (created if missing) and returns their
/// paths; the evaluation, robustness and study reports all land this way.
pub fn write_markdown_and_json(
    dir: &std::path::Path,
    stem: &str,
    markdown: &str,
    json: &str,
) -> Result<(std::path::PathBuf, std::path::PathBuf), Error> {
    let io = |p: &std::path::Path, e: std::io::Error| {
        Error::invalid("report output", format!("{}: {e}", p.display()))
    };
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let md = dir.join(format!("{stem}.md"));
    let json_path = dir.join(format!("{stem}.json"));
    std::fs::write(&md, markdown).map_err(|e| io(&md, e))?;
    std::fs::write(&json_path, json).map_err(|e| io(&json_path, e))?;
    Ok((md, json_path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_measures_the_fixed_faults_and_the_paper_goals_even_of_a_config_that_trained_over_others() {
        let mut config = Config::default();
        config.actuation.randomise = true;
        config.actuation.servo_lag = 0.1;
        config.task.near_goals.share = 0.3;
        let run = &protocol(&config)[0];
        let c = run_config(&config, run);
        assert!(!c.actuation.randomise);
        assert_eq!(c.actuation.servo_lag, 0.1);
        assert_eq!(c.task.near_goals.share, 0.0);
    }

    #[test]
    fn protocol_of_the_default_config_matches_the_paper() {
        let runs = protocol(&Config::default());
        let pick = |s: Setting| runs.iter().filter(move |r| r.setting == s);
        let seen: Vec<_> = pick(Setting::Seen).collect();
        assert_eq!(seen.len(), 1);
        assert_eq!(
            (seen[0].seed, seen[0].d_th, seen[0].max_episode_steps),
            (9527, 0.15, 300)
        );
        let unseen: Vec<(u64, &str)> = pick(Setting::Unseen)
            .map(|r| (r.seed, r.column.as_str()))
            .collect();
        assert_eq!(unseen, vec![(52, "Unseen 1"), (1234, "Unseen 2")]);
        let precision: Vec<u64> = pick(Setting::Precision).map(|r| r.seed).collect();
        assert_eq!(precision, vec![9527, 10, 52, 1234]);
        assert!(pick(Setting::Precision).all(|r| r.d_th == 0.10 && r.mode == EpisodeMode::Reset));
        assert!(
            pick(Setting::Continual)
                .all(|r| r.mode == EpisodeMode::Continual && r.max_episode_steps == 500)
        );
        let bench: Vec<_> = pick(Setting::Benchmark).collect();
        assert_eq!(bench.len(), 1);
        assert_eq!((bench[0].seed, bench[0].d_th), (10, 0.15));
        assert_eq!(bench[0].mode, EpisodeMode::Continual);
        assert!(runs.iter().all(|r| r.steps == 100_000));
    }

    fn pose_config() -> Config {
        let mut c = Config::default();
        c.task.goal = GoalKind::Pose;
        c.task.observation = ObservationLayout::pose();
        c
    }

    #[test]
    fn a_pose_protocol_runs_settings_i_to_iii_on_the_heading_ladder() {
        let position = protocol(&Config::default());
        let pose = protocol(&pose_config());
        assert!(position.iter().all(|r| r.heading_th.is_none()));
        let reset = position.iter().filter(|r| r.mode == EpisodeMode::Reset).count();
        let continual = position.len() - reset;
        assert_eq!(pose.len(), 3 * reset + continual);
        let five_degrees = 5f64.to_radians();
        for run in position.iter().filter(|r| r.mode == EpisodeMode::Reset) {
            let rungs: Vec<Option<f64>> = pose
                .iter()
                .filter(|p| p.setting == run.setting && p.seed == run.seed && p.d_th == run.d_th)
                .map(|p| p.heading_th)
                .collect();
            assert_eq!(rungs, vec![Some(0.2), Some(five_degrees), None], "{run:?}");
        }
        assert!(pose.iter().filter(|r| r.mode == EpisodeMode::Continual).all(|r| r.heading_th == Some(0.2)));
        assert!(pose.iter().all(|r| r.max_episode_steps == 800));
    }

    #[test]
    fn without_the_position_only_rung_a_pose_protocol_runs_only_the_heading_rungs() {
        let mut config = pose_config();
        config.eval.heading_th_values = vec![0.2];
        config.eval.position_only_rung = false;
        let runs = protocol(&config);
        assert!(runs.iter().all(|r| r.heading_th == Some(0.2)), "{runs:?}");
        assert_eq!(runs.iter().filter(|r| r.setting == Setting::Seen).count(), config.eval.seen_seeds.len());
    }

    /// The classical controller, reading the paper's layout, on the first `goals` goals of each setting (i) run
    /// of `config` that `keep` keeps, on the kinematic plant.
    fn classical_on_seen(config: &Config, goals: usize, keep: impl Fn(&EvalRun) -> bool) -> EvaluationReport {
        let runs: Vec<EvalRun> = protocol(config)
            .into_iter()
            .filter(|r| r.setting == Setting::Seen && keep(r))
            .map(|r| EvalRun { max_goals: Some(goals), steps: 1_000_000, ..r })
            .collect();
        let mut classical =
            crate::classical::ClassicalController::new(config.robot, config.classical.clone(), &ObservationLayout::paper())
                .unwrap();
        let plant = || Ok(crate::robot::KinematicPlant::new(config.robot));
        evaluate("classical", config, &runs, plant, &mut classical).unwrap()
    }

    #[test]
    fn a_stricter_heading_rung_never_reaches_more_goals_and_the_report_shows_the_ladder() {
        // The classical controller reading the paper's layout (the pose layout's first 14 values) goes for the
        // position with whatever heading its path ends in.
        let report = classical_on_seen(&pose_config(), 25, |_| true);
        let rates: Vec<f64> = report.runs.iter().map(|r| r.summary.success_rate).collect();
        assert!(rates[0] >= rates[1] && rates[2] >= rates[0], "{rates:?}");
        assert!(rates[2] > 0.9 && rates[0] < 0.5, "{rates:?}");
        for r in &report.runs {
            assert!(r.records.iter().all(|g| g.metrics.goal_heading.is_some()));
            assert!(r.summary.heading_error_mean.is_some());
        }
        let md = markdown(&report);
        for needle in ["| heading |", "0.20 rad (11 deg)", "0.09 rad (5 deg)", "position only", "successes stopped %"] {
            assert!(md.contains(needle), "{needle}: {md}");
        }
        // Its misses at the strict rungs are listed, each counted once.
        let first = &report.runs[0];
        let failures = first.records.iter().filter(|g| !g.metrics.success).count();
        let records = first.records.iter().map(|g| &g.metrics);
        let m = Misses::of(records, first.run.d_th, first.run.heading_th, first.run.max_episode_steps);
        assert_eq!(m.missed, failures);
        assert_eq!(m.near_stopped + m.near_moving + m.far + m.ended_early, failures);
        assert!(md.contains("## Misses") && md.contains("| missed | near, stopped |"), "{md}");
        let round_trip = from_json(&to_json(&report)).unwrap();
        assert_eq!(markdown(&recomputed(&round_trip).unwrap()), md);
    }

    #[test]
    fn among_obstacles_the_report_gives_each_runs_collision_rate() {
        let mut config = Config::default();
        config.scene.kind = crate::scene::SceneKind::SingleObstacle;
        // The classical controller does not know the posts; the kinematic robot drives through them.
        let report = classical_on_seen(&config, 40, |r| r.d_th == 0.15);
        assert!(report.obstacles);
        let rate = report.runs[0].summary.collision_rate;
        let hits = report.runs[0].records.iter().filter(|g| g.metrics.collided).count();
        assert!(rate > 0.0 && rate < 1.0 && rate == hits as f64 / 40.0, "{rate}");
        let md = markdown(&report);
        assert!(md.contains("collisions % |") && md.contains(&format!(" {:.1} |", 100.0 * rate)), "{md}");
        assert!(!markdown(&EvaluationReport { obstacles: false, ..report }).contains("collisions"));
    }

    #[test]
    fn with_the_shield_the_report_gives_the_share_of_steps_it_changed() {
        let mut config = Config::default();
        config.scene.kind = crate::scene::SceneKind::SingleObstacle;
        let mut fields = config.task.observation.fields().to_vec();
        fields.push(crate::observation::ObsField::RangeScan);
        config.task.observation = crate::observation::ObservationLayout::from_fields(fields).unwrap();
        config.shield.enabled = true;
        let report = classical_on_seen(&config, 20, |r| r.d_th == 0.15);
        assert!(report.shield);
        let summary = report.runs[0].summary;
        let records = &report.runs[0].records;
        let shielded: u32 = records.iter().map(|g| g.metrics.shielded_steps).sum();
        let steps: u32 = records.iter().map(|g| g.metrics.steps).sum();
        assert!(shielded > 0 && summary.shielded_share == shielded as f64 / steps as f64, "{summary:?}");
        let md = markdown(&report);
        assert!(md.contains("shielded % of steps |"), "{md}");
        assert!(md.contains(&format!(" {:.1} |", 100.0 * summary.shielded_share)), "{md}");
    }

    #[test]
    fn settings_parse_from_numerals_and_names() {
        let names = ["i", "ii", "iii", "iv", "benchmark"];
        let parsed: Vec<Setting> = names.iter().map(|n| Setting::parse(n).unwrap()).collect();
        assert_eq!(parsed, Setting::ALL);
        assert_eq!(Setting::parse(" Continual ").unwrap(), Setting::Continual);
        let e = Setting::parse("v").unwrap_err().to_string();
        assert!(e.contains("\"v\"") && e.contains("benchmark"), "{e}");
        let runs = select(
            protocol(&Config::default()),
            &[Setting::Seen, Setting::Benchmark],
        );
        let seeds: Vec<u64> = runs.iter().map(|r| r.seed).collect();
        assert_eq!(seeds, vec![9527, 10]);
    }

    /// Counts its resets and answers with the goal it was reset to.
    struct Echo {
        resets: usize,
        goal: [f32; 2],
    }

    impl Controller for Echo {
        fn reset(&mut self, obs: &[f32]) {
            self.resets += 1;
            self.goal = [obs[2], obs[3]];
        }
        fn act(&mut self, _obs: &[f32]) -> Result<[f32; 2], Error> {
            Ok(self.goal)
        }
    }

    #[test]
    fn a_new_goal_in_the_observation_resets_the_controller_once() {
        let layout = ObservationLayout::paper();
        let mut c = ResetOnNewGoal::new(
            Echo {
                resets: 0,
                goal: [0.0; 2],
            },
            &layout,
        );
        let mut obs = vec![0f32; layout.len()];
        obs[2] = 0.5;
        obs[3] = -1.0;
        for step in 0..3 {
            obs[0] = 0.1 * step as f32;
            assert_eq!(c.act(&obs).unwrap(), [0.5, -1.0]);
        }
        assert_eq!(c.inner().resets, 1);
        obs[3] = 1.2;
        assert_eq!(c.act(&obs).unwrap(), [0.5, 1.2]);
        assert_eq!((c.inner().resets, c.goals()), (2, 2));
    }

    #[test]
    fn bad_protocol_keys_are_errors_naming_the_key() {
        let mut c = Config::default();
        c.eval.table_unseen_seeds = vec![52, 9527];
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("eval.table_unseen_seeds[1]") && e.contains("9527"),
            "{e}"
        );
        let mut c = Config::default();
        c.eval.benchmark_seed = 9527;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("eval.benchmark_seed"), "{e}");
        let mut c = Config::default();
        c.eval.d_th_values.clear();
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("eval.d_th_values")
        );
    }
}
