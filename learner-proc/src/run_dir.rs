//! One run per run directory, and a run's config written once. A run directory is the run's whole state (its
//! config, checkpoint, policy, training log): two learners writing one directory, or a new run started over an
//! old one, would mix two runs' files or replace a run's work, so a learner takes the directory's lock for its
//! whole life and refuses a directory that already holds another run, before it writes anything there.
//!
//! The lock is `flock(2)` on `<run dir>/run.lock` (std's `File::try_lock`): the kernel releases it when its
//! holder's process ends however it ends, so a killed run leaves no stale lock, and the file names its last
//! holder (process id, host, run) for the refusal's message.
//!
//! `learner-proc prepare` takes the same decisions before any process of a run starts (scripts/train.sh calls
//! it first): it refuses what the learner would refuse, a resume whose config the checkpoint does not accept
//! included, without touching the directory, and otherwise writes the resolved config there, atomically, once;
//! then every process reads that one file.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use shared::config::{Config, ConfigArgs};

use crate::checkpoint::{CHANGEABLE_ON_RESUME, Checkpoint};
use crate::serve::training_log::CSV_NAME;
use crate::serve::{CHECKPOINT_NAME, CONFIG_NAME, POLICY_NAME, POLICY_SNAPSHOT_DIR, STATS_NAME};

/// The lock file in the run directory.
pub const LOCK_NAME: &str = "run.lock";
/// The files (and folder) a run writes into its directory: a directory holding any of them holds a run. Logs
/// and other files are not a run's state.
const RUN_FILES: [&str; 6] = [
    CONFIG_NAME,
    CHECKPOINT_NAME,
    POLICY_NAME,
    CSV_NAME,
    STATS_NAME,
    POLICY_SNAPSHOT_DIR,
];
/// The start of a TensorBoard event file's name.
const EVENTS_PREFIX: &str = "events.out.tfevents.";

#[derive(Debug, Clone, clap::Args)]
pub struct PrepareArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// The run directory. Default: the --resume directory.
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// The run continues the one whose checkpoint is in DIR.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// The run's namespace, named in the lock file while this command holds it.
    #[arg(long)]
    pub run: Option<String>,
}

/// Who takes a run directory: written into its lock file, named when another is refused.
pub struct Holder<'a> {
    /// The command (`learner-proc train`).
    pub command: &'a str,
    /// The run's namespace, if it has one.
    pub run: Option<&'a str>,
}

/// A run directory taken by this process: its lock is held until the value is dropped (or the process ends).
pub struct RunDir {
    dir: PathBuf,
    _lock: File,
}

/// The run directory a command names: `--run-dir`, or the `--resume` directory.
pub fn chosen(run_dir: Option<&Path>, resume: Option<&Path>) -> Result<PathBuf> {
    match (run_dir, resume) {
        (Some(dir), _) | (None, Some(dir)) => Ok(dir.to_path_buf()),
        (None, None) => bail!("--run-dir DIR is required (or --resume DIR)"),
    }
}

/// Takes `dir` for a run of `config` (continuing the checkpoint of `resume`, if given): refused, with nothing
/// written, when another process holds the directory, when a resume's checkpoint refuses the config, or when a
/// new run (or a resume into another directory) finds a run's files in `dir`. Creates the directory and its lock
/// file; the config is written by [`RunDir::write_config`].
pub fn open_run(
    dir: &Path,
    config: &Config,
    resume: Option<&Path>,
    holder: &Holder,
) -> Result<RunDir> {
    let lock_path = dir.join(LOCK_NAME);
    // An existing lock file is taken first, so that a refusal below is not a race with its holder.
    let mut lock = match OpenOptions::new().read(true).write(true).open(&lock_path) {
        Ok(file) => Some(take(file, &lock_path)?),
        // No lock file, or no directory to hold one yet (creating it says why when it cannot be).
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory
            ) =>
        {
            None
        }
        Err(e) => return Err(e).with_context(|| format!("cannot open {}", lock_path.display())),
    };
    let continues_here = match resume {
        Some(from) => {
            check_resume(from, config, dir)?;
            same_dir(from, dir)
        }
        None => false,
    };
    if !continues_here {
        check_holds_no_run(dir, config, resume.is_some())?;
    }
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the run directory {}", dir.display()))?;
    let mut file = match lock.take() {
        Some(file) => file,
        None => {
            let file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&lock_path)
                .with_context(|| format!("cannot create {}", lock_path.display()))?;
            take(file, &lock_path)?
        }
    };
    let record = format!(
        "pid={}\nhost={}\nrun={}\ncommand={}\n",
        std::process::id(),
        host_name(),
        holder.run.unwrap_or("-"),
        holder.command
    );
    file.set_len(0)
        .and_then(|()| file.rewind())
        .and_then(|()| file.write_all(record.as_bytes()))
        .with_context(|| format!("cannot write {}", lock_path.display()))?;
    Ok(RunDir {
        dir: dir.to_path_buf(),
        _lock: file,
    })
}

