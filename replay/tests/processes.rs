//! Real processes over the shared-memory transport: the `hippo-replay` server, two actor
//! stand-ins and a learner stand-in (`replay-standin`). One actor is SIGKILLed mid-stream and
//! restarted; every chunk of the survivors must be stored exactly once and the server's counts
//! must match what was sent. Then the server restarts from its snapshot. Also the snapshot's
//! lifecycle: consumed by the start that loads it, written at a requested stop only on request,
//! and a failed write still ends with the JSON summary.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use hippo_replay::testkit::read_stamp;
use hippo_testkit::{Proc, free_port, tempdir};
use serde_json::Value;

const SERVER: &str = env!("CARGO_BIN_EXE_hippo-replay");
const STANDIN: &str = env!("CARGO_BIN_EXE_replay-standin");
const LEN: usize = 4;

/// Waits (at most `limit`) for `p` to exit; returns (success, stdout, stderr).
fn finish(p: &mut Proc, limit: Duration) -> (bool, String, String) {
    let status = p.wait_exit(limit);
    (status.success(), p.stdout().join("\n"), p.stderr())
}

fn server(run_id: &str, snapshot: &Path, metrics_port: u16, extra: &[&str]) -> Proc {
    let port = metrics_port.to_string();
    Proc::spawn(
        "hippo-replay",
        Command::new(SERVER)
            .args([
                "--run-id",
                run_id,
                "--capacity",
                "2048",
                "--min-size",
                "64",
                "--samples-per-insert",
                "0",
                "--metrics-port",
                &port,
                "--snapshot",
                snapshot.to_str().unwrap(),
            ])
            .args(extra),
    )
}

/// Also at a requested stop (SIGTERM), not only after a failure.
const ON_STOP: &[&str] = &["--set", "replay.snapshot_on_stop=true"];

/// Waits until the server serves (its signal handling is installed by then), stops it with
/// SIGTERM and returns (success, stdout, stderr).
fn run_and_stop(p: &mut Proc, limit: Duration) -> (bool, String, String) {
    p.find_stderr(limit, "replay server running");
    p.signal(libc::SIGTERM);
    finish(p, limit)
}

fn actor(run_id: &str, actor_id: u32, chunks: u64, rate_hz: f64, malformed_every: u64) -> Command {
    let mut c = Command::new(STANDIN);
    c.args([
        "--role",
        "actor",
        "--run-id",
        run_id,
        "--actor-id",
        &actor_id.to_string(),
    ])
    .args([
        "--chunks",
        &chunks.to_string(),
        "--len",
        &LEN.to_string(),
        "--rate-hz",
        &rate_hz.to_string(),
    ])
    .args(["--malformed-every", &malformed_every.to_string()]);
    c
}

fn last_json(stdout: &str) -> Value {
    let line = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(line).unwrap_or_else(|e| panic!("last line {line:?} is not JSON: {e}"))
}

fn scrape(port: u16) -> String {
    hippo_testkit::metrics::scrape(&format!("127.0.0.1:{port}")).unwrap()
}

