//! What travels: the headers and records of every stream, laid out `repr(C)` so that they live in shared memory
//! as they are, and the weights' integrity check. The wire types end in `Record` (or `Header`), so that they
//! are not taken for the domain's types of similar meaning (the learner's replay transitions, the metrics'
//! episodes).
//!
//! The observation and transition records hold observations, whose length is a value of the run, not of the
//! build: they travel as slices of 32-bit words, laid out by [`RecordShape`] and read and written in place
//! through its views, so that no process computes an offset.

use core::fmt::Debug;

use iceoryx2::prelude::*;

use crate::PROTOCOL_VERSION;
use crate::error::ProtocolError;

mod record;
pub use record::*;

/// Values per action: (a0, a1) in [-1, 1]^2, scaled to (omega_c, phi_c) by the robot's action pipeline.
pub const ACTION_LEN: usize = shared::robot::ACTION_NAMES.len();

/// The header of every observation, action, transition, episode and control sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("maneuvernet::BatchHeader")]
#[repr(C)]
pub struct BatchHeader {
    pub protocol_version: u32,
    /// [`BatchHeader::DETERMINISTIC`] and future flags.
    pub flags: u32,
    /// The sending simulator (`0..pipeline.num_sims`); an action batch repeats the one of the observations.
    pub sim_id: u32,
    /// The sending sim's process id (0 from other senders): tells a restarted sim's batches from its dead
    /// predecessor's; an action batch repeats the one of the observations.
    pub incarnation: u32,
    /// Sequence number of the batch on its stream (per sim); an action batch repeats the one of the observations
    /// it answers.
    pub seq: u64,
    /// On actions: version of the weights that chose them (0: random actions, no weights yet). On observations:
    /// the oldest version the sim accepts (the newest it has seen), so a restarted actor waits for the weights
    /// instead of answering at random.
    pub weights_version: u64,
}

impl BatchHeader {
    /// On observations: the sim asks for deterministic actions (evaluation).
    pub const DETERMINISTIC: u32 = 1;
    /// On transitions and episodes: a gateway brought the batch from another host. After a gateway restart
    /// it may bring again what its predecessor delivered, so the learner skips such a repeat of a pool step it
    /// holds (and counts it) where a repeat from a local sim is an error.
    pub const FORWARDED: u32 = 2;
    /// On forwarded transitions: the first batch of its sim process that this host's gateway forwarded. A
    /// gateway that died took what it had in flight with it; the learner takes the pool steps before this
    /// batch that it lacks as lost with that gateway (skipped and counted), where any other gap is an error.
    pub const FIRST_FROM_GATEWAY: u32 = 4;

    pub fn new(seq: u64) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            flags: 0,
            sim_id: 0,
            incarnation: 0,
            seq,
            weights_version: 0,
        }
    }

    /// The same header from simulator `sim_id`.
    pub fn from_sim(self, sim_id: u32) -> Self {
        Self { sim_id, ..self }
    }

    pub fn deterministic(&self) -> bool {
        self.flags & Self::DETERMINISTIC != 0
    }

    pub fn forwarded(&self) -> bool {
        self.flags & Self::FORWARDED != 0
    }

    pub fn first_from_gateway(&self) -> bool {
        self.flags & Self::FIRST_FROM_GATEWAY != 0
    }
}

/// One env's action, answering the observation with the same env id and step.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("maneuvernet::ActionRecord")]
#[repr(C)]
pub struct ActionRecord {
    pub env_id: u32,
    pub reserved: u32,
    pub step: u64,
    pub action: [f32; ACTION_LEN],
}

/// A finished episode (one goal), with what the paper's metrics need (`shared::metrics`).
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("maneuvernet::FinishedEpisodeRecord")]
#[repr(C)]
pub struct FinishedEpisodeRecord {
    pub env_id: u32,
    /// 1 when the goal was reached.
    pub success: u8,
    pub reserved: [u8; 3],
    /// Index of the episode in its env.
    pub episode: u64,
    /// Steps the episode took.
    pub steps: u64,
    /// Undiscounted sum of rewards.
    pub episode_return: f64,
    /// Distance from the robot centre to the goal at the end (m).
    pub final_distance: f64,
    /// Path length driven, forward and reverse (m).
    pub path_length: f64,
    /// Straight-line start-goal distance (m).
    pub straight_length: f64,
    /// Reeds-Shepp shortest path to the goal position (m).
    pub reeds_shepp_length: f64,
}

