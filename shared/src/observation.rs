//! The observation as data: a run's task names its layout, and that one description sizes everything else.
//!
//! An observation is a row of `f32` values built from named fields of the robot state and the goal, in the order
//! the layout lists them. The payloads between the processes, the replay buffer, the networks' first layer, HER's
//! achieved and desired goals, the input features and the policy file's metadata all take their sizes and
//! offsets from the [`ObservationLayout`] of the run, so a new task is a new list of fields in a config, not an
//! edit of every process.
//!
//! The paper's observation is the first layout, [`ObservationLayout::paper`]: 14 values, in the
//! episode frame, not normalised, yaw wrapped to (-pi, pi]. It is the default of `task.observation` and stays
//! exactly what it was. The pose task's, [`ObservationLayout::pose`], adds the goal heading (15 values);
//! `pose_command` adds the previous centre command to that (17 values), so that a policy can see a lagging servo.
//! A config may name a preset (`observation = "paper"`) or list fields
//! (`observation = ["robot_position", "goal_position", "yaw"]`); every layout holds the robot's position, the
//! goal's position and the yaw, which the task's success test, HER and the input features need. A range scan
//! is a field whose width is its own: `{ range_scan = { beams = 36, fov_deg = 360.0, max_range = 4.5 } }`
//! (`"range_scan"` alone takes those), its geometry part of the layout, so a policy file says what its scan was.

use std::fmt;
use std::ops::Range;
use std::sync::OnceLock;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::error::Error;
use crate::robot::{CentreCommand, FL, FR, RL, RR, RobotState};
use crate::scene::{MAX_BEAMS, ScanGeometry};
use crate::task::{Pose2, wrap_angle};

/// One named group of observation values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObsField {
    /// The robot centre (x, y) in the episode frame: HER's achieved goal.
    RobotPosition,
    /// The goal (x, y) in the episode frame: HER's desired goal.
    GoalPosition,
    /// Front wheel speeds (FL, FR), rad/s.
    WheelSpeeds,
    /// Front steering angles (FL, FR), rad.
    SteeringAngles,
    /// Front steering rates (FL, FR), rad/s.
    SteeringRates,
    /// Rear wheel speeds (RL, RR), rad/s.
    RearWheelSpeeds,
    /// Rear steering angles (RL, RR), rad.
    RearSteeringAngles,
    /// Rear steering rates (RL, RR), rad/s.
    RearSteeringRates,
    /// Velocity of the centre (vx, vy) in the episode frame, m/s.
    CentreVelocity,
    /// Heading in the episode frame, wrapped to (-pi, pi].
    Yaw,
    /// Yaw rate, rad/s.
    YawRate,
    /// The goal's heading in the episode frame, wrapped to (-pi, pi]: pose goals only.
    GoalHeading,
    /// The centre command (omega_c rad/s, phi_c rad) applied at the previous step, after clipping, scaling and
    /// the rate limits (zero after a reset). With it a policy can tell a lagging or offset servo from one that
    /// follows: the steering angles show where the wheels are, this where they were told to go.
    PreviousCommand,
    /// The ranges of a planar scan from the robot's centre (m), one per beam in the layout's
    /// [`ScanGeometry`] order, `max_range` where a beam meets nothing.
    RangeScan,
}

impl ObsField {
    /// Every field, for error messages.
    pub const ALL: [ObsField; 14] = [
        ObsField::RobotPosition,
        ObsField::GoalPosition,
        ObsField::WheelSpeeds,
        ObsField::SteeringAngles,
        ObsField::SteeringRates,
        ObsField::RearWheelSpeeds,
        ObsField::RearSteeringAngles,
        ObsField::RearSteeringRates,
        ObsField::CentreVelocity,
        ObsField::Yaw,
        ObsField::YawRate,
        ObsField::GoalHeading,
        ObsField::PreviousCommand,
        ObsField::RangeScan,
    ];

