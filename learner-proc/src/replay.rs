//! The learner's replay buffer: every transition the learner has seen, in a fixed-size ring, and the minibatch
//! the CrossQ / SAC updates consume.
//!
//! Storage is struct-of-arrays (one flat `Vec` per field) so that a minibatch is gathered with row copies and
//! the buffer's memory is exactly what it stores: per transition 32 f32 (obs 14, action 2, reward 1, its
//! goal-free part 1, next_obs 14), two flag bytes (terminated, truncated), the episode bookkeeping HER needs
//! (episode start slot and episode length, u32 each) and a sequence number (u64): 146 B, so 146 MB for 1e6
//! transitions.
//! next_obs is stored as-is rather than read from the next slot: simpler, and correct across episode ends
//! and interleaved envs, at 56 MB per 1e6 transitions.
//!
//! The episode bookkeeping follows SB3's `HerReplayBuffer` (`ep_start`, `ep_length`): a slot's episode length
//! is 0 until its episode has finished, and when the ring starts to overwrite an old episode the whole old
//! episode is invalidated, so only finished, intact episodes are ever relabelled (see [`crate::her`]).
//!
//! With several envs (a sim process stepping N envs) each env owns a partition of the slots and its own ring,
//! so every episode stays contiguous, as HER's index arithmetic needs.
//!
//! The storage is allocated at full capacity when the buffer is made, fallibly: a buffer the machine cannot hold
//! is an error naming `learner.buffer_size` (the learner's memory plan, `crate::memory`, refuses most such
//! configs before this point). A checkpoint stores the filled part of each ring only (`crate::checkpoint`).
//!
//! Sampling is uniform with replacement from a ChaCha8 stream seeded by the caller; indices are drawn with an
//! explicit integer method ([`uniform_below`]) so the same seed gives the same indices on every machine.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

pub use shared::robot::ACTION_DIM;

pub use crate::batch::Batch;

/// One transition as the learner receives it from the simulator.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    /// The observation at s, of the buffer's width.
    pub obs: Vec<f32>,
    pub action: [f32; ACTION_DIM],
    pub reward: f32,
    /// The part of `reward` that does not depend on the goal (a collision penalty), which HER keeps.
    pub goal_free_reward: f32,
    pub next_obs: Vec<f32>,
    /// The episode ended in a terminal state (success, or a terminal collision): no bootstrap.
    pub terminated: bool,
    /// The episode was cut (time limit, left the workspace): bootstrap from next_obs.
    pub truncated: bool,
}

impl Transition {
    /// True when this transition closes its episode.
    pub fn ends_episode(&self) -> bool {
        self.terminated || self.truncated
    }
}

impl From<protocol::TransitionRecordRef<'_>> for Transition {
    /// A transition as the simulator publishes it, read in place. Any non-zero flag counts as set.
    fn from(t: protocol::TransitionRecordRef<'_>) -> Self {
        Self {
            obs: t.observation().collect(),
            action: t.action(),
            reward: t.reward(),
            goal_free_reward: t.goal_free_reward(),
            next_obs: t.next_observation().collect(),
            terminated: t.is_terminated(),
            truncated: t.is_truncated(),
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum ReplayError {
    #[error("replay capacity must be at least 1 and below 2^32, got {0}")]
    BadCapacity(usize),
    #[error("transition `{field}` has {got} observation values, the buffer's rows hold {expected} (task.observation)")]
    ObsWidth {
        field: &'static str,
        got: usize,
        expected: usize,
    },
    #[error(
        "replay capacity {capacity} cannot be split among {n_envs} envs (need 1 <= n_envs <= capacity)"
    )]
    BadEnvCount { n_envs: usize, capacity: usize },
    #[error("transition from env {env}, but the replay buffer has {n_envs} env rings")]
    UnknownEnv { env: usize, n_envs: usize },
    #[error(
        "config key `learner.buffer_size` = {capacity}: cannot allocate the replay buffer's {bytes} B ({why}); \
         lower learner.buffer_size"
    )]
    OutOfMemory { capacity: usize, bytes: u64, why: String },
    #[error("batch size must be at least 1, got {0}")]
    EmptyBatch(usize),
    #[error("cannot sample from an empty replay buffer")]
    Empty,
    #[error(
        "no finished episode in the replay buffer yet: HER samples only finished episodes \
         (choose learning_starts above the episode time limit)"
    )]
    NoFinishedEpisode,
    #[error("bad HER config: {0}")]
    BadHerConfig(String),
    #[error("non-finite value in transition field `{field}` (index {index}): {value}")]
    NonFinite {
        field: &'static str,
        index: usize,
        value: f32,
    },
}

