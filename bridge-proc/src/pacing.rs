//! The 40 Hz control clock, taken from the robot's own clock: the stamps of its odometry.
//!
//! A control step happens on the first odometry message whose stamp reaches the next slot of a grid of period
//! robot.dt; the grid advances by one period per step, so a robot publishing faster than 40 Hz (50 Hz, 100 Hz)
//! still gets 40 steps per second of its time on average, and one publishing at exactly 40 Hz gets every message.
//! A gap longer than a period (a paused simulation, a lost message) restarts the grid at the next message instead
//! of firing a burst of late steps. Pacing by the robot's stamps works the same for a real robot and for a
//! simulated one running on `/clock` time.

/// Decides which odometry stamps are control steps.
#[derive(Clone, Debug)]
pub struct ControlClock {
    period: f64,
    /// Stamp (s, robot clock) of the next slot; None before the first message.
    next_slot: Option<f64>,
}

/// Messages this much (in periods) before their slot still take it, for the jitter of the robot's stamps.
const SLOT_TOLERANCE: f64 = 0.1;

impl ControlClock {
    pub fn new(period: f64) -> Self {
        Self {
            period,
            next_slot: None,
        }
    }

    /// Forgets the grid: the next message is a step (a new goal starts at once).
    pub fn restart(&mut self) {
        self.next_slot = None;
    }

    /// Whether the message stamped `stamp` (s) is a control step.
    pub fn is_step(&mut self, stamp: f64) -> bool {
        let tolerance = SLOT_TOLERANCE * self.period;
        match self.next_slot {
            Some(slot) if stamp + tolerance < slot => false,
            Some(slot) if stamp < slot + self.period => {
                self.next_slot = Some(slot + self.period);
                true
            }
            // First message, or a gap of more than one period: restart the grid here.
            _ => {
                self.next_slot = Some(stamp + self.period);
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.025;

    fn steps(clock: &mut ControlClock, stamps: impl Iterator<Item = f64>) -> Vec<f64> {
        stamps.filter(|&t| clock.is_step(t)).collect()
    }

    #[test]
    fn every_message_of_a_40_hz_robot_is_a_step_despite_jitter() {
        let mut clock = ControlClock::new(DT);
        let jitter = [0.0, 0.0015, -0.002, 0.001, -0.0005];
        let got = steps(
            &mut clock,
            (0..200).map(|k| 10.0 + k as f64 * DT + jitter[k % jitter.len()]),
        );
        assert_eq!(got.len(), 200);
    }

    #[test]
    fn faster_robots_get_40_steps_per_second_of_their_time() {
        for rate in [50.0, 100.0, 250.0] {
            let mut clock = ControlClock::new(DT);
            let n = (rate * 10.0) as usize;
            let got = steps(&mut clock, (0..n).map(|k| k as f64 / rate));
            let per_second = got.len() as f64 / 10.0;
            assert!(
                (per_second - 40.0).abs() <= 0.2,
                "{rate} Hz odometry: {per_second} steps/s"
            );
            let longest = got.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
            assert!(
                longest <= DT + 1.0 / rate + 1e-9,
                "{rate} Hz: a gap of {longest} s"
            );
        }
    }

    #[test]
    fn a_pause_restarts_the_grid_without_a_burst() {
        let mut clock = ControlClock::new(DT);
        assert!(clock.is_step(0.0));
        assert!(clock.is_step(0.025));
        // Two seconds of silence, then 40 Hz again: one step per message, not 80 catch-up steps.
        let got = steps(&mut clock, (0..10).map(|k| 2.0 + k as f64 * DT));
        assert_eq!(got.len(), 10);
        // A repeated stamp is not a second step.
        assert!(!clock.is_step(2.0 + 9.0 * DT));
    }

    #[test]
    fn restart_makes_the_next_message_a_step() {
        let mut clock = ControlClock::new(DT);
        assert!(clock.is_step(1.0));
        assert!(!clock.is_step(1.005));
        clock.restart();
        assert!(clock.is_step(1.006));
    }
}
