//! The evaluation protocol through real processes: `sim-proc eval` steps the kinematic env and asks
//! `actor-proc serve --classical` for every action over the run's observation / action services.
//! - the reports: eval.md's aggregates are exactly those recomputed from eval.json's goal records, each record
//!   carries what a reader needs, and the whole table equals the one of the same evaluation in process (so the
//!   controller behind iceoryx2 replans at each new goal just as the in-process runner's reset makes it);
//! - the classical controller reaches its goals (>= 99 % in setting i and at d_th 0.10 on the seen seed);
//! - an absent controller, one killed mid-run, or one that stops answering is an error naming it, within its
//!   deadline, not a hang;
//! - a controller argument of eval.sh or robustness.sh that names nothing usable is refused, saying what is wrong.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pipeline_tests::{Proc, assert_shm_clean, unique_run, workspace_binary};
use protocol::RunName;
use shared::classical::ClassicalController;
use shared::config::Config;
use shared::evaluation::{Setting, evaluate, from_json, markdown, protocol, recomputed};
use shared::robot::KinematicPlant;

/// Env steps per run of the protocol: about 20 goals each, a few seconds for all eleven runs.
const STEPS: u64 = 3000;
const EVAL_TIMEOUT: Duration = Duration::from_secs(60);
const EXIT: Duration = Duration::from_secs(10);