/// One env's ring: its partition of the slots and where it stands in it (indices local to the partition).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct EnvRing {
    /// Next local slot to write.
    pub(crate) pos: usize,
    /// Local slots holding a transition (saturates at the partition size).
    pub(crate) len: usize,
    /// Local slot where the episode under way started.
    pub(crate) current_ep_start: usize,
}

/// Fixed-capacity rings of transitions (struct-of-arrays), one ring per env so that every episode is
/// contiguous in its ring, as HER's index arithmetic needs (SB3 lays its buffer out as `[pos, env]` for the
/// same reason). With one env the buffer is a single ring over all slots.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    /// Values per observation: a value rather than the task's constant, so that the layout can become run-time
    /// data (transitions still carry the task's `OBS_DIM` for now).
    obs_dim: usize,
    /// Slots per env partition; env `e` owns slots `e * part .. (e + 1) * part`.
    part: usize,
    rings: Vec<EnvRing>,
    /// Slots holding a transition, over all envs.
    len: usize,
    /// Sequence number the next transition gets; counts every transition ever added.
    next_seq: u64,
    /// Number of slots whose episode is finished and intact (ep_length > 0).
    valid: usize,
    pub(crate) obs: Vec<f32>,
    pub(crate) actions: Vec<f32>,
    pub(crate) rewards: Vec<f32>,
    /// The part of each reward that does not depend on the goal (a collision penalty): HER adds it back.
    pub(crate) goal_free_rewards: Vec<f32>,
    pub(crate) next_obs: Vec<f32>,
    pub(crate) terminated: Vec<u8>,
    pub(crate) truncated: Vec<u8>,
    /// Slot (global) of the first transition of this slot's episode.
    pub(crate) ep_start: Vec<u32>,
    /// Length of this slot's episode once it has finished; 0 while under way, unwritten or invalidated.
    pub(crate) ep_length: Vec<u32>,
    pub(crate) seq: Vec<u64>,
}

impl ReplayBuffer {
    /// A buffer for one env, of observations of `obs_dim` values.
    pub fn new(capacity: usize, obs_dim: usize) -> Result<Self, ReplayError> {
        Self::with_envs(capacity, 1, obs_dim)
    }

    /// A buffer for `n_envs` envs, each with `capacity / n_envs` slots, of observations of `obs_dim` values.
    pub fn with_envs(capacity: usize, n_envs: usize, obs_dim: usize) -> Result<Self, ReplayError> {
        if capacity == 0 || capacity >= u32::MAX as usize {
            return Err(ReplayError::BadCapacity(capacity));
        }
        if n_envs == 0 || capacity / n_envs == 0 {
            return Err(ReplayError::BadEnvCount { n_envs, capacity });
        }
        let part = capacity / n_envs;
        let capacity = part * n_envs;
        // Fallible: a buffer the machine cannot hold is an error naming the key, not an abort.
        let floats = |width: usize| {
            capacity
                .checked_mul(width)
                .ok_or_else(|| ReplayError::OutOfMemory {
                    capacity,
                    bytes: (capacity as u64).saturating_mul(crate::memory::replay_slot_bytes(obs_dim)),
                    why: "larger than any address space".into(),
                })
                .and_then(|n| zeroed(n, capacity, obs_dim))
        };
        Ok(Self {
            obs_dim,
            part,
            rings: vec![EnvRing::default(); n_envs],
            len: 0,
            next_seq: 0,
            valid: 0,
            obs: floats(obs_dim)?,
            actions: floats(ACTION_DIM)?,
            rewards: zeroed(capacity, capacity, obs_dim)?,
            goal_free_rewards: zeroed(capacity, capacity, obs_dim)?,
            next_obs: floats(obs_dim)?,
            terminated: zeroed(capacity, capacity, obs_dim)?,
            truncated: zeroed(capacity, capacity, obs_dim)?,
            ep_start: zeroed(capacity, capacity, obs_dim)?,
            ep_length: zeroed(capacity, capacity, obs_dim)?,
            seq: zeroed(capacity, capacity, obs_dim)?,
        })
    }

