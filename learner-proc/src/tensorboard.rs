//! TensorBoard event files: scalar curves of a training run, written into its run directory while it trains,
//! so `tensorboard --logdir runs` shows every run, as with Stable-Baselines3.
//!
//! An event file is a TFRecord stream of `tensorflow.Event` protocol buffers. Each record is
//! `u64 length (LE) | masked CRC32C of those 8 bytes | data | masked CRC32C of the data`, with
//! `mask(c) = ((c >> 15) | (c << 17)) + 0xa282ead8`. The few protobuf fields needed are encoded by hand:
//! `Event { double wall_time = 1; int64 step = 2; string file_version = 3; Summary summary = 5;
//! SessionLog session_log = 7; }`, `Summary { repeated Value value = 1; }`,
//! `Value { string tag = 1; float simple_value = 2; }` and `SessionLog { SessionStatus status = 1; }`.
//!
//! [`EventWriter::create`] opens `<dir>/events.out.tfevents.<unix secs>.<hostname>.<pid>.0` (the name TensorBoard
//! looks for), writes the `brain.Event:2` version record and a `SessionLog START` at the session's first step:
//! TensorBoard then drops the points a killed predecessor wrote past the checkpoint this session resumed
//! from, and the curves of a resumed run continue from the checkpoint's step. Each [`EventWriter::scalars`]
//! call is one event, flushed at once so TensorBoard sees it while the run trains. Write errors never stop
//! training: the first one is reported on stderr and the writer goes quiet.
//!
//! [`RunScalars`] holds the learner's figures between two points under Stable-Baselines3's tags.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::agent::UpdateStats;
use crate::core::WindowFigures;

/// The version record TensorBoard expects first in a file (it enables restart handling by `SessionLog`).
pub const FILE_VERSION: &str = "brain.Event:2";
/// File names of event files start with this.
pub const FILE_PREFIX: &str = "events.out.tfevents.";

/// The CRC32C (Castagnoli, reflected polynomial 0x82f63b78) lookup table.
const CRC32C_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0x82f6_3b78
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// CRC32C of `data`.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc = CRC32C_TABLE[((crc ^ b as u32) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// The masked CRC32C of TFRecord framing.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Appends one TFRecord holding `data` to `out`.
pub fn frame_record(data: &[u8], out: &mut Vec<u8>) {
    let len = (data.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
}

fn put_varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field (wire type 2).
fn put_bytes(field: u32, bytes: &[u8], out: &mut Vec<u8>) {
    put_varint(u64::from(field << 3 | 2), out);
    put_varint(bytes.len() as u64, out);
    out.extend_from_slice(bytes);
}

/// What an event carries besides its time and step.
pub enum EventBody<'a> {
    FileVersion(&'a str),
    /// `SessionLog { status: START }`.
    SessionStart,
    /// Scalars as `(tag, value)`; TensorBoard keeps them as f32.
    Scalars(&'a [(&'a str, f64)]),
}

/// The protobuf encoding of one `Event`.
pub fn encode_event(wall_time: f64, step: i64, body: &EventBody<'_>) -> Vec<u8> {
    let mut out = Vec::with_capacity(64);
    out.push(1 << 3 | 1); // wall_time, 64-bit
    out.extend_from_slice(&wall_time.to_le_bytes());
    out.push(2 << 3); // step, varint (an int64's two's complement)
    put_varint(step as u64, &mut out);
    match body {
        EventBody::FileVersion(v) => put_bytes(3, v.as_bytes(), &mut out),
        EventBody::SessionStart => put_bytes(7, &[1 << 3, 1], &mut out),
        EventBody::Scalars(values) => {
            let mut summary = Vec::with_capacity(32 * values.len());
            let mut value = Vec::with_capacity(64);
            for (tag, v) in values.iter() {
                value.clear();
                put_bytes(1, tag.as_bytes(), &mut value);
                value.push(2 << 3 | 5); // simple_value, 32-bit
                value.extend_from_slice(&(*v as f32).to_le_bytes());
                put_bytes(1, &value, &mut summary);
            }
            put_bytes(5, &summary, &mut out);
        }
    }
    out
}

fn unix_time() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn hostname() -> String {
    ["/proc/sys/kernel/hostname", "/etc/hostname"]
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok())
        .map(|s| s.trim().to_string())
        .find(|s| !s.is_empty() && !s.contains('/'))
        .unwrap_or_else(|| "localhost".into())
}

/// One event file, appended to as the run trains.
pub struct EventWriter {
    path: PathBuf,
    /// None once a write failed (or the file could not be created).
    file: Option<BufWriter<File>>,
    record: Vec<u8>,
    /// The step of the last point written.
    last_step: Option<u64>,
}

