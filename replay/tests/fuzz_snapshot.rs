//! The snapshot reader over arbitrary bytes and over valid snapshots edited and re-checksummed
//! (hippo_replay::fuzz; the cargo-fuzz targets `snapshot` and `snapshot_restamped` run the same
//! entries): a restarted replay loads the file or refuses it, never panics.

use hippo_proto::config::AlgoConfig;
use hippo_replay::fuzz::{restamp, snapshot, snapshot_restamped};
use hippo_replay::testkit::{ChunkId, chunk};
use hippo_replay::{ReplayConfig, ReplayServer};
use hippo_testkit::fuzz::fuzz;
use proptest::prelude::*;

/// A valid snapshot of two short chunks from two actors.
fn valid_snapshot() -> Vec<u8> {
    let cfg = ReplayConfig {
        capacity_transitions: 16,
        min_size_to_sample: 1,
        sample_timeout_s: 0.0,
        metrics_port: 0,
        ..ReplayConfig::default()
    };
    let s = ReplayServer::with_store(cfg, AlgoConfig::default()).unwrap();
    for (actor_id, seq) in [(1, 0), (2, 5)] {
        let id = ChunkId {
            actor_id,
            incarnation: 7,
            seq,
        };
        s.insert(&chunk(id, 2, 3)).unwrap();
    }
    let dir = hippo_testkit::tempdir("fuzz-snap");
    let path = dir.path().join("replay.snap");
    s.write_snapshot(&path).unwrap();
    std::fs::read(&path).unwrap()
}

const HEADER: usize = 32;

/// Where the edits land: the state's JSON and the counts around it, each record's metadata and
/// step fields (the image in between is never read by a check), or anywhere.
#[derive(Debug, Clone)]
enum Edit {
    /// The `which`-th number of the state JSON replaced by `NUMBERS[by]` (state length fixed up).
    StateNumber(usize, usize),
    Byte(usize, u8),
    /// An edge f32 or u64 at an 8-aligned offset of a record's metadata or step fields.
    RecordValue(usize, usize, usize),
    Cut(usize),
}

const NUMBERS: [&str; 8] = [
    "0",
    "1",
    "4294967295",
    "9007199254740993",
    "18446744073709551615",
    "-1",
    "1e300",
    "null",
];

const EDGE_BITS: [u64; 8] = [
    0x7fc0_0000, // NaN (f32)
    0x7f80_0000, // +inf (f32)
    0x7149_f2ca, // 1e30 (f32)
    0,
    u64::MAX,
    1 << 53,
    (1 << 53) + 1,
    0xbf80_0000, // -1.0 (f32)
];

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let e = prop_oneof![
        2 => (any::<usize>(), 0..NUMBERS.len()).prop_map(|(w, b)| Edit::StateNumber(w, b)),
        2 => (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Byte(p, b)),
        3 => (any::<usize>(), any::<usize>(), 0..EDGE_BITS.len())
            .prop_map(|(r, o, v)| Edit::RecordValue(r, o, v)),
        1 => any::<usize>().prop_map(Edit::Cut),
    ];
    prop::collection::vec(e, 0..3)
}

fn u64_at(f: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(f.get(at..at + 8)?.try_into().ok()?))
}

fn edited(file: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut f = file.to_vec();
    for e in edits {
        // The body as the file lays it out; an earlier edit may have broken it.
        let state_len = u64_at(&f, HEADER).map_or(0, |n| n as usize);
        let records_at = HEADER + 8 + state_len + 8;
        match *e {
            Edit::StateNumber(which, by) => {
                let Some(json) = f.get(HEADER + 8..HEADER + 8 + state_len) else {
                    continue;
                };
                let json = String::from_utf8_lossy(json).into_owned();
                let runs: Vec<(usize, usize)> = json
                    .char_indices()
                    .filter(|(i, c)| {
                        c.is_ascii_digit() && (*i == 0 || !json.as_bytes()[i - 1].is_ascii_digit())
                    })
                    .map(|(i, _)| {
                        let end = json[i..]
                            .find(|c: char| !c.is_ascii_digit())
                            .map_or(json.len(), |n| i + n);
                        (i, end)
                    })
                    .collect();
                let Some(&(s, e)) = runs.get(which % runs.len().max(1)) else {
                    continue;
                };
                let new = format!("{}{}{}", &json[..s], NUMBERS[by], &json[e..]);
                let mut g = f[..HEADER].to_vec();
                g.extend_from_slice(&(new.len() as u64).to_le_bytes());
                g.extend_from_slice(new.as_bytes());
                g.extend_from_slice(&f[HEADER + 8 + state_len..]);
                f = g;
            }
            Edit::Byte(p, b) => {
                if f.len() > HEADER {
                    let at = HEADER + p % (f.len() - HEADER);
                    f[at] = b;
                }
            }
            Edit::RecordValue(r, o, v) => {
                // A record: 80 bytes of metadata, the image, then 120 bytes of step fields.
                let record = 80 + 128 * 128 * 3 + 120;
                let n = f.len().saturating_sub(records_at) / record;
                if n == 0 {
                    continue;
                }
                let o = o % 200;
                let within = if o < 80 {
                    o
                } else {
                    80 + 128 * 128 * 3 + (o - 80)
                };
                let at = records_at + (r % n) * record + within / 4 * 4;
                let bytes = EDGE_BITS[v].to_le_bytes();
                let end = (at + 8).min(f.len());
                f[at..end].copy_from_slice(&bytes[..end - at]);
            }
            Edit::Cut(p) => f.truncate(p % (f.len() + 1)),
        }
    }
    restamp(&f)
}

#[test]
fn arbitrary_bytes_never_panic_the_reader() {
    let bytes = prop::collection::vec(any::<u8>(), 0..1024);
    fuzz("snapshot/bytes", 1_000, bytes.clone(), |b| snapshot(b));
    // Past the header and the CRC: arbitrary bodies.
    fuzz("snapshot/restamped-bytes", 1_000, bytes, |b| {
        snapshot_restamped(b)
    });
}

#[test]
fn edited_valid_snapshots_are_loaded_or_refused_never_panic() {
    let file = valid_snapshot();
    assert!(snapshot(&file) && snapshot_restamped(&file));
    let run = fuzz("snapshot/edited", 1_500, edits(), |e| {
        snapshot(&edited(&file, e))
    });
    assert!(run.accepted > 0 && run.accepted < run.cases, "{run:?}");
}
