//! Figures of a run as SVG, drawn with plotters: (a) training curves from the run's CSV log, (b) the robot's
//! trajectories for a sample of goals of each evaluated setting, (c) the reward shapes of the paper's fig. 3 as
//! heat maps.
//!
//! Inputs:
//! - training log: CSV with a header naming at least `env_steps`, `success_rate_100` (a fraction in [0, 1] over
//!   the last 100 episodes) and `mean_return_100` (mean episode return over the last 100 episodes); other
//!   columns (e.g. `episode`) are ignored, the order is free.
//! - trajectories: an evaluation JSON of [`shared::evaluation`] (its runs, their goal records and the kept
//!   trajectories, poses in each goal's episode frame, placed in the world frame with the goal's start pose).
//! - reward shapes: a reward evaluated directly with [`shared::rewards`], or a `sim-proc reward-grid` CSV
//!   (`dx,dy,reward`).
//!
//! Every figure has labelled axes with units; trajectories have equal aspect, so a circle of radius d_th is round.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::prelude::*;
use shared::config::Config;
use shared::evaluation::{EvaluationReport, RunResult};
use shared::rewards::{Reward, RewardConfig, RewardKind};
use shared::task::Pose2;

/// Columns the training-curve figure needs.
pub const TRAINING_COLUMNS: [&str; 3] = ["env_steps", "success_rate_100", "mean_return_100"];

/// Segments of the polygon that draws a success circle.
const CIRCLE_SEGMENTS: usize = 64;
/// Length of the heading arrow of a start pose (m).
const HEADING_ARROW: f64 = 0.25;
/// Colours of successive trajectories.
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];
/// Anchors of the heat map's colour scale (viridis), low to high.
const VIRIDIS: [(u8, u8, u8); 5] = [
    (68, 1, 84),
    (59, 82, 139),
    (33, 145, 140),
    (94, 201, 98),
    (253, 231, 37),
];

fn draw_error<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing failed: {e:?}")
}

/// One line of the training log.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainingPoint {
    pub env_steps: f64,
    /// Fraction in [0, 1].
    pub success_rate: f64,
    pub mean_return: f64,
}

/// Parses a training log; a missing column or a value that is not a finite number is an error naming the
/// column and the line.
pub fn read_training_csv(text: &str) -> Result<Vec<TrainingPoint>> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines
        .next()
        .context("training log: empty file, no header")?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut index = [0usize; 3];
    for (slot, column) in index.iter_mut().zip(TRAINING_COLUMNS) {
        *slot = names.iter().position(|n| *n == column).with_context(|| {
            format!("training log: no column `{column}` in the header {names:?}")
        })?;
    }
    let mut points = Vec::new();
    for (number, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let mut values = [0f64; 3];
        for ((v, &i), column) in values.iter_mut().zip(&index).zip(TRAINING_COLUMNS) {
            let raw = fields.get(i).copied().unwrap_or("");
            *v = raw
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .with_context(|| {
                    format!(
                        "training log line {}: `{column}` = {raw:?} is not a finite number",
                        number + 1
                    )
                })?;
        }
        points.push(TrainingPoint {
            env_steps: values[0],
            success_rate: values[1],
            mean_return: values[2],
        });
    }
    if points.is_empty() {
        bail!("training log: a header but no data lines");
    }
    Ok(points)
}

fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let span = (hi - lo).max(1e-9);
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// One panel of the training figure.
struct CurvePanel {
    label: &'static str,
    y_desc: &'static str,
    value: fn(&TrainingPoint) -> f64,
    colour: RGBColor,
    /// A percentage: the axis spans 0-100 whatever the data.
    percent: bool,
}

