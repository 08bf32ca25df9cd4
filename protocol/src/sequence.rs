//! Checks on the order of what arrives: [`SequenceCheck`] refuses lost or repeated samples, [`ReceiverWatch`]
//! notices a receiver that replaced a dead one (which a count of receivers cannot see).

use crate::error::ProtocolError;
use crate::payload::{Record, Seal, VersionedHeader};
use crate::port::Outlet;

/// Notices receivers a sender has not served yet, by identity: a receiver that replaced a dead one between two
/// looks leaves the count unchanged but is still a newcomer (e.g. a restarted actor that needs the pending
/// observations again).
#[derive(Clone, Debug, Default)]
pub struct ReceiverWatch {
    known: Vec<u128>,
}

impl ReceiverWatch {
    pub fn new() -> Self {
        Self::default()
    }

    /// True when a receiver appeared since the last call and every receiver can be woken (a receiver still
    /// creating its listener is reported at a later call).
    pub fn newcomers<T: Record, H: VersionedHeader + Seal<T>>(
        &mut self,
        outlet: &Outlet<T, H>,
    ) -> bool {
        let ids = outlet.receiver_ids();
        if outlet.receivers() < ids.len() {
            return false;
        }
        let new = ids.iter().any(|id| self.known.binary_search(id).is_err());
        self.known = ids;
        new
    }
}

/// Checks that sequence numbers (of transitions, of batches) arrive each exactly once, in order.
#[derive(Clone, Debug)]
pub struct SequenceCheck {
    stream: String,
    next: Option<u64>,
}

impl SequenceCheck {
    /// `stream` names the stream in errors. The first number seen starts the sequence (a receiver may attach late).
    pub fn new(stream: &str) -> Self {
        Self {
            stream: stream.to_string(),
            next: None,
        }
    }

    pub fn observe(&mut self, seq: u64) -> Result<(), ProtocolError> {
        if let Some(expected) = self.next
            && seq != expected
        {
            return Err(ProtocolError::SequenceGap {
                stream: self.stream.clone(),
                expected,
                got: seq,
            });
        }
        self.next = Some(seq + 1);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::*;

    #[test]
    fn sequence_gaps_and_repeats_are_named() {
        let mut check = SequenceCheck::new("transitions");
        for seq in 5..9 {
            check.observe(seq).unwrap();
        }
        let err = check.observe(10).unwrap_err().to_string();
        assert!(
            err.contains("transitions") && err.contains("10") && err.contains('9'),
            "{err}"
        );
        let mut check = SequenceCheck::new("obs");
        check.observe(0).unwrap();
        assert!(check.observe(0).is_err(), "a repeat is refused");
    }

    #[test]
    fn a_receiver_replacing_another_is_a_newcomer() {
        let run = crate::naming::unique_run("watch");
        {
            let config = ProtocolConfig::default();
            let sim = RunNode::open(&run, Role::Sim, &config).unwrap();
            let outlet: ObservationOutlet = sim
                .outlet(Stream::Observations, config.observation_batch_words())
                .unwrap();
            let mut watch = ReceiverWatch::new();
            assert!(!watch.newcomers(&outlet));
            let actor = RunNode::open(&run, Role::Actor, &config).unwrap();
            let first: ObservationInlet = actor.inlet(Stream::Observations).unwrap();
            assert!(watch.newcomers(&outlet));
            assert!(!watch.newcomers(&outlet), "reported once");
            drop(first);
            let second: ObservationInlet = actor.inlet(Stream::Observations).unwrap();
            assert_eq!(outlet.receivers(), 1, "the count alone cannot tell");
            assert!(watch.newcomers(&outlet));
            drop(second);
        }
        crate::node::assert_no_files_left(&run);
    }
}
