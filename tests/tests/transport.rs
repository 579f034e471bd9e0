//! End-to-end tests of the shared-memory transport across real processes (the stand-ins
//! `tp-publisher` and `tp-subscriber`). Every test has its own run id; timeouts are generous
//! and nothing asserts on timing.

use std::time::Duration;

use std::process::Command;

use hippo_proto::transport;
use hippo_testkit::metrics as prom;
use hippo_testkit::{Proc, wait_until};
use hippo_tests::unique_run_id;
use serde_json::Value;

const PUB: &str = env!("CARGO_BIN_EXE_tp-publisher");
const SUB: &str = env!("CARGO_BIN_EXE_tp-subscriber");
/// Long enough for a loaded 2-core machine; a hang fails the test instead of blocking CI.
const LONG: Duration = Duration::from_secs(120);
const SHORT: Duration = Duration::from_secs(30);

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

/// Starts a stand-in; its logs stay quiet unless the test's own `RUST_LOG` asks for more.
fn start(name: &str, bin: &str, args: &[String]) -> Proc {
    let log = std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into());
    Proc::spawn(name, Command::new(bin).args(args).env("RUST_LOG", log))
}

fn subscriber(run: &str, extra: &[&str]) -> Proc {
    subscriber_ready(run, extra).0
}

/// A started subscriber and its `ready` line (which carries the metrics address).
fn subscriber_ready(run: &str, extra: &[&str]) -> (Proc, Value) {
    let mut a = args(&["--run-id", run]);
    a.extend(args(extra));
    let mut p = start("subscriber", SUB, &a);
    let ready = p.wait_event("ready", SHORT);
    (p, ready)
}

fn publisher(run: &str, actor: u32, extra: &[&str]) -> Proc {
    let actor_s = actor.to_string();
    let mut a = args(&["--run-id", run, "--actor-id", &actor_s]);
    a.extend(args(extra));
    start(&format!("publisher-{actor}"), PUB, &a)
}

/// The summary's stream of `actor` with incarnation `inc` (or the only one if `inc` is None).
fn stream<'a>(summary: &'a Value, actor: u32, inc: Option<&str>) -> &'a Value {
    let all: Vec<&Value> = summary["streams"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["actor"] == actor && inc.is_none_or(|i| s["incarnation"] == i))
        .collect();
    assert_eq!(all.len(), 1, "streams of actor {actor}: {summary}");
    all[0]
}

fn assert_exact_stream(summary: &Value, actor: u32, inc: Option<&str>, count: u64) {
    let s = stream(summary, actor, inc);
    assert_eq!(s["count"], count, "actor {actor}: {s}");
    assert_eq!(s["first_seq"], 0, "actor {actor}: {s}");
    assert_eq!(s["last_seq"], count - 1, "actor {actor}: {s}");
    assert_eq!(s["gaps"], 0, "actor {actor}: {s}");
    assert_eq!(s["dups"], 0, "actor {actor}: {s}");
}

fn assert_clean_content(summary: &Value) {
    assert_eq!(summary["bad_content"], 0, "{summary}");
}

/// Nothing of the run is left but iceoryx2's `global_mgmt` file, which we then remove too.
fn assert_no_leftovers(run: &str) {
    let left = transport::leftovers(run);
    assert!(left.is_empty(), "leftovers of run {run}: {left:?}");
    remove_global_mgmt(run);
}

