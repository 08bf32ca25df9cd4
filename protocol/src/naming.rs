//! The names of a run: its own name, the names of its services and the prefix of its shared-memory files. Two
//! runs on one machine (or two tests) never share a name, so neither their services nor their dead-node
//! cleanups meet.

use crate::error::ProtocolError;
use crate::qos::Stream;

/// Default root of every service name (`[protocol] service_root`).
pub const DEFAULT_SERVICE_ROOT: &str = "maneuver";
/// Prefix of every shared-memory file of a run (`mnv_<run>_...`).
pub const SHM_PREFIX: &str = "mnv_";
/// The longest run name accepted: the shared-memory prefix must stay a short file name.
pub const MAX_RUN_NAME_LEN: usize = 48;

/// The name of a run: letters, digits, `-` and `_`, at most [`MAX_RUN_NAME_LEN`] characters.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunName(String);

impl RunName {
    pub fn new(name: &str) -> Result<Self, ProtocolError> {
        let invalid = |reason| ProtocolError::InvalidRunName {
            name: name.to_string(),
            reason,
        };
        if name.is_empty() {
            return Err(invalid("must not be empty"));
        }
        if name.len() > MAX_RUN_NAME_LEN {
            return Err(invalid("longer than 48 characters"));
        }
        if !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(invalid(
                "only ASCII letters, digits, '-' and '_' are allowed",
            ));
        }
        Ok(Self(name.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The prefix of every shared-memory file of this run.
    pub fn shm_prefix(&self) -> String {
        format!("{SHM_PREFIX}{}_", self.0)
    }
}

/// `<root>/<run>/<leaf>`, and `<root>/<run>/actions/<sim_id>` for the actions of sim `sim_id` (a per-sim stream).
pub fn service_name(root: &str, run: &RunName, stream: Stream, sim_id: u32) -> String {
    let base = format!("{root}/{}/{}", run.as_str(), stream.leaf());
    if stream.per_sim() {
        format!("{base}/{sim_id}")
    } else {
        base
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_names_are_checked() {
        assert!(RunName::new("train-9527_a").is_ok());
        let err = RunName::new("a/b").unwrap_err().to_string();
        assert!(err.contains("\"a/b\""), "{err}");
        assert!(RunName::new("").is_err());
        assert!(RunName::new(&"x".repeat(MAX_RUN_NAME_LEN + 1)).is_err());
        assert_eq!(RunName::new("r1").unwrap().shm_prefix(), "mnv_r1_");
    }
}

/// A run name no other test process uses.
#[cfg(test)]
pub(crate) fn unique_run(tag: &str) -> RunName {
    RunName::new(&format!("ut-{tag}-{}", std::process::id())).unwrap()
}
