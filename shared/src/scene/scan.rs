//! The geometry of a planar range scan, which is part of the observation layout.

use serde::{Deserialize, Serialize};

use crate::error::Error;

/// The geometry of a planar range scan: `beams` rays over `fov_deg` centred on the robot's heading, from the
/// robot's centre. It is part of the observation layout (`{ range_scan = { beams = 36 } }`), since a policy's
/// inputs mean nothing under another geometry.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanGeometry {
    pub beams: usize,
    /// Field of view (deg); 360 spreads the beams evenly around the robot.
    pub fov_deg: f64,
    /// A beam that meets nothing within `max_range` (m) reads `max_range`.
    pub max_range: f64,
}

/// Validated finite, so equality is an equivalence.
impl Eq for ScanGeometry {}

impl Default for ScanGeometry {
    fn default() -> Self {
        Self {
            beams: 36,
            fov_deg: 360.0,
            max_range: 4.5,
        }
    }
}

/// The most beams a scan may have.
pub const MAX_BEAMS: usize = 720;

impl ScanGeometry {
    /// Whether the beams go all the way round, so that the last one neighbours the first.
    pub fn full_circle(&self) -> bool {
        (self.fov_deg - 360.0).abs() < 1e-9
    }

    /// Each beam's angle from the robot's heading (rad), in order from the right (clockwise edge) to the left.
    pub fn angles(&self) -> Vec<f64> {
        let fov = self.fov_deg.to_radians();
        let full = self.full_circle();
        // A full circle spaces n beams by fov / n (the last is not the first again); an arc puts beams on its ends.
        let spacing = if full || self.beams == 1 { fov / self.beams as f64 } else { fov / (self.beams - 1) as f64 };
        let first = if full { -std::f64::consts::PI } else if self.beams == 1 { 0.0 } else { -fov / 2.0 };
        (0..self.beams).map(|k| first + k as f64 * spacing).collect()
    }

    /// Checks every value, naming `key` (where the geometry stands in the config).
    pub fn validate(&self, key: &str) -> Result<(), Error> {
        if self.beams == 0 || self.beams > MAX_BEAMS {
            return Err(Error::config(key, format!("beams must be 1..={MAX_BEAMS}, got {}", self.beams)));
        }
        if !(self.fov_deg > 0.0 && self.fov_deg <= 360.0) {
            return Err(Error::config(key, format!("fov_deg must be in (0, 360], got {}", self.fov_deg)));
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0) {
            let got = self.max_range;
            return Err(Error::config(key, format!("max_range must be a positive number of metres, got {got}")));
        }
        Ok(())
    }
}
