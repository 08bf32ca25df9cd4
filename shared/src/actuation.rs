//! The actuators between the action pipeline and the plant: ideal by default, or with the faults a real
//! robot's actuation has (`docs/pose.md`), fixed or drawn anew for every episode.
//!
//! The same authors' pose-control policy reached 100 % of poses in PyBullet and 25 % in Gazebo under strict
//! criteria: it did not survive another simulator's actuation. This module puts those differences into the
//! project's own simulation, on both backends, so a policy can be measured under them (the robustness table)
//! and trained over them (`actuation.randomise`). Each acts on the centre command that the action pipeline
//! produced, before the double-Ackermann mapping:
//!
//! - command delay: the plant receives the command of `command_delay` control steps ago (zero before);
//! - steering-servo lag: phi_c follows its command through a first-order lag of time constant `servo_lag` (s);
//! - steering offset: `steering_offset` (rad) is added to phi_c, as a misaligned servo would;
//! - wheel-speed gain: omega_c is multiplied by `wheel_speed_gain`, as a wrong encoder scale would.
//!
//! The pipeline's rate limits and the observation are untouched: the policy still sees the joint states the
//! plant reports, so a lag or an offset is observable, as it is on the robot.

use std::collections::VecDeque;

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::error::Error;
use crate::robot::CentreCommand;
use crate::task::unit_interval;

/// `[actuation]`: the actuators' faults, and whether training draws them per episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActuationConfig {
    /// Time constant of the steering servos' first-order lag (s); 0: none.
    pub servo_lag: f64,
    /// Control steps between a command and the plant receiving it.
    pub command_delay: u32,
    /// Added to the centre steering angle (rad).
    pub steering_offset: f64,
    /// Factor on the centre wheel speed.
    pub wheel_speed_gain: f64,
    /// Draw every fault anew for each episode, uniformly in the ranges below (training; off by default). The
    /// fixed values above are then ignored.
    pub randomise: bool,
    /// The share of the run (of `learner.total_steps`) after which `randomise` starts: episodes that begin
    /// before it have the fixed faults above (ideal actuators by default), so a policy first learns the task,
    /// then to do it under faults. 0: from the first episode.
    pub randomise_from: f64,
    pub servo_lag_range: [f64; 2],
    pub command_delay_range: [u32; 2],
    pub steering_offset_range: [f64; 2],
    pub wheel_speed_gain_range: [f64; 2],
}

impl Default for ActuationConfig {
    fn default() -> Self {
        Self {
            servo_lag: 0.0,
            command_delay: 0,
            steering_offset: 0.0,
            wheel_speed_gain: 1.0,
            randomise: false,
            randomise_from: 0.0,
            servo_lag_range: [0.0, 0.3],
            command_delay_range: [0, 3],
            steering_offset_range: [-0.02, 0.02],
            wheel_speed_gain_range: [0.9, 1.1],
        }
    }
}

/// The longest command delay accepted (control steps): a second at 40 Hz.
pub const MAX_COMMAND_DELAY: u32 = 40;

impl ActuationConfig {
    /// The run's env step from which episodes draw faults, in a run of `total_steps`.
    pub fn randomise_from_step(&self, total_steps: u64) -> u64 {
        (self.randomise_from * total_steps as f64).ceil() as u64
    }

    /// Checks every value, naming the key.
    pub fn validate(&self) -> Result<(), Error> {
        let check = |key: &str, ok: bool, allowed: &str| {
            if ok {
                Ok(())
            } else {
                Err(Error::config(format!("actuation.{key}"), format!("must be {allowed}")))
            }
        };
        let in_range = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
        check("servo_lag", in_range(self.servo_lag, 0.0, 10.0), "in [0, 10] s")?;
        check("command_delay", self.command_delay <= MAX_COMMAND_DELAY, "at most 40 steps")?;
        check("steering_offset", in_range(self.steering_offset, -0.5, 0.5), "in [-0.5, 0.5] rad")?;
        check("wheel_speed_gain", in_range(self.wheel_speed_gain, 0.1, 10.0), "in [0.1, 10]")?;
        check(
            "randomise_from",
            self.randomise_from.is_finite() && (0.0..1.0).contains(&self.randomise_from),
            "in [0, 1): the share of learner.total_steps after which faults are drawn",
        )?;
        let ordered = |r: [f64; 2], lo: f64, hi: f64| in_range(r[0], lo, hi) && in_range(r[1], r[0], hi);
        check("servo_lag_range", ordered(self.servo_lag_range, 0.0, 10.0), "[low, high] within [0, 10] s")?;
        check(
            "command_delay_range",
            self.command_delay_range[0] <= self.command_delay_range[1]
                && self.command_delay_range[1] <= MAX_COMMAND_DELAY,
            "[low, high] within [0, 40] steps",
        )?;
        check(
            "steering_offset_range",
            ordered(self.steering_offset_range, -0.5, 0.5),
            "[low, high] within [-0.5, 0.5] rad",
        )?;
        check(
            "wheel_speed_gain_range",
            ordered(self.wheel_speed_gain_range, 0.1, 10.0),
            "[low, high] within [0.1, 10]",
        )
    }
}

