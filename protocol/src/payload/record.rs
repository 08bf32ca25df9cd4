//! The observation and transition records, whose observations are as long as the run says: a sample of these
//! streams is a slice of 32-bit words, one record after the other, each its fixed metadata words followed by
//! its floats stored as their bits (`f32::to_bits` / `f32::from_bits`, exact). [`RecordShape`] owns the layout
//! and hands out views, so that senders write in place and receivers read in place, without allocating and
//! without any process computing an offset.

use super::ACTION_LEN;

/// Metadata words of an observation record: env id, step (low, high).
const OBS_META: usize = 3;
/// Metadata words of a transition record: seq (low, high), env id, terminated, truncated, step (low, high),
/// the goal-free part of the reward.
const TRANSITION_META: usize = 8;

/// The layout of the observation and transition records of a run with observations of `observation_len`
/// floats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RecordShape {
    observation_len: usize,
}

impl RecordShape {
    pub const fn new(observation_len: usize) -> Self {
        Self { observation_len }
    }

    pub fn observation_len(self) -> usize {
        self.observation_len
    }

    /// Words per observation record.
    pub fn observation_words(self) -> usize {
        OBS_META + self.observation_len
    }

    /// Words per transition record: metadata, s, a, r, s'.
    pub fn transition_words(self) -> usize {
        TRANSITION_META + 2 * self.observation_len + ACTION_LEN + 1
    }

    /// The observation records in `words` (a received sample's payload).
    pub fn observations(self, words: &[u32]) -> ObservationBatch<'_> {
        debug_assert_eq!(words.len() % self.observation_words(), 0);
        ObservationBatch { shape: self, words }
    }

    /// The observation records in `words` (a loaned sample's payload), to be written in place.
    pub fn observations_mut(
        self,
        words: &mut [u32],
    ) -> impl ExactSizeIterator<Item = ObservationRecordMut<'_>> {
        self.records_mut::<ObservationKind>(words)
    }

    /// The transition records in `words` (a received sample's payload).
    pub fn transitions(
        self,
        words: &[u32],
    ) -> impl ExactSizeIterator<Item = TransitionRecordRef<'_>> {
        debug_assert_eq!(words.len() % self.transition_words(), 0);
        let n = self.observation_len;
        words
            .chunks_exact(self.transition_words())
            .map(move |words| TransitionRecordRef { words, n })
    }

    /// The transition records in `words` (a loaned sample's payload), to be written in place.
    pub fn transitions_mut(
        self,
        words: &mut [u32],
    ) -> impl ExactSizeIterator<Item = TransitionRecordMut<'_>> {
        self.records_mut::<TransitionKind>(words)
    }

    /// The records of kind `K` in `words`, to be written in place.
    pub fn records_mut<K: RecordKind>(
        self,
        words: &mut [u32],
    ) -> impl ExactSizeIterator<Item = K::Mut<'_>> {
        let per_record = K::words(self);
        debug_assert_eq!(words.len() % per_record, 0);
        words
            .chunks_exact_mut(per_record)
            .map(move |words| K::view_mut(words, self))
    }

    /// The words of `records` (tests and stand-ins that build a batch before sending it).
    pub fn encode_observations(self, records: &[ObservationRecord]) -> Vec<u32> {
        let mut words = vec![0; records.len() * self.observation_words()];
        for (mut view, record) in self.observations_mut(&mut words).zip(records) {
            view.write(record.env_id, record.step, &record.observation);
        }
        words
    }
}

/// A kind of record (observation, transition): how many words one takes in a run's shape, and its view for
/// writing in place. Lets one sender serve both streams ([`crate::Outlet::send_records`]).
pub trait RecordKind {
    type Mut<'a>;
    fn words(shape: RecordShape) -> usize;
    fn view_mut(words: &mut [u32], shape: RecordShape) -> Self::Mut<'_>;
}

/// The observation records' [`RecordKind`].
pub enum ObservationKind {}

/// The transition records' [`RecordKind`].
pub enum TransitionKind {}

impl RecordKind for ObservationKind {
    type Mut<'a> = ObservationRecordMut<'a>;
    fn words(shape: RecordShape) -> usize {
        shape.observation_words()
    }
    fn view_mut(words: &mut [u32], _shape: RecordShape) -> Self::Mut<'_> {
        ObservationRecordMut { words }
    }
}