/// The training curves as SVG: success rate (%) and mean return against env steps, one panel each.
pub fn training_curves_svg(points: &[TrainingPoint], title: &str) -> Result<String> {
    if points.is_empty() {
        bail!("training curves: no points");
    }
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 700)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let root = root.titled(title, ("sans-serif", 22)).map_err(draw_error)?;
        let panels = root.split_evenly((2, 1));
        let x_max = points.iter().map(|p| p.env_steps).fold(1.0, f64::max);
        let series = [
            CurvePanel {
                label: "success rate over the last 100 episodes",
                y_desc: "success rate (%)",
                value: |p| 100.0 * p.success_rate,
                colour: PALETTE[0],
                percent: true,
            },
            CurvePanel {
                label: "mean return over the last 100 episodes",
                y_desc: "mean episode return",
                value: |p| p.mean_return,
                colour: PALETTE[1],
                percent: false,
            },
        ];
        for (panel, curve) in panels.iter().zip(series) {
            let CurvePanel {
                label,
                y_desc,
                value,
                colour,
                percent,
            } = curve;
            let y_range = if percent {
                (0.0, 100.0)
            } else {
                padded_range(points.iter().map(value))
            };
            let mut chart = ChartBuilder::on(panel)
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..x_max, y_range.0..y_range.1)
                .map_err(draw_error)?;
            chart
                .configure_mesh()
                .x_desc("env steps (thousands)")
                .x_label_formatter(&|v| format!("{:.0}", v / 1000.0))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .y_desc(y_desc)
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 16))
                .draw()
                .map_err(draw_error)?;
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|p| (p.env_steps, value(p))),
                    colour.stroke_width(2),
                ))
                .map_err(draw_error)?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()
                .map_err(draw_error)?;
        }
        root.present().map_err(draw_error)?;
    }
    Ok(svg)
}

/// Reads the training log `csv` and writes its curves to `out`.
pub fn write_training_curves(csv: &Path, out: &Path) -> Result<()> {
    let text =
        std::fs::read_to_string(csv).with_context(|| format!("reading {}", csv.display()))?;
    let points = read_training_csv(&text).with_context(|| csv.display().to_string())?;
    let svg = training_curves_svg(&points, "Training")?;
    std::fs::write(out, svg).with_context(|| format!("writing {}", out.display()))
}

fn circle(centre: [f64; 2], radius: f64) -> Vec<(f64, f64)> {
    (0..=CIRCLE_SEGMENTS)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / CIRCLE_SEGMENTS as f64;
            (centre[0] + radius * a.cos(), centre[1] + radius * a.sin())
        })
        .collect()
}

/// One goal of a trajectory figure, in the world frame.
struct DrawnGoal {
    start: Pose2,
    path: Vec<(f64, f64)>,
    goal: [f64; 2],
    /// A pose goal's heading in the world frame.
    goal_yaw: Option<f64>,
    success: bool,
    index: usize,
    /// The episode's obstacles (their outlines), the robot's outline at the end and the scan's hits then.
    obstacles: Vec<Vec<(f64, f64)>>,
    outline: Vec<Vec<(f64, f64)>>,
    scan: Vec<(f64, f64)>,
}

/// An arrow of `length` along a pose's heading: the shaft and the head.
fn heading_arrow(pose: Pose2, length: f64) -> [Vec<(f64, f64)>; 2] {
    let point = |p: [f64; 2]| {
        let q = pose.point_to_outer(p);
        (q[0], q[1])
    };
    let tip = point([length, 0.0]);
    [
        vec![(pose.x, pose.y), tip],
        vec![point([0.6 * length, 0.24 * length]), tip, point([0.6 * length, -0.24 * length])],
    ]
}

