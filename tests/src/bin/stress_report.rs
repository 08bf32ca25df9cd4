//! `stress-report RUN_DIR LEARNER_MIB ACTOR_MIB SIM_MIB`: prints the report and verdict of a `scripts/stress.sh` run. Wiring only; see
//! `pipeline_tests::stress_report`.

use std::path::PathBuf;
use std::process::ExitCode;

use pipeline_tests::stress_report::{MemoryBounds, analyse};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [dir, learner, actor, sim] = &args[..] else {
        eprintln!(
            "usage: stress-report RUN_DIR LEARNER_MIB ACTOR_MIB SIM_MIB (the peak-memory bounds per process kind)"
        );
        return ExitCode::from(2);
    };
    let bound = |what: &str, v: &str| {
        v.parse::<u64>().map_err(|_| {
            format!("stress-report: the {what} memory bound {v:?} is not a whole number of MiB")
        })
    };
    let bounds = match (
        bound("learner", learner),
        bound("actor", actor),
        bound("sim", sim),
    ) {
        (Ok(learner_mib), Ok(actor_mib), Ok(sim_mib)) => MemoryBounds {
            learner_mib,
            actor_mib,
            sim_mib,
        },
        (Err(e), _, _) | (_, Err(e), _) | (_, _, Err(e)) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    let dir = PathBuf::from(dir);
    match analyse(&dir, bounds) {
        Ok(report) => {
            print!("{}", report.to_markdown(bounds));
            if report.broken.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => {
            eprintln!("stress-report: {e:#}");
            ExitCode::FAILURE
        }
    }
}
