//! Whole-run crashes and supervision, through `hippo-launch` in reduced (CI) mode with real
//! processes: a run SIGKILLed whole is swept to nothing by `hippo-launch --cleanup` (a live
//! run's files untouched), a SIGKILLed launcher's children stop with the learner's checkpoint
//! written, and a stopped (SIGSTOP) actor is found by its heartbeat and restarted.

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use hippo_proto::config::RunConfig;
use hippo_proto::transport::{self, Transport, TransportMetrics};
use hippo_testkit::metrics::scrape_totals;
use hippo_testkit::{eventually, kill};
use hippo_tests::run::{LaunchedRun, bin_dir};
use hippo_tests::unique_run_id;
use serde_json::Value;

const MIN: Duration = Duration::from_secs(60);

/// One whole system at a time (two runs at once on 2 cores only make both slow).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// Field `n` (1-based, as proc(5) numbers them) of `/proc/<pid>/stat`; the command name (field
/// 2) may hold spaces, so fields are counted after its closing parenthesis.
fn stat_field(pid: i32, n: usize) -> Option<String> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &text[text.rfind(')')? + 2..];
    rest.split_whitespace().nth(n - 3).map(str::to_string)
}

/// The processes whose parent is `pid` (the launcher's children, Prometheus included).
fn children_of(pid: i32) -> Vec<i32> {
    let mut kids = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(p) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<i32>().ok())
        else {
            continue;
        };
        if stat_field(p, 4).and_then(|s| s.parse::<i32>().ok()) == Some(pid) {
            kids.push(p);
        }
    }
    kids.sort();
    kids
}

/// Gone and reaped: a zombie still holds its pid, which iceoryx2's liveness check reads as a
/// live node.
fn exited(pid: i32) -> bool {
    stat_field(pid, 3).is_none()
}

/// Runs `hippo-launch --cleanup`; returns its JSON report.
fn cleanup() -> Value {
    let out = Command::new(bin_dir().join("hippo-launch"))
        .arg("--cleanup")
        .output()
        .expect("hippo-launch --cleanup");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "--cleanup failed: {}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.starts_with("sweep: freed "), "{stdout}");
    let json = stdout.lines().last().expect("a JSON line");
    serde_json::from_str(json).unwrap_or_else(|e| panic!("{e}: {json}"))
}

fn listed(report: &Value, key: &str, id: &str) -> bool {
    report[key]
        .as_array()
        .is_some_and(|a| a.iter().any(|v| v.as_str() == Some(id)))
}

/// Every file of the run in /dev/shm and the iceoryx2 roots, `global_mgmt` included.
fn files_of(id: &str) -> Vec<PathBuf> {
    transport::all_files(id)
}