    /// The names of the field's values, in order (the policy file lists them); a scan's are the layout's
    /// ([`ObservationLayout::field_names`]).
    fn fixed_value_names(self) -> &'static [&'static str] {
        match self {
            ObsField::RobotPosition => &["robot x", "robot y"],
            ObsField::GoalPosition => &["goal x", "goal y"],
            ObsField::WheelSpeeds => &["wheel speed FL", "wheel speed FR"],
            ObsField::SteeringAngles => &["steering angle FL", "steering angle FR"],
            ObsField::SteeringRates => &["steering rate FL", "steering rate FR"],
            ObsField::RearWheelSpeeds => &["wheel speed RL", "wheel speed RR"],
            ObsField::RearSteeringAngles => &["steering angle RL", "steering angle RR"],
            ObsField::RearSteeringRates => &["steering rate RL", "steering rate RR"],
            ObsField::CentreVelocity => &["centre vx", "centre vy"],
            ObsField::Yaw => &["yaw"],
            ObsField::YawRate => &["yaw rate"],
            ObsField::GoalHeading => &["goal heading"],
            ObsField::PreviousCommand => &["previous omega_c", "previous phi_c"],
            ObsField::RangeScan => &[],
        }
    }

    /// The name used in configs and policy files.
    pub fn name(self) -> &'static str {
        match self {
            ObsField::RobotPosition => "robot_position",
            ObsField::GoalPosition => "goal_position",
            ObsField::WheelSpeeds => "wheel_speeds",
            ObsField::SteeringAngles => "steering_angles",
            ObsField::SteeringRates => "steering_rates",
            ObsField::RearWheelSpeeds => "rear_wheel_speeds",
            ObsField::RearSteeringAngles => "rear_steering_angles",
            ObsField::RearSteeringRates => "rear_steering_rates",
            ObsField::CentreVelocity => "centre_velocity",
            ObsField::Yaw => "yaw",
            ObsField::YawRate => "yaw_rate",
            ObsField::GoalHeading => "goal_heading",
            ObsField::PreviousCommand => "previous_command",
            ObsField::RangeScan => "range_scan",
        }
    }

    /// The field's values of a state, a goal (both in the episode frame) and the previous command (f64, before
    /// the f32 cast).
    fn values(self, state: &RobotState, goal: &Pose2, command: &CentreCommand) -> [f64; 2] {
        match self {
            ObsField::RobotPosition => [state.x, state.y],
            ObsField::GoalPosition => goal.position(),
            ObsField::WheelSpeeds => [state.wheel_speed[FL], state.wheel_speed[FR]],
            ObsField::SteeringAngles => [state.steer[FL], state.steer[FR]],
            ObsField::SteeringRates => [state.steer_rate[FL], state.steer_rate[FR]],
            ObsField::RearWheelSpeeds => [state.wheel_speed[RL], state.wheel_speed[RR]],
            ObsField::RearSteeringAngles => [state.steer[RL], state.steer[RR]],
            ObsField::RearSteeringRates => [state.steer_rate[RL], state.steer_rate[RR]],
            ObsField::CentreVelocity => [state.vx, state.vy],
            ObsField::Yaw => [state.yaw, 0.0],
            ObsField::YawRate => [state.yaw_rate, 0.0],
            ObsField::GoalHeading => [wrap_angle(goal.yaw), 0.0],
            ObsField::PreviousCommand => [command.omega_c, command.phi_c],
            ObsField::RangeScan => unreachable!("a scan's values are the ranges, written by the layout"),
        }
    }
}

/// The names of a scan's ranges, "range 0" to "range {MAX_BEAMS - 1}", made once.
fn range_names() -> &'static [&'static str] {
    static NAMES: OnceLock<Vec<&'static str>> = OnceLock::new();
    beam_names(&NAMES, "range")
}

/// The names of the beams' nearness features (`shared::features`), "range near 0" to "range near {MAX_BEAMS - 1}".
pub(crate) fn range_nearness_names() -> &'static [&'static str] {
    static NAMES: OnceLock<Vec<&'static str>> = OnceLock::new();
    beam_names(&NAMES, "range near")
}

