//! The report of a stress run (`scripts/stress.sh`): reads what the processes wrote about themselves into the
//! run directory and checks the pipeline's invariants.
//!
//! Why a separate reader: the processes that are SIGKILLed cannot report at exit, so every sim and actor keeps
//! its counters in a stats file rewritten as it goes (`shared::run_stats`), the learner writes what it received
//! from each sim and each of its processes, and the script records how each process ended and its peak memory.
//! This module joins the three: a transition a killed sim sent that the learner never received is *lost in
//! flight*, which is allowed only for a process that was killed; everything else must add up exactly.
//!
//! The learner too may be interrupted (SIGINT) and resumed from its checkpoint: each life's account is kept, and
//! the lives are joined per sim, where the resumed learner must expect exactly the sequence number after the last
//! one its predecessor stored (nothing lost, nothing stored twice across the resume).
//!
//! Run directory layout (written by the script and the processes):
//! - `learner_stats.json`: [`LearnerStats`] of the last learner; `stats/learner-<n>.json`: the n-th life's, of
//!   each one interrupted and resumed;
//! - `stats/sim-<id>-<n>.json`, `stats/actor-<n>.json`: [`SimStats`] / [`ActorStats`] of the n-th process;
//! - `processes.tsv`: `label  pid  end  vm_hwm_kib` per process, `end` being `killed` or `exit=<status>`;
//! - `script_broken.txt` (optional): invariants only the script can check, one `name: detail` per line.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use shared::run_stats::{ActorStats, LatencyHistogram, LearnerStats, SimStats, read_stats};

/// Peak-memory bounds (MiB of VmHWM) per kind of process.
#[derive(Clone, Copy, Debug)]
pub struct MemoryBounds {
    pub learner_mib: u64,
    pub actor_mib: u64,
    pub sim_mib: u64,
}

/// How one process ended, from `processes.tsv`.
#[derive(Clone, Debug)]
pub struct ProcessEnd {
    pub label: String,
    pub pid: u32,
    pub killed: bool,
    pub exit_status: Option<i32>,
    pub vm_hwm_kib: u64,
}

/// One sim id's transitions over the run.
#[derive(Clone, Debug, Default)]
pub struct SimAccount {
    pub sim_id: u32,
    pub processes: u32,
    pub killed: u32,
    pub sent: u64,
    pub stored: u64,
    pub resent_skipped: u64,
    /// Sent by a killed process and never received.
    pub lost_at_kill: u64,
    /// Stored more than once (stored count beyond the distinct sequence numbers).
    pub duplicates: u64,
}

/// The figures and the verdict of a stress run.
#[derive(Clone, Debug, Default)]
pub struct StressReport {
    pub sims: Vec<SimAccount>,
    pub actor_processes: u32,
    pub actors_killed: u32,
    pub batches_answered: u64,
    pub weights_read: u64,
    pub weights_torn: u64,
    pub weights_stale: u64,
    pub latency: LatencyHistogram,
    pub updates: u64,
    pub weights_version: u64,
    pub episodes: u64,
    /// Learner processes: 1, and one more for each interrupt and resume.
    pub learner_lives: u32,
    /// Peak VmHWM (KiB) per kind: learner, actor, sim.
    pub peak_kib: BTreeMap<String, u64>,
    /// Each broken invariant, named.
    pub broken: Vec<String>,
}

fn kind_of(label: &str) -> &str {
    label.split('-').next().unwrap_or(label)
}

/// Reads `processes.tsv`.
pub fn read_processes(path: &Path) -> Result<Vec<ProcessEnd>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read {}: did the stress script run?", path.display()))?;
    let mut ends = Vec::new();
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let fields: Vec<&str> = line.split('\t').collect();
        let [label, pid, end, hwm] = fields[..] else {
            bail!(
                "{} line {}: {line:?} is not `label<TAB>pid<TAB>end<TAB>vm_hwm_kib`",
                path.display(),
                n + 1
            );
        };
        let parse = |what: &str, v: &str| -> Result<u64> {
            v.trim().parse().with_context(|| {
                format!(
                    "{} line {}: {what} {v:?} is not a number",
                    path.display(),
                    n + 1
                )
            })
        };
        let killed = end == "killed";
        let exit_status = match end.strip_prefix("exit=") {
            Some(code) => Some(parse("exit status", code)? as i32),
            None if killed => None,
            None => bail!(
                "{} line {}: end {end:?} is neither `killed` nor `exit=<status>`",
                path.display(),
                n + 1
            ),
        };
        ends.push(ProcessEnd {
            label: label.to_string(),
            pid: parse("pid", pid)? as u32,
            killed,
            exit_status,
            vm_hwm_kib: parse("VmHWM", hwm)?,
        });
    }
    Ok(ends)
}

