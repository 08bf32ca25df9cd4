//! The obstacles a controller has seen: the returns of its range scans, gathered in the episode frame.
//!
//! Why it exists: the classical baseline among obstacles must plan from what the robot senses, as a field robot's
//! planner does from its costmap, not from the simulator's list of obstacles. It sees the same observation as a
//! policy, so it works unchanged on the bridge with a real LiDAR. Obstacles are static within a goal, so every
//! return is kept (deduplicated on a fine grid) until the controller clears the map for the next goal; a beam
//! that reads the scan's maximum range met nothing and adds nothing.

use std::collections::{HashMap, HashSet};

use crate::geometry::Point;
use crate::scene::ScanGeometry;
use crate::task::Pose2;

/// Returns closer than this (m) to one already kept add nothing: the map's resolution.
const DEDUPLICATE: f64 = 0.03;
/// Side of the buckets that answer "which points are near" (m).
const BUCKET: f64 = 0.5;
/// A range this close to the scan's maximum counts as "met nothing" (m): f32 observations round it.
const NO_RETURN_TOLERANCE: f64 = 1e-3;

/// Scan returns in the episode frame, bucketed for neighbourhood queries.
#[derive(Clone, Debug, Default)]
pub struct ScanMap {
    kept: HashSet<(i64, i64)>,
    buckets: HashMap<(i64, i64), Vec<Point>>,
    len: usize,
}

fn cell(p: Point, size: f64) -> (i64, i64) {
    ((p[0] / size).floor() as i64, (p[1] / size).floor() as i64)
}

impl ScanMap {
    /// Forgets every point (a new goal: the obstacles may have moved).
    pub fn clear(&mut self) {
        self.kept.clear();
        self.buckets.clear();
        self.len = 0;
    }

    /// Number of points kept.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds one point (episode frame); whether it was new at the map's resolution.
    pub fn add(&mut self, p: Point) -> bool {
        if !self.kept.insert(cell(p, DEDUPLICATE)) {
            return false;
        }
        self.buckets.entry(cell(p, BUCKET)).or_default().push(p);
        self.len += 1;
        true
    }

    /// Adds the returns of one scan of `geometry` (beam `angles`, `ranges` in metres) taken from `pose` (episode
    /// frame; the scan's origin is the robot's centre); the number of new points. The returns stay points: a
    /// convex robot passes between two of them only if its width fits between them, and the planner's outline
    /// test sees that without lines drawn between returns (which would close real openings, such as a bay's
    /// mouth seen past the end of its wall).
    pub fn add_scan(&mut self, pose: Pose2, geometry: &ScanGeometry, angles: &[f64], ranges: &[f32]) -> usize {
        debug_assert_eq!(angles.len(), ranges.len(), "one angle per beam");
        let mut added = 0;
        for (&angle, &range) in angles.iter().zip(ranges) {
            let range = range as f64;
            if !range.is_finite() || range >= geometry.max_range - NO_RETURN_TOLERANCE {
                continue;
            }
            let heading = pose.yaw + angle;
            added += usize::from(self.add([pose.x + range * heading.cos(), pose.y + range * heading.sin()]));
        }
        added
    }

    /// Calls `visit` with every point within `radius` of `centre` (and possibly a few farther ones, which the
    /// caller's exact test rejects); stops early when `visit` returns true, and says whether it did.
    pub fn any_near(&self, centre: Point, radius: f64, mut visit: impl FnMut(Point) -> bool) -> bool {
        let lo = cell([centre[0] - radius, centre[1] - radius], BUCKET);
        let hi = cell([centre[0] + radius, centre[1] + radius], BUCKET);
        for i in lo.0..=hi.0 {
            for j in lo.1..=hi.1 {
                if let Some(points) = self.buckets.get(&(i, j))
                    && points.iter().any(|&p| visit(p))
                {
                    return true;
                }
            }
        }
        false
    }

    /// Every point, in no particular order.
    pub fn points(&self) -> impl Iterator<Item = Point> + '_ {
        self.buckets.values().flatten().copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scan_adds_its_returns_in_the_episode_frame_and_skips_beams_that_met_nothing() {
        let geometry = ScanGeometry { beams: 4, fov_deg: 360.0, max_range: 4.0 };
        let angles = geometry.angles(); // -pi, -pi/2, 0, pi/2
        let pose = Pose2 { x: 1.0, y: 2.0, yaw: std::f64::consts::FRAC_PI_2 };
        let mut map = ScanMap::default();
        let added = map.add_scan(pose, &geometry, &angles, &[4.0, 1.0, 2.0, 3.999_99]);
        assert_eq!(added, 2);
        let mut points: Vec<Point> = map.points().collect();
        points.sort_by(|a, b| a[1].total_cmp(&b[1]));
        // Beam -pi/2 of a robot facing +y points along +x; beam 0 along +y.
        assert!((points[0][0] - 2.0).abs() < 1e-9 && (points[0][1] - 2.0).abs() < 1e-9, "{points:?}");
        assert!((points[1][0] - 1.0).abs() < 1e-9 && (points[1][1] - 4.0).abs() < 1e-9, "{points:?}");
        assert_eq!(map.add_scan(pose, &geometry, &angles, &[4.0, 1.0, 2.0, 4.0]), 0, "the same returns again");
    }

    #[test]
    fn neighbourhood_queries_find_points_across_buckets_and_clear_forgets_them() {
        let mut map = ScanMap::default();
        for p in [[0.49, 0.0], [0.51, 0.0], [3.0, 3.0]] {
            assert!(map.add(p));
        }
        let mut near = Vec::new();
        map.any_near([0.5, 0.0], 0.1, |p| {
            near.push(p);
            false
        });
        assert!(near.contains(&[0.49, 0.0]) && near.contains(&[0.51, 0.0]), "{near:?}");
        assert!(!near.contains(&[3.0, 3.0]));
        assert!(map.any_near([2.9, 3.0], 0.2, |p| (p[0] - 2.9f64).hypot(p[1] - 3.0) < 0.2));
        map.clear();
        assert!(map.is_empty() && !map.any_near([0.5, 0.0], 1.0, |_| true));
    }
}
