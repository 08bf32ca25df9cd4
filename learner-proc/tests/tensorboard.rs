//! The TensorBoard event files, read back with TensorBoard's own Python reader (`pip install tensorboard`):
//! the writer's records, a resumed session's, and the curves of a short in-process training run.
//! (`tests/tests/pipeline_processes.rs` reads those of a run through the three processes.)

use std::path::PathBuf;
use std::process::Command;

use learner_proc::tensorboard::{EventWriter, FILE_VERSION};
use pipeline_tests::tfevents::{TAGS, points, read_back};

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mnv-tb-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn the_writers_events_read_back_in_tensorboard() {
    let dir = temp_dir("writer");
    let mut w = EventWriter::create(&dir, 0);
    for (step, loss) in [(100u64, 0.1), (200, -2.5), (300, 1e6)] {
        w.scalars(
            step,
            &[
                ("train/critic_loss", loss),
                ("rollout/success_rate", step as f64 / 1e3),
            ],
        );
    }
    assert!(w.is_ok());
    drop(w);

    let read = read_back(&dir);
    assert_eq!(read["file_version"].as_f64(), Some(2.0), "{read}");
    let files = read["files"].as_array().unwrap();
    assert_eq!(files.len(), 1, "{read}");
    assert_eq!(files[0]["file_version"], FILE_VERSION);
    assert_eq!(
        files[0]["records"], 5,
        "version, session start, three points"
    );
    assert_eq!(files[0]["session_starts"], serde_json::json!([1]));
    let mut tags: Vec<&String> = read["scalars"].as_object().unwrap().keys().collect();
    tags.sort();
    assert_eq!(tags, ["rollout/success_rate", "train/critic_loss"]);
    assert_eq!(
        points(&read, "train/critic_loss"),
        [(100, 0.1f32), (200, -2.5), (300, 1e6)]
    );
    assert_eq!(
        points(&read, "rollout/success_rate"),
        [(100, 0.1f32), (200, 0.2), (300, 0.3)]
    );

    // A session resumed from a checkpoint at step 200: what its predecessor wrote after it is dropped, and
    // the curve goes on from there.
    let mut resumed = EventWriter::create(&dir, 200);
    resumed.scalars(250, &[("train/critic_loss", 7.0)]);
    resumed.scalars(300, &[("train/critic_loss", 8.0)]);
    drop(resumed);
    let read = read_back(&dir);
    let records: u64 = read["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["records"].as_u64().unwrap())
        .sum();
    assert_eq!(records, 9, "{read}");
    assert_eq!(
        points(&read, "train/critic_loss"),
        [(100, 0.1f32), (200, -2.5), (250, 7.0), (300, 8.0)]
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_in_process_run_writes_every_curve_against_env_steps() {
    let dir = temp_dir("loop");
    let config = dir.join("tiny.toml");
    let total = 1500u64;
    std::fs::write(
        &config,
        format!(
            "[physics]\nbackend = \"kinematic\"\n[task]\nmax_episode_steps = 100\n\
             [learner]\ntotal_steps = {total}\nlearning_starts = 200\nbatch_size = 32\nbuffer_size = 10000\n\
             [learner.crossq]\nactor_width = 16\ncritic_width = 256\n"
        ),
    )
    .unwrap();
    let run_dir = dir.join("run");
    let out = Command::new(env!("CARGO_BIN_EXE_learner-proc"))
        .args([
            "train",
            "--in-process",
            "--progress-interval-s",
            "0.2",
            "--config",
        ])
        .arg(&config)
        .arg("--run-dir")
        .arg(&run_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "learner-proc train --in-process failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    let read = read_back(&run_dir);
    assert_eq!(read["files"].as_array().unwrap().len(), 1, "{read}");
    for tag in TAGS {
        let p = points(&read, tag);
        assert!(
            p.windows(2).all(|w| w[0].0 < w[1].0),
            "{tag}: steps must rise: {p:?}"
        );
        assert_eq!(
            p.last().unwrap().0,
            total,
            "{tag}: the last point is the run's end: {p:?}"
        );
        assert!(p.iter().all(|v| v.1.is_finite()), "{tag}: {p:?}");
    }
    let last = |tag: &str| points(&read, tag).last().unwrap().1;
    assert!((0.0..=1.0).contains(&last("rollout/success_rate")));
    assert!((1.0..=100.0).contains(&last("rollout/ep_len_mean")));
    assert!(last("rollout/final_distance") >= 0.0);
    assert!(last("train/ent_coef") > 0.0);
    assert!(last("train/critic_loss") > 0.0);
    assert!(
        points(&read, "time/env_steps_per_s")
            .iter()
            .all(|p| p.1 > 0.0)
    );
    assert!(
        points(&read, "time/updates_per_s")
            .iter()
            .any(|p| p.1 > 0.0)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
