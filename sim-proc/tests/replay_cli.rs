//! `sim-proc replay` end to end: an action file in, a JSON Lines record out, on both backends; bad input is an
//! error naming what is wrong.

use std::path::PathBuf;
use std::process::Command;

fn sim_proc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sim-proc"))
}

/// A scratch directory under the target dir, unique per test.
fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("replay_cli_{name}_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn read_record(path: &PathBuf) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn replay_records_one_line_per_step_on_both_backends() {
    let dir = scratch("both");
    let actions = dir.join("actions.csv");
    let mut text = String::new();
    for k in 0..120 {
        text.push_str(if k < 60 { "0.6,0\n" } else { "0.6,0.5\n" });
    }
    std::fs::write(&actions, text).unwrap();
    let mut finals = Vec::new();
    for backend in ["rapier", "kinematic"] {
        let record = dir.join(format!("{backend}.jsonl"));
        let status = sim_proc()
            .args([
                "replay",
                "--backend",
                backend,
                "--goal",
                "1,-0.5",
                "--actions",
            ])
            .arg(&actions)
            .arg("--record")
            .arg(&record)
            .status()
            .unwrap();
        assert!(status.success(), "{backend}");
        let lines = read_record(&record);
        assert_eq!(
            lines.len(),
            121,
            "{backend}: reset state plus one line per action"
        );
        assert_eq!(lines[0]["t"], 0);
        assert!(lines[0]["action"].is_null());
        assert_eq!(lines[120]["t"], 120);
        assert_eq!(lines[120]["action"][1].as_f64().unwrap(), 0.5);
        assert_eq!(lines[120]["goal"][1].as_f64().unwrap(), -0.5);
        for key in [
            "x",
            "y",
            "yaw",
            "vx",
            "vy",
            "yaw_rate",
            "wheel_speed",
            "steer",
            "distance",
            "reward",
        ] {
            assert!(!lines[120][key].is_null(), "{backend}: {key}");
        }
        finals.push([
            lines[120]["x"].as_f64().unwrap(),
            lines[120]["y"].as_f64().unwrap(),
        ]);
    }
    // Same maneuver, two models: they end close to each other and well away from the start.
    let gap = (finals[0][0] - finals[1][0]).hypot(finals[0][1] - finals[1][1]);
    assert!(finals[1][0] > 0.5 && gap < 0.1, "{finals:?}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn a_bad_action_line_is_named_by_number() {
    let dir = scratch("bad");
    let actions = dir.join("actions.csv");
    std::fs::write(&actions, "1,0\n0.5,0.5\n2,0\n").unwrap();
    let output = sim_proc()
        .args(["replay", "--backend", "kinematic", "--actions"])
        .arg(&actions)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("line 3") && stderr.contains("outside [-1, 1]"),
        "{stderr}"
    );
    std::fs::remove_dir_all(dir).ok();
}