/// The faults in force for one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Faults {
    pub servo_lag: f64,
    pub command_delay: u32,
    pub steering_offset: f64,
    pub wheel_speed_gain: f64,
}

impl Faults {
    /// No fault: the plant receives every command as it is.
    pub const IDEAL: Faults = Faults {
        servo_lag: 0.0,
        command_delay: 0,
        steering_offset: 0.0,
        wheel_speed_gain: 1.0,
    };

    fn fixed(c: &ActuationConfig) -> Self {
        Self {
            servo_lag: c.servo_lag,
            command_delay: c.command_delay,
            steering_offset: c.steering_offset,
            wheel_speed_gain: c.wheel_speed_gain,
        }
    }
}

/// The actuators of one env: the faults, the commands in flight and the lagged steering.
#[derive(Clone, Debug)]
pub struct Actuation {
    config: ActuationConfig,
    faults: Faults,
    /// Seeded from the env's seed, so a randomised run draws the same faults each time.
    rng: ChaCha8Rng,
    /// The run's env steps from which episodes draw faults (`randomise_from` of the run's length), and the
    /// run's env steps so far, as the simulator last said.
    randomise_from_step: u64,
    run_env_steps: u64,
    in_flight: VecDeque<CentreCommand>,
    /// The lagged centre steering angle (before the offset).
    phi_c: f64,
    dt: f64,
}

impl Actuation {
    /// The actuators of `config` for an env of control period `dt` (s) drawing goals from `seed`, in a run of
    /// `total_steps` env steps (which `randomise_from` is a share of).
    pub fn new(config: &ActuationConfig, dt: f64, seed: u64, total_steps: u64) -> Self {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        // Another stream than the goals' (which use the bare seed).
        key[8..16].copy_from_slice(b"actuate!");
        let mut actuation = Self {
            config: config.clone(),
            faults: Faults::fixed(config),
            rng: ChaCha8Rng::from_seed(key),
            randomise_from_step: config.randomise_from_step(total_steps),
            run_env_steps: 0,
            in_flight: VecDeque::new(),
            phi_c: 0.0,
            dt,
        };
        actuation.rest();
        actuation
    }

    pub fn faults(&self) -> Faults {
        self.faults
    }

    /// The run's env steps so far (all envs of all simulators), for `randomise_from`.
    pub fn set_run_env_steps(&mut self, steps: u64) {
        self.run_env_steps = steps;
    }

    /// A new episode: with `randomise`, and once the run is past `randomise_from`, new faults.
    pub fn begin_episode(&mut self) {
        if self.config.randomise && self.run_env_steps >= self.randomise_from_step {
            let c = &self.config;
            let mut uniform = |r: [f64; 2]| r[0] + (r[1] - r[0]) * unit_interval(self.rng.next_u64());
            let servo_lag = uniform(c.servo_lag_range);
            let steering_offset = uniform(c.steering_offset_range);
            let wheel_speed_gain = uniform(c.wheel_speed_gain_range);
            let [lo, hi] = c.command_delay_range;
            let command_delay = lo + (self.rng.next_u64() % (hi - lo + 1) as u64) as u32;
            self.faults = Faults {
                servo_lag,
                command_delay,
                steering_offset,
                wheel_speed_gain,
            };
            self.resize_delay();
        }
    }

    /// The robot at rest: nothing in flight, steering straight.
    pub fn rest(&mut self) {
        self.in_flight.clear();
        self.resize_delay();
        self.phi_c = 0.0;
    }

    fn resize_delay(&mut self) {
        let n = self.faults.command_delay as usize;
        while self.in_flight.len() > n {
            self.in_flight.pop_front();
        }
        while self.in_flight.len() < n {
            self.in_flight.push_front(CentreCommand::default());
        }
    }