/// One name per beam, "{prefix} {k}", made once into `list`: feature names are `&'static str`.
fn beam_names(list: &'static OnceLock<Vec<&'static str>>, prefix: &str) -> &'static [&'static str] {
    list.get_or_init(|| (0..MAX_BEAMS).map(|k| &*format!("{prefix} {k}").leak()).collect())
}

/// What the robot's side knows at a step besides the state and the goal: the command it sent at the previous
/// step ([`ObsField::PreviousCommand`]) and the ranges its scan reads ([`ObsField::RangeScan`]; empty without).
#[derive(Clone, Copy, Debug, Default)]
pub struct Readings<'a> {
    pub previous_command: CentreCommand,
    pub ranges: &'a [f64],
}

/// The fields of an observation, in order, with their offsets.
#[derive(Clone, PartialEq, Eq)]
pub struct ObservationLayout {
    /// The preset's name when the layout is one (`paper`), so configs and files say it the short way.
    preset: Option<&'static str>,
    fields: Vec<ObsField>,
    offsets: Vec<usize>,
    len: usize,
    /// The scan's geometry when the layout has [`ObsField::RangeScan`].
    scan: Option<ScanGeometry>,
}

/// The paper's observation.
const PAPER_FIELDS: [ObsField; 8] = [
    ObsField::RobotPosition,
    ObsField::GoalPosition,
    ObsField::WheelSpeeds,
    ObsField::SteeringAngles,
    ObsField::SteeringRates,
    ObsField::CentreVelocity,
    ObsField::Yaw,
    ObsField::YawRate,
];

/// The preset layouts by name: the paper's, the pose task's (the paper's, then the goal heading), and the pose
/// task's with the previous command (for actuation that lags or is offset).
const PRESET_NAMES: [&str; 3] = ["paper", "pose", "pose_command"];

fn preset_fields(name: &str) -> Option<Vec<ObsField>> {
    match name {
        "paper" => Some(PAPER_FIELDS.to_vec()),
        "pose" => Some([&PAPER_FIELDS[..], &[ObsField::GoalHeading]].concat()),
        "pose_command" => Some(
            [&PAPER_FIELDS[..], &[ObsField::GoalHeading, ObsField::PreviousCommand]].concat(),
        ),
        _ => None,
    }
}

/// Fields every layout must hold: the task's success test, HER and the input features read them.
const REQUIRED_FIELDS: [ObsField; 3] = [
    ObsField::RobotPosition,
    ObsField::GoalPosition,
    ObsField::Yaw,
];

impl ObservationLayout {
    /// The paper's 14-value observation, the default.
    pub fn paper() -> Self {
        Self::preset("paper").expect("the paper's layout is a preset")
    }

    /// The pose task's 15 values: the paper's and the goal heading.
    pub fn pose() -> Self {
        Self::preset("pose").expect("the pose layout is a preset")
    }

    /// The preset named `name`, or `None`.
    pub fn preset(name: &str) -> Option<Self> {
        Some(Self::from_fields(preset_fields(name)?).expect("a preset layout is valid"))
    }

    /// A layout of `fields`, in order. Each field at most once; the required ones present. A range scan has the
    /// default [`ScanGeometry`].
    pub fn from_fields(fields: Vec<ObsField>) -> Result<Self, Error> {
        let scan = fields.contains(&ObsField::RangeScan).then(ScanGeometry::default);
        Self::with_scan(fields, scan)
    }

