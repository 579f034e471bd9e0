//! The snapshot file: the store's live contents and the server state needed to continue.
//!
//! Layout (little-endian):
//! ```text
//! header (32 bytes): magic "HIPPORPL" | format u32 | protocol u32 | body_len u64 | crc32 u32 | 0u32
//! body:              state_len u64 | state (JSON, SnapshotState) | n_records u64 | records
//! record:            SlotMeta fields (RECORD_META_BYTES) | StepRecord fields (STEP_BYTES)
//! ```
//! Records are oldest first. Writing goes to a unique temporary beside `path`, is fsynced and
//! renamed over `path`, so a crash mid-write leaves the previous snapshot intact. Reading checks
//! the magic, the versions, the length and the CRC-32 of the whole body before using a byte of
//! it, then the contents: the state's counters and actor streams (`SnapshotState::check`) and
//! every step, validated as if it came from an actor. A valid CRC only says the bytes are the
//! ones written; the checks after it refuse contents no server could have written.
//!
//! Lifecycle: a server that loaded a snapshot *consumes* it ([`consume`]: renamed to
//! `<path>.loaded`), so a later start does not load the same, by then stale, contents again.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use hippo_proto::{
    AXIS_OFFSET_DIM, MAX_ABS_TARGET, MAX_PRIORITY, OBS_BYTES, PROTOCOL_VERSION, StepRecord,
    TARGET_DIM, TRANSLATION_DIM, WireError,
};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::actors::Stream;
use crate::pod::boxed_zeroed;
use crate::store::SlotMeta;
use crate::targets::StepTargets;

pub const MAGIC: [u8; 8] = *b"HIPPORPL";
/// Bumped on any change of the layout above.
pub const FORMAT_VERSION: u32 = 2;
pub(crate) const HEADER_BYTES: u64 = 32;
/// Serialized `SlotMeta` (without `live`): 6 u64 + 2 u32 + 6 f32.
pub const RECORD_META_BYTES: usize = 6 * 8 + 2 * 4 + 6 * 4;
/// Serialized `StepRecord`.
pub const STEP_BYTES: usize =
    OBS_BYTES + 8 + 4 * (TARGET_DIM + 3 * TRANSLATION_DIM + 7 + AXIS_OFFSET_DIM) + 4 + 8;
pub const RECORD_BYTES: usize = RECORD_META_BYTES + STEP_BYTES;
/// The JSON state is small; anything larger is corruption.
const MAX_STATE_BYTES: u64 = 256 << 20;
/// Largest generation or limiter count a snapshot may hold: 285 years at a million transitions a
/// second, exact in the f64 the limiter computes with, and far from overflowing the `+= 1` of
/// every later write.
pub const MAX_COUNTER: u64 = 1 << 53;
/// Refusal causes a server can count (its own and the transport's `WireError` causes, far
/// fewer than this); more in a snapshot is corruption.
const MAX_REJECTION_CAUSES: usize = 64;
/// The suffix a consumed snapshot gets.
pub const LOADED_SUFFIX: &str = ".loaded";

#[derive(Debug, Error)]
pub enum SnapshotError {
    #[error("snapshot {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("snapshot {path} is not a hippo replay snapshot (bad magic)")]
    BadMagic { path: PathBuf },
    #[error("snapshot {path} has format v{found}, this binary reads v{expected}")]
    Format {
        path: PathBuf,
        found: u32,
        expected: u32,
    },
    #[error(
        "snapshot {path} was written for wire protocol v{found}, this binary speaks v{expected}"
    )]
    Protocol {
        path: PathBuf,
        found: u32,
        expected: u32,
    },
    #[error(
        "snapshot {path} is truncated or padded: header says {expected} body bytes, file has {found}"
    )]
    Length {
        path: PathBuf,
        expected: u64,
        found: u64,
    },
    #[error("snapshot {path} is corrupt: checksum {actual:#010x} != header {expected:#010x}")]
    Checksum {
        path: PathBuf,
        expected: u32,
        actual: u32,
    },
    #[error("snapshot {path} is corrupt: {what}")]
    Corrupt { path: PathBuf, what: String },
    #[error("snapshot {path}: record {index} is invalid: {source}")]
    Record {
        path: PathBuf,
        index: u64,
        source: WireError,
    },
}

