//! What a training run prints when its output is not a terminal: with `--progress auto` (and `bar`, whose bar
//! goes to a terminal if there is one, never to stderr) exactly the lines of a run without the flag, so the
//! logs of the scripts and whatever parses them do not change.

use std::path::PathBuf;
use std::process::{Command, Output};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "maneuvernet-progress-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A tiny in-process run, its stderr and stdout piped.
fn train(dir: &std::path::Path, progress: Option<&str>) -> Output {
    let config = dir.join("tiny.toml");
    std::fs::write(
        &config,
        "[physics]\nbackend = \"kinematic\"\n[task]\nmax_episode_steps = 100\n\
         [learner]\ntotal_steps = 1200\nlearning_starts = 200\nbatch_size = 32\nbuffer_size = 10000\n\
         [learner.crossq]\nactor_width = 16\ncritic_width = 256\n",
    )
    .unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_learner-proc"));
    cmd.args(["train", "--in-process", "--progress-interval-s", "0.1"])
        .arg("--config")
        .arg(&config)
        .arg("--run-dir")
        .arg(dir.join("run"));
    if let Some(mode) = progress {
        cmd.args(["--progress", mode]);
    }
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "learner-proc train --in-process {progress:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The lines with their figures replaced by `#`: what does not depend on the machine's speed.
fn shapes(text: &str) -> Vec<String> {
    text.lines()
        .map(|l| {
            let mut shape = String::new();
            let mut in_number = false;
            let chars: Vec<char> = l.chars().collect();
            for (i, &c) in chars.iter().enumerate() {
                let sign = c == '-' && chars.get(i + 1).is_some_and(|n| n.is_ascii_digit());
                if c.is_ascii_digit() || sign || (c == '.' && in_number) {
                    if !in_number {
                        shape.push('#');
                    }
                    in_number = true;
                } else {
                    // `ETA 3m05s`, `elapsed 1h02m`: units within a duration are figures too.
                    if !(in_number && matches!(c, 'h' | 'm' | 's')) {
                        in_number = false;
                        shape.push(c);
                    }
                }
            }
            shape
        })
        .collect()
}

#[test]
fn a_run_without_a_terminal_prints_the_lines_of_old() {
    let dir = temp_dir("lines");
    let plain = train(&dir, None);
    let stderr = String::from_utf8(plain.stderr.clone()).unwrap();
    let lines = shapes(&stderr);
    assert!(!lines.is_empty(), "no progress line: {stderr:?}");
    for line in &lines {
        assert_eq!(
            line,
            "progress: env_steps #/# (#%) episodes # success_# # mean_return_# # | # env steps/s | elapsed # ETA #",
            "{stderr}"
        );
    }
    let stdout = String::from_utf8(plain.stdout.clone()).unwrap();
    assert!(
        stdout.starts_with("in-process loop: 1200 env steps, ") && stdout.lines().count() == 1,
        "{stdout}"
    );
    for mode in ["lines", "auto", "bar"] {
        let out = train(&temp_dir(mode), Some(mode));
        let err = String::from_utf8(out.stderr).unwrap();
        assert!(
            !err.contains('\r') && !err.contains('\x1b'),
            "--progress {mode}: a bar on stderr: {err:?}"
        );
        assert!(!err.is_empty(), "--progress {mode}: no progress line");
        assert!(
            shapes(&err).iter().all(|l| l == &lines[0]),
            "--progress {mode}: other lines than without the flag:\n{err}"
        );
        assert_eq!(
            shapes(&String::from_utf8(out.stdout).unwrap()),
            shapes(&stdout),
            "--progress {mode}: stdout"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
