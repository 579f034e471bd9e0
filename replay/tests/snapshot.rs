//! Snapshot round trip and every way a snapshot file can be refused.

use std::path::PathBuf;

use hippo_proto::config::AlgoConfig;
use hippo_proto::transport::boxed_zeroed;
use hippo_proto::{
    BatchStatus, PROTOCOL_VERSION, PriorityItem, PriorityUpdate, SampleRequest, SampledBatch,
    TransitionKey,
};
use hippo_replay::InsertError;
use hippo_replay::SlotMeta;
use hippo_replay::SnapshotError;
use hippo_replay::testkit::{ChunkId, chunk, read_stamp};
use hippo_replay::{ReplayConfig, ReplayServer};

fn cfg(capacity: usize) -> ReplayConfig {
    ReplayConfig {
        capacity_transitions: capacity,
        min_size_to_sample: 1,
        samples_per_insert: 2.0,
        rate_tolerance_samples: 10_000.0,
        sample_timeout_s: 0.0,
        metrics_port: 0,
        ..ReplayConfig::default()
    }
}

/// A snapshot path in a fresh folder, removed with the returned guard.
fn tmp(name: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = hippo_testkit::tempdir(&format!("replay-snap-{name}"));
    let path = dir.path().join("replay.snap");
    (dir, path)
}

fn id(seq: u64) -> ChunkId {
    ChunkId {
        actor_id: 3,
        incarnation: 99,
        seq,
    }
}

/// A server with 5 chunks, priorities set on some, a few samples drawn.
fn populated(capacity: usize) -> ReplayServer {
    let s = ReplayServer::with_store(cfg(capacity), AlgoConfig::default()).unwrap();
    for seq in 0..5 {
        s.insert(&chunk(id(seq), 8 + seq as usize, seq)).unwrap();
    }
    let mut keys = Vec::new();
    s.for_each_live(|m, _| {
        keys.push(TransitionKey {
            slot: m.generation % capacity as u64,
            generation: m.generation,
        })
    });
    let mut u = boxed_zeroed::<PriorityUpdate>();
    u.protocol = PROTOCOL_VERSION;
    u.len = 10;
    for i in 0..10 {
        u.items[i] = PriorityItem {
            key: keys[i * 3],
            priority: 0.5 + i as f32,
            _reserved: 0,
        };
    }
    s.update_priorities(&u).unwrap();
    let mut b = boxed_zeroed::<SampledBatch>();
    let req = SampleRequest {
        protocol: PROTOCOL_VERSION,
        batch: 16,
        request_id: 1,
        learner_version: 4,
        beta_is: 0.3,
        _reserved: 0,
    };
    assert_eq!(s.sample(&req, &mut b), BatchStatus::Ok);
    s
}

/// Everything about the live contents except the generation (renumbered on load).
fn contents(s: &ReplayServer) -> Vec<(SlotMeta, Vec<u8>, f32, f32, u8)> {
    let mut v = Vec::new();
    s.for_each_live(|m, st| {
        let m = SlotMeta {
            generation: 0,
            ..*m
        };
        v.push((m, st.rgb.to_vec(), st.reward, st.value, st.flags));
    });
    v
}

#[test]
fn round_trip_keeps_contents_streams_and_limiter() {
    let (_dir, path) = tmp("round");
    let a = populated(128);
    let bytes = a.write_snapshot(&path).unwrap();
    assert_eq!(bytes, std::fs::metadata(&path).unwrap().len());
    // The temporary was renamed into place: nothing else in the folder, owner-only.
    let dir = path.parent().unwrap();
    let names: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, [path.file_name().unwrap()], "{names:?}");
    use std::os::unix::fs::MetadataExt;
    assert_eq!(std::fs::metadata(&path).unwrap().mode() & 0o777, 0o600);

    let b = ReplayServer::with_store(cfg(128), AlgoConfig::default()).unwrap();
    assert_eq!(b.load_snapshot(&path).unwrap(), a.len());
    assert_eq!(contents(&b), contents(&a));
    assert_eq!(b.counts().snapshot_loaded_transitions, a.len() as u64);
    let (sa, sb) = (a.summary(), b.summary());
    assert_eq!(sb.learner_version, Some(4));
    assert_eq!(sb.limiter, sa.limiter);
    assert_eq!((sa.limiter.inserted, sa.limiter.sampled), (50, 16));
    assert_eq!(
        sa.streams
            .iter()
            .map(|s| (s.incarnation, s.accepted, s.next_seq))
            .collect::<Vec<_>>(),
        sb.streams
            .iter()
            .map(|s| (s.incarnation, s.accepted, s.next_seq))
            .collect::<Vec<_>>()
    );
    // A chunk resent after the restart is still a duplicate; the next one is new.
    assert!(matches!(
        b.insert(&chunk(id(4), 4, 4)),
        Err(InsertError::Duplicate { .. })
    ));
    b.insert(&chunk(id(5), 4, 4)).unwrap();
    // Keys from before the restart never match: generations continue above the old ones.
    let mut old_keys = Vec::new();
    a.for_each_live(|m, _| {
        old_keys.push(TransitionKey {
            slot: m.generation % 128,
            generation: m.generation,
        })
    });
    let mut u = boxed_zeroed::<PriorityUpdate>();
    u.protocol = PROTOCOL_VERSION;
    u.len = old_keys.len() as u32;
    for (i, k) in old_keys.iter().enumerate() {
        u.items[i] = PriorityItem {
            key: *k,
            priority: 1.0,
            _reserved: 0,
        };
    }
    let rep = b.update_priorities(&u).unwrap();
    assert_eq!((rep.applied, rep.stale), (0, old_keys.len()));
    // The restored contents serve minibatches.
    let mut batch = boxed_zeroed::<SampledBatch>();
    let req = SampleRequest {
        protocol: PROTOCOL_VERSION,
        batch: 8,
        request_id: 2,
        learner_version: 4,
        beta_is: 0.3,
        _reserved: 0,
    };
    assert_eq!(b.sample(&req, &mut batch), BatchStatus::Ok);
    for t in batch.valid_items() {
        let (cid, _) = read_stamp(&t.step);
        assert_eq!(cid.actor_id, 3);
    }
}

