//! Exactly once across a network that loses what is in flight when a link goes down: the sim host's
//! [`Outbox`] keeps every transition batch until the learner acknowledges it and resends what was not, and the
//! learner host's [`Gate`] lets each sim's pool steps through once and in order.
//!
//! The acknowledgement is the learner's own count: each control record carries the pool steps the learner
//! has received from its sim (`learner_step`), so a batch below that count is stored and can be forgotten. A
//! resend repeats batches the gate may have let through already; the gate drops those. A batch that comes
//! early (its predecessors were lost in a cut) is dropped too and comes again with the resend. The learner
//! itself skips a forwarded repeat below its count, which covers the gate's own restart (a new gate does not
//! know what its predecessor let through).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// One sim's batches not yet acknowledged, oldest first.
struct Pending<F> {
    incarnation: Option<u32>,
    /// (pool step, frame).
    frames: VecDeque<(u64, F)>,
    /// When the learner last acknowledged something new (or the first frame was kept).
    progress: Option<Instant>,
}

impl<F> Default for Pending<F> {
    fn default() -> Self {
        Self {
            incarnation: None,
            frames: VecDeque::new(),
            progress: None,
        }
    }
}

/// The entry of sim `sim` in a per-sim table, made when the sim is first seen.
fn entry<T: Default>(table: &mut Vec<T>, sim: u32) -> &mut T {
    let sim = sim as usize;
    if table.len() <= sim {
        table.resize_with(sim + 1, T::default);
    }
    &mut table[sim]
}

/// The sim host's batches in flight to the learner, per sim id. A frame `F` is cloned for each resend: the
/// gateway keeps reference-counted bytes, so a clone copies nothing.
pub struct Outbox<F> {
    sims: Vec<Pending<F>>,
    /// Frames sent again.
    pub resent: u64,
}

impl<F> Default for Outbox<F> {
    fn default() -> Self {
        Self {
            sims: Vec::new(),
            resent: 0,
        }
    }
}

impl<F: Clone> Outbox<F> {
    fn sim(&mut self, sim: u32) -> &mut Pending<F> {
        entry(&mut self.sims, sim)
    }

    /// Keeps a frame sent for pool step `pool_step` of `sim`'s process `incarnation`. A new process of the sim
    /// starts where the learner says it holds everything before, so its predecessor's frames are dropped.
    pub fn keep(&mut self, sim: u32, incarnation: u32, pool_step: u64, frame: F, now: Instant) {
        let pending = self.sim(sim);
        if pending.incarnation != Some(incarnation) {
            pending.frames.clear();
            pending.incarnation = Some(incarnation);
        }
        if pending.frames.is_empty() {
            pending.progress = Some(now);
        }
        pending.frames.push_back((pool_step, frame));
    }

    /// Whether a frame of `sim`'s process `incarnation` was kept before (by this gateway).
    pub fn knows(&self, sim: u32, incarnation: u32) -> bool {
        self.sims
            .get(sim as usize)
            .is_some_and(|p| p.incarnation == Some(incarnation))
    }

    /// The learner holds `sim`'s pool steps below `received`.
    pub fn acknowledge(&mut self, sim: u32, received: u64, now: Instant) {
        let pending = self.sim(sim);
        let before = pending.frames.len();
        while pending.frames.front().is_some_and(|(step, _)| *step < received) {
            pending.frames.pop_front();
        }
        if pending.frames.len() < before {
            pending.progress = Some(now);
        }
    }

    /// Frames not acknowledged over all sims.
    pub fn in_flight(&self) -> usize {
        self.sims.iter().map(|p| p.frames.len()).sum()
    }

    /// The frames of every sim whose oldest frame has waited `after` without an acknowledgement, oldest first,
    /// each with its sim id; their clock starts again.
    pub fn due_for_resend(&mut self, after: Duration, now: Instant) -> Vec<(u32, F)> {
        let mut due = Vec::new();
        for (sim, pending) in self.sims.iter_mut().enumerate() {
            let waited = pending.progress.is_some_and(|t| now.duration_since(t) >= after);
            if pending.frames.is_empty() || !waited {
                continue;
            }
            pending.progress = Some(now);
            self.resent += pending.frames.len() as u64;
            due.extend(pending.frames.iter().map(|(_, f)| (sim as u32, f.clone())));
        }
        due
    }
}

/// What the gate does with a batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Admit {
    /// The next pool step of its sim: forward it.
    Forward,
    /// Let through already (a resend): drop it.
    Repeat,
    /// Its predecessors have not come (lost in a cut): drop it; the resend brings them all in order.
    Early,
    /// The first batch a restarted sim-host gateway forwarded, beyond what came before: its predecessor died
    /// with the batches in between, which can never come. Forward it; the learner counts the gap as lost.
    AfterLoss,
    /// From a process of the sim that a newer one replaced: drop it.
    Retired,
}

#[derive(Default)]
struct Lane {
    incarnation: Option<u32>,
    retired: Vec<u32>,
    /// The pool step due next; `None` until the learner's count is known.
    next: Option<u64>,
}

/// The learner host's admission of each sim's pool steps, once and in order.
#[derive(Default)]
pub struct Gate {
    lanes: Vec<Lane>,
    pub forwarded: u64,
    /// Batches forwarded across a gap that a dead gateway left.
    pub after_loss: u64,
    pub repeats: u64,
    pub early: u64,
    pub retired: u64,
}

impl Gate {
    fn lane(&mut self, sim: u32) -> &mut Lane {
        entry(&mut self.lanes, sim)
    }