    /// The command the plant receives in this control step for the pipeline's `command`.
    pub fn apply(&mut self, command: CentreCommand) -> CentreCommand {
        self.in_flight.push_back(command);
        let due = self.in_flight.pop_front().expect("a command was just queued");
        let f = self.faults;
        // Exact discretisation of the first-order lag over one control period.
        let follow = if f.servo_lag > 0.0 {
            1.0 - (-self.dt / f.servo_lag).exp()
        } else {
            1.0
        };
        self.phi_c += follow * (due.phi_c - self.phi_c);
        CentreCommand {
            omega_c: f.wheel_speed_gain * due.omega_c,
            phi_c: self.phi_c + f.steering_offset,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(omega_c: f64, phi_c: f64) -> CentreCommand {
        CentreCommand { omega_c, phi_c }
    }

    #[test]
    fn ideal_actuators_pass_every_command_through() {
        let mut a = Actuation::new(&ActuationConfig::default(), 0.025, 1, 1000);
        for c in [cmd(1.0, 0.2), cmd(-3.0, -0.3), cmd(0.0, 0.0)] {
            assert_eq!(a.apply(c), c);
        }
    }

    #[test]
    fn a_delay_holds_commands_for_its_steps_and_starts_from_zero() {
        let config = ActuationConfig { command_delay: 2, ..Default::default() };
        let mut a = Actuation::new(&config, 0.025, 1, 1000);
        let out: Vec<f64> = (1..=5).map(|k| a.apply(cmd(k as f64, 0.0)).omega_c).collect();
        assert_eq!(out, vec![0.0, 0.0, 1.0, 2.0, 3.0]);
        a.rest();
        assert_eq!(a.apply(cmd(9.0, 0.0)).omega_c, 0.0, "rest forgets the commands in flight");
    }

    #[test]
    fn the_lag_reaches_63_percent_after_one_time_constant_and_offset_and_gain_apply() {
        let config = ActuationConfig {
            servo_lag: 0.1,
            steering_offset: 0.02,
            wheel_speed_gain: 0.9,
            ..Default::default()
        };
        let mut a = Actuation::new(&config, 0.025, 1, 1000);
        let mut last = cmd(0.0, 0.0);
        for _ in 0..4 {
            last = a.apply(cmd(2.0, 0.3));
        }
        // Four steps of 25 ms = one time constant: 1 - 1/e of the way.
        let reached = (last.phi_c - 0.02) / 0.3;
        assert!((reached - (1.0 - (-1f64).exp())).abs() < 1e-12, "{reached}");
        assert!((last.omega_c - 1.8).abs() < 1e-12);
    }

    #[test]
    fn randomised_faults_stay_in_their_ranges_and_repeat_with_the_seed() {
        let config = ActuationConfig { randomise: true, ..Default::default() };
        let draw = |seed| {
            let mut a = Actuation::new(&config, 0.025, seed, 1000);
            (0..200)
                .map(|_| {
                    a.begin_episode();
                    a.faults()
                })
                .collect::<Vec<_>>()
        };
        let faults = draw(7);
        assert_eq!(faults, draw(7));
        assert_ne!(faults, draw(8));
        for f in &faults {
            assert!((0.0..=0.3).contains(&f.servo_lag));
            assert!(f.command_delay <= 3);
            assert!(f.steering_offset.abs() <= 0.02);
            assert!((0.9..=1.1).contains(&f.wheel_speed_gain));
        }
        for delay in 0..=3 {
            assert!(faults.iter().any(|f| f.command_delay == delay), "delay {delay} drawn");
        }
    }

    #[test]
    fn faults_start_once_the_run_is_past_randomise_from() {
        let config = ActuationConfig { randomise: true, randomise_from: 0.75, ..Default::default() };
        let mut a = Actuation::new(&config, 0.025, 3, 1000);
        a.set_run_env_steps(749);
        a.begin_episode();
        assert_eq!(a.faults(), Faults::IDEAL, "before 750 of 1000 steps: ideal actuators");
        a.set_run_env_steps(750);
        a.begin_episode();
        assert_ne!(a.faults(), Faults::IDEAL, "from 750 on: drawn");
    }

    #[test]
    fn bad_values_name_their_key() {
        for (config, key) in [
            (ActuationConfig { servo_lag: -0.1, ..Default::default() }, "actuation.servo_lag"),
            (ActuationConfig { command_delay: 41, ..Default::default() }, "actuation.command_delay"),
            (ActuationConfig { wheel_speed_gain: f64::NAN, ..Default::default() }, "actuation.wheel_speed_gain"),
            (
                ActuationConfig { steering_offset_range: [0.1, -0.1], ..Default::default() },
                "actuation.steering_offset_range",
            ),
            (ActuationConfig { command_delay_range: [3, 1], ..Default::default() }, "actuation.command_delay_range"),
            (ActuationConfig { randomise_from: 1.0, ..Default::default() }, "actuation.randomise_from"),
        ] {
            let e = config.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
        ActuationConfig::default().validate().unwrap();
    }
}