#[test]
fn actors_killed_and_restarted_every_survivor_chunk_stored_once() {
    let run_id = format!("rpt{}", std::process::id());
    let dir = tempdir("replay-proc");
    let snap = dir.path().join("replay.snap");
    let limit = Duration::from_secs(60);

    let port = free_port();
    let mut srv = server(&run_id, &snap, port, ON_STOP);
    // Actor 1: 160 chunks, every 25th malformed (6 of them, all followed by good ones). Actor 2: paced, killed mid-stream.
    let mut a1 = Proc::spawn("actor 1", &mut actor(&run_id, 1, 160, 300.0, 25));
    let mut a2 = Proc::spawn("actor 2", &mut actor(&run_id, 2, 100_000, 200.0, 0));
    let mut learner = Proc::spawn(
        "learner stand-in",
        Command::new(STANDIN).args([
            "--role",
            "learner",
            "--run-id",
            &run_id,
            "--batches",
            "12",
            "--batch",
            "64",
            "--learner-version",
            "0",
        ]),
    );

    // Follow actor 2's progress; SIGKILL it after 30 delivered chunks.
    let last_sent = |p: &Proc| -> Option<u64> {
        p.stdout()
            .iter()
            .filter_map(|l| l.strip_prefix("sent ")?.parse::<u64>().ok())
            .next_back()
    };
    hippo_testkit::wait_until(limit, "actor 2 delivering 30 chunks", || {
        last_sent(&a2).is_some_and(|s| s >= 30)
    });
    a2.sigkill();
    // Whatever it printed after the count we saw was also delivered.
    let last_sent = last_sent(&a2);
    let killed_delivered = last_sent.unwrap() + 1;

    // Restarted actor 2: same id, new incarnation, seq from 0.
    let mut a2b = Proc::spawn("actor 2 again", &mut actor(&run_id, 2, 60, 0.0, 0));
    let (ok1, out1, err1) = finish(&mut a1, limit);
    assert!(ok1, "actor 1 failed: {err1}");
    let (ok2, out2, err2) = finish(&mut a2b, limit);
    assert!(ok2, "restarted actor 2 failed: {err2}");
    let (okl, outl, errl) = finish(&mut learner, limit);
    assert!(okl, "learner failed: {errl}");
    let (s1, s2, sl) = (last_json(&out1), last_json(&out2), last_json(&outl));
    assert_eq!(s1["malformed"], 6);

    // The metrics endpoint shows the per-actor inserts and the learner's traffic.
    // (The server may still be taking the last queued chunks: poll.)
    let start = Instant::now();
    let mut text = scrape(port);
    while !text.contains("hippo_replay_actor_inserted_chunks_total{actor=\"1\"} 154") {
        assert!(start.elapsed() < limit, "{text}");
        std::thread::sleep(Duration::from_millis(50));
        text = scrape(port);
    }
    assert!(
        text.contains("hippo_replay_batches_total{status=\"ok\"} 12"),
        "{text}"
    );
    assert!(
        text.contains("hippo_rejected_total{cause=\"not_finite\",service=\"transitions\"} 6"),
        "{text}"
    );

    // Everything sent has been delivered into the server's queue; it drains it on SIGTERM.
    srv.signal(libc::SIGTERM);
    let (oks, outs, errs) = finish(&mut srv, limit);
    assert!(oks, "server failed: {errs}");
    let sum = last_json(&outs);
    let c = &sum["counts"];

    let inc1 = s1["incarnation"].as_u64().unwrap();
    let inc2b = s2["incarnation"].as_u64().unwrap();
    let streams: BTreeMap<(u64, u64), &Value> = sum["streams"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                (
                    s["actor_id"].as_u64().unwrap(),
                    s["incarnation"].as_u64().unwrap(),
                ),
                s,
            )
        })
        .collect();
    assert_eq!(streams.len(), 3, "{sum}");
    let st1 = streams[&(1, inc1)];
    assert_eq!(
        (
            st1["accepted"].as_u64(),
            st1["missing"].as_u64(),
            st1["duplicates"].as_u64()
        ),
        (Some(154), Some(6), Some(0))
    );
    let st2b = streams[&(2, inc2b)];
    assert_eq!(
        (
            st2b["accepted"].as_u64(),
            st2b["missing"].as_u64(),
            st2b["duplicates"].as_u64()
        ),
        (Some(60), Some(0), Some(0))
    );
    let (&(_, inc2), st2) = streams
        .iter()
        .find(|((a, i), _)| *a == 2 && *i != inc2b)
        .unwrap();
    let killed_stored = st2["accepted"].as_u64().unwrap();
    // A chunk in flight at the kill may or may not have made it; nothing delivered is lost.
    assert!(
        killed_stored == killed_delivered || killed_stored == killed_delivered + 1,
        "{killed_stored} vs {killed_delivered}"
    );
    assert_eq!(
        (st2["missing"].as_u64(), st2["duplicates"].as_u64()),
        (Some(0), Some(0))
    );

    // Counts match what was sent.
    let chunks = 154 + 60 + killed_stored;
    assert_eq!(c["stored_chunks"].as_u64(), Some(chunks));
    assert_eq!(c["stored_transitions"].as_u64(), Some(chunks * LEN as u64));
    assert_eq!(
        c["received_chunks"].as_u64(),
        Some(chunks),
        "malformed chunks never reach the server core"
    );
    assert_eq!(c["rejected"], serde_json::json!({"not_finite": 6}));
    assert_eq!(c["evicted_fifo"].as_u64(), Some(0));
    assert_eq!(sum["size"].as_u64(), Some(chunks * LEN as u64));
    assert_eq!(c["batches_ok"], sl["batches_ok"]);
    assert_eq!(c["sampled_transitions"], sl["sampled"]);
    assert_eq!(c["sampled_transitions"].as_u64(), Some(12 * 64));
    let updates = c["priority_updates_applied"].as_u64().unwrap()
        + c["priority_updates_stale"].as_u64().unwrap();
    assert_eq!(updates, 12 * 64);

    // The snapshot written at SIGTERM holds each survivor transition exactly once.
    let mut seen: BTreeMap<(u32, u64, u64, u8), u32> = BTreeMap::new();
    let state = hippo_replay::read_snapshot(&snap, |meta, step| {
        let (cid, k) = read_stamp(step);
        assert_eq!(
            (cid.actor_id, cid.incarnation, cid.seq),
            (meta.actor_id, meta.incarnation, meta.seq)
        );
        *seen
            .entry((cid.actor_id, cid.incarnation, cid.seq, k))
            .or_default() += 1;
    })
    .unwrap();
    assert_eq!(state.streams.len(), 3);
    assert!(
        seen.values().all(|n| *n == 1),
        "a transition is stored twice"
    );
    let seqs = |actor_id: u32, inc: u64| -> BTreeSet<u64> {
        let steps: Vec<_> = seen
            .keys()
            .filter(|k| k.0 == actor_id && k.1 == inc)
            .collect();
        let set: BTreeSet<u64> = steps.iter().map(|k| k.2).collect();
        assert_eq!(
            steps.len(),
            set.len() * LEN,
            "every stored chunk has all its steps"
        );
        set
    };
    let want1: BTreeSet<u64> = (0..160).filter(|s| s % 25 != 24).collect();
    assert_eq!(seqs(1, inc1), want1);
    assert_eq!(seqs(2, inc2b), (0..60).collect());
    assert_eq!(seqs(2, inc2), (0..killed_stored).collect());

    // A restart reloads the snapshot.
    let mut srv = server(&run_id, &snap, 0, ON_STOP);
    let (oks, outs, errs) = run_and_stop(&mut srv, limit);
    assert!(oks, "restarted server failed: {errs}");
    let sum2 = last_json(&outs);
    assert_eq!(
        sum2["counts"]["snapshot_loaded_transitions"].as_u64(),
        Some(chunks * LEN as u64)
    );
    assert_eq!(sum2["size"], sum["size"]);
    assert_eq!(sum2["streams"].as_array().unwrap().len(), 3);

    // Nothing of the run is left in shared memory once the dead actor's node is cleaned.
    let _ = hippo_proto::transport::cleanup_dead(&run_id);
    let left = hippo_proto::transport::leftovers(&run_id);
    assert!(left.is_empty(), "left behind: {left:?}");
}