/// Server state beside the records.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SnapshotState {
    /// Generations written before the snapshot (new writes continue above it).
    pub write_counter: u64,
    pub learner_version: Option<u64>,
    /// Rate limiter counters, so the ratio continues where it stopped.
    pub limiter_inserted: u64,
    pub limiter_sampled: u64,
    /// Actor streams, so a restarted server knows what it holds and what it lost.
    pub streams: Vec<Stream>,
    /// The server's counts, so the summary of a restarted server covers the whole run (absent in
    /// snapshots written before they were kept).
    #[serde(default)]
    pub counts: Option<crate::server::Counts>,
}

impl SnapshotState {
    /// Refuses a state this server could not have written (see the module docs).
    pub fn check(&self) -> Result<(), String> {
        for (what, v) in [
            ("write counter", self.write_counter),
            ("limiter inserted", self.limiter_inserted),
            ("limiter sampled", self.limiter_sampled),
        ] {
            if v > MAX_COUNTER {
                return Err(format!("{what} {v} beyond {MAX_COUNTER}"));
            }
        }
        if let Some(c) = &self.counts {
            if c.rejected.len() > MAX_REJECTION_CAUSES {
                return Err(format!(
                    "{} refusal causes, at most {MAX_REJECTION_CAUSES}",
                    c.rejected.len()
                ));
            }
            let json = serde_json::to_value(c).map_err(|e| format!("counts: {e}"))?;
            let too_large = json
                .as_object()
                .into_iter()
                .flatten()
                .find(|(_, v)| v.as_u64().is_some_and(|v| v > MAX_COUNTER));
            if let Some((name, v)) = too_large {
                return Err(format!("count {name} {v} beyond {MAX_COUNTER}"));
            }
            if let Some((cause, v)) = c.rejected.iter().find(|(_, v)| **v > MAX_COUNTER) {
                return Err(format!("refusals {cause} {v} beyond {MAX_COUNTER}"));
            }
        }
        self.streams.iter().try_for_each(Stream::check)
    }
}

/// Where [`consume`] moves the snapshot at `path`: `<path>.loaded`.
pub fn loaded_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_os_string();
    name.push(LOADED_SUFFIX);
    PathBuf::from(name)
}

/// Marks the snapshot at `path` as loaded: renames it to [`loaded_path`] (replacing an earlier
/// one) and syncs the folder, so neither a later start nor a crash brings the name back. Renamed
/// rather than removed: the contents stay for inspection until the next load replaces them, and
/// moving them back by hand reloads them. Returns the new path.
pub fn consume(path: &Path) -> Result<PathBuf, SnapshotError> {
    let io = io_at(path);
    let to = loaded_path(path);
    std::fs::rename(path, &to).map_err(io)?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    File::open(&dir).and_then(|d| d.sync_all()).map_err(io)?;
    Ok(to)
}

/// The error of an I/O failure on the snapshot at `path`.
fn io_at(path: &Path) -> impl Fn(std::io::Error) -> SnapshotError + Copy + '_ {
    move |source| SnapshotError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `state` and `records` (oldest first) atomically to `path`; returns the bytes written.
/// The records are read while the file is written (the caller's lock is held for the write).
pub fn write<'a>(
    path: &Path,
    state: &SnapshotState,
    n_records: u64,
    records: impl Iterator<Item = (&'a SlotMeta, &'a StepRecord)>,
) -> Result<u64, SnapshotError> {
    // Owner-only, a unique name, never through a planted link, removed on any failure, synced
    // and renamed into place (`private_file::write_atomic`).
    hippo_proto::private_file::write_atomic(path, io_at(path), |file| {
        let io = io_at(path);
        let mut w = CrcWriter::new(BufWriter::with_capacity(1 << 20, &mut *file));
        w.inner
            .write_all(&[0u8; HEADER_BYTES as usize])
            .map_err(io)?;
        put_body(&mut w, path, state, n_records, records)?;
        let (crc, len) = (w.crc.finalize(), w.len);
        let file = w.inner.into_inner().map_err(|e| io(e.into_error()))?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(&header(len, crc)).map_err(io)?;
        Ok(HEADER_BYTES + len)
    })
}