/// The kept trajectories of one run as SVG, in the world frame of the plant: each goal with its success circle
/// (radius d_th), the start pose with an arrow along its heading, and the path driven. Equal aspect.
pub fn trajectories_svg(run: &RunResult) -> Result<String> {
    if run.trajectories.is_empty() {
        bail!(
            "run {} seed {}: no trajectories kept (eval.trajectories_per_run = 0?)",
            run.run.setting.label(),
            run.run.seed
        );
    }
    let d_th = run.run.d_th;
    // Every drawn point in the world frame, to fit a square view around all of them.
    let mut drawn: Vec<DrawnGoal> = Vec::new();
    for t in &run.trajectories {
        let record = run
            .records
            .iter()
            .find(|r| r.index == t.index)
            .with_context(|| format!("trajectory of goal {} has no goal record", t.index))?;
        let [x, y, yaw] = record.start_pose;
        let start = Pose2 { x, y, yaw };
        let path: Vec<(f64, f64)> = t
            .poses
            .iter()
            .map(|p| {
                let q = start.point_to_outer([p[0], p[1]]);
                (q[0], q[1])
            })
            .collect();
        let points = |p: &[[f64; 2]]| p.iter().map(|q| (q[0], q[1])).collect::<Vec<_>>();
        drawn.push(DrawnGoal {
            start,
            path,
            goal: start.point_to_outer(t.goal),
            goal_yaw: t.goal_heading.map(|h| start.yaw + h),
            success: t.success,
            index: t.index,
            obstacles: t.obstacles.iter().map(|o| points(&o.polygon().vertices)).collect(),
            outline: t.final_outline.iter().map(|p| points(p)).collect(),
            scan: points(&t.final_scan),
        });
    }
    let all = drawn.iter().flat_map(
        |DrawnGoal {
             start: s,
             path,
             goal,
             obstacles,
             ..
         }| {
            path.iter().copied().chain(obstacles.iter().flatten().copied()).chain([
                (s.x, s.y),
                (goal[0] + d_th, goal[1] + d_th),
                (goal[0] - d_th, goal[1] - d_th),
            ])
        },
    );
    let (x0, x1) = padded_range(all.clone().map(|p| p.0));
    let (y0, y1) = padded_range(all.map(|p| p.1));
    let half = 0.5 * (x1 - x0).max(y1 - y0).max(1.0);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let success_count = run.records.iter().filter(|r| r.metrics.success).count();
    let title = format!(
        "{} seed {} (d_th {:.2} m{}, {:?}): {} of {} goals shown, SR {:.0} %",
        run.run.setting.label(),
        run.run.seed,
        d_th,
        match run.run.heading_th {
            Some(h) => format!(", heading {h:.2} rad"),
            None if drawn.iter().any(|g| g.goal_yaw.is_some()) => ", position only".to_string(),
            None => String::new(),
        },
        run.run.mode,
        drawn.len(),
        run.records.len(),
        100.0 * success_count as f64 / run.records.len().max(1) as f64,
    );
    // Same metres per pixel on both axes: the ranges follow the plotting area's measured aspect ratio.
    let size = (860, 900);
    let aspect = trajectory_plot_aspect(&title, size)?;
    let (half_x, half_y) = if aspect >= 1.0 {
        (half * aspect, half)
    } else {
        (half, half / aspect)
    };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let mut chart = trajectory_chart(&root, &title)
            .build_cartesian_2d(cx - half_x..cx + half_x, cy - half_y..cy + half_y)
            .map_err(draw_error)?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .draw()
            .map_err(draw_error)?;
        // The obstacles first, under everything; each goal's in a light shade of its colour, as goals differ.
        for (k, g) in drawn.iter().enumerate() {
            let shade = PALETTE[k % PALETTE.len()].mix(0.25);
            for outline in &g.obstacles {
                let obstacle = Polygon::new(outline.clone(), shade.filled());
                chart.draw_series(std::iter::once(obstacle)).map_err(draw_error)?;
            }
        }
        for (
            k,
            DrawnGoal {
                start,
                path,
                goal,
                goal_yaw,
                success,
                index,
                outline,
                scan,
                ..
            },
        ) in drawn.iter().enumerate()
        {
            let colour = PALETTE[k % PALETTE.len()];
            for body in outline {
                let closed: Vec<(f64, f64)> = body.iter().chain(body.first()).copied().collect();
                let body = PathElement::new(closed, colour.stroke_width(1));
                chart.draw_series(std::iter::once(body)).map_err(draw_error)?;
            }
            if let Some(&(x, y)) = path.last() {
                for &hit in scan {
                    let beam = PathElement::new(vec![(x, y), hit], colour.mix(0.3).stroke_width(1));
                    chart.draw_series(std::iter::once(beam)).map_err(draw_error)?;
                }
            }
            let outcome = if *success { "reached" } else { "missed" };
            chart
                .draw_series(LineSeries::new(
                    path.iter().copied(),
                    colour.stroke_width(2),
                ))
                .map_err(draw_error)?
                .label(format!("goal {index}: {outcome}"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
            chart
                .draw_series(std::iter::once(PathElement::new(
                    circle(*goal, d_th),
                    colour.stroke_width(1),
                )))
                .map_err(draw_error)?;
            chart
                .draw_series(std::iter::once(Cross::new(
                    (goal[0], goal[1]),
                    6,
                    colour.stroke_width(2),
                )))
                .map_err(draw_error)?;
            chart
                .draw_series(
                    heading_arrow(*start, HEADING_ARROW).map(|p| PathElement::new(p, BLACK.stroke_width(2))),
                )
                .map_err(draw_error)?;
            if let Some(yaw) = goal_yaw {
                let goal_pose = Pose2 { x: goal[0], y: goal[1], yaw: *yaw };
                chart
                    .draw_series(
                        heading_arrow(goal_pose, HEADING_ARROW)
                            .map(|p| PathElement::new(p, colour.stroke_width(2))),
                    )
                    .map_err(draw_error)?;
            }
            chart
                .draw_series(std::iter::once(Circle::new(
                    (start.x, start.y),
                    4,
                    BLACK.filled(),
                )))
                .map_err(draw_error)?;
        }
        // Legend entries for the markers shared by every goal.
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
            .map_err(draw_error)?
            .label("start pose (arrow: heading)")
            .legend(|(x, y)| Circle::new((x + 10, y), 4, BLACK.filled()));
        chart
            .draw_series(std::iter::empty::<Cross<(f64, f64), i32>>())
            .map_err(draw_error)?
            .label(if drawn.iter().any(|g| g.goal_yaw.is_some()) {
                format!("goal, circle: d_th = {d_th:.2} m, arrow: goal heading")
            } else {
                format!("goal, circle: d_th = {d_th:.2} m")
            })
            .legend(|(x, y)| Cross::new((x + 10, y), 6, BLACK.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(draw_error)?;
        root.present().map_err(draw_error)?;
    }
    Ok(svg)
}

fn trajectory_chart<'a, 'b, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, plotters::coord::Shift>,
    title: &'b str,
) -> ChartBuilder<'a, 'b, DB> {
    let mut builder = ChartBuilder::on(root);
    builder
        .caption(title, ("sans-serif", 18))
        .margin(15)
        .margin_right(30)
        .x_label_area_size(50)
        .y_label_area_size(55);
    builder
}

/// Width over height of the trajectory figure's plotting area, measured on a scratch drawing.
fn trajectory_plot_aspect(title: &str, size: (u32, u32)) -> Result<f64> {
    let mut scratch = String::new();
    let root = SVGBackend::with_string(&mut scratch, size).into_drawing_area();
    let chart = trajectory_chart(&root, title)
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)
        .map_err(draw_error)?;
    let (w, h) = chart.plotting_area().dim_in_pixel();
    Ok(w as f64 / h.max(1) as f64)
}

/// File stem of a run's trajectory figure, e.g. `trajectories_unseen_52_d15`; a pose run's ends in its heading
/// rung in degrees or `_anyheading`, e.g. `trajectories_seen_9527_d15_h11deg`.
pub fn trajectory_file_stem(run: &RunResult) -> String {
    let pose = run.records.iter().any(|r| r.metrics.goal_heading.is_some());
    let rung = match (pose, run.run.heading_th) {
        (false, _) => String::new(),
        (true, Some(h)) => format!("_h{:.0}deg", h.to_degrees()),
        (true, None) => "_anyheading".to_string(),
    };
    format!(
        "trajectories_{}_{}_d{:.0}{rung}",
        serde_json::to_value(run.run.setting)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_else(|| "run".into()),
        run.run.seed,
        100.0 * run.run.d_th
    )
}

/// Writes one trajectory figure per run of `report` that kept trajectories into `dir`; returns the paths.
pub fn write_trajectory_figures(report: &EvaluationReport, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut written = Vec::new();
    for run in report.runs.iter().filter(|r| !r.trajectories.is_empty()) {
        let path = dir.join(format!("{}.svg", trajectory_file_stem(run)));
        std::fs::write(&path, trajectories_svg(run)?)
            .with_context(|| format!("writing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// A reward sampled on a square grid of goal offsets (dx, dy) in the robot frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RewardGrid {
    pub reward: String,
    /// Sorted distinct dx and dy values (m).
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    /// `values[i * ys.len() + j]` is the reward at (xs[i], ys[j]).
    pub values: Vec<f64>,
}

/// The position part of reward `name` (the `reward-grid` semantics) on [-half_size, half_size]^2.
pub fn reward_grid(config: &Config, name: &str, half_size: f64, step: f64) -> Result<RewardGrid> {
    if !(step > 0.0 && step.is_finite() && half_size > 0.0 && half_size.is_finite()) {
        bail!("reward grid: half_size {half_size} and step {step} must be finite and > 0");
    }
    let reward = Reward::new(&RewardConfig {
        name: RewardKind::from_name(name)?,
        ..config.reward.clone()
    });
    let n = (2.0 * half_size / step + 1e-9).floor() as usize + 1;
    let axis: Vec<f64> = (0..n).map(|i| -half_size + i as f64 * step).collect();
    let mut values = Vec::with_capacity(n * n);
    for &dx in &axis {
        for &dy in &axis {
            values.push(reward.position_part(dx, dy, config.task.d_th));
        }
    }
    Ok(RewardGrid {
        reward: name.to_string(),
        xs: axis.clone(),
        ys: axis,
        values,
    })
}

/// Parses a `sim-proc reward-grid` CSV (header `dx,dy,reward`, a full grid in any order).
pub fn read_reward_grid_csv(text: &str, name: &str) -> Result<RewardGrid> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().context("reward grid: empty file")?;
    if header.trim() != "dx,dy,reward" {
        bail!("reward grid: header {header:?} is not `dx,dy,reward`");
    }
    let mut rows = Vec::new();
    for (number, line) in lines {
        let fields: Vec<f64> = line
            .split(',')
            .map(|f| f.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .ok()
            .filter(|f: &Vec<f64>| f.len() == 3 && f.iter().all(|v| v.is_finite()))
            .with_context(|| {
                format!(
                    "reward grid line {}: {line:?} is not three finite numbers",
                    number + 1
                )
            })?;
        rows.push((fields[0], fields[1], fields[2]));
    }
    let distinct = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    };
    let xs = distinct(rows.iter().map(|r| r.0).collect());
    let ys = distinct(rows.iter().map(|r| r.1).collect());
    if xs.len() * ys.len() != rows.len() || xs.len() < 2 || ys.len() < 2 {
        bail!(
            "reward grid: {} rows do not form a full grid of {} x {} points",
            rows.len(),
            xs.len(),
            ys.len()
        );
    }
    let mut values = vec![f64::NAN; rows.len()];
    for (dx, dy, r) in rows {
        let i = xs.partition_point(|x| *x < dx);
        let j = ys.partition_point(|y| *y < dy);
        values[i * ys.len() + j] = r;
    }
    if values.iter().any(|v| v.is_nan()) {
        bail!("reward grid: some grid points are repeated and others missing");
    }
    Ok(RewardGrid {
        reward: name.to_string(),
        xs,
        ys,
        values,
    })
}

fn viridis(t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0) * (VIRIDIS.len() - 1) as f64;
    let k = (t.floor() as usize).min(VIRIDIS.len() - 2);
    let f = t - k as f64;
    let (a, b) = (VIRIDIS[k], VIRIDIS[k + 1]);
    let mix = |x: u8, y: u8| (x as f64 + f * (y as f64 - x as f64)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Cell edges around sorted grid values: midpoints between neighbours, half a spacing beyond the ends.
fn cell_edges(axis: &[f64]) -> Vec<f64> {
    let mut edges = Vec::with_capacity(axis.len() + 1);
    edges.push(axis[0] - 0.5 * (axis[1] - axis[0]));
    for w in axis.windows(2) {
        edges.push(0.5 * (w[0] + w[1]));
    }
    let n = axis.len();
    edges.push(axis[n - 1] + 0.5 * (axis[n - 1] - axis[n - 2]));
    edges
}

/// Heat maps of reward shapes (the paper's fig. 3), one panel each with its own colour scale and colour bar;
/// the robot sits at the origin heading along +x.
pub fn reward_heatmaps_svg(grids: &[RewardGrid], d_th: f64) -> Result<String> {
    if grids.is_empty() {
        bail!("reward heat maps: no rewards given");
    }
    let columns = grids.len().min(3);
    let rows = grids.len().div_ceil(columns);
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (430 * columns as u32, 400 * rows as u32 + 40))
                .into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let root = root
            .titled(
                &format!("Reward shapes: reward for a goal at (dx, dy) in the robot frame, d_th = {d_th:.2} m"),
                ("sans-serif", 20),
            )
            .map_err(draw_error)?;
        for (panel, grid) in root.split_evenly((rows, columns)).iter().zip(grids) {
            if grid.xs.len() < 2 || grid.ys.len() < 2 {
                bail!("reward grid {}: needs at least 2 x 2 points", grid.reward);
            }
            let (heat, bar) = panel.split_horizontally(350);
            let (lo, hi) = grid
                .values
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(*v), hi.max(*v))
                });
            let span = (hi - lo).max(1e-12);
            let (ex, ey) = (cell_edges(&grid.xs), cell_edges(&grid.ys));
            let mut chart = ChartBuilder::on(&heat)
                .caption(&grid.reward, ("sans-serif", 18))
                .margin(8)
                .x_label_area_size(40)
                .y_label_area_size(45)
                .build_cartesian_2d(ex[0]..ex[ex.len() - 1], ey[0]..ey[ey.len() - 1])
                .map_err(draw_error)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc("dx (m)")
                .y_desc("dy (m)")
                .label_style(("sans-serif", 12))
                .axis_desc_style(("sans-serif", 14))
                .draw()
                .map_err(draw_error)?;
            let ny = grid.ys.len();
            chart
                .draw_series((0..grid.xs.len()).flat_map(|i| {
                    let (ex, ey) = (&ex, &ey);
                    (0..ny).map(move |j| {
                        let t = (grid.values[i * ny + j] - lo) / span;
                        Rectangle::new(
                            [(ex[i], ey[j]), (ex[i + 1], ey[j + 1])],
                            viridis(t).filled(),
                        )
                    })
                }))
                .map_err(draw_error)?;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    circle([0.0, 0.0], d_th),
                    WHITE.stroke_width(1),
                )))
                .map_err(draw_error)?;
            let mut scale = ChartBuilder::on(&bar)
                .margin_top(35)
                .margin_bottom(48)
                .margin_right(8)
                .y_label_area_size(0)
                .right_y_label_area_size(50)
                .build_cartesian_2d(0.0..1.0, lo..lo + span)
                .map_err(draw_error)?;
            scale
                .configure_mesh()
                .disable_mesh()
                .disable_x_axis()
                .y_labels(5)
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(draw_error)?;
            let steps = 64;
            scale
                .draw_series((0..steps).map(|k| {
                    let a = lo + span * k as f64 / steps as f64;
                    let b = lo + span * (k + 1) as f64 / steps as f64;
                    Rectangle::new(
                        [(0.0, a), (1.0, b)],
                        viridis(k as f64 / (steps - 1) as f64).filled(),
                    )
                }))
                .map_err(draw_error)?;
        }
        root.present().map_err(draw_error)?;
    }
    Ok(svg)
}

/// Rewards drawn by default: the paper's four designed shapes and the baselines with a position-only form.
pub const FIG3_REWARDS: [&str; 6] = ["hs", "es", "ch", "cl", "euclid", "exp"];

/// Computes the rewards `names` on [-half_size, half_size]^2 with the constants of `config` and writes their
/// heat maps to `out`.
pub fn write_reward_heatmaps(
    config: &Config,
    names: &[&str],
    half_size: f64,
    step: f64,
    out: &Path,
) -> Result<()> {
    let grids = names
        .iter()
        .map(|n| reward_grid(config, n, half_size, step))
        .collect::<Result<Vec<_>>>()?;
    let svg = reward_heatmaps_svg(&grids, config.task.d_th)?;
    std::fs::write(out, svg).with_context(|| format!("writing {}", out.display()))
}