/// The snapshot's lifecycle without periodic checkpoints: a loaded snapshot is consumed, and a
/// stop without `snapshot_on_stop` writes none, so a second start loads nothing.
#[test]
fn a_loaded_snapshot_is_consumed_and_a_requested_stop_writes_none() {
    let run_id = format!("rpc{}", std::process::id());
    let dir = tempdir("replay-consume");
    let snap = dir.path().join("replay.snap");
    let limit = Duration::from_secs(60);
    let cfg = hippo_replay::ReplayConfig {
        capacity_transitions: 2048,
        metrics_port: 0,
        ..hippo_replay::ReplayConfig::default()
    };
    let src =
        hippo_replay::ReplayServer::with_store(cfg, hippo_proto::config::AlgoConfig::default())
            .unwrap();
    for seq in 0..3 {
        let id = hippo_replay::testkit::ChunkId {
            actor_id: 1,
            incarnation: 5,
            seq,
        };
        src.insert(&hippo_replay::testkit::chunk(id, 16, 0))
            .unwrap();
    }
    src.write_snapshot(&snap).unwrap();
    let loaded = hippo_replay::snapshot_loaded_path(&snap);

    const NO_CHECKPOINTS: &[&str] = &["--set", "replay.checkpoint_every_s=off"];
    let mut first = server(&run_id, &snap, 0, NO_CHECKPOINTS);
    let (ok, out, err) = run_and_stop(&mut first, limit);
    assert!(ok, "first start failed: {err}");
    let sum = last_json(&out);
    assert_eq!(sum["counts"]["snapshot_loaded_transitions"], 48);
    assert_eq!(sum["size"], 48);
    assert!(!snap.exists(), "the loaded snapshot is still in place");
    assert!(loaded.exists());

    let mut second = server(&run_id, &snap, 0, NO_CHECKPOINTS);
    let (ok, out, err) = run_and_stop(&mut second, limit);
    assert!(ok, "second start failed: {err}");
    let sum = last_json(&out);
    assert_eq!(sum["counts"]["snapshot_loaded_transitions"], 0);
    assert_eq!(sum["size"], 0);
    assert!(
        !snap.exists(),
        "a requested stop wrote a snapshot nothing asked for"
    );
    let _ = hippo_proto::transport::cleanup_dead(&run_id);
    assert!(hippo_proto::transport::leftovers(&run_id).is_empty());
}

