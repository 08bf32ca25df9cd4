//! Counters each pipeline process keeps about its own traffic, written as a small JSON file that another tool
//! (the stress test's report) reads after the run.
//!
//! Why a file rewritten in place and not a line printed at exit: the stress test SIGKILLs simulators and actors,
//! and a killed process prints nothing. So the processes rewrite their counters at offset 0 of their file as
//! they go (a simulator before and after every batch of transitions it sends); what a killed process had
//! done up to its last write is in the page cache and survives it. The file holds one JSON object padded
//! with spaces, so a shorter rewrite never leaves the tail of a longer one behind.
//!
//! Latencies are kept in a [`LatencyHistogram`] with logarithmic buckets (16 per octave, about 4.4 % wide), so
//! files of several processes merge exactly and the percentiles of a whole run come from the merged counts.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// Buckets per doubling of the latency.
const SUB_BUCKETS: f64 = 16.0;
/// Latencies up to 2^40 ns (about 18 minutes) have a bucket; longer ones land in the last.
const BUCKETS: usize = 40 * SUB_BUCKETS as usize;

/// Counts of durations in logarithmic buckets; serialised sparse as `[[bucket, count], ...]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LatencyHistogram {
    counts: Vec<u64>,
    max_ns: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            max_ns: 0,
        }
    }
}

/// The serialised form: only the non-empty buckets.
#[derive(Serialize, Deserialize)]
struct SparseHistogram {
    buckets: Vec<(u32, u64)>,
    max_ns: u64,
}

impl Serialize for LatencyHistogram {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        SparseHistogram {
            buckets: self
                .counts
                .iter()
                .enumerate()
                .filter(|(_, c)| **c > 0)
                .map(|(i, c)| (i as u32, *c))
                .collect(),
            max_ns: self.max_ns,
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for LatencyHistogram {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let sparse = SparseHistogram::deserialize(d)?;
        let mut h = LatencyHistogram {
            max_ns: sparse.max_ns,
            ..Default::default()
        };
        for (i, c) in sparse.buckets {
            let slot = h.counts.get_mut(i as usize).ok_or_else(|| {
                serde::de::Error::custom(format!("latency bucket {i} is past the last ({BUCKETS})"))
            })?;
            *slot += c;
        }
        Ok(h)
    }
}

impl LatencyHistogram {
    fn bucket(ns: u64) -> usize {
        if ns <= 1 {
            return 0;
        }
        ((ns as f64).log2() * SUB_BUCKETS)
            .floor()
            .min((BUCKETS - 1) as f64) as usize
    }

    /// The geometric middle of a bucket, in ns.
    fn bucket_value(i: usize) -> f64 {
        ((i as f64 + 0.5) / SUB_BUCKETS).exp2()
    }

    pub fn record(&mut self, d: Duration) {
        let ns = d.as_nanos().min(u128::from(u64::MAX)) as u64;
        self.counts[Self::bucket(ns)] += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn merge(&mut self, other: &LatencyHistogram) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
        self.max_ns = self.max_ns.max(other.max_ns);
    }

    pub fn count(&self) -> u64 {
        self.counts.iter().sum()
    }

    pub fn max(&self) -> Duration {
        Duration::from_nanos(self.max_ns)
    }

    /// The `q` quantile (0..=1), to the bucket's width; None when empty.
    pub fn quantile(&self, q: f64) -> Option<Duration> {
        let n = self.count();
        if n == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * n as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let ns = Self::bucket_value(i).min(self.max_ns as f64);
                return Some(Duration::from_nanos(ns as u64));
            }
        }
        Some(self.max())
    }
}

/// What one simulator process (one incarnation of a sim id) sent.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SimStats {
    pub sim_id: u32,
    pub pid: u32,
    /// Sequence number of its first transition, and one past its last sent (or being sent, see `sending`).
    pub first_seq: u64,
    pub next_seq: u64,
    /// True while the batch ending at `next_seq` is being sent: a process killed then may or may not have sent it.
    pub sending: bool,
    pub pool_steps: u64,
    pub episodes: u64,
    /// Answers to another incarnation's observations (a predecessor's, answered after it died) or to an earlier
    /// pool step's, dropped.
    pub stale_actions: u64,
    /// Observations sent to actions received, per pool step.
    pub latency: LatencyHistogram,
    /// Set by the last write of a process that stopped on its own.
    pub clean_exit: bool,
}

/// What one actor process answered and which weights it read.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ActorStats {
    pub pid: u32,
    pub batches_answered: u64,
    /// Weights samples read from the learner, checked (layout, length, checksum) and taken.
    pub weights_read: u64,
    pub weights_taken: u64,
    /// Samples whose checksum did not match their header: torn or corrupted reads (refused, old weights kept).
    pub weights_torn: u64,
    /// Samples older than the weights in use (a mismatched read: refused).
    pub weights_stale: u64,
    pub clean_exit: bool,
}

/// What the learner received from one incarnation (one process) of a sim.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IncarnationReceipt {
    /// The process id the sim stamped on its batches.
    pub pid: u32,
    /// Transitions stored (sequence numbers new to the learner).
    pub stored: u64,
    /// Transitions of pool steps the learner already had (a successor resending after its predecessor died).
    pub resent: u64,
    /// Transitions lost with a host's gateway (in flight when it died): skipped, so the stored sequence numbers
    /// have a gap of this many.
    #[serde(default)]
    pub lost: u64,
}

