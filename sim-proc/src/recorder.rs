//! Episode recording as JSON Lines: one object per step, starting with the state after reset (t = 0), so any
//! run mode that takes `--record FILE` writes the same format and tools can plot or compare runs.
//!
//! Keys: `t`, centre pose and velocity in the episode's world frame (`x`, `y`, `yaw`, `vx`, `vy`, `yaw_rate`),
//! joint states in wheel order [FL, FR, RL, RR] (`wheel_speed`, `steer`, `steer_rate`), the `action` applied at
//! that step (null at t = 0), the `command` (omega_c, phi_c) it became, the `goal` [x, y], the `distance` to it
//! and the `reward` (null at t = 0). Pool runs add `env` and `episode`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use serde::Serialize;
use shared::env::StepOutcome;
use shared::robot::{CentreCommand, RobotState};

/// One line of a record.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepRecord {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub env: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub episode: Option<u64>,
    pub t: u32,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub vx: f64,
    pub vy: f64,
    pub yaw_rate: f64,
    pub wheel_speed: [f64; 4],
    pub steer: [f64; 4],
    pub steer_rate: [f64; 4],
    pub action: Option<[f32; 2]>,
    /// [omega_c, phi_c] after clipping, scaling and rate limiting.
    pub command: [f64; 2],
    pub goal: [f64; 2],
    pub distance: f64,
    pub reward: Option<f32>,
}

impl StepRecord {
    /// A record of `state` (already in the episode's frame) at step `t`.
    pub fn new(
        t: u32,
        state: &RobotState,
        action: Option<[f32; 2]>,
        command: CentreCommand,
        goal: [f64; 2],
        distance: f64,
        reward: Option<f32>,
    ) -> Self {
        Self {
            env: None,
            episode: None,
            t,
            x: state.x,
            y: state.y,
            yaw: state.yaw,
            vx: state.vx,
            vy: state.vy,
            yaw_rate: state.yaw_rate,
            wheel_speed: state.wheel_speed,
            steer: state.steer,
            steer_rate: state.steer_rate,
            action,
            command: [command.omega_c, command.phi_c],
            goal,
            distance,
            reward,
        }
    }

    /// The record of one env step: `state` in the episode's frame after the step, the `action` given and what
    /// the env made of it.
    pub fn of_step(state: &RobotState, action: [f32; 2], outcome: &StepOutcome) -> Self {
        Self::new(
            outcome.episode.steps,
            state,
            Some(action),
            outcome.command,
            outcome.episode.goal,
            outcome.distance,
            Some(outcome.reward),
        )
    }

    /// Tags the record with the env and episode it belongs to.
    pub fn in_pool(mut self, env: usize, episode: u64) -> Self {
        self.env = Some(env);
        self.episode = Some(episode);
        self
    }
}

/// Writes records as JSON Lines to a file or any writer.
pub struct Recorder<W: Write> {
    out: W,
    lines: u64,
}

impl Recorder<BufWriter<File>> {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let file = File::create(path).map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("cannot create record {}: {e}", path.display()),
            )
        })?;
        Ok(Self::new(BufWriter::new(file)))
    }
}

impl<W: Write> Recorder<W> {
    pub fn new(out: W) -> Self {
        Self { out, lines: 0 }
    }

    pub fn write(&mut self, record: &StepRecord) -> std::io::Result<()> {
        serde_json::to_writer(&mut self.out, record)?;
        self.out.write_all(b"\n")?;
        self.lines += 1;
        Ok(())
    }

    /// Lines written so far.
    pub fn lines(&self) -> u64 {
        self.lines
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_are_one_json_object_per_line_with_null_action_at_reset() {
        let mut recorder = Recorder::new(Vec::new());
        let state = RobotState {
            x: 0.5,
            steer: [0.1, 0.2, -0.1, -0.2],
            ..RobotState::default()
        };
        recorder
            .write(&StepRecord::new(
                0,
                &RobotState::default(),
                None,
                CentreCommand::default(),
                [1.0, 2.0],
                2.2,
                None,
            ))
            .unwrap();
        let cmd = CentreCommand {
            omega_c: 0.1,
            phi_c: 0.0,
        };
        recorder
            .write(
                &StepRecord::new(
                    1,
                    &state,
                    Some([1.0, -0.5]),
                    cmd,
                    [1.0, 2.0],
                    2.1,
                    Some(-2.1),
                )
                .in_pool(3, 7),
            )
            .unwrap();
        assert_eq!(recorder.lines(), 2);
        let text = String::from_utf8(recorder.finish().unwrap()).unwrap();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert!(lines[0]["action"].is_null() && lines[0]["reward"].is_null());
        assert!(lines[0].get("env").is_none());
        assert_eq!(lines[1]["t"], 1);
        assert_eq!(lines[1]["x"], 0.5);
        assert_eq!(lines[1]["steer"][3], -0.2);
        assert_eq!(lines[1]["action"][1], -0.5);
        assert_eq!(lines[1]["goal"][1], 2.0);
        assert_eq!(lines[1]["env"], 3);
        assert_eq!(lines[1]["episode"], 7);
        for key in [
            "y",
            "yaw",
            "vx",
            "vy",
            "yaw_rate",
            "wheel_speed",
            "distance",
            "reward",
        ] {
            assert!(lines[1].get(key).is_some(), "missing {key}");
        }
    }
}