/// A snapshot that cannot be written is an error, reported after the summary.
#[test]
fn the_summary_is_printed_when_the_snapshot_cannot_be_written() {
    let run_id = format!("rpf{}", std::process::id());
    let dir = tempdir("replay-unwritable");
    let snap = dir.path().join("replay.snap");
    let limit = Duration::from_secs(60);
    let mut srv = server(&run_id, &snap, 0, ON_STOP);
    srv.find_stderr(limit, "replay server running");
    // Once the server runs, a folder takes the snapshot's name: the final rename must fail.
    std::fs::create_dir(&snap).unwrap();
    std::fs::write(snap.join("keep"), b"x").unwrap();
    srv.signal(libc::SIGTERM);
    let (ok, out, err) = finish(&mut srv, limit);
    assert!(!ok, "a failed snapshot must fail the exit status");
    let sum = last_json(&out);
    assert_eq!(sum["counts"]["stored_chunks"], 0, "{sum}");
    assert_eq!(sum["capacity"], 2048, "{sum}");
    assert!(err.contains("writing snapshot"), "{err}");
    // The temporary it wrote is gone.
    let mut left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    left.sort();
    assert_eq!(left, ["replay.snap", "replay.snap.incarnation"], "{left:?}");
    let _ = hippo_proto::transport::cleanup_dead(&run_id);
    assert!(hippo_proto::transport::leftovers(&run_id).is_empty());
}