impl FinishedEpisodeRecord {
    pub fn is_success(&self) -> bool {
        self.success != 0
    }
}

/// What a control record asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// The sim may take steps up to `step_budget` (lockstep: the learner has done the updates owed).
    StepBudget = 1,
    /// The run is over: stop cleanly.
    Stop = 2,
}

/// learner -> sim.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("maneuvernet::ControlRecord")]
#[repr(C)]
pub struct ControlRecord {
    /// A [`ControlKind`] as u32 (read with [`ControlRecord::kind`]).
    pub kind: u32,
    /// The sim this record is for: a control sample holds one record per sim, in sim-id order.
    pub sim_id: u32,
    /// The sim may take its pool steps `k < step_budget`.
    pub step_budget: u64,
    /// Pool steps the learner has received from this sim: where a (restarted) sim continues.
    pub learner_step: u64,
}

impl ControlRecord {
    pub fn new(kind: ControlKind, step_budget: u64, learner_step: u64) -> Self {
        Self {
            kind: kind as u32,
            sim_id: 0,
            step_budget,
            learner_step,
        }
    }

    /// The same record for sim `sim_id`.
    pub fn for_sim(self, sim_id: u32) -> Self {
        Self { sim_id, ..self }
    }

    /// The kind, or an error naming the unknown value.
    pub fn kind(&self) -> Result<ControlKind, ProtocolError> {
        match self.kind {
            1 => Ok(ControlKind::StepBudget),
            2 => Ok(ControlKind::Stop),
            other => Err(ProtocolError::InvalidConfig {
                key: "ControlRecord.kind",
                value: other.to_string(),
                reason: "unknown control kind",
            }),
        }
    }
}

/// The header of a weights sample; the payload is the policy's flat `[f32]` parameter vector.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("maneuvernet::WeightsHeader")]
#[repr(C)]
pub struct WeightsHeader {
    pub protocol_version: u32,
    /// [`weights_checksum`] of the payload, written by the sending outlet after the parameters: a receiver that
    /// reads a sample while it is being overwritten (a torn read) sees a mismatch.
    pub checksum: u32,
    /// Hash of the parameter layout (shapes and order); a receiver refuses weights of another layout.
    pub layout_hash: u64,
    /// Increases with every publication.
    pub version: u64,
    /// The learner's gradient-step counter when the weights were taken.
    pub learner_step: u64,
}

impl WeightsHeader {
    pub fn new(layout_hash: u64, version: u64, learner_step: u64) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            checksum: 0,
            layout_hash,
            version,
            learner_step,
        }
    }

    /// Refuses weights of another protocol version, layout or length, naming what differs.
    pub fn check(
        &self,
        expected_layout_hash: u64,
        expected_len: usize,
        len: usize,
    ) -> Result<(), ProtocolError> {
        if self.protocol_version != PROTOCOL_VERSION {
            return Err(ProtocolError::WeightsMismatch {
                what: "protocol version",
                got: self.protocol_version.to_string(),
                expected: PROTOCOL_VERSION.to_string(),
            });
        }
        if self.layout_hash != expected_layout_hash {
            return Err(ProtocolError::WeightsMismatch {
                what: "layout hash",
                got: format!("{:#018x}", self.layout_hash),
                expected: format!("{expected_layout_hash:#018x}"),
            });
        }
        if len != expected_len {
            return Err(ProtocolError::WeightsMismatch {
                what: "parameter count",
                got: len.to_string(),
                expected: expected_len.to_string(),
            });
        }
        Ok(())
    }

    /// Refuses parameters whose checksum is not the header's (a torn or corrupted read).
    pub fn verify(&self, params: &[f32]) -> Result<(), ProtocolError> {
        let got = weights_checksum(params);
        if got != self.checksum {
            return Err(ProtocolError::WeightsTorn {
                version: self.version,
                header: self.checksum,
                payload: got,
            });
        }
        Ok(())
    }
}