impl RecordKind for TransitionKind {
    type Mut<'a> = TransitionRecordMut<'a>;
    fn words(shape: RecordShape) -> usize {
        shape.transition_words()
    }
    fn view_mut(words: &mut [u32], shape: RecordShape) -> Self::Mut<'_> {
        TransitionRecordMut {
            words,
            n: shape.observation_len,
        }
    }
}

fn u64_at(words: &[u32], at: usize) -> u64 {
    u64::from(words[at]) | (u64::from(words[at + 1]) << 32)
}

fn set_u64_at(words: &mut [u32], at: usize, value: u64) {
    words[at] = value as u32;
    words[at + 1] = (value >> 32) as u32;
}

fn floats(words: &[u32]) -> impl ExactSizeIterator<Item = f32> + '_ {
    words.iter().map(|w| f32::from_bits(*w))
}

/// Copies the floats of `words` into `out`; a length mismatch is a bug of the caller (every process of a run
/// has the same observation length, checked when it opens the services).
fn read_floats(words: &[u32], out: &mut [f32]) {
    assert_eq!(out.len(), words.len(), "observation length");
    for (o, w) in out.iter_mut().zip(words) {
        *o = f32::from_bits(*w);
    }
}

fn write_floats(words: &mut [u32], values: &[f32]) {
    assert_eq!(values.len(), words.len(), "observation length");
    for (w, v) in words.iter_mut().zip(values) {
        *w = v.to_bits();
    }
}

/// The observation records of a received batch.
#[derive(Clone, Copy, Debug)]
pub struct ObservationBatch<'a> {
    shape: RecordShape,
    words: &'a [u32],
}

impl<'a> ObservationBatch<'a> {
    pub fn shape(&self) -> RecordShape {
        self.shape
    }

    pub fn len(&self) -> usize {
        self.words.len() / self.shape.observation_words()
    }

    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    /// The words the batch lives in (to keep a batch for later).
    pub fn words(&self) -> &'a [u32] {
        self.words
    }

    pub fn iter(&self) -> impl ExactSizeIterator<Item = ObservationRecordRef<'a>> + use<'a> {
        self.words
            .chunks_exact(self.shape.observation_words())
            .map(|words| ObservationRecordRef { words })
    }
}

/// One env's observation at one step, read in place.
#[derive(Clone, Copy, Debug)]
pub struct ObservationRecordRef<'a> {
    words: &'a [u32],
}

impl<'a> ObservationRecordRef<'a> {
    pub fn env_id(&self) -> u32 {
        self.words[0]
    }

    /// The env's step counter (counts every step since the env started, across episodes).
    pub fn step(&self) -> u64 {
        u64_at(self.words, 1)
    }

    pub fn observation_len(&self) -> usize {
        self.words.len() - OBS_META
    }

    pub fn observation(&self) -> impl ExactSizeIterator<Item = f32> + 'a {
        floats(&self.words[OBS_META..])
    }

    /// Copies the observation into `out` (of the observation's length).
    pub fn read_observation(&self, out: &mut [f32]) {
        read_floats(&self.words[OBS_META..], out);
    }
}

/// One env's observation at one step, written in place.
#[derive(Debug)]
pub struct ObservationRecordMut<'a> {
    words: &'a mut [u32],
}

impl ObservationRecordMut<'_> {
    /// Writes the record; `observation` has the run's observation length.
    pub fn write(&mut self, env_id: u32, step: u64, observation: &[f32]) {
        self.words[0] = env_id;
        set_u64_at(self.words, 1, step);
        write_floats(&mut self.words[OBS_META..], observation);
    }
}

/// One env's observation at one step, owned (tests and stand-ins; the processes read and write in place).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObservationRecord {
    pub env_id: u32,
    pub step: u64,
    pub observation: Vec<f32>,
}

impl From<ObservationRecordRef<'_>> for ObservationRecord {
    fn from(r: ObservationRecordRef<'_>) -> Self {
        Self {
            env_id: r.env_id(),
            step: r.step(),
            observation: r.observation().collect(),
        }
    }
}

/// Word offsets of a transition record's fields for observations of `n` floats.
struct TransitionOffsets;

impl TransitionOffsets {
    const SEQ: usize = 0;
    const ENV_ID: usize = 2;
    const TERMINATED: usize = 3;
    const TRUNCATED: usize = 4;
    const STEP: usize = 5;
    const GOAL_FREE_REWARD: usize = 7;
    const OBSERVATION: usize = TRANSITION_META;
    const fn action(n: usize) -> usize {
        TRANSITION_META + n
    }
    const fn reward(n: usize) -> usize {
        Self::action(n) + ACTION_LEN
    }
    const fn next_observation(n: usize) -> usize {
        Self::reward(n) + 1
    }
}
use TransitionOffsets as At;