    /// Closes every env's episode under way as truncated at its last stored transition (bootstrapped, not
    /// terminal). A resumed run calls it: its simulator starts new episodes, and without the cut the first of
    /// them would continue the old one in the ring, one episode across a reset that HER would relabel across.
    /// Returns how many episodes it closed.
    pub fn truncate_open_episodes(&mut self) -> usize {
        self.truncate_open_episodes_of(0..self.rings.len())
    }

    /// [`ReplayBuffer::truncate_open_episodes`] for the env rings `envs` only: those of a simulator replaced by
    /// a successor, which resets its envs when it joins.
    pub fn truncate_open_episodes_of(&mut self, envs: std::ops::Range<usize>) -> usize {
        let mut closed = 0;
        for env in envs.start..envs.end.min(self.rings.len()) {
            let ring = self.rings[env];
            if ring.len == 0 {
                continue;
            }
            let last = env * self.part + (ring.pos + self.part - 1) % self.part;
            if self.terminated[last] != 0 || self.truncated[last] != 0 {
                continue;
            }
            self.truncated[last] = 1;
            self.close_episode(env);
            closed += 1;
        }
        closed
    }

    /// Values per observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Total slots (a multiple of the env count).
    pub fn capacity(&self) -> usize {
        self.part * self.rings.len()
    }

    pub fn n_envs(&self) -> usize {
        self.rings.len()
    }

    /// Slots per env.
    pub fn partition(&self) -> usize {
        self.part
    }

    /// Number of stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Transitions ever added (the sequence number of the next one).
    pub fn total_added(&self) -> u64 {
        self.next_seq
    }

    /// Stored transitions that belong to finished, intact episodes (what HER may sample).
    pub fn valid_len(&self) -> usize {
        self.valid
    }

    /// Bytes held by the buffer's storage (allocated for full capacity up front).
    pub fn memory_bytes(&self) -> usize {
        self.obs.capacity() * size_of::<f32>()
            + self.actions.capacity() * size_of::<f32>()
            + self.rewards.capacity() * size_of::<f32>()
            + self.goal_free_rewards.capacity() * size_of::<f32>()
            + self.next_obs.capacity() * size_of::<f32>()
            + self.terminated.capacity()
            + self.truncated.capacity()
            + self.ep_start.capacity() * size_of::<u32>()
            + self.ep_length.capacity() * size_of::<u32>()
            + self.seq.capacity() * size_of::<u64>()
            + self.rings.capacity() * size_of::<EnvRing>()
    }

    /// Appends a transition of env 0 (see [`ReplayBuffer::push_env`]).
    pub fn push(&mut self, t: &Transition) -> Result<(), ReplayError> {
        self.push_env(0, t)
    }

    /// Appends a transition of env `env`, overwriting that env's oldest one when its ring is full. A
    /// non-finite value is refused (it would poison every batch that samples it), as is an unknown env.
    pub fn push_env(&mut self, env: usize, t: &Transition) -> Result<(), ReplayError> {
        if env >= self.rings.len() {
            return Err(ReplayError::UnknownEnv {
                env,
                n_envs: self.rings.len(),
            });
        }
        for (field, row) in [("obs", &t.obs), ("next_obs", &t.next_obs)] {
            if row.len() != self.obs_dim {
                return Err(ReplayError::ObsWidth {
                    field,
                    got: row.len(),
                    expected: self.obs_dim,
                });
            }
        }
        check_finite("obs", &t.obs)?;
        check_finite("action", &t.action)?;
        check_finite("reward", &[t.reward, t.goal_free_reward])?;
        check_finite("next_obs", &t.next_obs)?;

        let base = env * self.part;
        let ring = self.rings[env];
        let slot = base + ring.pos;
        self.invalidate_episode_at(slot);

        let d = self.obs_dim;
        self.obs[slot * d..(slot + 1) * d].copy_from_slice(&t.obs);
        self.actions[slot * ACTION_DIM..(slot + 1) * ACTION_DIM].copy_from_slice(&t.action);
        self.rewards[slot] = t.reward;
        self.goal_free_rewards[slot] = t.goal_free_reward;
        self.next_obs[slot * d..(slot + 1) * d].copy_from_slice(&t.next_obs);
        self.terminated[slot] = t.terminated as u8;
        self.truncated[slot] = t.truncated as u8;
        self.ep_start[slot] = (base + ring.current_ep_start) as u32;
        self.ep_length[slot] = 0;
        self.seq[slot] = self.next_seq;

        self.next_seq += 1;
        let ring = &mut self.rings[env];
        ring.pos = (ring.pos + 1) % self.part;
        if ring.len < self.part {
            ring.len += 1;
            self.len += 1;
        }

        if t.ends_episode() {
            self.close_episode(env);
        }
        Ok(())
    }

