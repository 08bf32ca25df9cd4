//! The 40 Hz control clock, taken from the robot's own clock: the stamps of its odometry.
//!
//! A control step happens on the first odometry message whose stamp reaches the next slot of a grid of period
//! robot.dt; the grid advances by one period per step, so a robot publishing faster than 40 Hz (50 Hz, 100 Hz)
//! still gets 40 steps per second of its time on average, and one publishing at exactly 40 Hz gets every message.
//! A gap longer than a period (a paused simulation, a lost message) restarts the grid at the next message instead
//! of firing a burst of late steps. Pacing by the robot's stamps works the same for a real robot and for a
//! simulated one running on `/clock` time.
//!
//! A clock that jumps (a stamp earlier than the last one, as when a simulator's `/clock` restarts or the robot's
//! clock is set back; or stamps that advance much further than the bridge's own monotonic clock did) restarts
//! the grid at that message, which is a step, and is reported as a [`Pace::StepAfterJump`] for the log: without
//! the restart a jump back of 10 s would hold every step for 10 s of the robot's time.

/// Decides which odometry stamps are control steps.
#[derive(Clone, Debug)]
pub struct ControlClock {
    period: f64,
    /// Stamp (s, robot clock) of the next slot; None before the first message.
    next_slot: Option<f64>,
    /// The last message's stamp (s, robot clock) and arrival (s, the bridge's monotonic clock).
    last: Option<(f64, f64)>,
}

/// What one odometry message is to the control loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// Not a step: its slot has not come yet.
    Wait,
    Step,
    /// A step on a grid restarted because the robot's clock jumped by `jump` seconds (negative: back).
    StepAfterJump { jump: f64 },
}

impl Pace {
    pub fn is_step(self) -> bool {
        !matches!(self, Pace::Wait)
    }
}

/// Messages this much (in periods) before their slot still take it, for the jitter of the robot's stamps.
const SLOT_TOLERANCE: f64 = 0.1;
/// Stamps that advance this much (s) further than the bridge's own clock between two messages are a jump
/// forward, not a simulation running faster than real time (which gains a fraction of a period per message).
const FORWARD_JUMP_S: f64 = 1.0;

impl ControlClock {
    pub fn new(period: f64) -> Self {
        Self {
            period,
            next_slot: None,
            last: None,
        }
    }

    /// Forgets the grid: the next message is a step (a new goal starts at once).
    pub fn restart(&mut self) {
        self.next_slot = None;
    }

    /// What the message stamped `stamp` (s, robot clock) that arrived at `arrival` (s, monotonic) is.
    pub fn pace(&mut self, stamp: f64, arrival: f64) -> Pace {
        let jump = self.jump(stamp, arrival);
        self.last = Some((stamp, arrival));
        if let Some(jump) = jump {
            self.next_slot = Some(stamp + self.period);
            return Pace::StepAfterJump { jump };
        }
        let tolerance = SLOT_TOLERANCE * self.period;
        match self.next_slot {
            Some(slot) if stamp + tolerance < slot => Pace::Wait,
            Some(slot) if stamp < slot + self.period => {
                self.next_slot = Some(slot + self.period);
                Pace::Step
            }
            // First message, or a gap of more than one period: restart the grid here.
            _ => {
                self.next_slot = Some(stamp + self.period);
                Pace::Step
            }
        }
    }

    /// How far the robot's clock jumped since the last message, if it did: how much further it went than the
    /// bridge's clock (negative: back).
    fn jump(&self, stamp: f64, arrival: f64) -> Option<f64> {
        let (last_stamp, last_arrival) = self.last?;
        let advanced = stamp - last_stamp;
        let jump = advanced - (arrival - last_arrival);
        (advanced < -SLOT_TOLERANCE * self.period || jump > FORWARD_JUMP_S).then_some(jump)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.025;

    /// Stamps that arrive at the moment they carry (a robot whose clock runs with the bridge's).
    fn steps(clock: &mut ControlClock, stamps: impl Iterator<Item = f64>) -> Vec<f64> {
        stamps.filter(|&t| clock.pace(t, t).is_step()).collect()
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
        assert!(clock.pace(0.0, 0.0).is_step());
        assert!(clock.pace(0.025, 0.025).is_step());
        // Two seconds of silence, then 40 Hz again: one step per message, not 80 catch-up steps.
        let got = steps(&mut clock, (0..10).map(|k| 2.0 + k as f64 * DT));
        assert_eq!(got.len(), 10);
        // A repeated stamp is not a second step.
        assert!(!clock.pace(2.0 + 9.0 * DT, 2.0 + 9.0 * DT).is_step());
    }

    #[test]
    fn a_clock_set_back_restarts_the_grid_with_a_jump() {
        let mut clock = ControlClock::new(DT);
        for k in 0..40 {
            assert!(clock.pace(20.0 + k as f64 * DT, k as f64 * DT).is_step());
        }
        // The robot's clock goes back 10 s while the messages keep coming at 40 Hz.
        let pace = clock.pace(10.0 + 40.0 * DT, 40.0 * DT);
        match pace {
            Pace::StepAfterJump { jump } => assert!((jump + 10.0).abs() < 1e-9, "{jump}"),
            other => panic!("{other:?}"),
        }
        // Then every message is a step again, not one in 10 s.
        let got = (41..80)
            .filter(|&k| clock.pace(10.0 + k as f64 * DT, k as f64 * DT) == Pace::Step)
            .count();
        assert_eq!(got, 39);
    }

    #[test]
    fn a_clock_set_forward_is_a_jump_but_a_pause_or_a_fast_simulation_is_not() {
        let mut clock = ControlClock::new(DT);
        assert_eq!(clock.pace(0.0, 0.0), Pace::Step);
        assert_eq!(clock.pace(DT, DT), Pace::Step);
        match clock.pace(10.0 + 2.0 * DT, 2.0 * DT) {
            Pace::StepAfterJump { jump } => assert!((jump - 10.0).abs() < 1e-9, "{jump}"),
            other => panic!("{other:?}"),
        }
        // A robot silent for 5 s of both clocks (a pause) restarts the grid without a jump.
        assert_eq!(clock.pace(15.0, 5.0), Pace::Step);
        // A simulation at 4x real time: stamps gain 3/4 of a period per message on the bridge's clock.
        let mut fast = ControlClock::new(DT);
        let jumps = (0..400)
            .map(|k| fast.pace(k as f64 * DT, k as f64 * DT / 4.0))
            .filter(|p| matches!(p, Pace::StepAfterJump { .. }))
            .count();
        assert_eq!(jumps, 0);
    }

    #[test]
    fn restart_makes_the_next_message_a_step() {
        let mut clock = ControlClock::new(DT);
        assert!(clock.pace(1.0, 1.0).is_step());
        assert!(!clock.pace(1.005, 1.005).is_step());
        clock.restart();
        assert!(clock.pace(1.006, 1.006).is_step());
    }
}
