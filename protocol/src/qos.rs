//! The shape of a run's services: their sizes ([`ProtocolConfig`]), the streams and each stream's QoS, and the
//! event ids beside every data stream. One definition for every process, because the first process to open a
//! service fixes its QoS for all the others.

use core::time::Duration;

use serde::{Deserialize, Serialize};

use crate::error::ProtocolError;
use crate::naming::DEFAULT_SERVICE_ROOT;
use crate::payload::RecordShape;

/// Event ids on the event service beside each data stream.
pub mod event_ids {
    /// A sender published one or more samples.
    pub const SAMPLE_SENT: usize = 1;
    /// A peer created its sender (iceoryx2's notifier-created event).
    pub const PEER_ATTACHED: usize = 2;
    /// A peer dropped its sender cleanly.
    pub const PEER_DETACHED: usize = 3;
    /// A peer's node was found dead and its resources were cleaned up.
    pub const PEER_DIED: usize = 4;
    /// The largest id in use.
    pub const MAX: usize = 4;
}

/// The sizes of a run's services. Every process of a run must use the same values: the first process creates the
/// services with them, the others are refused if they ask for more.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProtocolConfig {
    /// Environments stepped together; one observation and one action record per env per step (1 in the paper).
    pub num_envs: usize,
    /// Observation / action batches a receiver may have queued (lockstep needs 1; more allows pipelining).
    pub step_buffer: usize,
    /// Transition batches the learner may have queued before the sim waits.
    pub transition_buffer: usize,
    /// Finished-episode records queued per receiver.
    pub episode_buffer: usize,
    /// Control messages queued per receiver.
    pub control_buffer: usize,
    /// Ports of one kind per service, counting dead peers not yet cleaned up.
    pub max_ports_per_service: usize,
    /// Without any sample from its peer for this long, a process checks for dead nodes and reports.
    pub peer_timeout_ms: u64,
    /// A sender whose receiver's queue stays full for this long fails instead of waiting forever.
    pub send_timeout_ms: u64,
    /// Services are named `<service_root>/<run>/<stream>`.
    pub service_root: String,
    /// Floats per observation. Not a config key: it is the run's observation layout, which each process takes
    /// from the run's config, not from its `[protocol]` table.
    #[serde(skip)]
    pub observation_len: usize,
    /// The hash of the run's resolved config (`shared::config::Config::hash`), for a process that has one: its
    /// node carries it, and the learner and the simulator refuse a peer whose hash differs (see
    /// [`RunNode::refuse_other_configs`](crate::RunNode::refuse_other_configs)). Not a config key either.
    #[serde(skip)]
    pub config_hash: Option<String>,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        Self {
            num_envs: 1,
            // One pending batch per sim plus its resend to a restarted actor, for a few sims.
            step_buffer: 8,
            transition_buffer: 1024,
            episode_buffer: 256,
            control_buffer: 16,
            // A few sims, each possibly with a dead predecessor not yet cleaned up.
            max_ports_per_service: 8,
            peer_timeout_ms: 1000,
            send_timeout_ms: 10_000,
            service_root: DEFAULT_SERVICE_ROOT.to_string(),
            observation_len: shared::observation::ObservationLayout::paper().len(),
            config_hash: None,
        }
    }
}

impl ProtocolConfig {
    /// The protocol of a process that has the run's config: its env count, observation length, service root and
    /// config hash, the protocol's defaults otherwise (the actor's command line sets the same).
    pub fn of_run(config: &shared::config::Config) -> Self {
        Self {
            num_envs: config.pipeline.num_envs,
            observation_len: config.task.observation.len(),
            service_root: config.pipeline.service_root.clone(),
            config_hash: Some(config.hash()),
            ..Self::default()
        }
    }

    /// Rejects sizes iceoryx2 cannot honour, naming the key.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        let positive = [
            ("num_envs", self.num_envs as u64),
            ("step_buffer", self.step_buffer as u64),
            ("transition_buffer", self.transition_buffer as u64),
            ("episode_buffer", self.episode_buffer as u64),
            ("control_buffer", self.control_buffer as u64),
            ("max_ports_per_service", self.max_ports_per_service as u64),
            ("peer_timeout_ms", self.peer_timeout_ms),
            ("send_timeout_ms", self.send_timeout_ms),
            ("observation_len", self.observation_len as u64),
        ];
        for (key, value) in positive {
            if value == 0 {
                return Err(ProtocolError::InvalidConfig {
                    key,
                    value: value.to_string(),
                    reason: "must be > 0",
                });
            }
        }
        if self.num_envs > u32::MAX as usize {
            return Err(ProtocolError::InvalidConfig {
                key: "num_envs",
                value: self.num_envs.to_string(),
                reason: "env ids are u32",
            });
        }
        let root_ok = !self.service_root.is_empty()
            && !self.service_root.starts_with('/')
            && !self.service_root.ends_with('/')
            && self
                .service_root
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_/".contains(c));
        if !root_ok {
            return Err(ProtocolError::InvalidConfig {
                key: "service_root",
                value: format!("{:?}", self.service_root),
                reason: "ASCII letters, digits, '-', '_' and inner '/' only",
            });
        }
        Ok(())
    }

    /// The layout of the observation and transition records.
    pub fn shape(&self) -> RecordShape {
        RecordShape::new(self.observation_len)
    }

    /// Words of a full observation batch (one record per env).
    pub fn observation_batch_words(&self) -> usize {
        self.num_envs * self.shape().observation_words()
    }

    /// Words of a full transition batch (one record per env).
    pub fn transition_batch_words(&self) -> usize {
        self.num_envs * self.shape().transition_words()
    }

    pub fn peer_timeout(&self) -> Duration {
        Duration::from_millis(self.peer_timeout_ms)
    }

    pub fn send_timeout(&self) -> Duration {
        Duration::from_millis(self.send_timeout_ms)
    }
}

