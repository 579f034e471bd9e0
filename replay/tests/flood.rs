//! A connection flood against the replay server's `/metrics` port that exhausts its file
//! descriptors, while actors' chunks keep flowing: the server keeps storing and serving, counts
//! what it could not do for lack of descriptors, and answers `/metrics` again afterwards.
//!
//! The server's descriptor limit is lowered (prlimit) to a few above what it holds once
//! running, with an actor and a learner stand-in connected, so that the idle connections it
//! accepts take the rest. Its learner loop used to make a WaitSet (a new descriptor) per wait
//! and died at the first one it could not make.

use std::net::TcpStream;
use std::process::Command;
use std::time::Duration;

use hippo_testkit::metrics as prom;
use hippo_testkit::{Proc, free_port};
use serde_json::Value;

const SERVER: &str = env!("CARGO_BIN_EXE_hippo-replay");
const STANDIN: &str = env!("CARGO_BIN_EXE_replay-standin");

const LONG: Duration = Duration::from_secs(120);
/// Descriptors the server may open beyond those it holds when the flood starts.
const HEADROOM: u64 = 6;
/// Idle connections the flood opens: fewer than the listen backlog (128) plus those accepted,
/// so that every connect completes.
const FLOOD: usize = 100;
const LEN: usize = 4;
/// Chunks the actor sends (LEN transitions each), paced over about 32 s: long enough for the
/// learner stand-in to be served and the flood to start while chunks still come.
const CHUNKS: u64 = 400;
const RATE_HZ: f64 = 12.5;
/// How long the learner stand-in may wait for its first batch.
const FIRST_BATCH: Duration = Duration::from_secs(30);
/// Batches the learner stand-in draws, BATCH transitions each: 1,536 of the 1,600 inserted.
const BATCHES: u64 = 48;
const BATCH: u64 = 32;

fn standin(args: &[&str]) -> Command {
    let mut c = Command::new(STANDIN);
    c.args(args).env("RUST_LOG", "warn");
    c
}

fn actor(run_id: &str, id: u32, chunks: u64, rate_hz: f64) -> Proc {
    let (id_s, chunks_s, rate_s, len_s) = (
        id.to_string(),
        chunks.to_string(),
        rate_hz.to_string(),
        LEN.to_string(),
    );
    Proc::spawn(
        &format!("actor {id}"),
        &mut standin(&[
            "--role",
            "actor",
            "--run-id",
            run_id,
            "--actor-id",
            &id_s,
            "--chunks",
            &chunks_s,
            "--len",
            &len_s,
            "--rate-hz",
            &rate_s,
        ]),
    )
}

fn last_sent(p: &Proc) -> Option<u64> {
    p.stdout()
        .iter()
        .filter_map(|l| l.strip_prefix("sent ")?.parse::<u64>().ok())
        .next_back()
}

fn last_json(p: &Proc) -> Value {
    let out = p.stdout();
    let line = out.last().cloned().unwrap_or_default();
    serde_json::from_str(&line)
        .unwrap_or_else(|e| panic!("{}: {line:?} is not JSON ({e}):\n{}", p.name, p.stderr()))
}

fn open_fds(pid: i32) -> u64 {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| d.count() as u64)
        .unwrap_or(0)
}

fn set_fd_limit(pid: i32, soft: u64) {
    let mut old = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: a null new limit only reads into `old`.
    let rc = unsafe { libc::prlimit(pid, libc::RLIMIT_NOFILE, std::ptr::null(), &mut old) };
    assert_eq!(rc, 0, "prlimit read: {}", std::io::Error::last_os_error());
    let new = libc::rlimit {
        rlim_cur: soft,
        rlim_max: old.rlim_max,
    };
    // SAFETY: valid limits for a process of ours (lowering needs no privilege).
    let rc = unsafe { libc::prlimit(pid, libc::RLIMIT_NOFILE, &new, std::ptr::null_mut()) };
    assert_eq!(rc, 0, "prlimit set: {}", std::io::Error::last_os_error());
}

fn learner_standin(run_id: &str) -> Proc {
    Proc::spawn(
        "learner stand-in",
        &mut standin(&[
            "--role",
            "learner",
            "--run-id",
            run_id,
            "--batches",
            &BATCHES.to_string(),
            "--batch",
            &BATCH.to_string(),
            "--max-seconds",
            "100",
        ]),
    )
}