/// A run SIGKILLed whole (launcher, every child, Prometheus) leaves its shared memory behind;
/// `hippo-launch --cleanup` frees all of it (not one file of the prefix left in /dev/shm or the
/// iceoryx2 root) and leaves a live run's files alone. Before the sweep a killed run left about
/// 120 files and 200 MB until reboot.
#[test]
fn a_run_killed_whole_is_swept_to_nothing_and_a_live_run_is_untouched() {
    let _one_at_a_time = serial();
    // The live run: a node of this test process with one open service.
    let live_id = unique_run_id("live");
    let live_run = RunConfig::for_run(&live_id);
    let metrics = TransportMetrics::unregistered().expect("metrics");
    let live = Transport::new(&live_run, "live", Default::default(), metrics).expect("transport");
    let _weights = live.weights_subscriber().expect("a live service");
    let live_files = files_of(&live_id);
    assert!(!live_files.is_empty(), "the live node made no files");

    let id = unique_run_id("whole");
    let mut run = LaunchedRun::start(&id, &["--duration-s", "0", "--no-eval"]);
    // Every process holds its shared memory once the actors step and the learner updates.
    run.wait_line(2 * MIN, "a progress line with updates", |l| {
        l.contains("env steps") && !l.contains("updates      0")
    });
    let launcher = run.launcher_pid();
    let kids = children_of(launcher);
    // replay, learner, two actors, the evaluator, and Prometheus where installed.
    assert!(kids.len() >= 5, "children {kids:?}");
    // Frozen first, so the count of the run's nodes cannot change before the kill.
    kill(launcher, libc::SIGSTOP);
    for k in &kids {
        kill(*k, libc::SIGSTOP);
    }
    let nodes = transport::live_nodes(&id).expect("node list");
    assert!(
        nodes >= 4,
        "{nodes} nodes: replay, learner and two actors have one each"
    );
    kill(launcher, libc::SIGKILL);
    for k in &kids {
        kill(*k, libc::SIGKILL);
    }
    // This test reaps the launcher; its orphaned children are reaped by init.
    run.wait_exit(MIN);
    eventually(MIN, "every process of the run gone", || {
        kids.iter().all(|k| exited(*k)).then_some(())
    });
    let left = files_of(&id);
    let shm_bytes: u64 = left
        .iter()
        .filter(|p| p.starts_with("/dev/shm"))
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum();
    assert!(
        left.len() > 10 && shm_bytes > 0,
        "the killed run left only {left:?}: nothing to sweep"
    );
    eprintln!(
        "killed whole: {} files, {shm_bytes} bytes in /dev/shm",
        left.len()
    );

    let report = cleanup();
    assert!(listed(&report, "runs_freed", &id), "{report}");
    assert!(listed(&report, "runs_live", &live_id), "{report}");
    assert!(!listed(&report, "runs_freed", &live_id), "{report}");
    // Every node of the run was cleaned as dead; other dead runs on the machine may add theirs.
    assert!(
        report["dead_nodes"].as_u64() >= Some(nodes as u64),
        "{nodes} nodes died: {report}"
    );
    assert!(
        report["files"].as_u64() >= Some(left.len() as u64),
        "{report}"
    );
    assert!(report["bytes"].as_u64() >= Some(shm_bytes), "{report}");
    assert_eq!(files_of(&id), Vec::<PathBuf>::new(), "left after the sweep");
    assert_eq!(
        files_of(&live_id),
        live_files,
        "the live run's files changed"
    );
    // A second sweep finds nothing more of the run.
    let again = cleanup();
    assert!(!listed(&again, "runs_freed", &id), "{again}");
    drop(_weights);
    drop(live);
    // The live node's clean exit leaves its global_mgmt file, which the next sweep takes.
    cleanup();
    assert_eq!(files_of(&live_id), Vec::<PathBuf>::new());
}

/// SIGKILL of the launcher alone: its children get SIGTERM (parent-death signal) and stop as
/// on a requested stop; the learner writes its final checkpoint first, which loads and holds
/// the version the learner ended at; the sweep then leaves nothing of the run.
#[test]
fn a_killed_launcher_stops_its_children_and_the_learner_keeps_its_checkpoint() {
    let _one_at_a_time = serial();
    let id = unique_run_id("orphan");
    let run = LaunchedRun::start(&id, &["--duration-s", "0", "--no-eval"]);
    run.wait_line(MIN, "actor1 start", |l| l.starts_with("actor1 "));
    let lport = run.metrics_port("learner").expect("learner port");
    let version = |port: u16| {
        scrape_totals(port).and_then(|m| m.get("hippo_learner_policy_version").copied())
    };
    let before = eventually(3 * MIN, "learner version 3", || {
        version(lport).filter(|v| *v >= 3.0)
    });
    let launcher = run.launcher_pid();
    let kids = children_of(launcher);
    assert!(kids.len() >= 5, "children {kids:?}");
    kill(launcher, libc::SIGKILL);
    let t0 = Instant::now();
    // The stop timeout is the launcher's 30 s grace; the children need no more than that alone.
    eventually(2 * MIN, "every child exited", || {
        kids.iter().all(|k| exited(*k)).then_some(())
    });
    eprintln!(
        "children exited {:.1}s after the launcher's SIGKILL",
        t0.elapsed().as_secs_f64()
    );

    let log = std::fs::read_to_string(run.dir().join("learner.log")).expect("learner log");
    let summary = run.summary_of("learner");
    let last = summary["last_version"].as_u64().expect("last_version");
    assert!(
        last as f64 >= before,
        "ended at {last}, below {before} seen before the kill"
    );
    assert!(log.contains("checkpoint written"), "{log}");
    let ck = hippo_learner::load_checkpoint(&run.dir().join("checkpoints/latest.ckpt"))
        .expect("the final checkpoint loads");
    assert_eq!(
        ck.counters.updates + ck.counters.version_offset,
        last,
        "the checkpoint is not the learner's last state"
    );
    assert_eq!(
        ck.counters.updates,
        summary["updates"].as_u64().unwrap_or(0)
    );

    let report = cleanup();
    assert!(!listed(&report, "runs_live", &id), "{report}");
    assert_eq!(files_of(&id), Vec::<PathBuf>::new(), "left after the sweep");
}