    /// The learner holds `received` pool steps of `sim` (a control record): where a lane that knows nothing
    /// yet starts, and, after the learner restarted from a checkpoint (`restart`), where every lane starts again.
    pub fn learner_holds(&mut self, sim: u32, received: u64, restart: bool) {
        let lane = self.lane(sim);
        if restart || lane.next.is_none() {
            lane.next = Some(received);
            lane.incarnation = None;
        }
    }

    /// Decides on pool step `pool_step` of `sim`'s process `incarnation`; `first_from_gateway`: the first
    /// batch of that process that its host's gateway forwarded (its predecessor may have died with more).
    pub fn admit(&mut self, sim: u32, incarnation: u32, pool_step: u64, first_from_gateway: bool) -> Admit {
        let lane = self.lane(sim);
        let verdict = match lane.next {
            _ if lane.retired.contains(&incarnation) => Admit::Retired,
            // Nothing known yet: only a control record says where the learner is.
            None => Admit::Early,
            Some(next) if pool_step > next && first_from_gateway && lane.incarnation == Some(incarnation) => {
                lane.next = Some(pool_step + 1);
                Admit::AfterLoss
            }
            Some(next) if pool_step > next => Admit::Early,
            Some(next) => {
                if lane.incarnation.is_some_and(|current| current != incarnation) {
                    // A new process of the sim: it starts at or below the learner's count (the learner skips
                    // what it holds), never above what came before it, so it takes over here.
                    let old = lane.incarnation.take().expect("checked above");
                    lane.retired.push(old);
                }
                lane.incarnation = Some(incarnation);
                if pool_step == next {
                    lane.next = Some(next + 1);
                    Admit::Forward
                } else {
                    Admit::Repeat
                }
            }
        };
        match verdict {
            Admit::Forward => self.forwarded += 1,
            Admit::AfterLoss => {
                self.forwarded += 1;
                self.after_loss += 1;
            }
            Admit::Repeat => self.repeats += 1,
            Admit::Early => self.early += 1,
            Admit::Retired => self.retired += 1,
        }
        verdict
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_outbox_forgets_what_the_learner_holds_and_resends_the_rest_in_order() {
        let t0 = Instant::now();
        let mut outbox = Outbox::default();
        for step in 0..5 {
            outbox.keep(1, 100, step, vec![step as u8], t0);
        }
        outbox.acknowledge(1, 2, t0);
        assert_eq!(outbox.in_flight(), 3);
        let wait = Duration::from_millis(300);
        assert!(outbox.due_for_resend(wait, t0 + Duration::from_millis(100)).is_empty());
        let due = outbox.due_for_resend(wait, t0 + wait);
        assert_eq!(due, vec![(1, vec![2u8]), (1, vec![3]), (1, vec![4])]);
        // The clock starts again after a resend.
        assert!(outbox.due_for_resend(wait, t0 + wait).is_empty());
        assert_eq!(outbox.resent, 3);
        // A new process of the sim replaces its predecessor's frames.
        outbox.keep(1, 200, 2, vec![9], t0);
        assert_eq!(outbox.in_flight(), 1);
        outbox.acknowledge(1, 3, t0);
        assert_eq!(outbox.in_flight(), 0);
    }

    #[test]
    fn the_gate_lets_each_pool_step_through_once_in_order() {
        let mut gate = Gate::default();
        assert_eq!(gate.admit(0, 7, 0, false), Admit::Early, "no count from the learner yet");
        gate.learner_holds(0, 3, false);
        assert_eq!(gate.admit(0, 7, 2, false), Admit::Repeat);
        assert_eq!(gate.admit(0, 7, 3, false), Admit::Forward);
        assert_eq!(gate.admit(0, 7, 5, false), Admit::Early, "4 was lost in a cut");
        assert_eq!(gate.admit(0, 7, 4, false), Admit::Forward);
        assert_eq!(gate.admit(0, 7, 5, false), Admit::Forward);
        assert_eq!(gate.admit(0, 7, 4, false), Admit::Repeat);
        // A later count of the same learner does not move a lane that knows better.
        gate.learner_holds(0, 2, false);
        assert_eq!(gate.admit(0, 7, 6, false), Admit::Forward);
        // A restarted sim process starts at or below the learner's count; its predecessor's resends are refused.
        assert_eq!(gate.admit(0, 8, 9, false), Admit::Early, "above what came before: its first batch was lost");
        assert_eq!(gate.admit(0, 8, 5, false), Admit::Repeat);
        assert_eq!(gate.admit(0, 7, 7, false), Admit::Retired);
        assert_eq!(gate.admit(0, 8, 7, false), Admit::Forward);
        // A learner resumed from its checkpoint: every lane starts at its count again.
        gate.learner_holds(0, 4, true);
        assert_eq!(gate.admit(0, 8, 4, false), Admit::Forward);
        assert_eq!((gate.forwarded, gate.repeats, gate.early, gate.retired), (6, 3, 3, 1));
        // A restarted gateway's first batch beyond the lane: what lay between died with its predecessor.
        assert_eq!(gate.admit(0, 8, 9, true), Admit::AfterLoss);
        assert_eq!(gate.admit(0, 8, 10, false), Admit::Forward);
        assert_eq!(gate.admit(0, 8, 9, true), Admit::Repeat, "its resend");
        // Sims are independent.
        gate.learner_holds(3, 0, false);
        assert_eq!(gate.admit(3, 1, 0, false), Admit::Forward);
    }
}