/// Builds the report from a run directory.
pub fn analyse(run_dir: &Path, bounds: MemoryBounds) -> Result<StressReport> {
    let ends = read_processes(&run_dir.join("processes.tsv"))?;
    let stats_dir = run_dir.join("stats");
    let mut broken = Vec::new();
    let LearnerLives { lives, joined: learner } = learner_lives(run_dir, &stats_dir, &mut broken)?;
    let mut report = StressReport {
        updates: learner.updates,
        weights_version: learner.weights_version,
        episodes: learner.episodes,
        learner_lives: lives,
        ..StressReport::default()
    };
    let by_pid: BTreeMap<u32, &ProcessEnd> = ends.iter().map(|e| (e.pid, e)).collect();

    for end in &ends {
        let peak = report
            .peak_kib
            .entry(kind_of(&end.label).to_string())
            .or_insert(0);
        *peak = (*peak).max(end.vm_hwm_kib);
        if !end.killed && end.exit_status != Some(0) {
            broken.push(format!(
                "clean exit: {} (pid {}) ended with {:?} without being killed",
                end.label, end.pid, end.exit_status
            ));
        }
    }
    if !learner.clean_exit {
        broken.push(
            "clean exit: the learner did not finish its stats (it did not stop cleanly)".into(),
        );
    }

    // The sims: what each process sent against what the learner got from that process.
    let mut sim_files: Vec<PathBuf> = list(&stats_dir, "sim-")?;
    sim_files.sort();
    let mut accounts: BTreeMap<u32, SimAccount> = BTreeMap::new();
    for path in &sim_files {
        let sim: SimStats = read_stats(path)?;
        let account = accounts.entry(sim.sim_id).or_insert_with(|| SimAccount {
            sim_id: sim.sim_id,
            ..SimAccount::default()
        });
        account.processes += 1;
        let killed = by_pid.get(&sim.pid).is_some_and(|e| e.killed);
        account.killed += u32::from(killed);
        let sent = sim.next_seq - sim.first_seq;
        account.sent += sent;
        report.latency.merge(&sim.latency);
        let receipt = learner
            .sims
            .get(sim.sim_id as usize)
            .and_then(|r| r.incarnations.iter().find(|i| i.pid == sim.pid));
        let got = receipt.map_or(0, |r| r.stored + r.resent);
        if got > sent {
            broken.push(format!(
                "no duplicates: the learner got {got} transitions from sim {} process {}, which sent {sent}",
                sim.sim_id, sim.pid
            ));
        } else if got < sent {
            if killed {
                account.lost_at_kill += sent - got;
            } else {
                broken.push(format!(
                    "lost only at a kill: sim {} process {} sent {sent} transitions and was not killed, the \
                     learner got {got}",
                    sim.sim_id, sim.pid
                ));
            }
        }
        if !killed && !sim.clean_exit {
            broken.push(format!(
                "clean exit: sim {} process {} was not killed but did not stop cleanly",
                sim.sim_id, sim.pid
            ));
        }
    }
    for receipt in &learner.sims {
        let account = accounts
            .entry(receipt.sim_id)
            .or_insert_with(|| SimAccount {
                sim_id: receipt.sim_id,
                ..SimAccount::default()
            });
        let stored: u64 = receipt.incarnations.iter().map(|i| i.stored).sum();
        account.stored = stored;
        account.resent_skipped = receipt.incarnations.iter().map(|i| i.resent).sum();
        let distinct = receipt.next_seq - receipt.first_seq;
        account.duplicates = stored.saturating_sub(distinct);
        if stored != distinct {
            broken.push(format!(
                "no duplicates: sim {} has {stored} transitions stored for the {distinct} sequence numbers {}..{}",
                receipt.sim_id, receipt.first_seq, receipt.next_seq
            ));
        }
        if stored == 0 {
            broken.push(format!(
                "progress: nothing was stored from sim {}",
                receipt.sim_id
            ));
        }
        for inc in &receipt.incarnations {
            if !sim_files.is_empty()
                && !ends
                    .iter()
                    .any(|e| e.pid == inc.pid && e.label.starts_with("sim-"))
            {
                broken.push(format!(
                    "accounting: the learner got transitions from sim {} process {}, which the script did not start",
                    receipt.sim_id, inc.pid
                ));
            }
        }
    }
    report.sims = accounts.into_values().collect();

    // The actor: every weights sample it read was whole and current.
    for path in list(&stats_dir, "actor-")? {
        let actor: ActorStats = read_stats(&path)?;
        report.actor_processes += 1;
        let killed = by_pid.get(&actor.pid).is_some_and(|e| e.killed);
        report.actors_killed += u32::from(killed);
        report.batches_answered += actor.batches_answered;
        report.weights_read += actor.weights_read;
        report.weights_torn += actor.weights_torn;
        report.weights_stale += actor.weights_stale;
        if !killed && !actor.clean_exit {
            broken.push(format!(
                "clean exit: actor process {} was not killed but did not stop cleanly",
                actor.pid
            ));
        }
    }
    if report.weights_torn > 0 || report.weights_stale > 0 {
        broken.push(format!(
            "whole weights: {} torn and {} stale weights reads",
            report.weights_torn, report.weights_stale
        ));
    }
    if report.updates == 0 {
        broken.push("progress: the learner made no update".into());
    }
    if report.latency.count() == 0 {
        broken.push("latency: no observation-to-action round trip was measured".into());
    }

    for (kind, bound) in [
        ("learner", bounds.learner_mib),
        ("actor", bounds.actor_mib),
        ("sim", bounds.sim_mib),
    ] {
        let peak = report.peak_kib.get(kind).copied().unwrap_or(0);
        if peak == 0 {
            broken.push(format!("memory: no VmHWM was read for any {kind} process"));
        } else if peak > bound * 1024 {
            broken.push(format!(
                "memory: a {kind} process peaked at {} MiB, above its bound of {bound} MiB",
                peak / 1024
            ));
        }
    }
    if let Ok(text) = std::fs::read_to_string(run_dir.join("script_broken.txt")) {
        broken.extend(
            text.lines()
                .filter(|l| !l.trim().is_empty())
                .map(String::from),
        );
    }
    report.broken = broken;
    Ok(report)
}

