//! What the networks see of an observation: the input features of actor and critics.
//!
//! The env, the wire protocol, the replay buffer and HER all keep the observation of the run's layout
//! ([`crate::observation`]), in the episode frame. The networks may see it through a fixed, parameter-free
//! transform applied to each row before their first layer. It exists because the task is invariant to where the
//! robot stands and which way it faces, while the paper's observation is not: goal and robot positions are in the
//! episode frame, so a network must learn to rotate `goal - robot` by the yaw before it knows whether the goal is
//! ahead or beside it. The rewards themselves are written in the robot's frame (`shared::rewards`).
//!
//! - [`InputFeatures::Raw`]: the observation itself (the paper).
//! - [`InputFeatures::Egocentric`]: first the goal in the robot's frame and its distance, the robot's position
//!   (the walls are fixed in the episode frame) and the heading as cos/sin; then every other field of the layout
//!   in its order, the centre velocity turned into the robot's frame (forward, lateral), the rest unchanged.
//!   Two values more than the layout (16 for the paper's 14), all continuous (no angle wrap). A pose layout's
//!   goal heading becomes the heading still to turn, as cos/sin of (goal heading - yaw): one more (18 for 15).
//! - [`InputFeatures::EgocentricNear`]: the egocentric features, then the goal offset magnified near the goal:
//!   `tanh(forward / s)`, `tanh(left / s)` and, for a pose layout, `tanh(heading to turn / s_h)`
//!   ([`NEAR_SCALE_M`], [`NEAR_SCALE_RAD`]). In metres over the whole square, 0.15 m and 0.08 m from the goal are
//!   nearly the same input once the batch is normalised (the offsets spread over metres), yet one misses a
//!   0.10 m test and the other passes it; these saturate a few tenths of a metre out, so their spread is about
//!   one and their slope near the goal about five per metre, ten times the plain offset's after normalisation.
//!   Two or three values more than the egocentric features (18 for the paper's 14, 21 for the pose layout's 15).
//!   A layout with a range scan gains each beam's nearness, `exp(-range / s_scan)` ([`NEAR_SCALE_SCAN_M`]), after
//!   them: the ranges spread over metres too, while a collision is a matter of centimetres at about 0.35-0.5 m
//!   from the centre. Every 0.05 m closer multiplies a beam's nearness by the same factor (1.18), wherever the
//!   footprint's edge lies along the beam, so once each beam's values are normalised in the batch the nearness
//!   reads the same as a clearance of the footprint along the beam, without the features knowing the footprint.
//!
//! The transform is a pure function of one row, so relabelling a goal in the replay buffer (HER) needs no change:
//! the features of the relabelled row are computed when the batch is drawn. The policy file names the transform,
//! and the deployed actor applies the same code.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::observation::{ObsField, ObservationLayout, range_nearness_names};
use crate::task::wrap_angle;

/// Which input transform the networks use (`learner.input_features`, and `--features` of the actor).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum InputFeatures {
    /// The observation as the env gives it (the paper's).
    #[default]
    #[serde(rename = "raw")]
    Raw,
    /// The goal in the robot's frame, its distance, the pose, the joints and the robot-frame velocity.
    #[serde(rename = "egocentric")]
    Egocentric,
    /// The egocentric features and the goal offset through `tanh` at the scale of a success test.
    #[serde(rename = "egocentric_near")]
    #[value(name = "egocentric_near")]
    EgocentricNear,
}

/// The distance (m) at which the near features of [`InputFeatures::EgocentricNear`] reach tanh(1) = 0.76.
pub const NEAR_SCALE_M: f64 = 0.2;
/// The heading still to turn (rad) at which the near heading feature reaches tanh(1).
pub const NEAR_SCALE_RAD: f64 = 0.2;
/// The range (m) over which a beam's nearness `exp(-range / s)` falls by a factor e.
pub const NEAR_SCALE_SCAN_M: f64 = 0.3;