/// One transition (s, a, r, s', terminated, truncated) of one env, read in place.
#[derive(Clone, Copy, Debug)]
pub struct TransitionRecordRef<'a> {
    words: &'a [u32],
    n: usize,
}

impl<'a> TransitionRecordRef<'a> {
    /// Sequence number of this transition on the run (the learner detects loss and duplicates with it).
    pub fn seq(&self) -> u64 {
        u64_at(self.words, At::SEQ)
    }

    pub fn env_id(&self) -> u32 {
        self.words[At::ENV_ID]
    }

    /// The episode ended by success (no bootstrap). Any non-zero word counts as set: shared memory written by
    /// another process holds no invalid value.
    pub fn is_terminated(&self) -> bool {
        self.words[At::TERMINATED] != 0
    }

    /// The episode was cut by the time limit or by leaving the workspace (bootstrap).
    pub fn is_truncated(&self) -> bool {
        self.words[At::TRUNCATED] != 0
    }

    /// The env's step counter at s.
    pub fn step(&self) -> u64 {
        u64_at(self.words, At::STEP)
    }

    pub fn observation(&self) -> impl ExactSizeIterator<Item = f32> + 'a {
        floats(&self.words[At::OBSERVATION..At::action(self.n)])
    }

    pub fn read_observation(&self, out: &mut [f32]) {
        read_floats(&self.words[At::OBSERVATION..At::action(self.n)], out);
    }

    pub fn action(&self) -> [f32; ACTION_LEN] {
        let mut action = [0.0; ACTION_LEN];
        read_floats(
            &self.words[At::action(self.n)..At::reward(self.n)],
            &mut action,
        );
        action
    }

    pub fn reward(&self) -> f32 {
        f32::from_bits(self.words[At::reward(self.n)])
    }

    /// The part of the reward that does not depend on the goal (a collision penalty), which HER keeps when it
    /// relabels the goal.
    pub fn goal_free_reward(&self) -> f32 {
        f32::from_bits(self.words[At::GOAL_FREE_REWARD])
    }

    pub fn next_observation(&self) -> impl ExactSizeIterator<Item = f32> + 'a {
        floats(&self.words[At::next_observation(self.n)..])
    }

    pub fn read_next_observation(&self, out: &mut [f32]) {
        read_floats(&self.words[At::next_observation(self.n)..], out);
    }
}

/// One transition of one env, written in place.
#[derive(Debug)]
pub struct TransitionRecordMut<'a> {
    words: &'a mut [u32],
    n: usize,
}

impl TransitionRecordMut<'_> {
    pub fn set_seq(&mut self, seq: u64) {
        set_u64_at(self.words, At::SEQ, seq);
    }

    pub fn set_env_id(&mut self, env_id: u32) {
        self.words[At::ENV_ID] = env_id;
    }

    pub fn set_flags(&mut self, terminated: bool, truncated: bool) {
        self.words[At::TERMINATED] = terminated.into();
        self.words[At::TRUNCATED] = truncated.into();
    }

    pub fn set_step(&mut self, step: u64) {
        set_u64_at(self.words, At::STEP, step);
    }

    pub fn write_observation(&mut self, observation: &[f32]) {
        write_floats(
            &mut self.words[At::OBSERVATION..At::action(self.n)],
            observation,
        );
    }

    pub fn set_action(&mut self, action: &[f32; ACTION_LEN]) {
        write_floats(
            &mut self.words[At::action(self.n)..At::reward(self.n)],
            action,
        );
    }

    pub fn set_reward(&mut self, reward: f32) {
        self.words[At::reward(self.n)] = reward.to_bits();
    }

    pub fn set_goal_free_reward(&mut self, reward: f32) {
        self.words[At::GOAL_FREE_REWARD] = reward.to_bits();
    }

    pub fn write_next_observation(&mut self, next_observation: &[f32]) {
        write_floats(
            &mut self.words[At::next_observation(self.n)..],
            next_observation,
        );
    }
}

