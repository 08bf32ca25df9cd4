//! The observation's range scan rebuilt from a real laser's `sensor_msgs/LaserScan`.
//!
//! In simulation each beam of the layout's [`ScanGeometry`] is one ray cast from the robot's centre. A real laser
//! sits elsewhere on the robot (`ros.scan_offset`), has its own angles and usually many more rays. So that the
//! policy sees the field it was trained on, [`ScanResampler`] moves every return into the robot's base frame,
//! takes its angle and range from the robot's centre, and gives each layout beam the return nearest to the beam's
//! angle within half a beam spacing: a single ray's reading, as in the simulator, not a minimum over a sector.
//! A beam with no return reads the layout's `max_range`, and every range is clamped to [0, max_range].
//!
//! The special values follow REP 117: `+inf` (nothing within range) and values above `range_max` are no return;
//! `-inf` (an object too close to measure) reads 0 on the beam of the ray's direction; finite values below
//! `range_min` are discarded, as the message says. `NaN` (an erroneous or missing measurement) carries no
//! information and is no return too; but a scan more than half NaN is a fault ([`ScanError::MostlyNan`]): a blinded
//! or failing laser must not pass for an empty world.
//!
//! A layout beam that no laser ray points near (the laser sees less than the layout's field of view, or is sparser
//! than the layout) has no meaning: reading `max_range` there would claim free space the sim never shows a 360
//! degree layout. Such a scan is refused ([`ScanError::Uncovered`]); the bridge stops on it, since it means the
//! policy's layout does not fit the robot's laser.

use shared::scene::ScanGeometry;
use shared::task::wrap_angle;

/// What the resampling reads of a `sensor_msgs/LaserScan` (angles in rad in the laser's frame, ranges in m).
#[derive(Clone, Copy, Debug)]
pub struct LaserScan<'a> {
    pub angle_min: f64,
    pub angle_increment: f64,
    pub range_min: f64,
    pub range_max: f64,
    pub ranges: &'a [f32],
}

/// The [`LaserScan`] view of a `sensor_msgs/LaserScan` message of either ROS version: both carry these fields,
/// in f32, under these names.
macro_rules! laser_scan_view {
    ($message:expr) => {
        $crate::scan::LaserScan {
            angle_min: $message.angle_min.into(),
            angle_increment: $message.angle_increment.into(),
            range_min: $message.range_min.into(),
            range_max: $message.range_max.into(),
            ranges: &$message.ranges,
        }
    };
}
pub(crate) use laser_scan_view;

/// Why a scan gives no ranges.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ScanError {
    #[error("the scan has no ranges")]
    Empty,
    #[error(
        "angle_min = {angle_min}, angle_increment = {angle_increment}, range_max = {range_max}: not a usable scan \
         (finite angles, a non-zero increment and a positive range_max needed)"
    )]
    Malformed {
        angle_min: f64,
        angle_increment: f64,
        range_max: f64,
    },
    #[error("{nan} of its {total} ranges are NaN (more than half): the laser is failing or blinded")]
    MostlyNan { nan: usize, total: usize },
    #[error(
        "{missing} of the layout's {beams} beams (the first at {first_deg:.1} deg from the heading) have no laser ray \
         within half a beam spacing: the laser's {rays} rays span {from_deg:.1} to {to_deg:.1} deg in the robot's \
         frame, the layout's range_scan needs {fov_deg} deg with {beams} beams"
    )]
    Uncovered {
        missing: usize,
        beams: usize,
        first_deg: f64,
        rays: usize,
        from_deg: f64,
        to_deg: f64,
        fov_deg: f64,
    },
}

/// The laser's mounting pose in the robot's base frame (`ros.scan_offset`: x, y in m, yaw in rad).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ScanOffset {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl From<[f64; 3]> for ScanOffset {
    fn from([x, y, yaw]: [f64; 3]) -> Self {
        Self { x, y, yaw }
    }
}

