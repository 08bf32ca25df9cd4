//! A reader that stops early (`sim-proc reward-grid ... | head`) ends the command quietly with exit 0, and a
//! full disk is still an error that names the cause.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

/// A grid of 160 000 rows: far more than a pipe holds, so the writer meets the closed pipe.
const GRID: [&str; 7] = ["reward-grid", "--reward", "hs", "--half-size", "2", "--step", "0.01"];

#[test]
fn a_closed_stdout_ends_the_command_quietly_with_exit_zero() {
    for command in [&GRID[..], &["study", "plan"][..]] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_sim-proc"))
            .args(command)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut first = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut first)
            .unwrap();
        assert!(!first.is_empty(), "{command:?} printed nothing");
        // The reader is gone: the rest of the output meets a closed pipe.
        let output = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{command:?}: {:?}, stderr {stderr}", output.status);
        assert!(stderr.is_empty(), "{command:?} said: {stderr}");
    }
}

#[test]
fn a_full_disk_is_an_error_naming_it() {
    let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else {
        return eprintln!("no /dev/full here: nothing to test");
    };
    let output = Command::new(env!("CARGO_BIN_EXE_sim-proc"))
        .args(GRID)
        .stdout(full)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("No space left on device"), "{stderr}");
}