/// Egocentric values that replace the goal position, the robot position and the yaw, in order.
const EGOCENTRIC_HEAD: [&str; 7] = [
    "goal forward (robot frame)",
    "goal left (robot frame)",
    "goal distance",
    "robot x",
    "robot y",
    "cos yaw",
    "sin yaw",
];

impl InputFeatures {
    /// Values per row that the networks receive from observations of `layout`.
    pub fn dim(self, layout: &ObservationLayout) -> usize {
        match self {
            InputFeatures::Raw => layout.len(),
            // (x, y, gx, gy, yaw) become the seven values of the head.
            InputFeatures::Egocentric => {
                layout.len() + EGOCENTRIC_HEAD.len() - 5 + layout.goal_heading().map_or(0, |_| 1)
            }
            InputFeatures::EgocentricNear => {
                InputFeatures::Egocentric.dim(layout)
                    + 2
                    + layout.goal_heading().map_or(0, |_| 1)
                    + beams(layout)
            }
        }
    }

    /// The names of the features, in order.
    pub fn names(self, layout: &ObservationLayout) -> Vec<&'static str> {
        match self {
            InputFeatures::Raw => layout.value_names(),
            InputFeatures::EgocentricNear => {
                let mut names = InputFeatures::Egocentric.names(layout);
                names.extend(["goal forward near", "goal left near"]);
                if layout.goal_heading().is_some() {
                    names.push("heading to turn near");
                }
                names.extend(&range_nearness_names()[..beams(layout)]);
                names
            }
            InputFeatures::Egocentric => {
                let mut names = EGOCENTRIC_HEAD.to_vec();
                for &field in layout.fields() {
                    match field {
                        ObsField::RobotPosition | ObsField::GoalPosition | ObsField::Yaw => {}
                        ObsField::CentreVelocity => names.extend(["forward speed", "lateral speed"]),
                        ObsField::GoalHeading => {
                            names.extend(["cos heading to turn", "sin heading to turn"])
                        }
                        other => names.extend(layout.field_names(other)),
                    }
                }
                names
            }
        }
    }

    /// The name used in configs and policy files.
    pub fn name(self) -> &'static str {
        match self {
            InputFeatures::Raw => "raw",
            InputFeatures::Egocentric => "egocentric",
            InputFeatures::EgocentricNear => "egocentric_near",
        }
    }

    /// The transform named `name`, or `None`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "raw" => Some(InputFeatures::Raw),
            "egocentric" => Some(InputFeatures::Egocentric),
            "egocentric_near" => Some(InputFeatures::EgocentricNear),
            _ => None,
        }
    }

    /// Writes the features of one observation of `layout` into `out` (`self.dim(layout)` values).
    pub fn row(self, layout: &ObservationLayout, obs: &[f32], out: &mut [f32]) {
        self.rows(layout, obs, out);
    }

    /// Transforms `rows` observations (`rows * layout.len()` values, row-major) into `out`
    /// (`rows * self.dim(layout)`).
    pub fn rows(self, layout: &ObservationLayout, obs: &[f32], out: &mut [f32]) {
        let (len, dim) = (layout.len(), self.dim(layout));
        debug_assert_eq!(obs.len() % len, 0);
        debug_assert_eq!(out.len(), obs.len() / len * dim);
        match self {
            InputFeatures::Raw => out.copy_from_slice(obs),
            InputFeatures::Egocentric | InputFeatures::EgocentricNear => {
                let plan = EgocentricPlan::of(layout, self == InputFeatures::EgocentricNear);
                for (o, f) in obs.chunks_exact(len).zip(out.chunks_exact_mut(dim)) {
                    plan.row(o, f);
                }
            }
        }
    }
}

/// The beams of the layout's scan, each of which gains a nearness feature (none without a scan).
fn beams(layout: &ObservationLayout) -> usize {
    layout.scan().map_or(0, |g| g.beams)
}

/// Where the egocentric transform reads and writes, worked out once per batch from the layout.
struct EgocentricPlan {
    robot: usize,
    goal: usize,
    yaw: usize,
    /// The other fields: (source range, how), in layout order.
    rest: Vec<(Range<usize>, Rest)>,
    /// Whether the near features follow the rest ([`InputFeatures::EgocentricNear`]).
    near: bool,
    /// The scan's ranges, whose nearness ends the near features.
    scan: Option<Range<usize>>,
}