/// Replay durability (ARCHITECTURE.md, "Processes and failure"): a SIGKILLed server loses at most
/// what it took since its last checkpoint, its restart continues from the checkpoint, and every
/// chunk an actor delivered is either accounted in the store's counts or in `lost_in_restart`,
/// exactly; nothing is reported missing. Then a clean stop removes the checkpoint.
#[test]
fn a_sigkilled_server_continues_from_its_checkpoint_and_counts_exactly_what_it_lost() {
    let run_id = format!("rpk{}", std::process::id());
    let dir = tempdir("replay-kill");
    let snap = dir.path().join("replay.snap");
    let limit = Duration::from_secs(90);
    let every: &[&str] = &["--set", "replay.checkpoint_every_s=0.3"];
    let port = free_port();
    let mut srv = server(&run_id, &snap, port, every);
    const CHUNKS: u64 = 600;
    let mut a = Proc::spawn("actor", &mut actor(&run_id, 1, CHUNKS, 100.0, 0));
    let metric = |name: &str| {
        hippo_testkit::metrics::scrape_totals(port)?
            .get(name)
            .copied()
    };
    hippo_testkit::wait_until(limit, "two checkpoints and 150 chunks", || {
        metric("hippo_replay_checkpoints_total").is_some_and(|n| n >= 2.0)
            && metric("hippo_replay_inserted_chunks_total").is_some_and(|n| n >= 150.0)
    });
    srv.sigkill();
    let delivered_by_kill = a
        .stdout()
        .iter()
        .filter_map(|l| l.strip_prefix("sent ")?.parse::<u64>().ok())
        .next_back()
        .map_or(0, |seq| seq + 1);
    assert!(snap.exists(), "no checkpoint to restart from");
    let restored = hippo_replay::read_snapshot(&snap, |_, _| {}).unwrap();
    let at_checkpoint = restored.streams[0].next_seq;

    // The restart: incarnation 1, from the checkpoint; the actor never stopped sending.
    let mut srv = server(&run_id, &snap, port, every);
    let (ok, out, err) = finish(&mut a, limit);
    assert!(ok, "actor failed: {err}");
    let sent = last_json(&out);
    assert_eq!(sent["sent"].as_u64(), Some(CHUNKS), "{sent}");
    // Everything sent is in the new server's queue; it drains it on SIGTERM.
    srv.find_stderr(limit, "replay server running");
    srv.signal(libc::SIGTERM);
    let (oks, outs, errs) = finish(&mut srv, limit);
    assert!(oks, "restarted server failed: {errs}");
    let sum = last_json(&outs);
    assert_eq!(sum["incarnation"], 1, "{sum}");
    let st = &sum["streams"][0];
    let (accepted, lost, missing, dups) = (
        st["accepted"].as_u64().unwrap(),
        st["lost_in_restart"].as_u64().unwrap(),
        st["missing"].as_u64().unwrap(),
        st["duplicates"].as_u64().unwrap(),
    );
    eprintln!("accepted {accepted}, lost in the restart {lost}, checkpoint at seq {at_checkpoint}");
    assert_eq!((missing, dups), (0, 0), "{sum}");
    assert_eq!(accepted + lost, CHUNKS, "{sum}");
    assert_eq!(sum["lost_in_restart_chunks"].as_u64(), Some(lost));
    // What was lost is exactly what the dead server took after its last checkpoint: the
    // restart's first chunk came right after those.
    // (One more may have been in flight when the actor's line was read.)
    assert!(
        lost <= delivered_by_kill + 1 - at_checkpoint,
        "lost {lost}: more than the {} delivered after the checkpoint at {at_checkpoint}",
        delivered_by_kill + 1 - at_checkpoint
    );
    // The counts continue the checkpoint's: every accepted chunk is stored (or too old: none
    // here), and every stored transition is in the store or counted evicted.
    let c = &sum["counts"];
    assert_eq!(c["stored_chunks"].as_u64(), Some(accepted), "{sum}");
    assert_eq!(c["too_old_chunks"].as_u64(), Some(0), "{sum}");
    assert_eq!(
        c["stored_transitions"].as_u64().unwrap(),
        sum["size"].as_u64().unwrap()
            + c["evicted_fifo"].as_u64().unwrap()
            + c["evicted_lag"].as_u64().unwrap(),
        "{sum}"
    );
    assert_eq!(
        c["stored_transitions"].as_u64(),
        Some(accepted * LEN as u64)
    );
    // A requested stop without `snapshot_on_stop` leaves no checkpoint for nothing to read.
    assert!(!snap.exists(), "the checkpoint outlived the clean stop");
    let _ = hippo_proto::transport::cleanup_dead(&run_id);
    assert!(hippo_proto::transport::leftovers(&run_id).is_empty());
}