fn remove_global_mgmt(run: &str) {
    let prefix = transport::prefix(run);
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

#[test]
fn four_publishers_deliver_every_chunk_exactly_once_in_order() {
    let run = unique_run_id("four");
    let n = 10_000u64;
    let mut sub = subscriber(&run, &["--expect-total", &(4 * n).to_string()]);
    let mut pubs: Vec<Proc> = (1..=4)
        .map(|a| publisher(&run, a, &["--count", &n.to_string()]))
        .collect();
    for p in &mut pubs {
        let done = p.finish("done", LONG);
        assert_eq!(done["sent"], n);
    }
    let summary = sub.finish("summary", LONG);
    assert_eq!(summary["total"], 4 * n);
    assert_clean_content(&summary);
    assert_eq!(summary["rejected"], serde_json::json!({}));
    for a in 1..=4 {
        assert_exact_stream(&summary, a, None, n);
    }
    assert_no_leftovers(&run);
}

fn progress_of(v: &Value, actor: u32) -> u64 {
    v["per_actor"][actor.to_string()].as_u64().unwrap_or(0)
}

#[test]
fn a_killed_publisher_does_not_disturb_the_others_and_can_come_back() {
    let run = unique_run_id("killpub");
    let mut sub = subscriber(&run, &["--progress-every", "200"]);
    let mut survivors: Vec<Proc> = (1..=3)
        .map(|a| publisher(&run, a, &["--progress-every", "200"]))
        .collect();
    let mut victim = publisher(&run, 4, &["--progress-every", "200"]);
    let first = victim.wait_event("ready", SHORT);
    for p in &mut survivors {
        p.wait_event("progress", LONG);
    }
    victim.wait_event("progress", LONG);
    victim.sigkill();
    let before = sub.wait_event("progress", LONG);
    let mut again = publisher(&run, 4, &["--count", "1000"]);
    let second = again.wait_event("ready", SHORT);
    let done_again = again.finish("done", LONG);
    assert_eq!(done_again["sent"], 1000);
    // The survivors kept going all along: they deliver more after the restart too.
    sub.next_json(LONG, |v| {
        v["event"] == "progress" && (1..=3).all(|a| progress_of(v, a) > progress_of(&before, a))
    });
    let mut sent = Vec::new();
    for p in &mut survivors {
        p.signal(libc::SIGTERM);
        sent.push(p.finish("done", LONG)["sent"].as_u64().unwrap());
    }
    sub.signal(libc::SIGTERM);
    let summary = sub.finish("summary", LONG);
    assert_clean_content(&summary);
    for (a, n) in (1..=3).zip(sent) {
        assert!(n > 0);
        assert_exact_stream(&summary, a, None, n);
    }
    assert_exact_stream(&summary, 4, second["incarnation"].as_str(), 1000);
    // The killed one lost at most its tail: what arrived is a gap-free prefix.
    let killed = stream(&summary, 4, first["incarnation"].as_str());
    assert_eq!(killed["first_seq"], 0, "{killed}");
    assert_eq!(killed["gaps"], 0, "{killed}");
    assert_eq!(killed["dups"], 0, "{killed}");
    transport::cleanup_dead(&run).unwrap();
    assert_no_leftovers(&run);
}

#[test]
fn publishers_survive_a_killed_subscriber_and_reach_its_successor() {
    let run = unique_run_id("killsub");
    let mut first = subscriber(&run, &["--progress-every", "100"]);
    let mut pubs: Vec<Proc> = (1..=2)
        .map(|a| publisher(&run, a, &["--deadline-ms", "300"]))
        .collect();
    first.next_json(LONG, |v| {
        v["event"] == "progress" && progress_of(v, 1) > 0 && progress_of(v, 2) > 0
    });
    first.sigkill();
    // Neither hung nor crashed: each reports send timeouts and keeps trying.
    for p in &mut pubs {
        p.wait_event("timeout", LONG);
    }
    let mut second = subscriber(&run, &["--progress-every", "100"]);
    second.next_json(LONG, |v| {
        v["event"] == "progress" && progress_of(v, 1) > 0 && progress_of(v, 2) > 0
    });
    let mut done = Vec::new();
    for p in &mut pubs {
        p.signal(libc::SIGTERM);
        done.push(p.finish("done", LONG));
    }
    second.signal(libc::SIGTERM);
    let summary = second.finish("summary", LONG);
    assert_clean_content(&summary);
    for (a, d) in (1..=2).zip(&done) {
        assert!(d["timeouts"].as_u64().unwrap() > 0, "{d}");
        let s = stream(&summary, a, d["incarnation"].as_str());
        // Once the successor was connected, every chunk reached it, in order, up to the last.
        assert_eq!(s["gaps"], 0, "{s}");
        assert_eq!(s["dups"], 0, "{s}");
        assert_eq!(
            s["last_seq"].as_u64().unwrap() + 1,
            d["sent"].as_u64().unwrap(),
            "{s} vs {d}"
        );
    }
    transport::cleanup_dead(&run).unwrap();
    assert_no_leftovers(&run);
}

#[test]
fn two_runs_at_once_do_not_see_each_other() {
    let (a, b) = (unique_run_id("runa"), unique_run_id("runb"));
    let n = 2000u64;
    let ns = n.to_string();
    // Same actor id in both runs, different contents: any crossing shows as bad content.
    let mut sub_a = subscriber(&a, &["--seed", "11", "--expect-total", &ns]);
    let mut pub_a = publisher(&a, 1, &["--seed", "11", "--count", &ns]);
    // Run b starts its publisher before its subscriber exists (the start-up trap).
    let mut pub_b = publisher(&b, 1, &["--seed", "22", "--count", &ns]);
    pub_b.wait_event("ready", SHORT);
    let mut sub_b = subscriber(&b, &["--seed", "22", "--expect-total", &ns]);
    for p in [&mut pub_a, &mut pub_b] {
        assert_eq!(p.finish("done", LONG)["sent"], n);
    }
    for s in [&mut sub_a, &mut sub_b] {
        let summary = s.finish("summary", LONG);
        assert_clean_content(&summary);
        assert_eq!(summary["total"], n, "{summary}");
        assert_eq!(summary["streams"].as_array().unwrap().len(), 1, "{summary}");
        assert_exact_stream(&summary, 1, None, n);
    }
    assert_no_leftovers(&a);
    assert_no_leftovers(&b);
}

#[test]
fn wrong_protocol_and_invalid_chunks_are_refused_counted_and_survived() {
    let run = unique_run_id("bad");
    let (mut sub, ready) = subscriber_ready(&run, &[]);
    let metrics_addr = ready["metrics"].as_str().unwrap().to_string();
    let good = 300u64;
    let mut first = publisher(&run, 1, &["--count", &good.to_string()]);
    assert_eq!(first.finish("done", LONG)["sent"], good);

    // A peer built for another protocol version refuses to join, with a clear error.
    let mut alien = publisher(&run, 99, &["--count", "5", "--name-protocol", "999"]);
    let status = alien.wait_exit(LONG);
    assert_eq!(status.code(), Some(3), "stderr: {}", alien.stderr());
    let err = alien.stderr();
    assert!(
        err.contains("protocol version mismatch")
            && err.contains("v999")
            && err.contains(&format!("v{}", hippo_proto::PROTOCOL_VERSION)),
        "{err}"
    );

    // Broken chunks, each kind from its own publisher.
    let per_kind = 20u64;
    let kinds = ["nan", "inf", "range", "bend", "flags", "len", "protocol"];
    for (i, kind) in kinds.iter().enumerate() {
        let mut p = publisher(
            &run,
            10 + i as u32,
            &["--count", &per_kind.to_string(), "--corrupt", kind],
        );
        assert_eq!(p.finish("done", LONG)["sent"], per_kind);
    }
    // The receiver keeps working.
    let mut last = publisher(&run, 2, &["--count", &good.to_string()]);
    assert_eq!(last.finish("done", LONG)["sent"], good);

    // The same counts on the subscriber's /metrics, which must be strict Prometheus text. The
    // last good chunk may still be queued, so wait until the counter shows all of them.
    let rejected = |samples: &[prom::Sample], cause: &str| {
        prom::value(
            samples,
            "hippo_rejected_total",
            &[("service", "transitions"), ("cause", cause)],
        )
    };
    let mut samples = Vec::new();
    let mut text = String::new();
    wait_until(LONG, "all good chunks counted on /metrics", || {
        text = prom::scrape(&metrics_addr).unwrap();
        samples = prom::parse(&text);
        prom::value(
            &samples,
            "hippo_transport_delivered_total",
            &[("service", "transitions")],
        ) == Some((2 * good) as f64)
    });
    prom::check(&text).unwrap_or_else(|e| panic!("bad exposition: {e}\n{text}"));
    assert_eq!(
        rejected(&samples, "not_finite"),
        Some((2 * per_kind) as f64)
    );
    assert_eq!(
        rejected(&samples, "out_of_range"),
        Some((2 * per_kind) as f64)
    );
    assert_eq!(rejected(&samples, "bad_flags"), Some(per_kind as f64));
    assert_eq!(rejected(&samples, "bad_length"), Some(per_kind as f64));
    assert_eq!(rejected(&samples, "protocol"), Some(per_kind as f64));

    sub.signal(libc::SIGTERM);
    let summary = sub.finish("summary", LONG);
    assert_clean_content(&summary);
    assert_eq!(summary["total"], 2 * good);
    assert_exact_stream(&summary, 1, None, good);
    assert_exact_stream(&summary, 2, None, good);
    let want = serde_json::json!({
        "not_finite": 2 * per_kind, "out_of_range": 2 * per_kind, "bad_flags": per_kind,
        "bad_length": per_kind, "protocol": per_kind,
    });
    assert_eq!(summary["rejected"], want, "{summary}");
    assert_no_leftovers(&run);
}
