//! What the learner has received from the simulators, per sim id and in all: the exactly-once bookkeeping
//! (pool steps and sequence numbers due, the processes that delivered them, what a restarted one resent)
//! kept apart from the pacing that decides what they may send next.

use anyhow::{Context, Result, bail};
use protocol::{BatchHeader, ControlKind, ControlRecord};
use shared::console;
use shared::run_stats::{IncarnationReceipt, SimReceipt};

use crate::replay::{ReplayBuffer, Transition};

/// What the learner has received from one sim id.
#[derive(Default)]
pub struct SimFeed {
    /// Pool steps received (stored).
    pub received: u64,
    /// Sequence number of the next transition due.
    pub expected_seq: u64,
    /// Sequence number of the first transition stored (by this process, or the checkpoint's next).
    first_seq: Option<u64>,
    /// The process id on its newest batches.
    incarnation: Option<u32>,
    /// A new process took over from a dead one and may resend pool steps already received.
    rejoining: bool,
    /// The step budget last granted.
    pub last_budget: u64,
    /// What each of its processes delivered.
    incarnations: Vec<IncarnationReceipt>,
}

impl SimFeed {
    /// The first sequence number stored, or the next due when nothing was.
    fn first_seq(&self) -> u64 {
        self.first_seq.unwrap_or(self.expected_seq)
    }
}

/// Every sim's feed and the totals over them.
pub struct SimFeeds {
    num_envs: u64,
    /// Pool steps received, over all sims.
    pub received: u64,
    /// Per sim id.
    pub sims: Vec<SimFeed>,
    pub received_transitions: u64,
    pub skipped_transitions: u64,
    /// A simulator is sending (cleared when one is found gone, so its successor is announced).
    pub attached: bool,
}

impl SimFeeds {
    pub fn new(num_sims: usize, num_envs: u64) -> Self {
        Self {
            num_envs,
            received: 0,
            sims: (0..num_sims).map(|_| SimFeed::default()).collect(),
            received_transitions: 0,
            skipped_transitions: 0,
            attached: false,
        }
    }

    pub fn env_steps(&self) -> u64 {
        self.received * self.num_envs
    }