/// A snapshot's body encoded in memory: the caller copies the store under its lock, then writes
/// the file ([`write_encoded`]) without it.
pub struct EncodedBody {
    bytes: Vec<u8>,
    crc: u32,
}

/// The body bytes of `records`, for [`write_encoded`]; `record_count` as [`write`]'s.
pub fn encode<'a>(
    path: &Path,
    state: &SnapshotState,
    n_records: u64,
    records: impl Iterator<Item = (&'a SlotMeta, &'a StepRecord)>,
) -> Result<EncodedBody, SnapshotError> {
    let capacity = (n_records as usize).saturating_mul(RECORD_BYTES) + (1 << 16);
    let mut w = CrcWriter::new(Vec::with_capacity(capacity));
    put_body(&mut w, path, state, n_records, records)?;
    Ok(EncodedBody {
        crc: w.crc.finalize(),
        bytes: w.inner,
    })
}

/// Writes an encoded body atomically to `path` (as [`write`]); returns the bytes written.
pub fn write_encoded(path: &Path, body: &EncodedBody) -> Result<u64, SnapshotError> {
    hippo_proto::private_file::write_atomic(path, io_at(path), |file| {
        let io = io_at(path);
        file.write_all(&header(body.bytes.len() as u64, body.crc))
            .map_err(io)?;
        file.write_all(&body.bytes).map_err(io)?;
        Ok(HEADER_BYTES + body.bytes.len() as u64)
    })
}

fn header(body_len: u64, crc: u32) -> Vec<u8> {
    let mut header = Vec::with_capacity(HEADER_BYTES as usize);
    header.extend_from_slice(&MAGIC);
    header.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    header.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    header.extend_from_slice(&body_len.to_le_bytes());
    header.extend_from_slice(&crc.to_le_bytes());
    header.extend_from_slice(&0u32.to_le_bytes());
    header
}

/// The body (module docs' layout) through `w`.
fn put_body<'a, W: Write>(
    w: &mut CrcWriter<W>,
    path: &Path,
    state: &SnapshotState,
    n_records: u64,
    records: impl Iterator<Item = (&'a SlotMeta, &'a StepRecord)>,
) -> Result<(), SnapshotError> {
    let io = io_at(path);
    let json = serde_json::to_vec(state).map_err(|e| SnapshotError::Corrupt {
        path: path.to_path_buf(),
        what: format!("state: {e}"),
    })?;
    w.put(&(json.len() as u64).to_le_bytes()).map_err(io)?;
    w.put(&json).map_err(io)?;
    w.put(&n_records.to_le_bytes()).map_err(io)?;
    let mut written = 0u64;
    let mut buf = vec![0u8; RECORD_BYTES];
    for (meta, step) in records {
        encode_record(meta, step, &mut buf);
        w.put(&buf).map_err(io)?;
        written += 1;
    }
    if written != n_records {
        return Err(SnapshotError::Corrupt {
            path: path.to_path_buf(),
            what: format!("writer produced {written} records, announced {n_records}"),
        });
    }
    Ok(())
}

struct CrcWriter<W: Write> {
    inner: W,
    crc: crc32fast::Hasher,
    len: u64,
}

impl<W: Write> CrcWriter<W> {
    fn new(inner: W) -> Self {
        CrcWriter {
            inner,
            crc: crc32fast::Hasher::new(),
            len: 0,
        }
    }

    fn put(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.crc.update(bytes);
        self.len += bytes.len() as u64;
        self.inner.write_all(bytes)
    }
}

/// Reads a snapshot record by record after checking it whole.
pub struct SnapshotReader {
    path: PathBuf,
    r: BufReader<File>,
    remaining: u64,
    index: u64,
    buf: Vec<u8>,
}

