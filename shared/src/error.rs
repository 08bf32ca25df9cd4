//! The one error type of the domain, so that every process reports bad input the same way: each variant names
//! the offending value, component or configuration key.

/// What can go wrong in the domain layer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A policy produced a NaN or infinite action component.
    #[error("action component {component} is not finite: {value}")]
    NonFiniteAction { component: &'static str, value: f32 },
    /// A plant reported a state that would put a NaN or infinity into the observation.
    #[error("observation value {index} ({name}) is not finite: {value}")]
    NonFiniteObservation {
        index: usize,
        name: &'static str,
        value: f64,
    },
    /// A configuration value is missing, of the wrong type, unknown or out of range.
    #[error("config key `{key}`: {message}")]
    Config { key: String, message: String },
    /// A reward name that is not one of the twelve.
    #[error("unknown reward `{name}`; valid names: {valid}")]
    UnknownReward { name: String, valid: String },
    /// Any other argument out of its domain, e.g. a goal outside the workspace.
    #[error("invalid {what}: {message}")]
    Invalid { what: String, message: String },
    /// Another process of the run (e.g. the controller an evaluation drives) is absent, gone or answered
    /// wrongly; `what` names it.
    #[error("{what}: {message}")]
    Peer { what: String, message: String },
    /// A file could not be created, written, read or parsed.
    #[error("{path}: {detail}")]
    Io { path: String, detail: String },
}

impl Error {
    pub(crate) fn config(key: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Config {
            key: key.into(),
            message: message.into(),
        }
    }

    pub(crate) fn invalid(what: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Invalid {
            what: what.into(),
            message: message.into(),
        }
    }
}
