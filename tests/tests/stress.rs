//! `scripts/stress.sh` bounded to half a minute: two sims of four envs, the actor and the learner free-running,
//! one sim and one actor SIGKILLed and restarted, one process SIGSTOPped then continued, and the learner
//! interrupted (SIGINT) and resumed from its checkpoint, at seeded moments; the script's report must find every
//! invariant kept (no duplicates, transitions lost only at a kill, an exact resume, no torn weights, bounded
//! memory, clean exits).
//! The full ten-minute run and its figures are in the README.

use std::path::Path;
use std::process::Command;

use pipeline_tests::workspace_binary;

#[test]
fn half_a_minute_of_stress_with_kills_keeps_every_invariant() {
    let report_binary = workspace_binary("stress-report");
    let bin_dir = report_binary.parent().expect("target/<profile>");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/stress.sh");
    let run_dir = std::env::temp_dir().join(format!("mnv-stress-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run_dir);
    let out = Command::new("bash")
        .arg(&script)
        .args(["--minutes", "0.5", "--sims", "2", "--envs-per-sim", "4"])
        .arg("--bin-dir")
        .arg(bin_dir)
        .arg("--run-dir")
        .arg(&run_dir)
        .output()
        .expect("run scripts/stress.sh");
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "stress.sh failed:\n{text}");
    assert!(text.contains("stress: PASS"), "{text}");
    // The kills happened and every process was replaced.
    let kills = std::fs::read_to_string(run_dir.join("kills.tsv")).unwrap();
    assert!(
        kills.contains("\tsim-") && kills.contains("\tactor-"),
        "a sim and the actor must have been killed: {kills}"
    );
    let faults = std::fs::read_to_string(run_dir.join("faults.tsv")).unwrap();
    assert!(
        faults.contains("\tstop ") && faults.contains("\tinterrupt and resume"),
        "a stop and a learner resume must have happened: {faults}"
    );
    assert!(
        text.contains("learner: 2 processes (1 interrupted and resumed)"),
        "{text}"
    );
    let all = text
        .lines()
        .find(|l| l.starts_with("| all |"))
        .unwrap_or_else(|| panic!("no totals row in the report:\n{text}"));
    let cells: Vec<&str> = all.split('|').map(str::trim).collect();
    let stored: u64 = cells[5].parse().unwrap();
    assert!(stored > 1000, "too little went through: {all}");
    assert_eq!(cells[8], "0", "duplicates: {all}");
    let _ = std::fs::remove_dir_all(&run_dir);
}