    /// SB3 `add`: when a ring is about to overwrite a slot of a finished episode, that whole episode (from
    /// this slot to its end) stops being sampleable.
    fn invalidate_episode_at(&mut self, slot: usize) {
        let length = self.ep_length[slot] as usize;
        if length == 0 {
            return;
        }
        let base = slot / self.part * self.part;
        let local = slot - base;
        let start = self.ep_start[slot] as usize - base;
        let end = start + length;
        // Local slots from `local` to the episode's end (unwrapped), as SB3's `np.arange(self.pos, episode_end)`.
        let mut unwrapped = if local >= start {
            local
        } else {
            local + self.part
        };
        while unwrapped < end {
            let i = base + unwrapped % self.part;
            if self.ep_length[i] > 0 {
                self.ep_length[i] = 0;
                self.valid -= 1;
            }
            unwrapped += 1;
        }
    }

    /// SB3 `_compute_episode_length`: stamps the episode's length on all its slots.
    fn close_episode(&mut self, env: usize) {
        let base = env * self.part;
        let ring = &mut self.rings[env];
        let start = ring.current_ep_start;
        let mut end = ring.pos;
        // SB3 tests `end < start`, which gives an episode exactly as long as the ring a length of 0; `<=`
        // keeps it sampleable.
        if end <= start {
            end += self.part;
        }
        ring.current_ep_start = ring.pos;
        let length = end - start;
        for unwrapped in start..end {
            let i = base + unwrapped % self.part;
            if self.ep_length[i] == 0 {
                self.valid += 1;
            }
            self.ep_length[i] = length as u32;
        }
    }

    /// Copies slot `slot` into row `row` of `batch` as stored.
    pub(crate) fn copy_into(&self, slot: usize, batch: &mut Batch, row: usize) {
        let d = self.obs_dim;
        batch.obs[row * d..(row + 1) * d].copy_from_slice(&self.obs[slot * d..(slot + 1) * d]);
        batch.actions[row * ACTION_DIM..(row + 1) * ACTION_DIM]
            .copy_from_slice(&self.actions[slot * ACTION_DIM..(slot + 1) * ACTION_DIM]);
        batch.rewards[row] = self.rewards[slot];
        batch.next_obs[row * d..(row + 1) * d]
            .copy_from_slice(&self.next_obs[slot * d..(slot + 1) * d]);
        batch.terminated[row] = self.terminated[slot] as f32;
    }

    /// The range slots are drawn from: with one env the filled prefix, else all slots (unfilled ones rejected).
    fn draw_range(&self) -> u64 {
        if self.rings.len() == 1 {
            self.len as u64
        } else {
            self.capacity() as u64
        }
    }

    fn is_filled(&self, slot: usize) -> bool {
        let env = slot / self.part;
        slot - env * self.part < self.rings[env].len
    }

    /// A slot drawn uniformly among the stored transitions.
    pub fn sample_slot(&self, rng: &mut ChaCha8Rng) -> Result<usize, ReplayError> {
        if self.len == 0 {
            return Err(ReplayError::Empty);
        }
        loop {
            let slot = uniform_below(rng, self.draw_range()) as usize;
            if self.is_filled(slot) {
                return Ok(slot);
            }
        }
    }