/// Resamples laser scans onto one layout's [`ScanGeometry`].
#[derive(Clone, Debug)]
pub struct ScanResampler {
    geometry: ScanGeometry,
    angles: Vec<f64>,
    /// Angle between neighbouring beams (rad); a single beam's window is the whole field of view.
    spacing: f64,
    full_circle: bool,
    offset: ScanOffset,
}

/// The return a beam reads so far: how far off the beam's angle it lies (rad), its range from the centre (m).
struct Hit {
    off: f64,
    range: f64,
}

impl ScanResampler {
    pub fn new(geometry: ScanGeometry, offset: ScanOffset) -> Self {
        let angles = geometry.angles();
        let spacing = match angles[..] {
            [a, b, ..] => b - a,
            _ => geometry.fov_deg.to_radians(),
        };
        Self {
            geometry,
            angles,
            spacing,
            full_circle: (geometry.fov_deg - 360.0).abs() < 1e-9,
            offset,
        }
    }

    pub fn geometry(&self) -> &ScanGeometry {
        &self.geometry
    }

    /// The beam whose window (half a spacing either side of its angle) holds `angle` (rad, from the heading).
    fn beam_of(&self, angle: f64) -> Option<(usize, f64)> {
        let n = self.angles.len();
        let from_first = if self.full_circle {
            (angle - self.angles[0]).rem_euclid(std::f64::consts::TAU)
        } else {
            // Wrapped about the arc's middle, so that angles just past either end stay just past it.
            let middle = 0.5 * (self.angles[0] + self.angles[n - 1]);
            wrap_angle(angle - middle) + (middle - self.angles[0])
        };
        let k = (from_first / self.spacing).round();
        let beam = if self.full_circle {
            (k as i64).rem_euclid(n as i64) as usize
        } else if k >= 0.0 && (k as usize) < n {
            k as usize
        } else {
            return None;
        };
        let off = wrap_angle(angle - self.angles[beam]).abs();
        (off <= 0.5 * self.spacing + 1e-12).then_some((beam, off))
    }

    /// The layout's ranges of one scan (one per beam, in [0, max_range]), or why the scan gives none.
    pub fn resample(&self, scan: &LaserScan) -> Result<Vec<f64>, ScanError> {
        if scan.ranges.is_empty() {
            return Err(ScanError::Empty);
        }
        let usable = scan.angle_min.is_finite()
            && scan.angle_increment.is_finite()
            && scan.angle_increment != 0.0
            && scan.range_max > 0.0;
        if !usable {
            return Err(ScanError::Malformed {
                angle_min: scan.angle_min,
                angle_increment: scan.angle_increment,
                range_max: scan.range_max,
            });
        }
        let nan = scan.ranges.iter().filter(|r| r.is_nan()).count();
        if 2 * nan > scan.ranges.len() {
            return Err(ScanError::MostlyNan {
                nan,
                total: scan.ranges.len(),
            });
        }
        self.check_coverage(scan)?;
        let (sin, cos) = self.offset.yaw.sin_cos();
        let mut best: Vec<Option<Hit>> = (0..self.angles.len()).map(|_| None).collect();
        for (i, &r) in scan.ranges.iter().enumerate() {
            let r = f64::from(r);
            let ray = scan.angle_min + i as f64 * scan.angle_increment;
            let (angle, range) = if r == f64::NEG_INFINITY {
                // Something touches the laser: the robot is there, whatever the laser's offset.
                (ray + self.offset.yaw, 0.0)
            } else if r.is_finite() && r >= scan.range_min && r <= scan.range_max {
                let (s, c) = ray.sin_cos();
                let (lx, ly) = (r * c, r * s);
                let x = self.offset.x + cos * lx - sin * ly;
                let y = self.offset.y + sin * lx + cos * ly;
                (y.atan2(x), x.hypot(y))
            } else {
                continue;
            };
            let Some((beam, off)) = self.beam_of(angle) else {
                continue;
            };
            let better = match &best[beam] {
                None => true,
                // On a tie of angles the nearer return wins: the cautious reading.
                Some(hit) => off < hit.off || (off == hit.off && range < hit.range),
            };
            if better {
                best[beam] = Some(Hit { off, range });
            }
        }
        let max = self.geometry.max_range;
        Ok(best
            .iter()
            .map(|hit| hit.as_ref().map_or(max, |h| h.range.clamp(0.0, max)))
            .collect())
    }