impl RunDir {
    /// Writes `config` as the run's `config.toml`, atomically (`shared::atomic_file`), unless the file already
    /// holds exactly its text: a run started by `learner-proc prepare` finds it written and leaves it alone.
    /// Returns whether it wrote.
    pub fn write_config(&self, config: &Config) -> Result<bool> {
        let path = self.dir.join(CONFIG_NAME);
        let text = config.to_toml();
        if std::fs::read_to_string(&path).is_ok_and(|old| old == text) {
            return Ok(false);
        }
        shared::atomic_file::write(&path, text.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(true)
    }
}

/// `file` locked for this process, or the refusal naming the holder the file records.
fn take(mut file: File, path: &Path) -> Result<File> {
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(TryLockError::WouldBlock) => {
            let mut record = String::new();
            let _ = file.read_to_string(&mut record);
            let field = |key: &str| {
                record
                    .lines()
                    .find_map(|l| l.strip_prefix(&format!("{key}=")))
                    .unwrap_or("?")
                    .to_string()
            };
            let pid = field("pid");
            bail!(
                "the run directory {} is in use: {} holds its lock {} (process {pid} on host {}, run {}); one run \
                 per directory: wait for that run to end or stop it (kill -INT {pid}), or give this run another \
                 --run-dir",
                path.parent().unwrap_or(Path::new(".")).display(),
                field("command"),
                path.display(),
                field("host"),
                field("run"),
            )
        }
        Err(TryLockError::Error(e)) => {
            Err(e).with_context(|| format!("cannot lock {}", path.display()))
        }
    }
}

/// A resume of the checkpoint in `from` with `config`: refused naming the first key the checkpoint's config
/// differs at. Only the checkpoint's header is read.
fn check_resume(from: &Path, config: &Config, dir: &Path) -> Result<()> {
    let path = from.join(CHECKPOINT_NAME);
    if !path.is_file() {
        bail!(
            "--resume {}: there is no {} to continue from (a run's checkpoint is written at every \
             pipeline.checkpoint_interval and at its end)",
            from.display(),
            path.display()
        );
    }
    let checkpoint = Checkpoint::read_metadata(&path)?;
    checkpoint.check_config(config).with_context(|| {
        format!(
            "--resume {} refused, nothing in {} was changed: a resumed run keeps its config except {}; resume \
             with the run's own config ({}) and --set only those keys, or start a new run in another --run-dir",
            from.display(),
            dir.display(),
            CHANGEABLE_ON_RESUME.join(", "),
            from.join(CONFIG_NAME).display()
        )
    })
}

/// Refuses a directory that holds a run's files, except a `config.toml` that is exactly `config`'s (written for
/// this run by `learner-proc prepare`).
fn check_holds_no_run(dir: &Path, config: &Config, resuming: bool) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    let mut found: Vec<String> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| RUN_FILES.contains(&name.as_str()) || name.starts_with(EVENTS_PREFIX))
        .collect();
    let config_path = dir.join(CONFIG_NAME);
    if std::fs::read_to_string(&config_path).is_ok_and(|text| text == config.to_toml()) {
        found.retain(|name| name != CONFIG_NAME);
    }
    if found.is_empty() {
        return Ok(());
    }
    found.sort();
    let fix = if resuming {
        "resume into the run's own directory or an empty one"
    } else {
        "continue that run with --resume"
    };
    bail!(
        "the run directory {} already holds a run ({}): a new run would replace or mix its files; {fix} {}, \
         or give this run another --run-dir",
        dir.display(),
        found.join(", "),
        dir.display()
    )
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "?".into())
}

/// `learner-proc prepare`: the run directory's decisions and its config, before any process starts. Prints the
/// config's hash on stdout.
pub fn prepare(args: PrepareArgs) -> Result<()> {
    let config = args.config.load()?;
    crate::serve::refuse_untrainable(&config)?;
    let dir = chosen(args.run_dir.as_deref(), args.resume.as_deref())?;
    let run_dir = open_run(
        &dir,
        &config,
        args.resume.as_deref(),
        &Holder {
            command: "learner-proc prepare",
            run: args.run.as_deref(),
        },
    )?;
    let wrote = run_dir.write_config(&config)?;
    eprintln!(
        "learner-proc: config {} {} {}",
        config.hash(),
        if wrote { "written to" } else { "already in" },
        dir.join(CONFIG_NAME).display()
    );
    println!("{}", config.hash());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("mnv-rundir-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn holder() -> Holder<'static> {
        Holder {
            command: "learner-proc train",
            run: Some("r1"),
        }
    }

    #[test]
    fn a_held_directory_is_refused_naming_its_holder() {
        let dir = scratch("held");
        let config = Config::default();
        let first = open_run(&dir, &config, None, &holder()).unwrap();
        let err = open_run(&dir, &config, None, &holder())
            .err()
            .unwrap()
            .to_string();
        let pid = std::process::id();
        assert!(
            err.contains(&format!("process {pid} on host"))
                && err.contains("run r1")
                && err.contains(&format!("kill -INT {pid}")),
            "{err}"
        );
        drop(first);
        // Released with its holder.
        open_run(&dir, &config, None, &holder()).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_new_run_refuses_a_run_but_accepts_its_own_config() {
        let dir = scratch("new");
        let config = Config::default();
        let run = open_run(&dir, &config, None, &holder()).unwrap();
        assert!(run.write_config(&config).unwrap());
        assert!(!run.write_config(&config).unwrap(), "written once");
        std::fs::write(dir.join("learner.log"), "x").unwrap();
        drop(run);
        open_run(&dir, &config, None, &holder()).unwrap();
        let mut other = config.clone();
        other.task.d_th = 0.1;
        let err = open_run(&dir, &other, None, &holder())
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("already holds a run (config.toml)") && err.contains("--resume"),
            "{err}"
        );
        std::fs::write(dir.join(CSV_NAME), "episode\n").unwrap();
        let err = open_run(&dir, &config, None, &holder())
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("(training.csv)"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_resume_without_a_checkpoint_creates_nothing() {
        let dir = scratch("nockpt");
        let err = open_run(&dir, &Config::default(), Some(&dir), &holder())
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("checkpoint.safetensors"), "{err}");
        assert!(!dir.exists());
    }
}
