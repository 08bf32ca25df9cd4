//! Files a reader sees whole or not at all: the run's config, which the simulator reads while the learner
//! starts, its checkpoint and its policy must never be seen half-written, and two writers of one directory must
//! not share a temporary file.
//!
//! [`write`] writes a temporary file beside the target under a name unique to this writer (its process id and a
//! counter), syncs it, renames it over the target and syncs the directory; on any failure the temporary file is
//! removed, so a failed write leaves the directory as it was.

use std::ffi::OsString;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The temporary name of a write of `path` by this writer: `.<name>.<pid>.<n>.tmp` in the same directory (the
/// same file system, so the rename is atomic).
pub fn temp_path(path: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let mut name = OsString::from(".");
    name.push(path.file_name().unwrap_or_default());
    name.push(format!(".{}.{n}.tmp", std::process::id()));
    path.with_file_name(name)
}

/// Replaces `path` with `bytes` atomically (see the module doc). The caller's error names the file.
pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_with(path, |out| out.write_all(bytes))
}

/// Replaces `path` atomically with what `fill` writes (streamed through a buffer, for files too large to hold
/// twice in memory). On a failure the error names the file, the temporary file and the system's reason (for a
/// full disk, "No space left on device"), and the temporary file is removed.
pub fn write_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let tmp = temp_path(path);
    let result = write_then_rename(&tmp, path, fill);
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(std::io::Error::new(
            e.kind(),
            format!(
                "cannot write {} (through {}): {e}",
                path.display(),
                tmp.display()
            ),
        ));
    }
    Ok(())
}

fn write_then_rename(
    tmp: &Path,
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(tmp)?;
    let mut out = std::io::BufWriter::with_capacity(1 << 20, file);
    fill(&mut out)?;
    let file = out.into_inner().map_err(|e| e.into_error())?;
    file.sync_all()?;
    drop(file);
    std::fs::rename(tmp, path)?;
    // The rename itself reaches the disk with the directory.
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::File::open(dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("mnv-atomic-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// The names of the files in `dir`: what "no temporary file is left" is checked against.
    fn names_in(dir: &Path) -> Vec<OsString> {
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name()).collect()
    }

    #[test]
    fn a_write_replaces_the_file_and_leaves_no_temporary_file() {
        let dir = scratch("ok");
        let path = dir.join("config.toml");
        write(&path, b"first").unwrap();
        write(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        assert_eq!(names_in(&dir), [OsString::from("config.toml")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn temporary_names_are_unique_per_write() {
        let path = Path::new("run/config.toml");
        let (a, b) = (temp_path(path), temp_path(path));
        assert_ne!(a, b);
        assert!(
            a.to_string_lossy()
                .contains(&format!(".config.toml.{}.", std::process::id())),
            "{a:?}"
        );
        assert_eq!(a.parent(), path.parent());
    }

    #[test]
    fn a_failed_write_leaves_the_directory_as_it_was() {
        let dir = scratch("fail");
        // A directory where the file should go: the rename fails after the temporary file was written.
        let path = dir.join("config.toml");
        std::fs::create_dir(&path).unwrap();
        std::fs::write(path.join("inside"), b"x").unwrap();
        write(&path, b"text").unwrap_err();
        assert_eq!(names_in(&dir), [OsString::from("config.toml")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