    /// A slot drawn uniformly among the transitions of finished, intact episodes (rejection: the rejected
    /// share is the episodes under way, partly overwritten ones and, with several envs, unfilled slots).
    pub fn sample_valid_slot(&self, rng: &mut ChaCha8Rng) -> Result<usize, ReplayError> {
        if self.valid == 0 {
            return Err(ReplayError::NoFinishedEpisode);
        }
        loop {
            let slot = uniform_below(rng, self.draw_range()) as usize;
            if self.ep_length[slot] > 0 {
                return Ok(slot);
            }
        }
    }

    /// Fills `batch` with `batch.size` transitions drawn uniformly with replacement (no relabelling).
    pub fn sample_uniform(
        &self,
        rng: &mut ChaCha8Rng,
        batch: &mut Batch,
    ) -> Result<(), ReplayError> {
        check_batch(batch)?;
        for row in 0..batch.size {
            let slot = self.sample_slot(rng)?;
            self.copy_into(slot, batch, row);
        }
        Ok(())
    }

    /// Per-env cursors, the sequence counter and the valid count, for checkpoints.
    pub(crate) fn cursor(&self) -> (&[EnvRing], u64, usize) {
        (&self.rings, self.next_seq, self.valid)
    }

    /// Restores what [`ReplayBuffer::cursor`] gave; the caller has checked every ring against the partition.
    pub(crate) fn set_cursor(&mut self, rings: &[EnvRing], next_seq: u64, valid: usize) {
        self.rings.copy_from_slice(rings);
        self.len = rings.iter().map(|r| r.len).sum();
        self.next_seq = next_seq;
        self.valid = valid;
    }

    /// Sequence number of the transition in `slot`.
    pub fn seq_at(&self, slot: usize) -> u64 {
        self.seq[slot]
    }

    /// Episode start slot and finished length (0 while under way) of the transition in `slot`.
    pub fn episode_at(&self, slot: usize) -> (usize, usize) {
        (self.ep_start[slot] as usize, self.ep_length[slot] as usize)
    }
}

pub(crate) fn check_batch(batch: &Batch) -> Result<(), ReplayError> {
    if batch.size == 0 {
        return Err(ReplayError::EmptyBatch(0));
    }
    Ok(())
}

/// `len` zeros, or the error of a buffer of `capacity` slots that does not fit.
fn zeroed<T: Clone + Default>(len: usize, capacity: usize, obs_dim: usize) -> Result<Vec<T>, ReplayError> {
    crate::memory::try_zeroed(len).map_err(|e| ReplayError::OutOfMemory {
        capacity,
        bytes: capacity as u64 * crate::memory::replay_slot_bytes(obs_dim),
        why: e.to_string(),
    })
}