/// A checksum of the parameters' bits (FNV-1a over 32-bit words): cheap next to an update, and any changed
/// value changes it.
pub fn weights_checksum(params: &[f32]) -> u32 {
    let mut h: u32 = 0x811c_9dc5;
    for p in params {
        h = (h ^ p.to_bits()).wrapping_mul(0x0100_0193);
    }
    h
}

/// Fills a header's integrity field from the payload just before the sample is sent.
pub trait Seal<T> {
    fn seal(&mut self, payload: &[T]);
}
impl<T> Seal<T> for BatchHeader {
    fn seal(&mut self, _payload: &[T]) {}
}
impl Seal<f32> for WeightsHeader {
    fn seal(&mut self, payload: &[f32]) {
        self.checksum = weights_checksum(payload);
    }
}

/// A record of a batch: plain data that may live in shared memory.
pub trait Record: Debug + Copy + Default + ZeroCopySend + 'static {}
impl<T: Debug + Copy + Default + ZeroCopySend + 'static> Record for T {}

/// A header that carries the protocol version, so receivers can refuse stray samples.
pub trait VersionedHeader: Debug + Copy + Default + ZeroCopySend + 'static {
    fn protocol_version(&self) -> u32;
    /// The same header claiming another version (only the version-check tests speak another version).
    fn with_version(self, protocol_version: u32) -> Self;
}
/// Both headers keep the version in a field of that name.
macro_rules! versioned_header {
    ($($header:ty),*) => {$(
        impl VersionedHeader for $header {
            fn protocol_version(&self) -> u32 {
                self.protocol_version
            }
            fn with_version(self, protocol_version: u32) -> Self {
                Self {
                    protocol_version,
                    ..self
                }
            }
        }
    )*};
}
versioned_header!(BatchHeader, WeightsHeader);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_layouts_are_fixed() {
        // The wire format is these sizes; a change must bump PROTOCOL_VERSION.
        assert_eq!(core::mem::size_of::<BatchHeader>(), 32);
        assert_eq!(core::mem::size_of::<WeightsHeader>(), 32);
        assert_eq!(core::mem::size_of::<ActionRecord>(), 16 + 4 * ACTION_LEN);
        assert_eq!(core::mem::size_of::<FinishedEpisodeRecord>(), 64);
        assert_eq!(core::mem::size_of::<ControlRecord>(), 24);
    }

    #[test]
    fn weights_check_names_what_differs() {
        let header = WeightsHeader::new(0xabc, 3, 100);
        assert!(header.check(0xabc, 10, 10).is_ok());
        let err = header.check(0xdef, 10, 10).unwrap_err().to_string();
        assert!(
            err.contains("0x0000000000000abc") && err.contains("0x0000000000000def"),
            "{err}"
        );
        let err = header.check(0xabc, 10, 9).unwrap_err().to_string();
        assert!(
            err.contains("parameter count") && err.contains("9") && err.contains("10"),
            "{err}"
        );
        let stale = header.with_version(PROTOCOL_VERSION + 1);
        assert_eq!(stale.layout_hash, 0xabc);
        let err = stale.check(0xabc, 10, 10).unwrap_err().to_string();
        assert!(err.contains("protocol version"), "{err}");
    }

    #[test]
    fn a_changed_parameter_fails_the_checksum() {
        let params = [0.5f32, -1.0, 3.25, 0.0];
        let mut header = WeightsHeader::new(1, 2, 3);
        Seal::seal(&mut header, &params[..]);
        assert!(header.verify(&params).is_ok());
        let mut torn = params;
        torn[2] = 3.5;
        let err = header.verify(&torn).unwrap_err().to_string();
        assert!(err.contains("torn") && err.contains("version 2"), "{err}");
    }

    #[test]
    fn control_kind_rejects_unknown_values() {
        assert_eq!(
            ControlRecord::new(ControlKind::Stop, 0, 0).kind().unwrap(),
            ControlKind::Stop
        );
        let bad = ControlRecord {
            kind: 7,
            ..ControlRecord::default()
        };
        assert!(bad.kind().unwrap_err().to_string().contains('7'));
    }
}
