//! The Python helpers of `scripts/` hold the arithmetic of their reports (a benchmark's times, which snapshot
//! met a target); their doctests pin it down. Every script with a `>>>` example runs under `python3 -m doctest`,
//! which takes well under a second and needs nothing but the interpreter.

use std::path::Path;
use std::process::Command;

#[test]
fn the_examples_in_the_python_scripts_hold() {
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts");
    let mut checked = Vec::new();
    for entry in std::fs::read_dir(&scripts).expect("scripts/ is readable") {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "py")
            && std::fs::read_to_string(&path).unwrap().contains(">>> ")
        {
            let out = Command::new("python3")
                .args(["-m", "doctest"])
                .arg(&path)
                .output()
                .expect("run python3 -m doctest");
            assert!(
                out.status.success(),
                "doctests of {} failed:\n{}{}",
                path.display(),
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
            checked.push(path.file_name().unwrap().to_string_lossy().into_owned());
        }
    }
    assert!(
        checked.iter().any(|n| n == "time_to_policy.py"),
        "time_to_policy.py's doctests were not found: {checked:?}"
    );
}