/// The data streams of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stream {
    /// sim -> actor: one observation record per env (see [`RecordShape`]).
    Observations,
    /// actor -> sim: one [`ActionRecord`](crate::ActionRecord) per env, answering an observation batch.
    Actions,
    /// sim -> learner: transition records (see [`RecordShape`]), each with its own sequence number.
    Transitions,
    /// learner -> actor: the policy's flat parameter vector with a [`WeightsHeader`](crate::WeightsHeader).
    Weights,
    /// sim -> learner and monitors: one [`FinishedEpisodeRecord`](crate::FinishedEpisodeRecord) per finished episode.
    Episodes,
    /// learner -> sim: [`ControlRecord`](crate::ControlRecord)s (step budget in lockstep, stop).
    Control,
}

impl Stream {
    pub const ALL: [Stream; 6] = [
        Stream::Observations,
        Stream::Actions,
        Stream::Transitions,
        Stream::Weights,
        Stream::Episodes,
        Stream::Control,
    ];

    /// The last component of the service name.
    pub fn leaf(self) -> &'static str {
        match self {
            Stream::Observations => "obs",
            Stream::Actions => "actions",
            Stream::Transitions => "transitions",
            Stream::Weights => "weights",
            Stream::Episodes => "episodes",
            Stream::Control => "control",
        }
    }

    /// Whether the stream's records hold observations: its services carry the observation length as an
    /// attribute, so that processes of different lengths are refused instead of misreading each other.
    pub fn carries_observations(self) -> bool {
        matches!(self, Stream::Observations | Stream::Transitions)
    }

    /// Whether each sim has its own service of this stream (the actions: see the crate doc).
    pub fn per_sim(self) -> bool {
        self == Stream::Actions
    }

    /// The stream's QoS; the single definition every process uses.
    pub fn qos(self, config: &ProtocolConfig) -> StreamQos {
        let lossless = |buffer| StreamQos {
            history: 0,
            buffer,
            safe_overflow: false,
        };
        match self {
            Stream::Observations | Stream::Actions => lossless(config.step_buffer),
            Stream::Transitions => lossless(config.transition_buffer),
            Stream::Episodes => lossless(config.episode_buffer),
            // Only the newest weights matter, and an actor that attaches late must still get them.
            Stream::Weights => StreamQos {
                history: 1,
                buffer: 1,
                safe_overflow: true,
            },
            // The newest record is what counts (budgets only grow, Stop is the last word), and a sim that attaches
            // late must get it. A full queue drops its oldest record rather than stall the learner: a sim that
            // is slow to read, not yet connected or dead (its queue stays until cleanup) loses nothing it needs.
            Stream::Control => StreamQos {
                history: 1,
                buffer: config.control_buffer,
                safe_overflow: true,
            },
        }
    }
}

/// The QoS of one stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamQos {
    /// Samples replayed to a receiver that attaches late.
    pub history: usize,
    /// Samples a receiver may have queued.
    pub buffer: usize,
    /// true: a full queue drops its oldest sample; false: the sender waits (bounded by `send_timeout_ms`).
    pub safe_overflow: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_errors_name_the_key() {
        let config = ProtocolConfig {
            step_buffer: 0,
            ..ProtocolConfig::default()
        };
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("step_buffer") && err.contains("0"), "{err}");
        assert!(ProtocolConfig::default().validate().is_ok());
        let config = ProtocolConfig {
            service_root: "/abs".into(),
            ..ProtocolConfig::default()
        };
        let err = config.validate().unwrap_err().to_string();
        assert!(
            err.contains("service_root") && err.contains("/abs"),
            "{err}"
        );
        let parsed: ProtocolConfig = toml::from_str("num_envs = 8").unwrap();
        assert_eq!(parsed.num_envs, 8);
        assert_eq!(parsed.step_buffer, ProtocolConfig::default().step_buffer);
        assert!(toml::from_str::<ProtocolConfig>("num_env = 8").is_err());
        // The observation length is the run's, never a key of the [protocol] table.
        assert_eq!(parsed.observation_len, 14);
        assert!(toml::from_str::<ProtocolConfig>("observation_len = 9").is_err());
        let config = ProtocolConfig {
            observation_len: 0,
            ..ProtocolConfig::default()
        };
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("observation_len"), "{err}");
    }

    #[test]
    fn transitions_and_steps_are_lossless_weights_keep_the_newest() {
        let config = ProtocolConfig::default();
        for stream in [
            Stream::Observations,
            Stream::Actions,
            Stream::Transitions,
            Stream::Episodes,
        ] {
            let qos = stream.qos(&config);
            assert!(!qos.safe_overflow, "{stream:?} must not drop samples");
            assert_eq!(
                qos.history, 0,
                "{stream:?} must not replay answered samples"
            );
        }
        let weights = Stream::Weights.qos(&config);
        assert!(weights.safe_overflow && weights.history == 1);
        let control = Stream::Control.qos(&config);
        assert!(control.safe_overflow && control.history == 1);
    }
}