#[test]
fn a_smaller_store_keeps_the_newest() {
    let (_dir, path) = tmp("smaller");
    let a = populated(128); // 8 + 9 + 10 + 11 + 12 = 50 transitions
    a.write_snapshot(&path).unwrap();
    let b = ReplayServer::with_store(cfg(20), AlgoConfig::default()).unwrap();
    assert_eq!(b.load_snapshot(&path).unwrap(), 20);
    let want: Vec<_> = contents(&a).into_iter().skip(30).collect();
    assert_eq!(contents(&b), want);
    assert_eq!(b.counts().evicted_fifo, 30);
}

fn expect_err(path: &std::path::Path) -> SnapshotError {
    let b = ReplayServer::with_store(cfg(128), AlgoConfig::default()).unwrap();
    let e = b.load_snapshot(path).unwrap_err();
    assert!(b.is_empty(), "a failed load leaves nothing behind");
    e
}

#[test]
fn corrupt_truncated_and_foreign_files_are_clear_errors() {
    let (_dir, path) = tmp("corrupt");
    populated(128).write_snapshot(&path).unwrap();
    let good = std::fs::read(&path).unwrap();

    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 0x40;
    std::fs::write(&path, &flipped).unwrap();
    let e = expect_err(&path);
    assert!(matches!(e, SnapshotError::Checksum { .. }), "{e}");
    assert!(e.to_string().contains("corrupt"), "{e}");

    std::fs::write(&path, &good[..good.len() - 100]).unwrap();
    assert!(matches!(expect_err(&path), SnapshotError::Length { .. }));

    std::fs::write(&path, &good[..10]).unwrap();
    assert!(matches!(expect_err(&path), SnapshotError::Length { .. }));

    let mut magic = good.clone();
    magic[0] = b'X';
    std::fs::write(&path, &magic).unwrap();
    assert!(matches!(expect_err(&path), SnapshotError::BadMagic { .. }));

    let mut format = good.clone();
    format[8] = 9;
    std::fs::write(&path, &format).unwrap();
    assert!(matches!(
        expect_err(&path),
        SnapshotError::Format { found: 9, .. }
    ));

    let mut proto = good.clone();
    proto[12] = 7;
    std::fs::write(&path, &proto).unwrap();
    assert!(matches!(
        expect_err(&path),
        SnapshotError::Protocol { found: 7, .. }
    ));

    std::fs::remove_file(&path).unwrap();
    assert!(matches!(expect_err(&path), SnapshotError::Io { .. }));

    // The intact file still loads, but not into a store that holds data.
    std::fs::write(&path, &good).unwrap();
    let busy = populated(128);
    assert!(busy.load_snapshot(&path).is_err());
    assert_eq!(busy.len(), 50);
}