impl EventWriter {
    /// A new event file in `dir` for a session whose first env step is `first_step` (0 for a new run, the
    /// checkpoint's env steps for a resumed one). A failure is reported on stderr and leaves a writer that
    /// writes nothing.
    pub fn create(dir: &Path, first_step: u64) -> Self {
        let now = unix_time();
        let name = format!(
            "{FILE_PREFIX}{}.{}.{}.0",
            now as u64,
            hostname(),
            std::process::id()
        );
        let path = dir.join(name);
        let mut writer = Self {
            file: None,
            record: Vec::new(),
            last_step: None,
            path,
        };
        match std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&writer.path)
        {
            Ok(file) => writer.file = Some(BufWriter::new(file)),
            Err(e) => writer.fail(&e),
        }
        writer.write(now, first_step, &EventBody::FileVersion(FILE_VERSION));
        writer.write(now, first_step + 1, &EventBody::SessionStart);
        writer.flush();
        writer
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether every write so far succeeded.
    pub fn is_ok(&self) -> bool {
        self.file.is_some()
    }

    /// One event with `values` at `step` (env steps), flushed to the file. Steps rise: a point at or before
    /// the last one written (the closing point of a run that had just written one) is left out.
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) {
        if values.is_empty() || self.last_step.is_some_and(|last| step <= last) {
            return;
        }
        self.last_step = Some(step);
        self.write(unix_time(), step, &EventBody::Scalars(values));
        self.flush();
    }

    fn write(&mut self, wall_time: f64, step: u64, body: &EventBody<'_>) {
        let Some(file) = self.file.as_mut() else {
            return;
        };
        self.record.clear();
        frame_record(
            &encode_event(wall_time, step as i64, body),
            &mut self.record,
        );
        if let Err(e) = file.write_all(&self.record) {
            self.fail(&e);
        }
    }

    fn flush(&mut self) {
        if let Some(Err(e)) = self.file.as_mut().map(|f| f.flush()) {
            self.fail(&e);
        }
    }

    fn fail(&mut self, e: &std::io::Error) {
        self.file = None;
        shared::console::message(&format!(
            "learner-proc: warning: cannot write the TensorBoard events {}: {e}; training goes on without them",
            self.path.display()
        ));
    }
}

/// The learner's figures for one point of the curves: the episode window, means over the updates since the
/// previous point, and the rates over that interval.
#[derive(Default)]
pub struct RunScalars {
    critic_loss: f64,
    alpha: f64,
    learning_rate: f64,
    target_entropy: f64,
    updates: u64,
    actor_loss: f64,
    entropy: f64,
    actor_updates: u64,
}

impl RunScalars {
    /// Adds one gradient step's figures.
    pub fn add(&mut self, stats: &UpdateStats) {
        self.critic_loss += f64::from(stats.critic_loss);
        self.alpha += f64::from(stats.alpha);
        self.learning_rate = f64::from(stats.learning_rate);
        self.target_entropy = f64::from(stats.target_entropy);
        self.updates += 1;
        if stats.actor_updated {
            self.actor_loss += f64::from(stats.actor_loss);
            self.entropy += f64::from(stats.entropy);
            self.actor_updates += 1;
        }
    }