fn out_dir(run: &RunName) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("maneuvernet-{}", run.as_str()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn spawn_classical(run: &RunName) -> Proc {
    Proc::spawn(
        workspace_binary("actor-proc"),
        &["serve", "--run", run.as_str(), "--classical"],
    )
}

fn spawn_eval(run: &RunName, out: &Path, steps: u64, extra: &[&str]) -> Proc {
    let steps = format!("eval.steps_per_setting={steps}");
    let mut args = vec![
        "eval",
        "--run",
        run.as_str(),
        "--backend",
        "kinematic",
        "--controller",
        "classical",
        "--out",
        out.to_str().unwrap(),
        "--set",
        &steps,
    ];
    args.extend_from_slice(extra);
    Proc::spawn(workspace_binary("sim-proc"), &args)
}

#[test]
fn evaluation_through_the_processes_reports_exactly_its_records_and_the_classical_controller_succeeds()
 {
    let run = unique_run("eval");
    let out = out_dir(&run);
    let mut controller = spawn_classical(&run);
    let mut sim = spawn_eval(&run, &out, STEPS, &[]);
    let status = sim.wait_exit(EVAL_TIMEOUT);
    assert!(
        status.success(),
        "sim-proc eval: {status}\n{}\ncontroller:\n{}",
        sim.output(),
        controller.output()
    );
    controller.terminate();
    let status = controller.wait_exit(EXIT);
    assert!(
        status.success(),
        "controller: {status}\n{}",
        controller.output()
    );
    assert_shm_clean(&run);
    let sim_output = sim.output();
    assert!(
        sim_output.contains("progress: run 1/11 (i) seen seed 9527"),
        "progress lines name the run:\n{sim_output}"
    );

    let md = std::fs::read_to_string(out.join("eval.md")).expect("eval.md written");
    let json = std::fs::read_to_string(out.join("eval.json")).expect("eval.json written");
    let report = from_json(&json).unwrap();
    assert_eq!(report.runs.len(), 11, "every run of the protocol");
    assert_eq!(
        markdown(&recomputed(&report).unwrap()),
        md,
        "eval.md's aggregates are those recomputed from eval.json's records"
    );
    // One record per goal with what a reader needs, under these names.
    let raw: serde_json::Value = serde_json::from_str(&json).unwrap();
    let record = &raw["runs"][0]["records"][0];
    for key in [
        "seed",
        "setting",
        "start_pose",
        "goal",
        "success",
        "final_distance",
        "path_length",
        "straight_distance",
        "reeds_shepp_distance",
        "steps",
    ] {
        assert!(!record[key].is_null(), "record without {key}: {record}");
    }

    let rate = |setting: Setting, seed: u64, d_th: f64| {
        let r = report
            .runs
            .iter()
            .find(|r| r.run.setting == setting && r.run.seed == seed && r.run.d_th == d_th)
            .unwrap_or_else(|| panic!("no run {setting:?} seed {seed} d_th {d_th}"));
        assert!(r.summary.goals >= 15, "{:?}", r.summary);
        r.summary.success_rate
    };
    let seen = rate(Setting::Seen, 9527, 0.15);
    let precise = rate(Setting::Precision, 9527, 0.10);
    assert!(
        seen >= 0.99 && precise >= 0.99,
        "SR {seen} at 0.15 m, {precise} at 0.10 m\n{md}"
    );

    // The same evaluation in process gives the same table, to the last printed digit.
    let config = Config::load(None, &[format!("eval.steps_per_setting={STEPS}")]).unwrap();
    let mut classical = ClassicalController::from_config(&config).unwrap();
    let local = evaluate(
        "classical",
        &config,
        &protocol(&config),
        || Ok(KinematicPlant::new(config.robot)),
        &mut classical,
    )
    .unwrap();
    assert_eq!(markdown(&local), md, "through the processes = in process");

    let figures = std::fs::read_dir(out.join("figures")).unwrap().count();
    assert_eq!(figures, 11, "one trajectory figure per run");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn evaluation_without_a_controller_fails_naming_it_within_its_deadline() {
    let run = unique_run("eval-alone");
    let out = out_dir(&run);
    let started = Instant::now();
    let mut sim = spawn_eval(&run, &out, STEPS, &["--connect-timeout", "2"]);
    let status = sim.wait_exit(Duration::from_secs(30));
    let elapsed = started.elapsed();
    let output = sim.output();
    assert!(!status.success(), "{output}");
    assert!(
        output.contains("no controller attached") && output.contains("actor-proc serve"),
        "the error names what is missing and how to start it:\n{output}"
    );
    assert!(elapsed < Duration::from_secs(15), "took {elapsed:?}");
    assert!(
        !out.join("eval.json").exists(),
        "no report without a controller"
    );
    assert_shm_clean(&run);
}

#[test]
fn a_controller_killed_mid_evaluation_is_named_by_the_simulator() {
    let run = unique_run("eval-kill");
    let out = out_dir(&run);
    let mut controller = spawn_classical(&run);
    // Far more steps than the test waits for: the evaluation is under way when the controller dies.
    let mut sim = spawn_eval(&run, &out, 10_000_000, &["--settings", "i"]);
    sim.wait_for_line("controller attached", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    controller.kill();
    let killed = Instant::now();
    let status = sim.wait_exit(Duration::from_secs(30));
    let output = sim.output();
    assert!(!status.success(), "{output}");
    assert!(
        output.contains("controller process died"),
        "the error names the dead controller:\n{output}"
    );
    assert!(
        killed.elapsed() < Duration::from_secs(10),
        "noticed after {:?}",
        killed.elapsed()
    );
    assert_shm_clean(&run);
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_controller_that_stops_answering_fails_the_evaluation_at_the_answer_deadline() {
    let run = unique_run("eval-stuck");
    let out = out_dir(&run);
    let mut controller = spawn_classical(&run);
    let mut sim = spawn_eval(
        &run,
        &out,
        10_000_000,
        &["--settings", "i", "--answer-timeout", "2"],
    );
    sim.wait_for_line("controller attached", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    // Alive but frozen: no dead node to find, only the deadline can end the wait.
    let signal = |which: &str| {
        let pid = controller.pid().to_string();
        let status = std::process::Command::new("kill")
            .args([which, &pid])
            .status()
            .unwrap();
        assert!(status.success(), "kill {which} {pid}");
    };
    signal("-STOP");
    let stopped = Instant::now();
    let status = sim.wait_exit(Duration::from_secs(30));
    let waited = stopped.elapsed();
    signal("-CONT");
    let output = sim.output();
    assert!(!status.success(), "{output}");
    assert!(
        output.contains("no answer to observation") && output.contains("--answer-timeout"),
        "the error names the silent controller and the deadline:\n{output}"
    );
    assert!(waited < Duration::from_secs(10), "noticed after {waited:?}");
    controller.terminate();
    assert!(
        controller.wait_exit(EXIT).success(),
        "{}",
        controller.output()
    );
    assert_shm_clean(&run);
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn an_evaluation_stopped_longer_than_its_answer_deadline_and_continued_goes_on() {
    let run = unique_run("eval-ctrlz");
    let out = out_dir(&run);
    let mut controller = spawn_classical(&run);
    let mut sim = spawn_eval(&run, &out, 10_000_000, &["--settings", "i", "--answer-timeout", "2"]);
    sim.wait_for_line("controller attached", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(200));
    // As Ctrl-Z and `fg` would, for longer than the answer deadline, in the worst order (a group's members stop
    // and wake in any order): the controller stops first, so an observation waits unanswered, and the simulator
    // wakes first.
    controller.send("-STOP");
    std::thread::sleep(Duration::from_millis(50));
    sim.send("-STOP");
    std::thread::sleep(Duration::from_secs(3));
    sim.send("-CONT");
    std::thread::sleep(Duration::from_millis(300));
    controller.send("-CONT");
    // Longer than the deadline again: an evaluation that took the stop for a silent controller has failed by now.
    std::thread::sleep(Duration::from_secs(3));
    sim.interrupt();
    sim.wait_exit(EXIT);
    let output = sim.output();
    assert!(!output.contains("no answer to observation"), "the stop was taken for a silent controller:\n{output}");
    assert!(
        output.contains("interrupted by a signal"),
        "the evaluation ran until the Ctrl-C:\n{output}"
    );
    controller.terminate();
    assert!(controller.wait_exit(EXIT).success(), "{}", controller.output());
    assert_shm_clean(&run);
    std::fs::remove_dir_all(&out).ok();
}

/// An evaluation's lines with its run, its directory and every figure replaced, sorted (stdout and stderr are
/// read by two threads) and each once.
fn shapes(output: &str, run: &RunName, out: &Path) -> Vec<String> {
    let text = output
        .replace(out.to_str().unwrap(), "OUT")
        .replace(run.as_str(), "RUN");
    let mut shapes: Vec<String> = text
        .lines()
        .map(|l| {
            let mut shape = String::new();
            let mut in_number = false;
            for c in l.chars() {
                if c.is_ascii_digit() || (c == '.' && in_number) {
                    if !in_number {
                        shape.push('#');
                    }
                    in_number = true;
                } else {
                    in_number = false;
                    shape.push(c);
                }
            }
            shape
        })
        .collect();
    shapes.sort();
    shapes.dedup();
    shapes
}

#[test]
fn an_evaluation_without_a_terminal_prints_the_lines_of_old_whatever_its_progress_flag() {
    let eval = |tag: &str, extra: &[&str]| {
        let run = unique_run(tag);
        let out = out_dir(&run);
        let mut controller = spawn_classical(&run);
        let mut args = vec!["--settings", "i"];
        args.extend_from_slice(extra);
        let mut sim = spawn_eval(&run, &out, 1000, &args);
        let status = sim.wait_exit(EVAL_TIMEOUT);
        let output = sim.output();
        assert!(
            status.success(),
            "sim-proc eval {extra:?}: {status}\n{output}"
        );
        controller.terminate();
        controller.wait_exit(EXIT);
        let _ = std::fs::remove_dir_all(&out);
        (output.clone(), shapes(&output, &run, &out))
    };
    let (plain, plain_shapes) = eval("eval-lines", &[]);
    assert!(
        plain_shapes.iter().any(|l| l
            == "progress: run #/# (i) seen seed # d_th #: goals # SR # % steps #/# (# steps/s)"),
        "{plain}"
    );
    for mode in ["lines", "auto", "bar"] {
        let (output, shapes) = eval(&format!("eval-{mode}"), &["--progress", mode]);
        assert!(
            !output.contains('\r') && !output.contains('\x1b'),
            "--progress {mode}: a bar in the output: {output:?}"
        );
        assert_eq!(
            shapes, plain_shapes,
            "--progress {mode}:\n{output}\nwithout the flag:\n{plain}"
        );
    }
}

#[test]
fn a_controller_argument_that_names_nothing_usable_is_refused_saying_what_is_wrong() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let empty = std::env::temp_dir().join(format!("maneuvernet-{}", unique_run("target").as_str()));
    std::fs::create_dir_all(&empty).unwrap();
    let missing = empty.join("policy-300000.safetensors");
    for script in ["scripts/eval.sh", "scripts/robustness.sh"] {
        for (target, expected) in [
            (&missing, "does not exist: give 'classical', a run directory or a policy file"),
            (&empty, "no policy.safetensors in the run directory"),
        ] {
            let out = std::process::Command::new("bash")
                .current_dir(&root)
                .arg(script)
                .arg(target)
                .output()
                .expect("run the script");
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{script} {}: {stderr}", target.display());
            assert!(stderr.contains(expected) && stderr.contains("RUN_DIR/policies"), "{script}: {stderr}");
        }
    }
    std::fs::remove_dir_all(&empty).unwrap();
}