    /// Checks a pool step's numbers and puts its transitions into the replay buffer. False when it repeats pool
    /// steps already received from a sim's predecessor (skipped and counted).
    pub fn store<'a>(
        &mut self,
        header: &BatchHeader,
        payload: impl ExactSizeIterator<Item = protocol::TransitionRecordRef<'a>>,
        replay: &mut ReplayBuffer,
    ) -> Result<bool> {
        let num_sims = self.sims.len();
        let sim = header.sim_id as usize;
        let Some(feed) = self.sims.get_mut(sim) else {
            bail!(
                "transitions from sim {sim}, but pipeline.num_sims = {num_sims}: give every sim-proc a --sim-id \
                 below it and the same config as the learner"
            );
        };
        if !self.attached {
            self.attached = true;
            console::message(&format!(
                "learner-proc: simulator attached (pool step {})",
                header.seq
            ));
        }
        if feed.incarnation != Some(header.incarnation) {
            // A new process of this sim id: after a predecessor, it may resend what was received already.
            feed.rejoining = feed.incarnation.is_some();
            if feed.rejoining {
                // The successor resets its envs: the predecessor's episodes under way end here, or the first
                // episodes of the successor would continue them in the replay buffer (and HER across them).
                let base = sim * self.num_envs as usize;
                replay.truncate_open_episodes_of(base..base + self.num_envs as usize);
            }
            feed.incarnation = Some(header.incarnation);
            feed.incarnations.push(IncarnationReceipt {
                pid: header.incarnation,
                ..IncarnationReceipt::default()
            });
        }
        let receipt = feed.incarnations.last_mut().expect("pushed above");
        let pool_step = header.seq;
        // A gateway restarted on this host may bring again what its predecessor delivered; a local sim's
        // process never repeats itself.
        if pool_step < feed.received && (feed.rejoining || header.forwarded()) {
            receipt.resent += payload.len() as u64;
            self.skipped_transitions += payload.len() as u64;
            return Ok(false);
        }
        if pool_step > feed.received && header.forwarded() && header.first_from_gateway() {
            self.account_loss(sim, pool_step, payload.len() as u64, replay);
        }
        let feed = &mut self.sims[sim];
        let receipt = feed.incarnations.last_mut().expect("pushed above");
        if pool_step != feed.received {
            bail!(
                "transitions of sim {sim}: pool step {pool_step} arrived where {} was due (lost or repeated samples)",
                feed.received
            );
        }
        feed.rejoining = false;
        for t in payload {
            if t.seq() != feed.expected_seq {
                bail!(
                    "transitions of sim {sim}: sequence number {} where {} was due (lost or repeated samples)",
                    t.seq(),
                    feed.expected_seq
                );
            }
            feed.first_seq.get_or_insert(t.seq());
            feed.expected_seq += 1;
            receipt.stored += 1;
            self.received_transitions += 1;
            replay
                .push_env(t.env_id() as usize, &Transition::from(t))
                .with_context(|| format!("transition {} of sim {sim}", t.seq()))?;
        }
        feed.received += 1;
        self.received += 1;
        Ok(true)
    }

    /// The pool steps of `sim` from its count up to `pool_step` went with a host's gateway that died: they are
    /// skipped and counted, and the envs' open episodes end here (their transitions have a hole).
    fn account_loss(&mut self, sim: usize, pool_step: u64, envs: u64, replay: &mut ReplayBuffer) {
        let feed = &mut self.sims[sim];
        let lost_steps = pool_step - feed.received;
        let receipt = feed.incarnations.last_mut().expect("an incarnation is pushed before");
        receipt.lost += lost_steps * envs;
        feed.received = pool_step;
        feed.expected_seq += lost_steps * envs;
        self.received += lost_steps;
        let base = sim * self.num_envs as usize;
        replay.truncate_open_episodes_of(base..base + self.num_envs as usize);
        console::message(&format!(
            "learner-proc: sim {sim}: {lost_steps} pool step(s) ({} transitions) lost with a host's gateway that              died; continuing at pool step {pool_step}",
            lost_steps * envs
        ));
    }

    /// One record per sim: its budget granted last and the pool steps received from it.
    pub fn control_records(&self, kind: ControlKind) -> Vec<ControlRecord> {
        self.sims
            .iter()
            .enumerate()
            .map(|(i, f)| ControlRecord::new(kind, f.last_budget, f.received).for_sim(i as u32))
            .collect()
    }

    /// What `learner_stats.json` says of each sim.
    pub fn receipts(&self) -> Vec<SimReceipt> {
        self.sims
            .iter()
            .enumerate()
            .map(|(i, f)| SimReceipt {
                sim_id: i as u32,
                pool_steps: f.received,
                first_seq: f.first_seq(),
                next_seq: f.expected_seq,
                incarnations: f.incarnations.clone(),
            })
            .collect()
    }

    /// `first..next` sequence numbers of each sim, for the last line of a run.
    pub fn seq_ranges(&self) -> String {
        let ranges: Vec<String> = self
            .sims
            .iter()
            .map(|f| format!("{}..{}", f.first_seq(), f.expected_seq))
            .collect();
        ranges.join(", ")
    }

    /// Per sim: pool steps received and the next sequence number due (the checkpoint's `learner/sim_feeds`).
    pub fn checkpoint_pairs(&self) -> Vec<u64> {
        self.sims
            .iter()
            .flat_map(|f| [f.received, f.expected_seq])
            .collect()
    }

    /// The counts of a checkpoint: `pairs` as [`SimFeeds::checkpoint_pairs`] wrote them, or, from a checkpoint
    /// before several sims, sim 0's `expected_seq` alone (one sim had it all).
    pub fn restore(&mut self, received: u64, pairs: Option<&[u64]>, expected_seq: u64) {
        self.received = received;
        match pairs {
            Some(pairs) => {
                for (feed, pair) in self.sims.iter_mut().zip(pairs.chunks_exact(2)) {
                    feed.received = pair[0];
                    feed.expected_seq = pair[1];
                }
            }
            None => {
                self.sims[0].received = received;
                self.sims[0].expected_seq = expected_seq;
            }
        }
        for feed in &mut self.sims {
            feed.first_seq = Some(feed.expected_seq);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::RecordShape;

    const OBS: usize = 3;
    const ENVS: u64 = 2;

    /// Pool step `k` of a sim's process `pid`, its transitions numbered as the sims number them.
    fn pool_step(k: u64, pid: u32, flags: u32) -> (BatchHeader, Vec<u32>) {
        let shape = RecordShape::new(OBS);
        let mut words = vec![0; ENVS as usize * shape.transition_words()];
        for (i, mut t) in shape.transitions_mut(&mut words).enumerate() {
            t.set_seq(k * ENVS + i as u64);
            t.set_env_id(i as u32);
            t.write_observation(&[0.0; OBS]);
            t.write_next_observation(&[0.0; OBS]);
        }
        let header = BatchHeader {
            incarnation: pid,
            flags,
            ..BatchHeader::new(k)
        };
        (header, words)
    }

    fn store(feeds: &mut SimFeeds, replay: &mut ReplayBuffer, step: (BatchHeader, Vec<u32>)) -> Result<bool> {
        let (header, words) = step;
        feeds.store(&header, RecordShape::new(OBS).transitions(&words), replay)
    }

    #[test]
    fn forwarded_repeats_are_skipped_a_dead_gateways_gap_is_counted_any_other_is_an_error() {
        let forwarded = BatchHeader::FORWARDED;
        let first = BatchHeader::FORWARDED | BatchHeader::FIRST_FROM_GATEWAY;
        let mut replay = ReplayBuffer::with_envs(64, ENVS as usize, OBS).unwrap();
        let mut feeds = SimFeeds::new(1, ENVS);
        for k in 0..3 {
            assert!(store(&mut feeds, &mut replay, pool_step(k, 7, forwarded)).unwrap());
        }
        // A restarted learner-host gateway brings pool step 1 again: skipped and counted.
        assert!(!store(&mut feeds, &mut replay, pool_step(1, 7, forwarded)).unwrap());
        // The same repeat from a local sim's own process is an error.
        let err = store(&mut feeds, &mut replay, pool_step(1, 7, 0)).unwrap_err().to_string();
        assert!(err.contains("pool step 1 arrived where 3 was due"), "{err}");
        // A gap: an error, unless it is the first batch a restarted sim-host gateway forwarded.
        let err = store(&mut feeds, &mut replay, pool_step(5, 7, forwarded)).unwrap_err().to_string();
        assert!(err.contains("pool step 5 arrived where 3 was due"), "{err}");
        assert!(store(&mut feeds, &mut replay, pool_step(5, 7, first)).unwrap());
        assert!(store(&mut feeds, &mut replay, pool_step(6, 7, forwarded)).unwrap());
        let receipt = &feeds.receipts()[0];
        assert_eq!((receipt.pool_steps, receipt.first_seq, receipt.next_seq), (7, 0, 14));
        let [process] = receipt.incarnations.as_slice() else { panic!("{receipt:?}") };
        assert_eq!((process.stored, process.resent, process.lost), (10, 2, 4));
    }
}