/// A write that fails half way leaves no temporary file behind (and no snapshot).
#[test]
fn a_failed_write_leaves_nothing_behind() {
    let (_dir, path) = tmp("failed");
    let state = hippo_replay::SnapshotState::default();
    // Five records announced, none given: refused after the header and state are written.
    let r = hippo_replay::write_snapshot(&path, &state, 5, std::iter::empty());
    assert!(matches!(r, Err(SnapshotError::Corrupt { .. })), "{r:?}");
    let left: Vec<_> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// Rewrites the header's body length and CRC-32 after the contents were edited, so the file
/// passes every check that looks at bytes only.
fn reseal(bytes: &mut [u8]) {
    let body_len = (bytes.len() - 32) as u64;
    bytes[16..24].copy_from_slice(&body_len.to_le_bytes());
    let crc = crc32fast::hash(&bytes[32..]);
    bytes[24..28].copy_from_slice(&crc.to_le_bytes());
}

/// The offset of the one occurrence of `needle` in `hay`.
fn find_unique(hay: &[u8], needle: &[u8]) -> usize {
    let at: Vec<usize> = hay
        .windows(needle.len())
        .enumerate()
        .filter(|(_, w)| *w == needle)
        .map(|(i, _)| i)
        .collect();
    assert_eq!(at.len(), 1, "{needle:?} found at {at:?}");
    at[0]
}

#[test]
fn a_valid_crc_over_an_invalid_step_is_refused() {
    let (_dir, path) = tmp("crc-step");
    let s = populated(128); // 50 transitions, records 0..50
    const MARK: f32 = 0.123_456_79;
    let mut c = chunk(id(5), 4, 4);
    c.steps[1].reward = MARK;
    s.insert(&c).unwrap();
    s.write_snapshot(&path).unwrap();
    let good = std::fs::read(&path).unwrap();
    let at = find_unique(&good, &MARK.to_le_bytes());
    for (value, field) in [(f32::NAN, "scalars"), (1e30, "reward")] {
        let mut bad = good.clone();
        bad[at..at + 4].copy_from_slice(&value.to_le_bytes());
        reseal(&mut bad);
        std::fs::write(&path, &bad).unwrap();
        let e = expect_err(&path);
        match &e {
            SnapshotError::Record { index, source, .. } => {
                assert_eq!(*index, 51, "{e}");
                let named = match source {
                    hippo_proto::WireError::NotFinite { field } => *field,
                    hippo_proto::WireError::OutOfRange { field, .. } => *field,
                    other => panic!("{other:?}"),
                };
                assert_eq!(named, field, "{e}");
            }
            other => panic!("expected a record error, got {other}"),
        }
        let msg = e.to_string();
        assert!(
            msg.contains("record 51 is invalid") && msg.contains(field),
            "{msg}"
        );
    }
    // The untouched bytes still load.
    std::fs::write(&path, &good).unwrap();
    let b = ReplayServer::with_store(cfg(128), AlgoConfig::default()).unwrap();
    assert_eq!(b.load_snapshot(&path).unwrap(), 54);
}

#[test]
fn a_valid_crc_over_an_impossible_state_is_refused() {
    let (_dir, path) = tmp("crc-state");
    populated(128).write_snapshot(&path).unwrap();
    let good = std::fs::read(&path).unwrap();
    let mut b8 = [0u8; 8];
    b8.copy_from_slice(&good[32..40]);
    let state_len = u64::from_le_bytes(b8) as usize;
    let json = std::str::from_utf8(&good[40..40 + state_len]).unwrap();
    let max = u64::MAX.to_string();
    for (from, what) in [
        // `seq + 1` of the stream's next chunk would overflow.
        ("\"next_seq\":5", "next seq"),
        // Every later write adds one to the generation.
        ("\"write_counter\":50", "write counter"),
    ] {
        assert!(json.contains(from), "{json}");
        let key = from.split(':').next().unwrap();
        let edited = json.replace(from, &format!("{key}:{max}"));
        let mut bad = good[..32].to_vec();
        bad.extend_from_slice(&(edited.len() as u64).to_le_bytes());
        bad.extend_from_slice(edited.as_bytes());
        bad.extend_from_slice(&good[40 + state_len..]);
        reseal(&mut bad);
        std::fs::write(&path, &bad).unwrap();
        let e = expect_err(&path);
        assert!(matches!(e, SnapshotError::Corrupt { .. }), "{e}");
        assert!(e.to_string().contains(what), "{e}");
    }
}

#[test]
fn a_restored_snapshot_is_consumed_so_no_later_start_loads_it_again() {
    let (_dir, path) = tmp("consume");
    let a = populated(128);
    a.write_snapshot(&path).unwrap();
    let fresh = || ReplayServer::with_store(cfg(128), AlgoConfig::default()).unwrap();
    let b = fresh();
    let r = b.restore_snapshot(&path).unwrap().unwrap();
    assert_eq!(r.transitions, 50);
    assert_eq!(r.moved_to, hippo_replay::snapshot_loaded_path(&path));
    assert!(!path.exists() && r.moved_to.exists());
    assert_eq!(contents(&b), contents(&a));
    // The next start finds nothing to load.
    let c = fresh();
    assert_eq!(c.restore_snapshot(&path).unwrap(), None);
    assert!(c.is_empty());
    assert_eq!(c.counts().snapshot_loaded_transitions, 0);
    // A file that does not load stays where it is, for its error to be looked into.
    std::fs::write(&path, b"not a snapshot").unwrap();
    let d = fresh();
    let e = d.restore_snapshot(&path).unwrap_err();
    assert!(matches!(e, SnapshotError::Length { .. }), "{e}");
    assert!(path.exists() && d.is_empty());
}