/// The learner's lives joined into one account.
struct LearnerLives {
    lives: u32,
    joined: LearnerStats,
}

/// Reads each interrupted learner's `stats/learner-<n>.json` (in order) and the last one's
/// `learner_stats.json`, and joins them: counters from the last, per sim the incarnations of all and the
/// sequence range from the first life's start to the last's end. A resumed life that does not start where its
/// predecessor ended is broken.
fn learner_lives(run_dir: &Path, stats_dir: &Path, broken: &mut Vec<String>) -> Result<LearnerLives> {
    let mut earlier: Vec<(u32, PathBuf)> = Vec::new();
    for path in list(stats_dir, "learner-")? {
        let name = path.file_stem().map(|n| n.to_string_lossy().into_owned());
        let n = name
            .as_deref()
            .and_then(|n| n.strip_prefix("learner-"))
            .and_then(|n| n.parse().ok())
            .with_context(|| format!("{} is not named learner-<n>.json", path.display()))?;
        earlier.push((n, path));
    }
    earlier.sort();
    let mut lives: Vec<LearnerStats> = Vec::new();
    for (_, path) in &earlier {
        lives.push(read_stats(path)?);
    }
    lives.push(read_stats(&run_dir.join("learner_stats.json"))?);
    let mut joined = lives.pop().expect("the last life was just pushed");
    let clean = lives.iter().all(|l| l.clean_exit) && joined.clean_exit;
    for (life, previous) in lives.iter().enumerate().rev() {
        for receipt in &mut joined.sims {
            let Some(before) = previous.sims.iter().find(|r| r.sim_id == receipt.sim_id) else {
                continue;
            };
            if before.next_seq != receipt.first_seq {
                broken.push(format!(
                    "exact resume: learner life {} stored sim {}'s sequence numbers up to {}, the resumed life \
                     continued at {}",
                    life + 1,
                    receipt.sim_id,
                    before.next_seq,
                    receipt.first_seq
                ));
            }
            receipt.first_seq = before.first_seq;
            receipt.pool_steps += before.pool_steps;
            let mut incarnations = before.incarnations.clone();
            incarnations.append(&mut receipt.incarnations);
            receipt.incarnations = incarnations;
        }
    }
    joined.clean_exit = clean;
    Ok(LearnerLives {
        lives: lives.len() as u32 + 1,
        joined,
    })
}