    /// The tags of one point, and a fresh start for the next. Rollout tags need a finished episode in the
    /// window; training tags an update (actor figures an actor update) since the previous point.
    pub fn take(
        &mut self,
        window: &WindowFigures,
        env_steps_per_s: f64,
        updates_per_s: f64,
    ) -> Vec<(&'static str, f64)> {
        let mut v = Vec::with_capacity(12);
        if window.episodes > 0 {
            v.extend([
                ("rollout/success_rate", window.success_rate),
                ("rollout/ep_rew_mean", window.mean_return),
                ("rollout/ep_len_mean", window.mean_length),
                ("rollout/final_distance", window.mean_final_distance),
            ]);
        }
        if self.updates > 0 {
            let n = self.updates as f64;
            v.extend([
                ("train/critic_loss", self.critic_loss / n),
                ("train/ent_coef", self.alpha / n),
                ("train/learning_rate", self.learning_rate),
                ("train/target_entropy", self.target_entropy),
            ]);
        }
        if self.actor_updates > 0 {
            let n = self.actor_updates as f64;
            v.extend([
                ("train/actor_loss", self.actor_loss / n),
                ("train/entropy", self.entropy / n),
            ]);
        }
        v.extend([
            ("time/updates_per_s", updates_per_s),
            ("time/env_steps_per_s", env_steps_per_s),
        ]);
        *self = Self::default();
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_of_the_check_string() {
        assert_eq!(crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(crc32c(b""), 0);
        // RFC 3720 B.4: 32 bytes of zeros.
        assert_eq!(crc32c(&[0u8; 32]), 0x8a91_36aa);
    }

    #[test]
    fn masked_crcs_are_tensorboards() {
        // TensorBoard's own `masked_crc32c` of these.
        assert_eq!(masked_crc32c(b"123456789"), 0xc78a_b0e5);
        assert_eq!(masked_crc32c(b""), 0xa282_ead8);
        assert_eq!(masked_crc32c(&[0u8; 8]), 0x0798_0329);
    }

    #[test]
    fn a_record_is_length_crc_data_crc() {
        let mut out = Vec::new();
        frame_record(b"abc", &mut out);
        assert_eq!(out.len(), 8 + 4 + 3 + 4);
        assert_eq!(&out[..8], &3u64.to_le_bytes());
        assert_eq!(
            &out[8..12],
            &masked_crc32c(&3u64.to_le_bytes()).to_le_bytes()
        );
        assert_eq!(&out[12..15], b"abc");
        assert_eq!(&out[15..], &masked_crc32c(b"abc").to_le_bytes());
    }

    #[test]
    fn events_encode_as_protobuf() {
        let e = encode_event(1.5, 300, &EventBody::Scalars(&[("a/b", 0.25)]));
        let mut want = vec![0x09];
        want.extend_from_slice(&1.5f64.to_le_bytes());
        want.extend_from_slice(&[0x10, 0xac, 0x02]); // step 300 as a varint
        // summary (field 5) { value (field 1) { tag "a/b", simple_value 0.25 } }
        want.extend_from_slice(&[0x2a, 12, 0x0a, 10, 0x0a, 3, b'a', b'/', b'b', 0x15]);
        want.extend_from_slice(&0.25f32.to_le_bytes());
        assert_eq!(e, want);
        let v = encode_event(0.0, 0, &EventBody::FileVersion(FILE_VERSION));
        assert_eq!(&v[9..11], &[0x10, 0]);
        assert_eq!(v[11], 0x1a);
        assert_eq!(v[12] as usize, FILE_VERSION.len());
        assert_eq!(&v[13..], FILE_VERSION.as_bytes());
        let s = encode_event(0.0, 1, &EventBody::SessionStart);
        assert_eq!(&s[9..], &[0x10, 1, 0x3a, 2, 0x08, 1]);
    }

    #[test]
    fn the_file_holds_framed_events_and_a_failed_create_only_warns() {
        let dir = std::env::temp_dir().join(format!("mnv-tb-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut w = EventWriter::create(&dir, 0);
        w.scalars(10, &[("x", 1.0)]);
        w.scalars(10, &[("x", 2.0)]);
        assert!(w.is_ok());
        let name = w.path().file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.starts_with(FILE_PREFIX), "{name}");
        assert!(
            name.ends_with(&format!(".{}.0", std::process::id())),
            "{name}"
        );
        let bytes = std::fs::read(w.path()).unwrap();
        let mut records = 0;
        let mut at = 0;
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            let data = &bytes[at + 12..at + 12 + len];
            let crc = u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap());
            assert_eq!(crc, masked_crc32c(data));
            at += 16 + len;
            records += 1;
        }
        assert_eq!(records, 3);
        std::fs::remove_dir_all(&dir).unwrap();

        let mut gone = EventWriter::create(&dir.join("missing"), 0);
        assert!(!gone.is_ok());
        gone.scalars(1, &[("x", 1.0)]);
    }

    #[test]
    fn run_scalars_average_since_the_previous_point() {
        let mut s = RunScalars::default();
        let window = WindowFigures::default();
        let tags: Vec<&str> = s.take(&window, 5.0, 2.0).iter().map(|t| t.0).collect();
        assert_eq!(tags, ["time/updates_per_s", "time/env_steps_per_s"]);
        for (i, actor) in [(1.0, false), (3.0, true)] {
            s.add(&UpdateStats {
                critic_loss: i,
                alpha: 0.5,
                actor_loss: 7.0,
                entropy: -2.0,
                actor_updated: actor,
                learning_rate: 1e-3 * i,
                target_entropy: -2.0 * i,
                ..UpdateStats::default()
            });
        }
        let window = WindowFigures {
            episodes: 2,
            success_rate: 0.5,
            ..WindowFigures::default()
        };
        let v = s.take(&window, 5.0, 2.0);
        assert_eq!(v.len(), 12);
        let get = |tag: &str| v.iter().find(|t| t.0 == tag).unwrap().1;
        assert_eq!(get("train/critic_loss"), 2.0);
        assert_eq!(get("train/ent_coef"), 0.5);
        let rate = get("train/learning_rate");
        assert!((rate - 3e-3).abs() < 1e-9, "the rate of the last update: {rate}");
        assert_eq!(get("train/target_entropy"), -6.0, "the target of the last update");
        assert_eq!(get("train/actor_loss"), 7.0);
        assert_eq!(get("train/entropy"), -2.0);
        assert_eq!(get("rollout/success_rate"), 0.5);
        assert_eq!(get("time/env_steps_per_s"), 5.0);
        assert_eq!(s.take(&window, 0.0, 0.0).len(), 6);
    }
}