    /// A layout of `fields` whose range scan, if it lists one, has the geometry `scan`.
    pub fn with_scan(fields: Vec<ObsField>, scan: Option<ScanGeometry>) -> Result<Self, Error> {
        match (fields.contains(&ObsField::RangeScan), scan) {
            (true, Some(geometry)) => geometry.validate("task.observation (range_scan)")?,
            (true, None) => {
                return Err(Error::config("task.observation", "lists `range_scan` without its geometry"));
            }
            (false, Some(_)) => {
                return Err(Error::config("task.observation", "has a scan geometry but no `range_scan` field"));
            }
            (false, None) => {}
        }
        for (i, f) in fields.iter().enumerate() {
            if fields[..i].contains(f) {
                return Err(Error::config(
                    "task.observation",
                    format!("lists `{}` twice", f.name()),
                ));
            }
        }
        if let Some(missing) = REQUIRED_FIELDS.iter().find(|f| !fields.contains(f)) {
            return Err(Error::config(
                "task.observation",
                format!(
                    "must list `{}`: every layout needs {} (the success test, HER and the input features read them)",
                    missing.name(),
                    REQUIRED_FIELDS.map(ObsField::name).join(", ")
                ),
            ));
        }
        let field_len = |f: &ObsField| match f {
            ObsField::RangeScan => scan.map_or(0, |g| g.beams),
            other => other.fixed_value_names().len(),
        };
        let mut offsets = Vec::with_capacity(fields.len());
        let mut len = 0;
        for f in &fields {
            offsets.push(len);
            len += field_len(f);
        }
        let preset = PRESET_NAMES
            .into_iter()
            .find(|name| preset_fields(name).as_deref() == Some(fields.as_slice()));
        Ok(Self {
            preset,
            fields,
            offsets,
            len,
            scan,
        })
    }

    /// The scan's geometry, when the layout has a range scan.
    pub fn scan(&self) -> Option<&ScanGeometry> {
        self.scan.as_ref()
    }

    /// The names of `field`'s values in this layout (none when the layout lacks it).
    pub fn field_names(&self, field: ObsField) -> &'static [&'static str] {
        match (field, self.scan) {
            (ObsField::RangeScan, Some(g)) => &range_names()[..g.beams],
            (ObsField::RangeScan, None) => &[],
            (other, _) => other.fixed_value_names(),
        }
    }

    /// Values per observation.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn fields(&self) -> &[ObsField] {
        &self.fields
    }

    /// Whether this is the paper's layout.
    pub fn is_paper(&self) -> bool {
        self.preset == Some("paper")
    }

    /// Where `field`'s values sit in an observation, if the layout has it.
    pub fn range(&self, field: ObsField) -> Option<Range<usize>> {
        let i = self.fields.iter().position(|&f| f == field)?;
        Some(self.offsets[i]..self.offsets[i] + self.field_names(field).len())
    }

    fn required(&self, field: ObsField) -> Range<usize> {
        self.range(field)
            .expect("a layout holds its required fields (checked when it was built)")
    }

    /// Where the achieved goal of HER (the robot's position) sits.
    pub fn achieved_goal(&self) -> Range<usize> {
        self.required(ObsField::RobotPosition)
    }

    /// Where the desired goal of HER (the goal's position) sits.
    pub fn desired_goal(&self) -> Range<usize> {
        self.required(ObsField::GoalPosition)
    }

    /// Where the yaw sits.
    pub fn yaw(&self) -> usize {
        self.required(ObsField::Yaw).start
    }

    /// Where the goal heading sits, when the layout has it (pose goals).
    pub fn goal_heading(&self) -> Option<usize> {
        self.range(ObsField::GoalHeading).map(|r| r.start)
    }

    /// The names of every value, in order.
    pub fn value_names(&self) -> Vec<&'static str> {
        self.fields
            .iter()
            .flat_map(|&f| self.field_names(f).iter().copied())
            .collect()
    }

    /// The config's and policy file's spelling: the preset's name, or the list of field names.
    pub fn describe(&self) -> String {
        let name = |f: &ObsField| match (f, self.scan) {
            (ObsField::RangeScan, Some(g)) => {
                format!("range_scan ({} beams over {} deg to {} m)", g.beams, g.fov_deg, g.max_range)
            }
            _ => f.name().to_string(),
        };
        match self.preset {
            Some(name) => name.to_string(),
            None => format!("[{}]", self.fields.iter().map(name).collect::<Vec<_>>().join(", ")),
        }
    }

    /// The observation of a state and a goal (a position, or a pose), both in the episode frame, and of the
    /// robot side's other `readings`, into `out` (`self.len()` values). A non-finite value is an error naming
    /// it, so a diverged plant never reaches a network; so is a scan of the wrong length.
    pub fn write(
        &self,
        state: &RobotState,
        goal: impl Into<Pose2>,
        readings: &Readings,
        out: &mut [f32],
    ) -> Result<(), Error> {
        assert_eq!(out.len(), self.len, "observation buffer of the wrong length");
        let goal = goal.into();
        let mut index = 0;
        for &field in &self.fields {
            let names = self.field_names(field);
            let fixed;
            let values: &[f64] = if field == ObsField::RangeScan {
                if readings.ranges.len() != names.len() {
                    return Err(Error::invalid(
                        "range scan",
                        format!("has {} ranges, the layout {} beams", readings.ranges.len(), names.len()),
                    ));
                }
                readings.ranges
            } else {
                fixed = field.values(state, &goal, &readings.previous_command);
                &fixed[..names.len()]
            };
            for (&v, &name) in values.iter().zip(names) {
                if !v.is_finite() || !(v as f32).is_finite() {
                    return Err(Error::NonFiniteObservation { index, name, value: v });
                }
                out[index] = v as f32;
                index += 1;
            }
        }
        Ok(())
    }

    /// The observation of a state, a goal and the other readings as a new row.
    pub fn observe(
        &self,
        state: &RobotState,
        goal: impl Into<Pose2>,
        readings: &Readings,
    ) -> Result<Vec<f32>, Error> {
        let mut out = vec![0f32; self.len];
        self.write(state, goal, readings, &mut out)?;
        Ok(out)
    }

    /// The robot's position of an observation (HER's achieved goal).
    pub fn robot_position(&self, obs: &[f32]) -> [f32; 2] {
        let r = self.achieved_goal();
        [obs[r.start], obs[r.start + 1]]
    }

    /// The goal of an observation (HER's desired goal).
    pub fn goal_position(&self, obs: &[f32]) -> [f32; 2] {
        let r = self.desired_goal();
        [obs[r.start], obs[r.start + 1]]
    }

    /// Checks that a row has this layout's length, naming what carried it.
    pub fn check_len(&self, what: &str, len: usize) -> Result<(), Error> {
        if len == self.len {
            Ok(())
        } else {
            Err(Error::invalid(
                what,
                format!(
                    "has {len} observation values, but the layout {} has {}",
                    self.describe(),
                    self.len
                ),
            ))
        }
    }
}