fn check_finite(field: &'static str, values: &[f32]) -> Result<(), ReplayError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(ReplayError::NonFinite {
            field,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

/// A uniform integer in [0, n), n > 0, by Lemire's widening multiply with rejection: exact, and defined only in
/// terms of `next_u64`, so identical on every platform and independent of `rand`'s distribution internals.
pub fn uniform_below(rng: &mut ChaCha8Rng, n: u64) -> u64 {
    debug_assert!(n > 0);
    let threshold = n.wrapping_neg() % n;
    loop {
        let m = (rng.next_u64() as u128) * (n as u128);
        if (m as u64) >= threshold {
            return (m >> 64) as u64;
        }
    }
}

#[cfg(test)]
mod tests {
    const OBS_DIM: usize = 14;
    use super::*;
    use rand::SeedableRng;

    fn transition(step: usize, ends: bool) -> Transition {
        let mut obs = [0.0; OBS_DIM];
        obs[0] = step as f32;
        let mut next_obs = obs;
        next_obs[0] = step as f32 + 1.0;
        Transition {
            obs: obs.to_vec(),
            action: [0.1, -0.1],
            reward: -(step as f32),
            goal_free_reward: 0.0,
            next_obs: next_obs.to_vec(),
            terminated: false,
            truncated: ends,
        }
    }

    #[test]
    fn same_seed_gives_same_batch_and_different_seed_differs() {
        let mut buffer = ReplayBuffer::new(1000, OBS_DIM).unwrap();
        for step in 0..700 {
            buffer.push(&transition(step, step % 50 == 49)).unwrap();
        }
        let draw = |seed: u64| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut batch = Batch::new(64, OBS_DIM);
            buffer.sample_uniform(&mut rng, &mut batch).unwrap();
            batch
        };
        assert_eq!(draw(7), draw(7));
        assert_ne!(draw(7).obs, draw(8).obs);
    }

    #[test]
    fn uniform_below_is_pinned_for_a_seed() {
        // The first indices of seed 9527 for n = 1000: a change here means every run's sampling changed.
        let mut rng = ChaCha8Rng::seed_from_u64(9527);
        let first: Vec<u64> = (0..5).map(|_| uniform_below(&mut rng, 1000)).collect();
        assert_eq!(first, [500, 495, 34, 499, 919]);
    }

    #[test]
    fn uniform_below_covers_its_range_evenly() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut counts = [0usize; 10];
        for _ in 0..100_000 {
            counts[uniform_below(&mut rng, 10) as usize] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "counts {counts:?}");
        }
    }

    #[test]
    fn ring_overwrites_oldest_and_keeps_sequence_numbers() {
        let mut buffer = ReplayBuffer::new(10, OBS_DIM).unwrap();
        for step in 0..25 {
            buffer.push(&transition(step, false)).unwrap();
        }
        assert_eq!(buffer.len(), 10);
        assert_eq!(buffer.total_added(), 25);
        // Slot 4 was written last by step 24, slot 5 by step 15.
        assert_eq!(buffer.seq_at(4), 24);
        assert_eq!(buffer.seq_at(5), 15);
        assert_eq!(buffer.obs[5 * OBS_DIM], 15.0);
    }

    #[test]
    fn episodes_get_lengths_when_finished_and_lose_them_when_overwritten() {
        let mut buffer = ReplayBuffer::new(10, OBS_DIM).unwrap();
        for step in 0..4 {
            buffer.push(&transition(step, step == 3)).unwrap();
        }
        for step in 0..3 {
            buffer.push(&transition(step, false)).unwrap();
        }
        assert_eq!(buffer.valid_len(), 4);
        assert_eq!(buffer.episode_at(2), (0, 4));
        assert_eq!(buffer.episode_at(5), (4, 0));
        // Finish the second episode across the wrap: slots 4..=9 and 0..=1 (8 steps).
        for step in 3..8 {
            buffer.push(&transition(step, step == 7)).unwrap();
        }
        // Writing slots 0 and 1 invalidated the whole first episode (slots 0..=3), before the second one
        // finished on slots 4..=1.
        assert_eq!(buffer.episode_at(1), (4, 8));
        assert_eq!(buffer.episode_at(9), (4, 8));
        assert_eq!(buffer.episode_at(2).1, 0);
        assert_eq!(buffer.episode_at(3).1, 0);
        assert_eq!(buffer.valid_len(), 8);
    }

    #[test]
    fn memory_for_a_million_transitions_stays_under_200_mb() {
        let buffer = ReplayBuffer::new(1_000_000, OBS_DIM).unwrap();
        let bytes = buffer.memory_bytes();
        assert_eq!(bytes, 1_000_000 * 146 + size_of::<EnvRing>());
        assert!(bytes < 200_000_000);
    }

    #[test]
    fn a_buffer_that_cannot_be_allocated_is_an_error_naming_the_key() {
        let err = ReplayBuffer::new(4_000_000_000, 1 << 40).unwrap_err().to_string();
        assert!(err.starts_with("config key `learner.buffer_size` = 4000000000: cannot allocate"), "{err}");
    }

    #[test]
    fn an_episode_open_at_a_checkpoint_is_closed_as_truncated_and_only_that_one() {
        let mut buffer = ReplayBuffer::with_envs(20, 2, OBS_DIM).unwrap();
        for step in 0..3 {
            buffer.push_env(0, &transition(step, step == 2)).unwrap();
        }
        for step in 0..4 {
            buffer.push_env(1, &transition(step, false)).unwrap();
        }
        assert_eq!(buffer.valid_len(), 3);
        assert_eq!(buffer.truncate_open_episodes_of(0..1), 0, "env 0's episode is finished");
        assert_eq!(buffer.truncated[13], 0, "env 1 is not among those closed");
        assert_eq!(buffer.truncate_open_episodes(), 1);
        assert_eq!(buffer.episode_at(13), (10, 4));
        assert_eq!(buffer.truncated[13], 1);
        assert_eq!(buffer.valid_len(), 7);
        assert_eq!(buffer.truncate_open_episodes(), 0, "nothing left open");
    }

    #[test]
    fn non_finite_input_is_refused_with_its_field() {
        let mut buffer = ReplayBuffer::new(4, OBS_DIM).unwrap();
        let mut t = transition(0, false);
        t.next_obs[3] = f32::NAN;
        let err = buffer.push(&t).unwrap_err();
        assert!(
            matches!(
                err,
                ReplayError::NonFinite {
                    field: "next_obs",
                    index: 3,
                    ..
                }
            ),
            "{err}"
        );
        assert!(buffer.is_empty());
    }

    #[test]
    fn a_published_transition_converts_field_by_field() {
        let mut t = protocol::TransitionRecord {
            terminated: true,
            truncated: false,
            reward: -0.5,
            goal_free_reward: -5.0,
            action: [0.25, -1.0],
            observation: vec![0.0; OBS_DIM],
            next_observation: vec![0.0; OBS_DIM],
            ..Default::default()
        };
        t.observation[3] = 2.0;
        t.next_observation[13] = -3.0;
        let shape = protocol::RecordShape::new(OBS_DIM);
        let mut words = vec![0; shape.transition_words()];
        let mut view = shape.transitions_mut(&mut words).next().unwrap();
        t.write_to(&mut view);
        let r = Transition::from(shape.transitions(&words).next().unwrap());
        assert!(r.terminated && !r.truncated);
        assert_eq!(
            (r.reward, r.goal_free_reward, r.action, r.obs[3], r.next_obs[13]),
            (-0.5, -5.0, [0.25, -1.0], 2.0, -3.0)
        );
    }

    #[test]
    fn interleaved_envs_keep_their_episodes_apart() {
        let mut buffer = ReplayBuffer::with_envs(20, 2, OBS_DIM).unwrap();
        assert_eq!((buffer.capacity(), buffer.partition()), (20, 10));
        // Env 0 runs 3-step episodes, env 1 a 4-step one, pushed alternately.
        for step in 0..4 {
            if step < 3 {
                buffer.push_env(0, &transition(step, step == 2)).unwrap();
            }
            buffer
                .push_env(1, &transition(100 + step, step == 3))
                .unwrap();
        }
        assert_eq!(buffer.len(), 7);
        assert_eq!(buffer.episode_at(2), (0, 3));
        assert_eq!(buffer.episode_at(10), (10, 4));
        assert_eq!(buffer.episode_at(13), (10, 4));
        assert_eq!(buffer.valid_len(), 7);
        // Only written slots are sampled.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..500 {
            let slot = buffer.sample_slot(&mut rng).unwrap();
            assert!(slot < 3 || (10..14).contains(&slot), "slot {slot}");
        }
        // Env 0's ring wraps inside its partition; env 1's slots are untouched.
        for step in 0..9 {
            buffer.push_env(0, &transition(200 + step, false)).unwrap();
        }
        assert_eq!(
            buffer.obs[OBS_DIM],
            209.0 - 1.0,
            "slot 1 rewritten by the 9th push"
        );
        assert_eq!(
            buffer.episode_at(2).1,
            0,
            "env 0's first episode invalidated"
        );
        assert_eq!(buffer.episode_at(13), (10, 4));
        assert_eq!(
            buffer.push_env(2, &transition(0, false)).unwrap_err(),
            ReplayError::UnknownEnv { env: 2, n_envs: 2 }
        );
        assert!(matches!(
            ReplayBuffer::with_envs(3, 4, OBS_DIM),
            Err(ReplayError::BadEnvCount { .. })
        ));
    }

    #[test]
    fn empty_buffer_and_bad_capacity_are_errors() {
        assert_eq!(
            ReplayBuffer::new(0, OBS_DIM).unwrap_err(),
            ReplayError::BadCapacity(0)
        );
        let buffer = ReplayBuffer::new(4, OBS_DIM).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut batch = Batch::new(2, OBS_DIM);
        assert_eq!(
            buffer.sample_uniform(&mut rng, &mut batch).unwrap_err(),
            ReplayError::Empty
        );
    }
}
