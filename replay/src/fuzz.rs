//! Fuzz entry points of the snapshot reader (ARCHITECTURE.md, "Fuzzing"), shared by the property
//! tests (`replay/tests/fuzz_snapshot.rs`) and the cargo-fuzz targets (`fuzz/`). Each takes any
//! bytes as a snapshot file, loads it into an empty server the way a restarted replay does,
//! serves one minibatch from what it loaded, and says whether the file was accepted; it must
//! never panic nor allocate beyond the file's size.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use hippo_proto::config::AlgoConfig;
use hippo_proto::transport::boxed_zeroed;
use hippo_proto::{PROTOCOL_VERSION, SampleRequest, SampledBatch};

use crate::config::ReplayConfig;
use crate::server::ReplayServer;
use crate::snapshot::{FORMAT_VERSION, MAGIC};

/// Bytes before the body: magic, format, protocol, body length, CRC, zero.
const HEADER_BYTES: usize = crate::snapshot::HEADER_BYTES as usize;

/// `data` as a snapshot file, loaded into an empty server; true when it loaded.
pub fn snapshot(data: &[u8]) -> bool {
    static N: AtomicU64 = AtomicU64::new(0);
    // The reader takes a path: one private file per call, removed after.
    let path = std::env::temp_dir().join(format!(
        "hippo-fuzz-snapshot-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let loaded = write_and_load(&path, data);
    let _ = std::fs::remove_file(&path);
    loaded
}

fn write_and_load(path: &PathBuf, data: &[u8]) -> bool {
    if std::fs::write(path, data).is_err() {
        return false;
    }
    let cfg = ReplayConfig {
        capacity_transitions: 64,
        min_size_to_sample: 1,
        sample_timeout_s: 0.0,
        metrics_port: 0,
        ..ReplayConfig::default()
    };
    let Ok(server) = ReplayServer::with_store(cfg, AlgoConfig::default()) else {
        return false;
    };
    if server.load_snapshot(path).is_err() {
        return false;
    }
    // What was loaded is served as it is: sampling must hold up too.
    let req = SampleRequest {
        protocol: PROTOCOL_VERSION,
        batch: 8,
        request_id: 1,
        learner_version: server.summary().learner_version.unwrap_or(0),
        beta_is: 0.5,
        _reserved: 0,
    };
    let mut out = boxed_zeroed::<SampledBatch>();
    server.sample(&req, &mut out);
    true
}

/// [`snapshot`] of `data` with a valid header: the magic and versions of this binary, the body
/// length and CRC-32 of what follows, so the contents checks after the CRC are reached.
pub fn snapshot_restamped(data: &[u8]) -> bool {
    snapshot(&restamp(data))
}

/// `data` with its first [`HEADER_BYTES`] replaced by a valid header over the rest (padded to
/// a header when shorter).
pub fn restamp(data: &[u8]) -> Vec<u8> {
    let body = data.get(HEADER_BYTES..).unwrap_or(&[]);
    let mut out = Vec::with_capacity(HEADER_BYTES + body.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(body).to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(body);
    out
}