/// What the learner received from one sim id over the run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SimReceipt {
    pub sim_id: u32,
    /// Pool steps and transitions stored; the stored sequence numbers are exactly `first_seq..next_seq`.
    pub pool_steps: u64,
    pub first_seq: u64,
    pub next_seq: u64,
    pub incarnations: Vec<IncarnationReceipt>,
}

/// The learner's account of the run, written into the run directory at exit (and with every progress line).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LearnerStats {
    pub pid: u32,
    pub env_steps: u64,
    pub updates: u64,
    pub weights_version: u64,
    pub episodes: u64,
    pub sims: Vec<SimReceipt>,
    pub clean_exit: bool,
    /// Seconds of this process from its first budget granted to its last update: the time its ingest is
    /// measured over (peers attaching before, and the stop's drain after, are not in it).
    #[serde(default)]
    pub serving_s: f64,
    /// The part of `serving_s` it waited with no update owed, for transitions: a learner that waits is fed
    /// too slowly, one that does not is what limits the run.
    #[serde(default)]
    pub waiting_s: f64,
}

/// A stats file rewritten in place (see the module doc).
pub struct StatsFile {
    path: PathBuf,
    file: File,
    longest: usize,
    buf: Vec<u8>,
}

impl StatsFile {
    pub fn create(path: &Path) -> Result<Self, crate::Error> {
        let file = File::create(path).map_err(|e| crate::Error::Io {
            path: path.display().to_string(),
            detail: format!("cannot create the stats file: {e}"),
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            longest: 0,
            buf: Vec::with_capacity(4096),
        })
    }

    pub fn write<T: Serialize>(&mut self, stats: &T) -> Result<(), crate::Error> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, stats).map_err(|e| crate::Error::Io {
            path: self.path.display().to_string(),
            detail: format!("cannot serialise the stats: {e}"),
        })?;
        let len = self.buf.len();
        self.buf.resize(self.longest.max(len), b' ');
        self.buf.push(b'\n');
        self.longest = self.longest.max(len);
        self.file
            .write_all_at(&self.buf, 0)
            .map_err(|e| crate::Error::Io {
                path: self.path.display().to_string(),
                detail: format!("cannot write the stats file: {e}"),
            })
    }
}

/// A process's counters and, when it was asked to keep them (`--stats FILE`), their file.
pub struct StatsSink<T> {
    file: Option<StatsFile>,
    pub stats: T,
}

impl<T: Serialize> StatsSink<T> {
    pub fn open(path: Option<&Path>, stats: T) -> Result<Self, crate::Error> {
        Ok(Self {
            file: path.map(StatsFile::create).transpose()?,
            stats,
        })
    }

    /// Rewrites the file with the current counters (nothing without a file).
    pub fn write(&mut self) -> Result<(), crate::Error> {
        match &mut self.file {
            Some(file) => file.write(&self.stats),
            None => Ok(()),
        }
    }
}

/// Reads a stats file written by [`StatsFile`].
pub fn read_stats<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, crate::Error> {
    let text = std::fs::read_to_string(path).map_err(|e| crate::Error::Io {
        path: path.display().to_string(),
        detail: format!("cannot read the stats file: {e}"),
    })?;
    serde_json::from_str(text.trim_end()).map_err(|e| crate::Error::Io {
        path: path.display().to_string(),
        detail: format!("not a stats file of this version: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_within_a_bucket_and_merge_exactly() {
        let mut a = LatencyHistogram::default();
        for us in 1..=100u64 {
            a.record(Duration::from_micros(us));
        }
        let p50 = a.quantile(0.5).unwrap().as_nanos() as f64;
        assert!((p50 / 50_000.0 - 1.0).abs() < 0.05, "{p50}");
        let p99 = a.quantile(0.99).unwrap().as_nanos() as f64;
        assert!((p99 / 99_000.0 - 1.0).abs() < 0.05, "{p99}");
        assert_eq!(a.max(), Duration::from_micros(100));
        let mut b = LatencyHistogram::default();
        b.record(Duration::from_secs(2));
        a.merge(&b);
        assert_eq!(a.count(), 101);
        assert_eq!(a.max(), Duration::from_secs(2));
        let text = serde_json::to_string(&a).unwrap();
        let back: LatencyHistogram = serde_json::from_str(&text).unwrap();
        assert_eq!(back, a);
    }

    #[test]
    fn a_rewritten_stats_file_reads_back_the_last_write() {
        let path = std::env::temp_dir().join(format!("mnv-stats-{}.json", std::process::id()));
        let mut file = StatsFile::create(&path).unwrap();
        let mut stats = SimStats {
            sim_id: 3,
            next_seq: 123_456_789,
            ..SimStats::default()
        };
        file.write(&stats).unwrap();
        stats.next_seq = 7;
        file.write(&stats).unwrap();
        let back: SimStats = read_stats(&path).unwrap();
        assert_eq!(back, stats);
        let _ = std::fs::remove_file(&path);
    }
}