impl Default for ObservationLayout {
    fn default() -> Self {
        Self::paper()
    }
}

impl fmt::Debug for ObservationLayout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ObservationLayout({}, {} values)", self.describe(), self.len)
    }
}

/// The TOML and JSON spelling: a preset's name, or a list of fields, each a name or, for a scan with its
/// geometry, `{ range_scan = { beams = 36, fov_deg = 360.0, max_range = 4.5 } }` (`"range_scan"` alone: those).
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum LayoutSpelling {
    Preset(String),
    Fields(Vec<FieldSpelling>),
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum FieldSpelling {
    Name(ObsField),
    Scan { range_scan: ScanGeometry },
}

impl Serialize for ObservationLayout {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let spell = |&f: &ObsField| match (f, self.scan) {
            (ObsField::RangeScan, Some(range_scan)) => FieldSpelling::Scan { range_scan },
            _ => FieldSpelling::Name(f),
        };
        match self.preset {
            Some(name) => LayoutSpelling::Preset(name.to_string()),
            None => LayoutSpelling::Fields(self.fields.iter().map(spell).collect()),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for ObservationLayout {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error as _;
        let known = || ObsField::ALL.map(ObsField::name).join(", ");
        match LayoutSpelling::deserialize(d).map_err(|_| {
            D::Error::custom(format!(
                "an observation layout is one of the presets {} or a list of fields among: {} (a scan with \
                 its geometry: {{ range_scan = {{ beams = 36, fov_deg = 360.0, max_range = 4.5 }} }})",
                PRESET_NAMES.join(", "),
                known()
            ))
        })? {
            LayoutSpelling::Preset(name) => Self::preset(&name).ok_or_else(|| {
                D::Error::custom(format!(
                    "no observation layout preset `{name}` (known: {}; or list fields among: {})",
                    PRESET_NAMES.join(", "),
                    known()
                ))
            }),
            LayoutSpelling::Fields(spelled) => {
                let mut scan = None;
                let fields = spelled
                    .into_iter()
                    .map(|f| match f {
                        FieldSpelling::Name(ObsField::RangeScan) => {
                            scan = Some(ScanGeometry::default());
                            ObsField::RangeScan
                        }
                        FieldSpelling::Name(other) => other,
                        FieldSpelling::Scan { range_scan } => {
                            scan = Some(range_scan);
                            ObsField::RangeScan
                        }
                    })
                    .collect();
                Self::with_scan(fields, scan).map_err(|e| D::Error::custom(e.to_string()))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_layout_is_spec_section_2() {
        let p = ObservationLayout::paper();
        assert_eq!(p.len(), 14);
        assert_eq!(p.achieved_goal(), 0..2);
        assert_eq!(p.desired_goal(), 2..4);
        assert_eq!(p.yaw(), 12);
        assert_eq!(p.range(ObsField::CentreVelocity), Some(10..12));
        assert_eq!(p.range(ObsField::RearSteeringAngles), None);
        assert_eq!(p.value_names()[13], "yaw rate");
        assert!(p.is_paper());
        // A list of the paper's fields is the paper's layout.
        assert_eq!(ObservationLayout::from_fields(PAPER_FIELDS.to_vec()).unwrap(), p);
    }

    #[test]
    fn the_pose_layout_is_the_papers_and_the_wrapped_goal_heading() {
        let p = ObservationLayout::pose();
        assert_eq!(p.len(), 15);
        assert_eq!(p.describe(), "pose");
        assert_eq!(p.goal_heading(), Some(14));
        assert_eq!(ObservationLayout::paper().goal_heading(), None);
        let goal = Pose2 { x: 1.0, y: -1.0, yaw: 3.0 * std::f64::consts::PI / 2.0 };
        let obs = p.observe(&RobotState::default(), goal, &Readings::default()).unwrap();
        assert_eq!(&obs[2..4], &[1.0, -1.0]);
        assert!((obs[14] + std::f32::consts::FRAC_PI_2).abs() < 1e-6, "{}", obs[14]);
        assert_eq!(ObservationLayout::preset("pose").unwrap(), p);
    }

    #[test]
    fn the_pose_command_layout_is_the_pose_layout_and_the_previous_command() {
        let p = ObservationLayout::preset("pose_command").unwrap();
        assert_eq!(p.len(), 17);
        assert_eq!(p.describe(), "pose_command");
        assert_eq!(&p.fields()[..9], ObservationLayout::pose().fields());
        assert_eq!(p.range(ObsField::PreviousCommand), Some(15..17));
        assert_eq!(&p.value_names()[15..], &["previous omega_c", "previous phi_c"]);
        let at_rest = RobotState::default();
        let sent = |omega_c, phi_c| Readings { previous_command: CentreCommand { omega_c, phi_c }, ranges: &[] };
        let obs = p.observe(&at_rest, Pose2::default(), &sent(4.5, -0.25)).unwrap();
        assert_eq!(&obs[15..], &[4.5, -0.25]);
        let e = p.observe(&at_rest, Pose2::default(), &sent(f64::NAN, 0.0)).unwrap_err().to_string();
        assert!(e.contains("previous omega_c"), "{e}");
    }

    #[test]
    fn a_range_scan_is_a_field_of_its_geometrys_width_spelled_with_that_geometry() {
        #[derive(Debug, Deserialize, Serialize)]
        struct T {
            observation: ObservationLayout,
        }
        let with = |scan: &str| format!(r#"observation = ["robot_position", "goal_position", "yaw", {scan}]"#);
        let t: T = toml::from_str(&with("{ range_scan = { beams = 4, max_range = 3.0 } }")).unwrap();
        let layout = &t.observation;
        assert_eq!(layout.len(), 9);
        assert_eq!(layout.range(ObsField::RangeScan), Some(5..9));
        assert_eq!(layout.scan(), Some(&ScanGeometry { beams: 4, fov_deg: 360.0, max_range: 3.0 }));
        assert_eq!(&layout.value_names()[5..], &["range 0", "range 1", "range 2", "range 3"]);
        assert!(layout.describe().contains("range_scan (4 beams over 360 deg to 3 m)"), "{}", layout.describe());
        // The geometry survives a round trip (the policy file and the run's config.toml write it so).
        let back: T = toml::from_str(&toml::to_string(&t).unwrap()).unwrap();
        assert_eq!(&back.observation, layout);
        // A bare name takes the default geometry.
        let plain: T = toml::from_str(&with(r#""range_scan""#)).unwrap();
        assert_eq!(plain.observation.scan(), Some(&ScanGeometry::default()));
        assert_eq!(plain.observation.len(), 5 + 36);

        let ranges = [1.0, 2.0, 4.5, 0.5];
        let readings = Readings { ranges: &ranges, ..Readings::default() };
        let obs = layout.observe(&RobotState::default(), [1.0, 1.0], &readings).unwrap();
        assert_eq!(&obs[5..], &[1.0, 2.0, 4.5, 0.5]);
        let short = Readings { ranges: &ranges[..3], ..Readings::default() };
        let e = layout.observe(&RobotState::default(), [1.0, 1.0], &short).unwrap_err().to_string();
        assert!(e.contains("3 ranges") && e.contains("4 beams"), "{e}");
        let nan = [1.0, f64::NAN, 1.0, 1.0];
        let e = layout.observe(&RobotState::default(), [1.0, 1.0], &Readings { ranges: &nan, ..readings });
        assert!(e.unwrap_err().to_string().contains("range 1"));

        let bad = toml::from_str::<T>(&with("{ range_scan = { beams = 0 } }"));
        assert!(bad.unwrap_err().to_string().contains("beams"));
    }

    #[test]
    fn a_layout_writes_its_fields_in_order_and_refuses_non_finite_values() {
        let layout = ObservationLayout::from_fields(vec![
            ObsField::Yaw,
            ObsField::GoalPosition,
            ObsField::RearSteeringAngles,
            ObsField::RobotPosition,
        ])
        .unwrap();
        assert_eq!(layout.len(), 7);
        let s = RobotState {
            x: 1.0,
            y: 2.0,
            yaw: 0.5,
            steer: [0.0, 0.0, 0.25, -0.25],
            ..RobotState::default()
        };
        let obs = layout.observe(&s, [3.0, 4.0], &Readings::default()).unwrap();
        assert_eq!(obs, vec![0.5, 3.0, 4.0, 0.25, -0.25, 1.0, 2.0]);
        assert_eq!(layout.robot_position(&obs), [1.0, 2.0]);
        assert_eq!(layout.goal_position(&obs), [3.0, 4.0]);
        let bad = RobotState { steer: [0.0, 0.0, f64::NAN, 0.0], ..s };
        let e = layout.observe(&bad, [3.0, 4.0], &Readings::default()).unwrap_err().to_string();
        assert!(e.contains("steering angle RL"), "{e}");
    }

    #[test]
    fn layouts_read_from_toml_as_a_preset_or_a_list_and_bad_ones_name_the_problem() {
        #[derive(Deserialize, Serialize)]
        struct T {
            observation: ObservationLayout,
        }
        let t: T = toml::from_str("observation = \"paper\"").unwrap();
        assert!(t.observation.is_paper());
        let t: T = toml::from_str("observation = [\"robot_position\", \"goal_position\", \"yaw\"]").unwrap();
        assert_eq!(t.observation.len(), 5);
        let back: T = toml::from_str(&toml::to_string(&t).unwrap()).unwrap();
        assert_eq!(back.observation, t.observation);
        for (text, needle) in [
            ("observation = \"docking\"", "no observation layout preset `docking`"),
            ("observation = [\"robot_position\", \"yaw\"]", "must list `goal_position`"),
            (
                "observation = [\"robot_position\", \"goal_position\", \"yaw\", \"yaw\"]",
                "lists `yaw` twice",
            ),
            ("observation = [\"robot_position\", \"heading\"]", "rear_steering_rates"),
        ] {
            let e = toml::from_str::<T>(text).err().unwrap().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }
}