/// A stopped actor (SIGSTOP: its pid and its shared memory stay, it does nothing) is found by
/// its heartbeat going still, SIGKILLed and restarted; the restart is counted and the run goes
/// on. Without the heartbeat watch the run would go on with one actor fewer, for ever.
#[test]
fn a_stopped_actor_is_found_by_its_heartbeat_and_restarted() {
    let _one_at_a_time = serial();
    let id = unique_run_id("stall");
    let mut run = LaunchedRun::start(
        &id,
        &[
            "--duration-s",
            "0",
            "--no-eval",
            "--set",
            "launch.liveness_timeout_s=15",
        ],
    );
    run.wait_line(MIN, "actor1 start", |l| l.starts_with("actor1 "));
    let a0port = run.metrics_port("actor0").expect("actor0 port");
    let lport = run.metrics_port("learner").expect("learner port");
    let metric = |port: u16, name: &str| scrape_totals(port).and_then(|m| m.get(name).copied());
    eventually(2 * MIN, "actor0 heartbeat and steps", || {
        (metric(a0port, transport::HEARTBEAT)? > 0.0
            && metric(a0port, "hippo_actor_env_steps_total")? > 0.0)
            .then_some(())
    });
    let a0 = run.pid("actor0").expect("actor0 pid");
    kill(a0, libc::SIGSTOP);
    let line = run.wait_line(2 * MIN, "actor0 stalled", |l| {
        l.starts_with("actor0 stalled")
    });
    assert!(line.contains(&format!("pid {a0}")), "{line}");
    run.wait_line(MIN, "actor0 exit", |l| l.starts_with("actor0 exited"));
    let again = eventually(2 * MIN, "restarted actor0 steps", || {
        let p = run.pid("actor0")?;
        (p != a0).then_some(())?;
        metric(a0port, "hippo_actor_env_steps_total").filter(|s| *s > 0.0)
    });
    assert!(again > 0.0);
    assert!(exited(a0), "the stopped actor still exists");
    let v = metric(lport, "hippo_learner_policy_version").expect("version");
    eventually(2 * MIN, "the learner goes on", || {
        metric(lport, "hippo_learner_policy_version").filter(|x| *x >= v + 2.0)
    });
    run.signal(libc::SIGTERM);
    let status = run.wait_exit(2 * MIN);
    let out = run.stdout().join("\n");
    assert!(status.success(), "{status}\n{out}\n{}", run.stderr());
    assert_eq!(
        run.count_lines(|l| l.starts_with("actor0 stalled")),
        1,
        "{out}"
    );
    assert!(out.contains("restarts: actor0 1"), "{out}");
    assert!(out.contains("stalls: actor0 1"), "{out}");
    assert!(out.contains("nothing of the run left in /dev/shm"), "{out}");
}