impl SnapshotReader {
    /// Opens `path`, checks magic, versions, length and the CRC-32 of the whole body, and reads
    /// the state. Records follow with [`next_record`](Self::next_record).
    pub fn open(path: &Path) -> Result<(SnapshotReader, SnapshotState), SnapshotError> {
        let p = || path.to_path_buf();
        let io = io_at(path);
        let corrupt = |what: String| SnapshotError::Corrupt {
            path: path.to_path_buf(),
            what,
        };
        let mut file = File::open(path).map_err(io)?;
        let file_len = file.metadata().map_err(io)?.len();
        let mut header = [0u8; HEADER_BYTES as usize];
        if file_len < HEADER_BYTES {
            return Err(SnapshotError::Length {
                path: p(),
                expected: 0,
                found: file_len,
            });
        }
        file.read_exact(&mut header).map_err(io)?;
        if header[..8] != MAGIC {
            return Err(SnapshotError::BadMagic { path: p() });
        }
        let u32_at =
            |o: usize| u32::from_le_bytes([header[o], header[o + 1], header[o + 2], header[o + 3]]);
        let format = u32_at(8);
        if format != FORMAT_VERSION {
            return Err(SnapshotError::Format {
                path: p(),
                found: format,
                expected: FORMAT_VERSION,
            });
        }
        let protocol = u32_at(12);
        if protocol != PROTOCOL_VERSION {
            return Err(SnapshotError::Protocol {
                path: p(),
                found: protocol,
                expected: PROTOCOL_VERSION,
            });
        }
        let mut b8 = [0u8; 8];
        b8.copy_from_slice(&header[16..24]);
        let body_len = u64::from_le_bytes(b8);
        let expected_crc = u32_at(24);
        if file_len - HEADER_BYTES != body_len {
            return Err(SnapshotError::Length {
                path: p(),
                expected: body_len,
                found: file_len - HEADER_BYTES,
            });
        }
        // Pass 1: the checksum of the whole body, before trusting any of it.
        let mut r = BufReader::with_capacity(1 << 20, file);
        let mut crc = crc32fast::Hasher::new();
        let mut chunk = vec![0u8; 1 << 20];
        loop {
            let n = r.read(&mut chunk).map_err(io)?;
            if n == 0 {
                break;
            }
            crc.update(&chunk[..n]);
        }
        let actual = crc.finalize();
        if actual != expected_crc {
            return Err(SnapshotError::Checksum {
                path: p(),
                expected: expected_crc,
                actual,
            });
        }
        // Pass 2: parse.
        r.seek(SeekFrom::Start(HEADER_BYTES)).map_err(io)?;
        r.read_exact(&mut b8).map_err(io)?;
        let state_len = u64::from_le_bytes(b8);
        if state_len > MAX_STATE_BYTES || state_len + 16 > body_len {
            return Err(corrupt(format!(
                "state length {state_len} of a {body_len}-byte body"
            )));
        }
        let mut json = vec![0u8; state_len as usize];
        r.read_exact(&mut json).map_err(io)?;
        let state: SnapshotState =
            serde_json::from_slice(&json).map_err(|e| corrupt(format!("state: {e}")))?;
        state.check().map_err(|e| corrupt(format!("state: {e}")))?;
        r.read_exact(&mut b8).map_err(io)?;
        let n_records = u64::from_le_bytes(b8);
        let rest = body_len - 16 - state_len;
        if n_records.checked_mul(RECORD_BYTES as u64) != Some(rest) {
            return Err(corrupt(format!(
                "{n_records} records do not fill the remaining {rest} bytes"
            )));
        }
        let reader = SnapshotReader {
            path: p(),
            r,
            remaining: n_records,
            index: 0,
            buf: vec![0u8; RECORD_BYTES],
        };
        Ok((reader, state))
    }