/// How the egocentric transform passes on a field that is not in its head.
#[derive(Clone, Copy, PartialEq)]
enum Rest {
    Copy,
    /// A velocity of the episode frame, turned into the robot's.
    Rotate,
    /// The goal heading, as cos/sin of the heading still to turn.
    HeadingToTurn,
}

impl EgocentricPlan {
    fn of(layout: &ObservationLayout, near: bool) -> Self {
        let rest = layout
            .fields()
            .iter()
            .filter(|f| !matches!(f, ObsField::RobotPosition | ObsField::GoalPosition | ObsField::Yaw))
            .map(|&f| {
                let range = layout.range(f).expect("a field of the layout has a range");
                let how = match f {
                    ObsField::CentreVelocity => Rest::Rotate,
                    ObsField::GoalHeading => Rest::HeadingToTurn,
                    _ => Rest::Copy,
                };
                (range, how)
            })
            .collect();
        Self {
            robot: layout.achieved_goal().start,
            goal: layout.desired_goal().start,
            yaw: layout.yaw(),
            rest,
            near,
            scan: layout.range(ObsField::RangeScan),
        }
    }

    fn row(&self, obs: &[f32], out: &mut [f32]) {
        let (x, y) = (obs[self.robot] as f64, obs[self.robot + 1] as f64);
        let (gx, gy) = (obs[self.goal] as f64, obs[self.goal + 1] as f64);
        let yaw = obs[self.yaw] as f64;
        let (s, c) = yaw.sin_cos();
        let (dx, dy) = (gx - x, gy - y);
        let head = [c * dx + s * dy, -s * dx + c * dy, dx.hypot(dy), x, y, c, s];
        for (o, v) in out.iter_mut().zip(head) {
            *o = v as f32;
        }
        let mut k = head.len();
        let mut heading_to_turn = None;
        for (range, how) in &self.rest {
            match how {
                Rest::Rotate => {
                    let (vx, vy) = (obs[range.start] as f64, obs[range.start + 1] as f64);
                    out[k] = (c * vx + s * vy) as f32;
                    out[k + 1] = (-s * vx + c * vy) as f32;
                    k += 2;
                }
                Rest::HeadingToTurn => {
                    let turn = obs[range.start] as f64 - yaw;
                    heading_to_turn = Some(turn);
                    let (s_turn, c_turn) = turn.sin_cos();
                    out[k] = c_turn as f32;
                    out[k + 1] = s_turn as f32;
                    k += 2;
                }
                Rest::Copy => {
                    out[k..k + range.len()].copy_from_slice(&obs[range.clone()]);
                    k += range.len();
                }
            }
        }
        if self.near {
            out[k] = (head[0] / NEAR_SCALE_M).tanh() as f32;
            out[k + 1] = (head[1] / NEAR_SCALE_M).tanh() as f32;
            k += 2;
            if let Some(turn) = heading_to_turn {
                out[k] = (wrap_angle(turn) / NEAR_SCALE_RAD).tanh() as f32;
                k += 1;
            }
            if let Some(scan) = &self.scan {
                for (o, &range) in out[k..k + scan.len()].iter_mut().zip(&obs[scan.clone()]) {
                    *o = (-(range as f64) / NEAR_SCALE_SCAN_M).exp() as f32;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::Readings;
    use crate::robot::RobotState;
    use crate::task::goal_in_robot_frame;

    const EGOCENTRIC_DIM: usize = 16;

    fn paper() -> ObservationLayout {
        ObservationLayout::paper()
    }

    fn observation(s: &RobotState, goal: [f64; 2]) -> Result<Vec<f32>, crate::Error> {
        paper().observe(s, goal, &Readings::default())
    }

    fn state(x: f64, y: f64, yaw: f64, vx: f64, vy: f64) -> RobotState {
        RobotState {
            x,
            y,
            yaw,
            vx,
            vy,
            ..RobotState::default()
        }
    }

    #[test]
    fn a_pose_layout_gives_the_heading_to_turn_as_cos_and_sin() {
        let layout = ObservationLayout::pose();
        let f = InputFeatures::Egocentric;
        assert_eq!(f.dim(&layout), 18);
        assert_eq!(f.names(&layout).len(), 18);
        let goal = crate::task::Pose2 { x: 1.0, y: 0.5, yaw: 2.0 };
        let obs = layout.observe(&state(0.2, -0.1, -1.0, 0.0, 0.0), goal, &Readings::default()).unwrap();
        let mut out = vec![0.0; 18];
        f.row(&layout, &obs, &mut out);
        let names = f.names(&layout);
        let at = |n: &str| out[names.iter().position(|m| *m == n).unwrap()];
        assert!((at("cos heading to turn") - 3f32.cos()).abs() < 1e-6);
        assert!((at("sin heading to turn") - 3f32.sin()).abs() < 1e-6);
        assert_eq!(at("yaw rate"), 0.0);
    }

    #[test]
    fn egocentric_goal_is_the_rewards_robot_frame_goal() {
        for &(x, y, yaw) in &[
            (0.0, 0.0, 0.0),
            (1.0, -0.5, 2.5),
            (-1.5, 1.2, -3.0),
            (0.3, 0.2, 1.57),
        ] {
            let s = state(x, y, yaw, 0.0, 0.0);
            let goal = [0.7, -1.3];
            let obs = observation(&s, goal).unwrap();
            let mut f = [0f32; EGOCENTRIC_DIM];
            InputFeatures::Egocentric.row(&paper(), &obs, &mut f);
            let want = goal_in_robot_frame(&s, goal);
            assert!((f[0] as f64 - want[0]).abs() < 1e-5 && (f[1] as f64 - want[1]).abs() < 1e-5);
            assert!((f[2] as f64 - want[0].hypot(want[1])).abs() < 1e-5);
            assert_eq!((f[3], f[4]), (x as f32, y as f32));
        }
    }

    #[test]
    fn egocentric_velocity_is_forward_and_lateral() {
        // Facing +y and driving along +y: all of it is forward speed.
        let obs = observation(
            &state(0.0, 0.0, std::f64::consts::FRAC_PI_2, 0.0, 0.5),
            [1.0, 1.0],
        )
        .unwrap();
        let mut f = [0f32; EGOCENTRIC_DIM];
        InputFeatures::Egocentric.row(&paper(), &obs, &mut f);
        assert!((f[13] - 0.5).abs() < 1e-6 && f[14].abs() < 1e-6, "{f:?}");
        assert!(f[5].abs() < 1e-6 && (f[6] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn features_do_not_depend_on_where_the_episode_frame_is() {
        // The same relative situation seen from two episode frames: every feature but the position agrees.
        let a = observation(&state(0.0, 0.0, 0.0, 0.3, 0.0), [1.0, 0.5]).unwrap();
        let (yaw, px, py) = (1.1f64, 0.4, -0.8);
        let (s, c) = yaw.sin_cos();
        let goal = [px + c * 1.0 - s * 0.5, py + s * 1.0 + c * 0.5];
        let b = observation(&state(px, py, yaw, 0.3 * c, 0.3 * s), goal).unwrap();
        let (mut fa, mut fb) = ([0f32; EGOCENTRIC_DIM], [0f32; EGOCENTRIC_DIM]);
        InputFeatures::Egocentric.row(&paper(), &a, &mut fa);
        InputFeatures::Egocentric.row(&paper(), &b, &mut fb);
        for i in [0, 1, 2, 13, 14] {
            assert!(
                (fa[i] - fb[i]).abs() < 1e-5,
                "feature {i} ({}): {fa:?} vs {fb:?}",
                InputFeatures::Egocentric.names(&paper())[i]
            );
        }
    }

    #[test]
    fn raw_is_the_identity_and_rows_transform_each_row() {
        let p = paper();
        let obs: Vec<f32> = (0..2 * p.len()).map(|i| i as f32 * 0.1).collect();
        let mut raw = vec![0f32; 2 * p.len()];
        InputFeatures::Raw.rows(&p, &obs, &mut raw);
        assert_eq!(raw, obs);
        let mut ego = vec![0f32; 2 * EGOCENTRIC_DIM];
        InputFeatures::Egocentric.rows(&p, &obs, &mut ego);
        let mut second = [0f32; EGOCENTRIC_DIM];
        InputFeatures::Egocentric.row(&p, &obs[p.len()..], &mut second);
        assert_eq!(&ego[EGOCENTRIC_DIM..], &second);
    }

    /// The paper's egocentric features, as they were written before layouts existed: the general transform must
    /// give the same values, bit for bit, in the same order.
    fn paper_egocentric(obs: &[f32]) -> [f32; 16] {
        let mut out = [0f32; 16];
        let (x, y) = (obs[0] as f64, obs[1] as f64);
        let (gx, gy) = (obs[2] as f64, obs[3] as f64);
        let (s, c) = (obs[12] as f64).sin_cos();
        let (dx, dy) = (gx - x, gy - y);
        let (vx, vy) = (obs[10] as f64, obs[11] as f64);
        let values = [c * dx + s * dy, -s * dx + c * dy, dx.hypot(dy), x, y, c, s];
        for (o, v) in out.iter_mut().zip(values) {
            *o = v as f32;
        }
        out[7..13].copy_from_slice(&obs[4..10]);
        out[13] = (c * vx + s * vy) as f32;
        out[14] = (-s * vx + c * vy) as f32;
        out[15] = obs[13];
        out
    }

    #[test]
    fn the_general_transform_is_the_papers_on_the_paper_layout() {
        let p = paper();
        assert_eq!(InputFeatures::Egocentric.dim(&p), 16);
        let names = InputFeatures::Egocentric.names(&p);
        assert_eq!(names.len(), 16);
        assert_eq!((names[7], names[13], names[15]), ("wheel speed FL", "forward speed", "yaw rate"));
        let obs: Vec<f32> = (0..14).map(|i| (i as f32 * 0.37).sin() * 1.7).collect();
        let mut f = [0f32; 16];
        InputFeatures::Egocentric.row(&p, &obs, &mut f);
        assert_eq!(f.map(f32::to_bits), paper_egocentric(&obs).map(f32::to_bits));
    }

    #[test]
    fn egocentric_features_of_another_layout_keep_its_extra_fields() {
        use crate::observation::ObsField::*;
        let layout = ObservationLayout::from_fields(vec![
            CentreVelocity, RobotPosition, RearSteeringAngles, GoalPosition, Yaw,
        ])
        .unwrap();
        assert_eq!(InputFeatures::Egocentric.dim(&layout), 11);
        let s = RobotState {
            yaw: std::f64::consts::FRAC_PI_2,
            vy: 0.5,
            steer: [0.0, 0.0, 0.1, -0.1],
            ..RobotState::default()
        };
        let obs = layout.observe(&s, [0.0, 2.0], &Readings::default()).unwrap();
        let mut f = vec![0f32; 11];
        InputFeatures::Egocentric.row(&layout, &obs, &mut f);
        // The goal is 2 m ahead; the robot drives forward at 0.5 m/s; the rear angles pass through.
        assert!((f[0] - 2.0).abs() < 1e-6 && f[1].abs() < 1e-6, "{f:?}");
        assert!((f[7] - 0.5).abs() < 1e-6 && f[8].abs() < 1e-6, "{f:?}");
        assert_eq!((f[9], f[10]), (0.1, -0.1));
        assert_eq!(InputFeatures::Egocentric.names(&layout)[9], "steering angle RL");
    }

    #[test]
    fn near_features_are_the_egocentric_ones_and_the_offset_through_tanh() {
        let layout = ObservationLayout::pose();
        let (ego, near) = (InputFeatures::Egocentric, InputFeatures::EgocentricNear);
        assert_eq!(near.dim(&layout), 21);
        assert_eq!(near.names(&layout).len(), 21);
        assert_eq!((near.dim(&paper()), near.names(&paper()).len()), (18, 18));
        // Facing +y, the goal 0.1 m ahead and 0.3 m to the right, its heading 0.1 rad to the left of the yaw.
        let yaw = std::f64::consts::FRAC_PI_2;
        let goal = crate::task::Pose2 { x: 1.3, y: 0.1, yaw: yaw + 0.1 };
        let obs = layout.observe(&state(1.0, 0.0, yaw, 0.0, 0.0), goal, &Readings::default()).unwrap();
        let (mut e, mut n) = (vec![0f32; 18], vec![0f32; 21]);
        ego.row(&layout, &obs, &mut e);
        near.row(&layout, &obs, &mut n);
        assert_eq!(&n[..18], &e[..]);
        let names = near.names(&layout);
        let at = |name: &str| n[names.iter().position(|m| *m == name).unwrap()];
        assert!((at("goal forward near") - 0.5f32.tanh()).abs() < 1e-5, "{n:?}");
        assert!((at("goal left near") - (-1.5f32).tanh()).abs() < 1e-5, "{n:?}");
        assert!((at("heading to turn near") - 0.5f32.tanh()).abs() < 1e-5, "{n:?}");
        // Across the wrap: a goal heading 0.1 rad to the left of a yaw near pi is 0.1 rad to turn, not 0.1 - 2 pi.
        let yaw = 3.1;
        let goal = crate::task::Pose2 { x: 0.0, y: 0.0, yaw: crate::task::wrap_angle(yaw + 0.1) };
        let obs = layout.observe(&state(0.0, 0.0, yaw, 0.0, 0.0), goal, &Readings::default()).unwrap();
        near.row(&layout, &obs, &mut n);
        assert!((n[20] - 0.5f32.tanh()).abs() < 1e-4, "{n:?}");
    }

    #[test]
    fn near_features_of_a_scan_layout_end_with_each_beams_nearness() {
        use crate::observation::ObsField::*;
        use crate::scene::ScanGeometry;
        let geometry = ScanGeometry { beams: 4, fov_deg: 360.0, max_range: 4.5 };
        let fields = vec![RobotPosition, GoalPosition, Yaw, RangeScan];
        let layout = ObservationLayout::with_scan(fields, Some(geometry)).unwrap();
        let near = InputFeatures::EgocentricNear;
        // 7 of the head, the 4 ranges, 2 near goal values, 4 nearness values.
        assert_eq!(near.dim(&layout), 17);
        let names = near.names(&layout);
        assert_eq!(names.len(), 17);
        assert_eq!((names[7], names[13], names[16]), ("range 0", "range near 0", "range near 3"));
        let ranges = [0.35, 0.40, 1.0, 4.5];
        let readings = Readings { ranges: &ranges, ..Readings::default() };
        let obs = layout.observe(&state(0.0, 0.0, 0.0, 0.0, 0.0), [1.0, 0.0], &readings).unwrap();
        let mut f = vec![0f32; 17];
        near.row(&layout, &obs, &mut f);
        assert_eq!(&f[7..11], &ranges.map(|r| r as f32));
        for (k, r) in ranges.iter().enumerate() {
            let want = (-r / NEAR_SCALE_SCAN_M).exp() as f32;
            assert!((f[13 + k] - want).abs() < 1e-6, "beam {k}: {f:?}");
        }
        // 5 cm closer is the same factor on every beam, wherever it starts.
        assert!(((f[13] / f[14]) - (0.05 / NEAR_SCALE_SCAN_M).exp() as f32).abs() < 1e-5);
        // Without a scan, nothing is added: the paper layout keeps its 18.
        assert_eq!(near.dim(&paper()), 18);
    }

    #[test]
    fn names_round_trip() {
        for f in [InputFeatures::Raw, InputFeatures::Egocentric, InputFeatures::EgocentricNear] {
            assert_eq!(InputFeatures::from_name(f.name()), Some(f));
        }
        assert_eq!(InputFeatures::from_name("ego"), None);
    }
}