    /// Every layout beam needs a laser ray pointing within half a spacing of it. Judged by the rays' directions in
    /// the base frame, which is exact for a laser at the centre and near enough for one offset by centimetres.
    fn check_coverage(&self, scan: &LaserScan) -> Result<(), ScanError> {
        let n = self.angles.len();
        let mut covered = vec![false; n];
        let rays = scan.ranges.len();
        for i in 0..rays {
            let direction = scan.angle_min + i as f64 * scan.angle_increment + self.offset.yaw;
            if let Some((beam, _)) = self.beam_of(direction) {
                covered[beam] = true;
            }
        }
        let missing = covered.iter().filter(|c| !**c).count();
        let Some(first) = covered.iter().position(|c| !*c) else {
            return Ok(());
        };
        let end = scan.angle_min + (rays - 1) as f64 * scan.angle_increment;
        let (from, to) = (scan.angle_min.min(end), scan.angle_min.max(end));
        Err(ScanError::Uncovered {
            missing,
            beams: n,
            first_deg: self.angles[first].to_degrees(),
            rays,
            from_deg: (from + self.offset.yaw).to_degrees(),
            to_deg: (to + self.offset.yaw).to_degrees(),
            fov_deg: self.geometry.fov_deg,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{PI, TAU};

    fn geometry(beams: usize, fov_deg: f64, max_range: f64) -> ScanGeometry {
        ScanGeometry { beams, fov_deg, max_range }
    }

    /// A laser of `rays` rays evenly over the full circle from -pi, reading `range(angle)` (its own frame).
    fn full_laser(rays: usize, range: impl Fn(f64) -> f32) -> (Vec<f32>, f64) {
        let increment = TAU / rays as f64;
        ((0..rays).map(|i| range(-PI + i as f64 * increment)).collect(), increment)
    }

    fn scan(ranges: &[f32], angle_min: f64, angle_increment: f64) -> LaserScan<'_> {
        LaserScan { angle_min, angle_increment, range_min: 0.05, range_max: 10.0, ranges }
    }

    /// The range from the point `origin` along `angle` to the wall x = `wall` (none when it points away).
    fn to_wall(origin: [f64; 2], angle: f64, wall: f64) -> Option<f64> {
        let c = angle.cos();
        let t = (wall - origin[0]) / c;
        (c.abs() > 1e-9 && t > 0.0).then_some(t)
    }

    #[test]
    fn a_laser_at_the_centre_with_the_layouts_angles_reads_through() {
        let layout = geometry(4, 360.0, 4.5);
        let resampler = ScanResampler::new(layout, ScanOffset::default());
        // Behind, right, ahead, left: the layout's own angles.
        let ranges = [1.0, 2.0, 3.0, 4.0];
        let out = resampler.resample(&scan(&ranges, -PI, PI / 2.0)).unwrap();
        assert_eq!(out, vec![1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn an_offset_laser_reads_as_from_the_robots_centre() {
        // A wall 2 m ahead of the centre, seen by a dense laser 0.3 m ahead and 0.1 m left of it, turned 0.4 rad.
        let offset = ScanOffset { x: 0.3, y: 0.1, yaw: 0.4 };
        let origin = [offset.x, offset.y];
        let (ranges, increment) =
            full_laser(3600, |a| to_wall(origin, a + offset.yaw, 2.0).map_or(f32::INFINITY, |r| r as f32));
        let layout = geometry(36, 360.0, 4.5);
        let out = ScanResampler::new(layout, offset).resample(&scan(&ranges, -PI, increment)).unwrap();
        for (k, (&got, angle)) in out.iter().zip(layout.angles()).enumerate() {
            let want = to_wall([0.0, 0.0], angle, 2.0).unwrap_or(f64::INFINITY).min(layout.max_range);
            // 0.1 deg of ray spacing moves a wall hit by at most a few millimetres at these angles.
            assert!((got - want).abs() < 0.01, "beam {k} at {:.0} deg: {got} vs {want}", angle.to_degrees());
        }
        // Ahead: the wall at 2 m from the centre, not the 1.7 m the laser measures.
        assert!((out[18] - 2.0).abs() < 1e-3, "{}", out[18]);
    }

    #[test]
    fn a_dense_laser_gives_each_beam_its_nearest_ray_not_the_sectors_minimum() {
        // 720 rays; each reads 1 m except the ray 2 deg right of the heading, a thin post at 0.5 m.
        let (mut ranges, increment) = full_laser(720, |_| 1.0);
        let post = 720 / 2 - 4;
        ranges[post] = 0.5;
        // The ray nearest to the 10 deg beam reads 3 m.
        ranges[720 / 2 + 20] = 3.0;
        let layout = geometry(36, 360.0, 4.5);
        let out = ScanResampler::new(layout, ScanOffset::default()).resample(&scan(&ranges, -PI, increment)).unwrap();
        assert_eq!(out.len(), 36);
        // The beam ahead (index 18) has a ray exactly on it: the post 2 deg aside is not its reading.
        assert_eq!(out[18], 1.0);
        assert_eq!(out[19], 3.0);
        assert!(out.iter().enumerate().all(|(k, &r)| k == 19 || r == 1.0), "{out:?}");
    }

    #[test]
    fn a_ray_between_beams_goes_to_the_nearer_beam_within_half_a_spacing() {
        let layout = geometry(36, 360.0, 4.5);
        let spacing = TAU / 36.0;
        let resampler = ScanResampler::new(layout, ScanOffset::default());
        assert_eq!(resampler.beam_of(-PI + 0.25 * spacing).map(|b| b.0), Some(0));
        assert_eq!(resampler.beam_of(-PI + 0.75 * spacing).map(|b| b.0), Some(1));
        assert_eq!(resampler.beam_of(PI - 0.25 * spacing).map(|b| b.0), Some(0), "wraps to the first beam");
        // An arc has no beam past its ends' windows.
        let front = ScanResampler::new(geometry(19, 180.0, 4.5), ScanOffset::default());
        assert_eq!(front.beam_of(94f64.to_radians()).map(|b| b.0), Some(18));
        assert_eq!(front.beam_of(96f64.to_radians()), None);
        assert_eq!(front.beam_of(PI), None);
    }

    #[test]
    fn rep_117_values_inf_no_return_minus_inf_zero_nan_no_information() {
        let layout = geometry(4, 360.0, 4.5);
        let resampler = ScanResampler::new(layout, ScanOffset::default());
        // Rays on the beams behind, right, ahead, left: +inf, -inf, above range_max, NaN.
        let alone = [f32::INFINITY, f32::NEG_INFINITY, 12.0, f32::NAN];
        let out = resampler.resample(&scan(&alone, -PI, PI / 2.0)).unwrap();
        assert_eq!(out, vec![4.5, 0.0, 4.5, 4.5]);
        // The same with 1 m rays between them, 4 rays a beam: a ray that gave no return leaves its beam to the
        // nearest ray that did; -inf on the beam's own angle stays its reading.
        let between: Vec<f32> = (0..16).map(|i| if i % 4 == 0 { alone[i / 4] } else { 1.0 }).collect();
        let out = resampler.resample(&scan(&between, -PI, PI / 8.0)).unwrap();
        assert_eq!(out, vec![1.0, 0.0, 1.0, 1.0]);
        // A finite value below range_min is discarded; one beyond max_range but within range_max is clamped.
        let near = [0.01f32, 7.0, 0.5, 0.5];
        let out = resampler.resample(&scan(&near, -PI, PI / 2.0)).unwrap();
        assert_eq!(out, vec![4.5, 4.5, 0.5, 0.5]);
    }

    #[test]
    fn a_scan_mostly_nan_is_a_fault_a_few_nan_are_not() {
        let resampler = ScanResampler::new(geometry(36, 360.0, 4.5), ScanOffset::default());
        let (mut ranges, increment) = full_laser(720, |_| 2.0);
        for r in ranges.iter_mut().take(360) {
            *r = f32::NAN;
        }
        let half = resampler.resample(&scan(&ranges, -PI, increment)).unwrap();
        // The NaN half carries nothing: its beams without another ray read max_range.
        assert_eq!(half[9], 4.5, "the beam to the right");
        assert_eq!(half[0], 2.0, "the beam behind, which the ray at 179.5 deg reaches");
        assert_eq!(half[35], 2.0);
        ranges[400] = f32::NAN;
        let err = resampler.resample(&scan(&ranges, -PI, increment)).unwrap_err();
        assert_eq!(err, ScanError::MostlyNan { nan: 361, total: 720 });
        assert!(err.to_string().contains("361 of its 720 ranges are NaN"), "{err}");
    }

    #[test]
    fn a_laser_narrower_than_the_layout_is_refused_naming_the_angles() {
        // A 260 deg laser (-130..130) under a 360 deg layout: the beams behind are unknown, not free.
        let rays = 1041;
        let increment = 260f64.to_radians() / (rays - 1) as f64;
        let ranges = vec![2.0f32; rays];
        let laser = scan(&ranges, -130f64.to_radians(), increment);
        let err = ScanResampler::new(geometry(36, 360.0, 4.5), ScanOffset::default()).resample(&laser).unwrap_err();
        let ScanError::Uncovered { missing, first_deg, .. } = err else { panic!("{err:?}") };
        // Beams at -180..-140 and 140..170 deg: 5 + 4.
        assert_eq!(missing, 9);
        assert_eq!(first_deg, -180.0);
        assert!(err.to_string().contains("-130.0 to 130.0 deg"), "{err}");
        // A 180 deg layout fits the same laser; a laser mounted backwards does not.
        let front = geometry(19, 180.0, 4.5);
        let out = ScanResampler::new(front, ScanOffset::default()).resample(&laser).unwrap();
        assert_eq!(out, vec![2.0; 19]);
        let backwards = ScanOffset { yaw: PI, ..ScanOffset::default() };
        assert!(matches!(
            ScanResampler::new(front, backwards).resample(&laser),
            Err(ScanError::Uncovered { .. })
        ));
    }

    #[test]
    fn a_laser_sparser_than_the_layout_is_refused() {
        let (ranges, increment) = full_laser(36, |_| 1.0);
        let err = ScanResampler::new(geometry(72, 360.0, 4.5), ScanOffset::default())
            .resample(&scan(&ranges, -PI, increment))
            .unwrap_err();
        assert!(matches!(err, ScanError::Uncovered { missing: 36, .. }), "{err:?}");
    }

    #[test]
    fn an_unusable_scan_is_a_fault() {
        let resampler = ScanResampler::new(geometry(4, 360.0, 4.5), ScanOffset::default());
        assert_eq!(resampler.resample(&scan(&[], -PI, 0.1)).unwrap_err(), ScanError::Empty);
        let err = resampler.resample(&scan(&[1.0; 4], -PI, 0.0)).unwrap_err();
        assert!(err.to_string().contains("angle_increment = 0"), "{err}");
    }
}