fn list(dir: &Path, prefix: &str) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let path = entry?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        if name.is_some_and(|n| n.starts_with(prefix) && n.ends_with(".json")) {
            files.push(path);
        }
    }
    Ok(files)
}

fn micros(d: Option<Duration>) -> String {
    d.map_or("-".into(), |d| format!("{:.0} us", d.as_secs_f64() * 1e6))
}

impl StressReport {
    /// The report as Markdown; its last line is `stress: PASS` or `stress: FAIL (...)`.
    pub fn to_markdown(&self, bounds: MemoryBounds) -> String {
        let mut out = String::new();
        let total = |f: fn(&SimAccount) -> u64| self.sims.iter().map(f).sum::<u64>();
        let _ = writeln!(
            out,
            "| sim | processes | killed | transitions sent | received (stored) | resent, skipped | lost in flight at a kill | duplicates |"
        );
        let _ = writeln!(out, "|---|---|---|---|---|---|---|---|");
        for s in &self.sims {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} | {} | {} | {} |",
                s.sim_id,
                s.processes,
                s.killed,
                s.sent,
                s.stored,
                s.resent_skipped,
                s.lost_at_kill,
                s.duplicates
            );
        }
        let _ = writeln!(
            out,
            "| all | {} | {} | {} | {} | {} | {} | {} |",
            self.sims.iter().map(|s| s.processes).sum::<u32>(),
            self.sims.iter().map(|s| s.killed).sum::<u32>(),
            total(|s| s.sent),
            total(|s| s.stored),
            total(|s| s.resent_skipped),
            total(|s| s.lost_at_kill),
            total(|s| s.duplicates)
        );
        let _ = writeln!(out);
        let _ = writeln!(
            out,
            "- actor: {} processes ({} killed), {} observation batches answered, {} weights samples read, {} torn, \
             {} stale",
            self.actor_processes,
            self.actors_killed,
            self.batches_answered,
            self.weights_read,
            self.weights_torn,
            self.weights_stale
        );
        let _ = writeln!(
            out,
            "- learner: {} processes ({} interrupted and resumed), {} updates, last weights version {}, {} episodes",
            self.learner_lives,
            self.learner_lives.saturating_sub(1),
            self.updates,
            self.weights_version,
            self.episodes
        );
        let _ = writeln!(
            out,
            "- observation to action (at the sims, {} round trips): p50 {}, p99 {}, max {}",
            self.latency.count(),
            micros(self.latency.quantile(0.5)),
            micros(self.latency.quantile(0.99)),
            micros(Some(self.latency.max()))
        );
        let peak = |kind: &str| self.peak_kib.get(kind).copied().unwrap_or(0) as f64 / 1024.0;
        let _ = writeln!(
            out,
            "- peak RSS (VmHWM) of any process: learner {:.1} MiB (bound {}), actor {:.1} MiB (bound {}), sim {:.1} \
             MiB (bound {})",
            peak("learner"),
            bounds.learner_mib,
            peak("actor"),
            bounds.actor_mib,
            peak("sim"),
            bounds.sim_mib
        );
        let _ = writeln!(out);
        if self.broken.is_empty() {
            let _ = writeln!(out, "stress: PASS");
        } else {
            for b in &self.broken {
                let _ = writeln!(out, "- broken: {b}");
            }
            let names: Vec<&str> = self
                .broken
                .iter()
                .map(|b| b.split(':').next().unwrap_or(b))
                .collect();
            let _ = writeln!(out, "stress: FAIL ({})", names.join(", "));
        }
        out
    }
}