    /// The next record (oldest first) into `step`, validated; None after the last.
    pub fn next_record(
        &mut self,
        step: &mut StepRecord,
    ) -> Result<Option<SlotMeta>, SnapshotError> {
        if self.remaining == 0 {
            return Ok(None);
        }
        let index = self.index;
        self.r
            .read_exact(&mut self.buf)
            .map_err(|source| SnapshotError::Io {
                path: self.path.clone(),
                source,
            })?;
        let meta = decode_record(&self.buf, step);
        step.validate().map_err(|source| SnapshotError::Record {
            path: self.path.clone(),
            index,
            source,
        })?;
        let corrupt = |what: String| SnapshotError::Corrupt {
            path: self.path.clone(),
            what: format!("record {index} has {what}"),
        };
        if !(meta.priority.is_finite() && meta.priority > 0.0 && meta.priority <= MAX_PRIORITY) {
            return Err(corrupt(format!("priority {}", meta.priority)));
        }
        // Served as they are in every minibatch: one bad target would get every batch holding
        // it refused by the learner.
        let t = &meta.targets;
        for v in [t.reward_rpa, t.adv_rl, t.ret, t.v_target, t.adv_h] {
            if !(v.is_finite() && v.abs() <= MAX_ABS_TARGET) {
                return Err(corrupt(format!("target {v}")));
            }
        }
        self.remaining -= 1;
        self.index += 1;
        Ok(Some(meta))
    }
}

/// Reads a whole snapshot, handing each record (oldest first) to `f`; returns the state.
pub fn read(
    path: &Path,
    mut f: impl FnMut(SlotMeta, &StepRecord),
) -> Result<SnapshotState, SnapshotError> {
    let (mut reader, state) = SnapshotReader::open(path)?;
    let mut step = boxed_zeroed::<StepRecord>();
    while let Some(meta) = reader.next_record(&mut step)? {
        f(meta, &step);
    }
    Ok(state)
}

fn encode_record(m: &SlotMeta, s: &StepRecord, out: &mut [u8]) {
    let mut w = Writer { buf: out, at: 0 };
    for v in [
        m.generation,
        m.policy_version,
        m.incarnation,
        m.seq,
        m.episode_id,
        m.step_in_episode,
    ] {
        w.put(&v.to_le_bytes());
    }
    w.put(&m.actor_id.to_le_bytes());
    w.put(&m.env_id.to_le_bytes());
    let t = &m.targets;
    for v in [
        m.priority,
        t.reward_rpa,
        t.adv_rl,
        t.ret,
        t.v_target,
        t.adv_h,
    ] {
        w.put(&v.to_le_bytes());
    }
    w.put(&s.rgb);
    w.put(&s.policy_version.to_le_bytes());
    for v in s
        .target
        .iter()
        .chain(&s.policy_translation_raw)
        .chain(&s.exec_translation)
        .chain(&s.human_translation)
        .chain(&[
            s.policy_logp,
            s.policy_logp_bend,
            s.reward,
            s.value,
            s.value_agent,
            s.wall_distance_m,
            s.contact_force_n,
        ])
        .chain(&s.axis_offset)
    {
        w.put(&v.to_le_bytes());
    }
    w.put(&[s.policy_bend, s.exec_bend, s.human_bend, s.flags]);
    w.put(&s._reserved);
}