fn samples(port: u16) -> Vec<prom::Sample> {
    prom::scrape(&format!("127.0.0.1:{port}"))
        .map(|t| prom::parse(&t))
        .unwrap_or_default()
}

/// Batches the server's publisher delivered to a subscriber.
fn batches_delivered(port: u16) -> f64 {
    prom::value(
        &samples(port),
        "hippo_transport_sent_total",
        &[("service", "batches")],
    )
    .unwrap_or(0.0)
}

#[test]
fn replay_keeps_serving_through_a_metrics_flood_that_exhausts_descriptors() {
    let run_id = format!("flood{}", std::process::id());
    let port = free_port();
    let port_s = port.to_string();
    let mut srv = Proc::spawn(
        "hippo-replay",
        Command::new(SERVER)
            .args([
                "--run-id",
                &run_id,
                "--capacity",
                "4096",
                "--min-size",
                "64",
            ])
            // One sampled transition per inserted one: the learner's last batches wait for
            // the actor's last chunks, which come during the flood.
            .args(["--samples-per-insert", "1", "--metrics-port", &port_s])
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1"),
    );
    srv.find_stderr(LONG, "replay server running");
    let mut a1 = actor(&run_id, 1, CHUNKS, RATE_HZ);
    // Both peers connected and served before the flood: iceoryx2 connects a port to a new peer
    // at its first send or receive. A connection that fails at start-up (a race in iceoryx2
    // 0.10, about one run in two) is retried by the transport (`reconnect`); before that it
    // never was, and no batch reached this stand-in.
    let mut learner = learner_standin(&run_id);
    let deadline = std::time::Instant::now() + FIRST_BATCH;
    while std::time::Instant::now() < deadline && batches_delivered(port) < 1.0 {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        batches_delivered(port) >= 1.0,
        "no batch reached the learner stand-in: {}",
        srv.stderr()
    );

    set_fd_limit(srv.pid(), open_fds(srv.pid()) + HEADROOM);
    let flood: Vec<TcpStream> = (0..FLOOD)
        .filter_map(|_| TcpStream::connect(("127.0.0.1", port)).ok())
        .collect();
    assert!(flood.len() as u64 > HEADROOM, "{} connections", flood.len());
    srv.find_stderr(LONG, "metrics accept failed");
    let at_exhaustion = last_sent(&a1).unwrap_or(0);
    // The learner's last batch needs more transitions than were stored when the flood began.
    assert!(
        (at_exhaustion + 1) * (LEN as u64) < BATCHES * BATCH,
        "the stand-ins finished before the flood ({at_exhaustion} chunks)"
    );

    // Descriptors exhausted (the flood is still held): every chunk is stored, every batch
    // served.
    for p in [&mut a1, &mut learner] {
        let st = p.wait_exit(LONG);
        let server: Vec<String> = srv
            .stderr()
            .lines()
            .filter(|l| !l.contains("accept failed"))
            .map(String::from)
            .collect();
        assert!(
            st.success(),
            "{} failed: {}\nserver:\n{}",
            p.name,
            p.stderr(),
            server.join("\n")
        );
    }
    assert!(
        srv.try_exit().is_none(),
        "the server died: {}",
        srv.stderr()
    );
    let learned = last_json(&learner);
    assert_eq!(learned["batches_ok"].as_u64(), Some(BATCHES), "{learned}");
    drop(flood);

    // /metrics answers again and shows what the flood cost.
    let text = prom::scrape(&format!("127.0.0.1:{port}")).unwrap();
    let failed = prom::value(
        &prom::parse(&text),
        "hippo_metrics_accept_failures_total",
        &[],
    );
    assert!(failed.is_some_and(|n| n >= 1.0), "{text}");

    srv.signal(libc::SIGTERM);
    let st = srv.wait_exit(LONG);
    assert!(st.success(), "server failed: {}", srv.stderr());
    let sum = last_json(&srv);
    let c = &sum["counts"];
    assert_eq!(c["stored_chunks"].as_u64(), Some(CHUNKS), "{sum}");
    assert_eq!(c["batches_ok"].as_u64(), Some(BATCHES), "{sum}");
    let left = hippo_proto::transport::leftovers(&run_id);
    assert!(left.is_empty(), "left behind: {left:?}");
}