/// One transition, owned (tests; the learner stores the in-place view directly).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransitionRecord {
    pub seq: u64,
    pub env_id: u32,
    pub terminated: bool,
    pub truncated: bool,
    pub step: u64,
    pub observation: Vec<f32>,
    pub action: [f32; ACTION_LEN],
    pub reward: f32,
    /// The part of `reward` HER keeps (a collision penalty; 0 without).
    pub goal_free_reward: f32,
    pub next_observation: Vec<f32>,
}

impl TransitionRecord {
    /// Writes this transition into a loaned record.
    pub fn write_to(&self, view: &mut TransitionRecordMut<'_>) {
        view.set_seq(self.seq);
        view.set_env_id(self.env_id);
        view.set_flags(self.terminated, self.truncated);
        view.set_step(self.step);
        view.write_observation(&self.observation);
        view.set_action(&self.action);
        view.set_reward(self.reward);
        view.set_goal_free_reward(self.goal_free_reward);
        view.write_next_observation(&self.next_observation);
    }
}

impl From<TransitionRecordRef<'_>> for TransitionRecord {
    fn from(r: TransitionRecordRef<'_>) -> Self {
        Self {
            seq: r.seq(),
            env_id: r.env_id(),
            terminated: r.is_terminated(),
            truncated: r.is_truncated(),
            step: r.step(),
            observation: r.observation().collect(),
            action: r.action(),
            reward: r.reward(),
            goal_free_reward: r.goal_free_reward(),
            next_observation: r.next_observation().collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, base: f32) -> Vec<f32> {
        // Includes values whose bits must survive exactly: negative zero, a NaN payload, the smallest subnormal.
        let special = [-0.0, f32::from_bits(0x7fc0_1234), f32::from_bits(1)];
        (0..n)
            .map(|i| special.get(i).copied().unwrap_or(base + i as f32 * 0.37))
            .collect()
    }

    fn same_bits(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    #[test]
    fn observations_of_other_lengths_round_trip() {
        for n in [9, 14, 30] {
            let shape = RecordShape::new(n);
            assert_eq!(shape.observation_words(), 3 + n);
            let records: Vec<ObservationRecord> = (0..3)
                .map(|i| ObservationRecord {
                    env_id: 7 + i,
                    step: u64::MAX - u64::from(i),
                    observation: values(n, i as f32),
                })
                .collect();
            let words = shape.encode_observations(&records);
            assert_eq!(words.len(), 3 * shape.observation_words());
            let batch = shape.observations(&words);
            assert_eq!(batch.len(), 3);
            for (view, record) in batch.iter().zip(&records) {
                let back = ObservationRecord::from(view);
                assert_eq!((back.env_id, back.step), (record.env_id, record.step));
                assert!(same_bits(&back.observation, &record.observation), "n = {n}");
                let mut read = vec![0.0; n];
                view.read_observation(&mut read);
                assert!(same_bits(&read, &record.observation));
            }
        }
    }

    #[test]
    fn transitions_of_other_lengths_round_trip() {
        for n in [9, 14, 30] {
            let shape = RecordShape::new(n);
            assert_eq!(shape.transition_words(), 8 + 2 * n + ACTION_LEN + 1);
            let records: Vec<TransitionRecord> = (0..2)
                .map(|i| TransitionRecord {
                    seq: (1 << 40) + i,
                    env_id: i as u32,
                    terminated: i == 0,
                    truncated: i == 1,
                    step: (1 << 33) + 5 * i,
                    observation: values(n, 1.0),
                    action: [-1.0, 0.25 * i as f32],
                    reward: -0.5 - i as f32,
                    goal_free_reward: -5.0 * i as f32,
                    next_observation: values(n, -2.0),
                })
                .collect();
            let mut words = vec![0; records.len() * shape.transition_words()];
            for (mut view, record) in shape.transitions_mut(&mut words).zip(&records) {
                record.write_to(&mut view);
            }
            let views = shape.transitions(&words);
            assert_eq!(views.len(), 2);
            for (view, record) in views.zip(&records) {
                let back = TransitionRecord::from(view);
                assert!(same_bits(&back.observation, &record.observation));
                assert!(same_bits(&back.next_observation, &record.next_observation));
                // The NaNs are compared by their bits above; the other fields by value.
                let without_observations = |t: &TransitionRecord| TransitionRecord {
                    observation: Vec::new(),
                    next_observation: Vec::new(),
                    ..t.clone()
                };
                assert_eq!(
                    without_observations(&back),
                    without_observations(record),
                    "n = {n}"
                );
            }
        }
    }
}