fn decode_record(buf: &[u8], s: &mut StepRecord) -> SlotMeta {
    let mut r = Reader { buf, at: 0 };
    let mut m = SlotMeta {
        generation: r.u64(),
        policy_version: r.u64(),
        incarnation: r.u64(),
        seq: r.u64(),
        episode_id: r.u64(),
        step_in_episode: r.u64(),
        actor_id: r.u32(),
        env_id: r.u32(),
        priority: r.f32(),
        live: true,
        ..SlotMeta::default()
    };
    m.targets = StepTargets {
        reward_rpa: r.f32(),
        adv_rl: r.f32(),
        ret: r.f32(),
        v_target: r.f32(),
        adv_h: r.f32(),
    };
    s.rgb.copy_from_slice(r.take(OBS_BYTES));
    s.policy_version = r.u64();
    for v in s.target.iter_mut() {
        *v = r.f32();
    }
    for v in s.policy_translation_raw.iter_mut() {
        *v = r.f32();
    }
    for v in s.exec_translation.iter_mut() {
        *v = r.f32();
    }
    for v in s.human_translation.iter_mut() {
        *v = r.f32();
    }
    s.policy_logp = r.f32();
    s.policy_logp_bend = r.f32();
    s.reward = r.f32();
    s.value = r.f32();
    s.value_agent = r.f32();
    s.wall_distance_m = r.f32();
    s.contact_force_n = r.f32();
    for v in s.axis_offset.iter_mut() {
        *v = r.f32();
    }
    let b = r.take(4);
    (s.policy_bend, s.exec_bend, s.human_bend, s.flags) = (b[0], b[1], b[2], b[3]);
    let n = s._reserved.len();
    s._reserved.copy_from_slice(r.take(n));
    m
}

/// Writes into a record buffer of exactly `RECORD_BYTES` (the sizes are fixed, so writes never run
/// past its end).
struct Writer<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn put(&mut self, bytes: &[u8]) {
        self.buf[self.at..self.at + bytes.len()].copy_from_slice(bytes);
        self.at += bytes.len();
    }
}

/// Reads from a record buffer of exactly `RECORD_BYTES`.
struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> &'a [u8] {
        let s = &self.buf[self.at..self.at + n];
        self.at += n;
        s
    }
    fn u64(&mut self) -> u64 {
        let mut b = [0u8; 8];
        b.copy_from_slice(self.take(8));
        u64::from_le_bytes(b)
    }
    fn u32(&mut self) -> u32 {
        let mut b = [0u8; 4];
        b.copy_from_slice(self.take(4));
        u32::from_le_bytes(b)
    }
    fn f32(&mut self) -> f32 {
        f32::from_bits(self.u32())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_sizes_match_the_types() {
        // The step layout has no padding, so its field bytes are its size.
        assert_eq!(STEP_BYTES, std::mem::size_of::<StepRecord>());
    }

    #[test]
    fn record_round_trip_is_exact() {
        let mut s = boxed_zeroed::<StepRecord>();
        for (i, b) in s.rgb.iter_mut().enumerate() {
            *b = (i * 7 % 251) as u8;
        }
        s.target = [0.5, -0.25, 1.0, -1.0, 0.125, -0.5, 0.75];
        s.policy_translation_raw = [3.5, -7.0, 0.1];
        s.exec_translation = [0.1, 0.2, 0.3];
        s.human_translation = [-0.1, -0.2, -0.3];
        s.policy_logp = -1.5;
        s.policy_logp_bend = -0.5;
        s.value_agent = 0.125;
        s.policy_version = 77;
        s.reward = 0.75;
        s.value = 2.0;
        s.wall_distance_m = 0.004;
        s.contact_force_n = 0.2;
        s.axis_offset = [0.75, -1.5];
        s.policy_bend = 1;
        s.exec_bend = 2;
        s.human_bend = 3;
        s.flags = 1;
        let m = SlotMeta {
            generation: 1 << 40,
            policy_version: 9,
            actor_id: 3,
            env_id: 4,
            incarnation: 0xdead_beef,
            seq: 77,
            episode_id: 5,
            step_in_episode: 123,
            priority: 0.37,
            targets: StepTargets {
                reward_rpa: 1.0,
                adv_rl: 2.0,
                ret: 3.0,
                v_target: 4.0,
                adv_h: 5.0,
            },
            live: true,
        };
        let mut buf = vec![0u8; RECORD_BYTES];
        encode_record(&m, &s, &mut buf);
        let mut back = boxed_zeroed::<StepRecord>();
        let m2 = decode_record(&buf, &mut back);
        assert_eq!(m2, m);
        assert_eq!(back.rgb[..], s.rgb[..]);
        let mut buf2 = vec![0u8; RECORD_BYTES];
        encode_record(&m2, &back, &mut buf2);
        assert_eq!(buf, buf2);
    }
}
