//! The whole system through `hippo-launch` in reduced (CI) mode, real processes throughout:
//! actors -> replay -> learner -> weights back, Prometheus scraping every process, faults and
//! bad input.

use std::time::Duration;

use hippo_testkit::metrics::scrape_totals;
use hippo_testkit::{alive, eventually, kill};
use hippo_tests::run::LaunchedRun;
use hippo_tests::unique_run_id;
use serde_json::Value;

const MIN: Duration = Duration::from_secs(60);

/// One whole system at a time: each test runs every process of a run, and two runs at once on 2
/// cores would only make both slow.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

fn num(v: &Value, key: &str) -> f64 {
    v.get(key)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("no number {key} in {v}"))
}

/// Asks the run's Prometheus server's HTTP query API.
fn prom_query(port: u16, query: &str) -> Option<Value> {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(10)))
        .build()
        .into();
    let text = agent
        .get(format!("http://127.0.0.1:{port}/api/v1/query"))
        .query("query", query)
        .call()
        .ok()?
        .body_mut()
        .read_to_string()
        .ok()?;
    serde_json::from_str(&text).ok()
}

/// The jobs (process names) that have a series `metric` in Prometheus.
fn jobs_with(port: u16, metric: &str) -> Vec<String> {
    let Some(v) = prom_query(port, metric) else {
        return Vec::new();
    };
    let mut jobs: Vec<String> = v["data"]["result"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|r| r["metric"]["job"].as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default();
    jobs.sort();
    jobs.dedup();
    jobs
}

#[test]
fn pipeline_counts_agree_at_every_hop_and_prometheus_scrapes_every_process() {
    let _one_at_a_time = serial();
    let id = unique_run_id("pipe");
    let mut run = LaunchedRun::start(&id, &["--duration-s", "100", "--no-eval"]);
    let prom = run.wait_line(MIN, "prometheus address", |l| l.starts_with("prometheus:"));
    let prom_port: Option<u16> = prom
        .split("http://")
        .nth(1)
        .and_then(|u| u.split_whitespace().next())
        .and_then(|hp| hp.rsplit(':').next())
        .and_then(|p| p.trim_end_matches('/').parse().ok());

    // Prometheus (when installed) scrapes every process and serves the project's series.
    if let Some(port) = prom_port {
        let want = |metric: &str, jobs: &[&str]| {
            eventually(
                2 * MIN,
                &format!("{metric} for {jobs:?} in prometheus"),
                || {
                    let got = jobs_with(port, metric);
                    jobs.iter()
                        .all(|j| got.iter().any(|g| g == j))
                        .then_some(())
                },
            )
        };
        want("up", &["replay", "learner", "actor0", "actor1"]);
        want("hippo_actor_env_steps_total", &["actor0", "actor1"]);
        want("hippo_replay_inserted_transitions_total", &["replay"]);
        want("hippo_learner_updates_total", &["learner"]);
        // Each process's page passes Prometheus's own parser and linter.
        for name in ["replay", "learner", "actor0", "actor1"] {
            let port = run
                .metrics_port(name)
                .unwrap_or_else(|| panic!("no metrics port for {name}"));
            let text = hippo_testkit::metrics::scrape(&format!("127.0.0.1:{port}"))
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            hippo_testkit::metrics::check(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    } else {
        assert!(
            run.stdout().iter().any(|l| l.contains("not installed")),
            "prometheus line: {prom}"
        );
        panic!("prometheus is not installed: deploy/setup.sh must install it");
    }

    let status = run.wait_exit(4 * MIN);
    assert!(
        status.success(),
        "launcher failed: {status}\n{}\n{}",
        run.stdout().join("\n"),
        run.stderr()
    );
    let out = run.stdout().join("\n");
    assert!(out.contains("nothing of the run left in /dev/shm"), "{out}");

    // Hop 1: actors -> replay. Every chunk an actor saw delivered was received exactly once.
    let replay = run.summary_of("replay");
    let counts = &replay["counts"];
    let mut sent_total = 0.0;
    for a in 0..2 {
        let s = run.summary_of(&format!("actor{a}"));
        let sent = num(&s, "chunks_sent");
        assert!(sent > 0.0, "actor{a} sent nothing: {s}");
        assert!(
            num(&s, "last_version") >= 1.0,
            "weights never reached actor{a}: {s}"
        );
        sent_total += sent;
        let streams = replay["streams"].as_array().expect("streams");
        let st = streams
            .iter()
            .find(|st| st["actor_id"].as_u64() == Some(a))
            .expect("stream of actor");
        assert_eq!(num(st, "accepted"), sent, "actor{a}: stored != sent");
        assert_eq!(num(st, "duplicates"), 0.0);
        assert_eq!(num(st, "missing"), 0.0);
    }
    assert_eq!(num(counts, "received_chunks"), sent_total);
    // The replay server serves its actors in turn (proto's fair receive): before it, the first
    // connected actor took nearly every slot the rate limiter opened (3,551 chunks against 44 in
    // a 300 s run) and the other one's chunks aged in its queue.
    let sent: Vec<f64> = (0..2)
        .map(|a| num(&run.summary_of(&format!("actor{a}")), "chunks_sent"))
        .collect();
    let (lo, hi) = (sent[0].min(sent[1]), sent[0].max(sent[1]));
    assert!(lo >= 0.5 * hi, "actors served unequally: {sent:?}");
    // Chunks keep their full length T = 16 while the learner publishes new versions: only an
    // episode's last chunk is shorter, so short chunks are at most one per finished episode, and
    // chunks whose steps were sampled by several versions exist (versions changed mid-chunk).
    let episodes: f64 = (0..2)
        .map(|a| num(&run.summary_of(&format!("actor{a}")), "episodes"))
        .sum();
    let learner_updates = num(&run.summary_of("learner"), "updates");
    assert!(
        learner_updates >= 10.0,
        "too few versions to test: {learner_updates}"
    );
    assert!(
        num(counts, "short_chunks") <= episodes,
        "short chunks {} > episodes {episodes}: chunks are cut at version changes ({counts})",
        num(counts, "short_chunks")
    );
    assert!(num(counts, "full_length_chunks") > 0.0, "{counts}");
    assert!(num(counts, "multi_version_chunks") > 0.0, "{counts}");
    assert_eq!(
        num(counts, "full_length_chunks") + num(counts, "short_chunks"),
        num(counts, "stored_chunks")
    );

    // Chunks that arrived already past the lag limit are counted, not stored.
    assert_eq!(
        num(counts, "stored_chunks") + num(counts, "too_old_chunks"),
        sent_total
    );
    assert!(
        counts["rejected"].as_object().is_some_and(|m| m.is_empty()),
        "{counts}"
    );

    // Hop 2: replay -> learner. Every transition served was trained on (or counted as late).
    let learner = run.summary_of("learner");
    let served = num(counts, "sampled_transitions");
    assert!(served > 0.0, "learner got nothing: {replay}");
    assert_eq!(
        num(&learner, "samples") + num(&learner, "skipped_samples") + num(&learner, "late_samples"),
        served,
        "{learner}"
    );
    // Hop 3: learner -> replay priorities: one per trained transition.
    assert_eq!(num(&learner, "link_errors"), 0.0, "{learner}");
    assert_eq!(
        num(counts, "priority_updates_applied") + num(counts, "priority_updates_stale"),
        num(&learner, "samples")
    );

    // Losses finite, checkpoint written.
    let log = std::fs::read_to_string(run.dir().join("train.jsonl")).expect("train log");
    let mut lines = 0;
    for l in log.lines() {
        let v: Value = serde_json::from_str(l).expect("json line");
        for (k, x) in v.as_object().expect("object") {
            if let Some(f) = x.as_f64() {
                assert!(f.is_finite(), "{k} = {f} in {l}");
            }
        }
        lines += 1;
    }
    assert!(lines as f64 >= num(&learner, "updates") && lines > 0);
    assert!(run.dir().join("checkpoints/latest.ckpt").exists());

    // The learner keeps the human steps it trained on (its demonstration memory): from the first
    // batch with a human step on, every batch carries demonstration rows, also once the replay
    // has evicted those steps and the supervisor has stopped.
    let rows: Vec<Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    let f = |v: &Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
    let first_human = rows
        .iter()
        .position(|v| f(v, "human_fraction") > 0.0)
        .expect("the supervisor intervened in the first minute: some batch has a human step");
    for v in &rows[first_human + 1..] {
        assert_eq!(
            f(v, "demo_steps"),
            32.0,
            "learner.demo_rows (default 32): {v}"
        );
        assert_eq!(f(v, "batch"), f(v, "demo_steps") + 256.0, "{v}");
    }
    assert!(
        rows.len() > first_human + 1,
        "no batch after the first human step"
    );
}

#[test]
fn faults_killed_processes_come_back_and_training_goes_on() {
    let _one_at_a_time = serial();
    let id = unique_run_id("fault");
    let mut run = LaunchedRun::start(&id, &["--duration-s", "0", "--no-eval"]);
    // The launcher prints one line per process as it starts them, actor1 last: its line means
    // every port is known (waiting for the learner's raced the actors' lines).
    run.wait_line(MIN, "actor1 start", |l| l.starts_with("actor1 "));
    let lport = run.metrics_port("learner").expect("learner port");
    let rport = run.metrics_port("replay").expect("replay port");
    let a0port = run.metrics_port("actor0").expect("actor0 port");
    let metric = |port: u16, name: &str| scrape_totals(port).and_then(|m| m.get(name).copied());
    let version_at_least = |v: f64, what: &str| {
        eventually(3 * MIN, what, || {
            metric(lport, "hippo_learner_policy_version").filter(|x| *x >= v)
        })
    };
    version_at_least(3.0, "learner version 3");

    // SIGKILL an actor: the launcher restarts it and it acts again.
    let a0 = run.pid("actor0").expect("actor0 pid");
    kill(a0, libc::SIGKILL);
    run.wait_line(MIN, "actor0 restart", |l| l.starts_with("actor0 exited"));
    eventually(2 * MIN, "restarted actor0 steps", || {
        (run.pid("actor0").is_some_and(|p| p != a0)
            && metric(a0port, "hippo_actor_env_steps_total")? > 0.0)
            .then_some(())
    });

    // SIGKILL the learner: restarted with --resume, its versions continue above every version
    // it may have published (its version ledger), never naming other weights with one of those.
    let ck = run.dir().join("checkpoints/latest.ckpt");
    eventually(2 * MIN, "a checkpoint", || ck.exists().then_some(()));
    let before = metric(lport, "hippo_learner_policy_version").expect("version");
    let lpid = run.pid("learner").expect("learner pid");
    kill(lpid, libc::SIGKILL);
    run.wait_line(MIN, "learner restart", |l| l.starts_with("learner exited"));
    // The restarted learner serves its metrics once it has loaded the checkpoint and made an
    // update.
    let after = eventually(2 * MIN, "resumed learner version", || {
        let p = run.pid("learner")?;
        (p != lpid).then_some(())?;
        metric(lport, "hippo_learner_policy_version").filter(|v| *v >= 1.0)
    });
    let log = std::fs::read_to_string(run.dir().join("learner.log")).expect("learner log");
    assert!(
        log.contains("resumed from checkpoint"),
        "learner log does not show a resume:\n{log}"
    );
    // Checkpoints come every 20 updates (ci.toml) and one existed before the kill.
    assert!(
        after >= 20.0,
        "resumed at version {after}: not from the checkpoint"
    );
    // The killed learner published `before` or more; the resumed one starts above everything
    // it may have published (the ledger's mark >= before) by more than the lag limit.
    let lag = hippo_proto::config::AlgoConfig::default().max_policy_lag as f64;
    assert!(
        after > before + lag,
        "resumed at {after}: not above the {before} already published plus the lag limit {lag}"
    );
    version_at_least(after + 2.0, "versions continue after resume");

    // SIGKILL the replay server: actors and learner live on; all resume when it is back.
    let actor_pids: Vec<i32> = (0..2)
        .map(|a| run.pid(&format!("actor{a}")).expect("pid"))
        .collect();
    let lpid = run.pid("learner").expect("learner pid");
    let rpid = run.pid("replay").expect("replay pid");
    kill(rpid, libc::SIGKILL);
    run.wait_line(MIN, "replay restart", |l| l.starts_with("replay exited"));
    eventually(MIN, "new replay", || {
        run.pid("replay").filter(|p| *p != rpid)
    });
    eventually(2 * MIN, "transitions into the new replay server", || {
        metric(rport, "hippo_replay_inserted_transitions_total").filter(|x| *x > 0.0)
    });
    let v = metric(lport, "hippo_learner_policy_version").expect("version");
    version_at_least(v + 2.0, "learner updates from the new replay server");
    for p in actor_pids.iter().chain([&lpid]) {
        assert!(alive(*p), "pid {p} died with the replay server");
    }
    assert_eq!(run.count_lines(|l| l.starts_with("learner exited")), 1);
    assert_eq!(run.count_lines(|l| l.starts_with("actor1 exited")), 0);

    // A clean stop leaves nothing in shared memory.
    run.signal(libc::SIGTERM);
    let status = run.wait_exit(2 * MIN);
    assert!(status.success(), "{status}\n{}", run.stdout().join("\n"));
    let out = run.stdout().join("\n");
    assert!(out.contains("nothing of the run left in /dev/shm"), "{out}");
    assert!(hippo_proto::transport::leftovers(&id).is_empty());

    // Across the replay's SIGKILL, every chunk a living actor delivered is accounted exactly:
    // stored by the restarted server, or lost with the dead one (after its last checkpoint, or
    // all of it when it died before one), and none counted missing.
    let replay = run.summary_of("replay");
    assert_eq!(replay["incarnation"], 1, "{replay}");
    let streams = replay["streams"].as_array().expect("streams");
    for a in 0..2 {
        let s = run.summary_of(&format!("actor{a}"));
        let st = streams
            .iter()
            .find(|st| st["incarnation"] == s["incarnation"])
            .unwrap_or_else(|| panic!("no stream of actor{a} {s} in {replay}"));
        let sum = num(st, "accepted") + num(st, "lost_in_restart") + num(st, "missing");
        assert_eq!(sum, num(&s, "chunks_sent"), "actor{a}: {st} against {s}");
        assert_eq!(
            (num(st, "missing"), num(st, "duplicates")),
            (0.0, 0.0),
            "{st}"
        );
    }
}

#[test]
fn bad_input_is_refused_before_anything_starts() {
    let _one_at_a_time = serial();
    let cases: [(&str, Vec<String>, &str); 5] = [
        ("badcfg", vec!["--set".into(), "algo.gamma=7.0".into()], "gamma"),
        (
            "nocolon",
            vec![
                "--set".into(),
                "sim.colon={ kind = \"mesh_files\", mesh = \"/nonexistent/colon.vtk\", path = \"/nonexistent/p.jsn\", landmarks = \"/nonexistent/l.json\" }".into(),
            ],
            "nonexistent",
        ),
        (
            "badname",
            vec!["--colon".into(), "gca99".into()],
            "unknown colon",
        ),
        (
            "badinsuf",
            vec![
                "--set".into(),
                "sim.colon={ kind = \"bundled\", name = \"gca20\", insufflation = { min_radius_m = -1.0 } }".into(),
            ],
            "min_radius_m",
        ),
        ("badckpt", vec!["--resume".into(), "CORRUPT".into()], "checkpoint"),
    ];
    let scratch = hippo_testkit::tempdir("bad-input");
    for (tag, args, needle) in cases {
        let id = unique_run_id(tag);
        let mut args = args;
        if args[0] == "--resume" {
            let p = scratch.path().join(format!("{id}.ckpt"));
            std::fs::write(&p, b"HIPPOCKP this is not a checkpoint").expect("write");
            args[1] = p.display().to_string();
        }
        let argv: Vec<&str> = args.iter().map(String::as_str).collect();
        let mut run = LaunchedRun::start(&id, &argv);
        let status = run.wait_exit(2 * MIN);
        assert!(!status.success(), "{tag}: launcher accepted bad input");
        let err = run.stderr();
        assert!(
            err.to_lowercase().contains(needle),
            "{tag}: unclear error:\n{err}"
        );
        assert!(
            !run.stdout().iter().any(|l| l.contains(" pid ")),
            "{tag}: something was started"
        );
        assert!(!run.dir().exists(), "{tag}: run folder left behind");
        assert!(hippo_proto::transport::leftovers(&id).is_empty());
    }
}

/// A real colon by its name in training and in evaluation: the actors train on GCA 00020 (the
/// run's config says so), the final evaluation runs on the HuBMAP colon, and both name them.
#[test]
fn a_real_colon_by_name_in_training_and_evaluation() {
    let _one_at_a_time = serial();
    let id = unique_run_id("real");
    let mut run = LaunchedRun::start(
        &id,
        &[
            "--colon",
            "gca20",
            "--eval-colon",
            "vhm",
            "--duration-s",
            "25",
            "--set",
            "launch.eval_interval_s=0",
        ],
    );
    let status = run.wait_exit(5 * MIN);
    assert!(
        status.success(),
        "launcher failed: {status}\n{}\n{}",
        run.stdout().join("\n"),
        run.stderr()
    );
    let cfg: toml::Table = std::fs::read_to_string(run.dir().join("config.toml"))
        .expect("run config")
        .parse()
        .expect("toml");
    let colon = &cfg["sim"]["colon"];
    assert_eq!(colon["kind"].as_str(), Some("bundled"));
    assert_eq!(colon["name"].as_str(), Some("gca20"));
    assert_eq!(cfg["launch"]["eval_colon"].as_str(), Some("vhm"));
    // The actors built that colon and stepped it.
    for a in ["actor0.log", "actor1.log"] {
        let log = std::fs::read_to_string(run.dir().join(a)).expect("actor log");
        assert!(
            log.lines()
                .any(|l| l.contains("colon built") && l.contains("gca20")),
            "{a}:\n{log}"
        );
    }
    let out = run.stdout().join("\n");
    assert!(out.contains("on colon vhm"), "{out}");
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run.dir().join("eval.json")).expect("eval.json"),
    )
    .expect("json");
    assert_eq!(report["colon"], "vhm");
    assert_eq!(report["reports"][0]["colon"], "vhm");
}

/// Two launches on one run id (different runs folders) would share one shared-memory namespace
/// and exchange chunks and weights: the second is refused while the first has live processes,
/// and the first goes on.
#[test]
fn a_run_id_with_live_processes_is_refused() {
    let _one_at_a_time = serial();
    let id = unique_run_id("twice");
    let mut first = LaunchedRun::start(&id, &["--duration-s", "30", "--no-eval"]);
    // Its processes hold their shared memory once they step: wait for the first progress line.
    first.wait_line(MIN, "the first progress line", |l| l.contains("env steps"));
    let mut second = LaunchedRun::start(&id, &["--no-eval"]);
    let status = second.wait_exit(MIN);
    assert!(
        !status.success(),
        "a second launch on a live run id was accepted"
    );
    let err = second.stderr();
    assert!(
        err.contains("is in use") && err.contains("live process"),
        "{err}"
    );
    assert!(
        !second.dir().exists(),
        "the refused launch left a run folder"
    );
    let status = first.wait_exit(3 * MIN);
    assert!(
        status.success(),
        "the first launch failed: {status}\n{}",
        first.stderr()
    );
}

/// A learner that exits cleanly at `learner.max_updates` ends the run: it is not restarted in a
/// loop, and the launcher stops the rest in order and exits 0 long before the configured time.
#[test]
fn a_learner_that_finishes_ends_the_run() {
    let _one_at_a_time = serial();
    let id = unique_run_id("done");
    let t0 = std::time::Instant::now();
    let mut run = LaunchedRun::start(
        &id,
        &[
            "--duration-s",
            "600",
            "--no-eval",
            "--set",
            "learner.max_updates=3",
        ],
    );
    let status = run.wait_exit(5 * MIN);
    let out = run.stdout().join("\n");
    assert!(
        status.success(),
        "launcher failed: {status}\n{out}\n{}",
        run.stderr()
    );
    assert!(out.contains("learner finished"), "{out}");
    assert!(!out.contains("restart"), "something was restarted:\n{out}");
    assert!(t0.elapsed() < std::time::Duration::from_secs(300), "{out}");
    assert!(out.contains("nothing of the run left in /dev/shm"), "{out}");
}

/// Pacing under several legal settings (reduced mode, 40 s each): next to no env work is thrown
/// away (at most 1 % arrives or is stored too old), both actors are served alike, and the learner finds
/// a batch ready when it asks. Before lags counted from the published weights, the broadcast
/// cadence alone broke the last: with `broadcast_every = 4` lag eviction emptied the store once
/// per broadcast, and 62 of 129 samples had to wait for data (the pipeline at half speed).
#[test]
fn pacing_keeps_both_sides_busy_under_several_settings() {
    let _one_at_a_time = serial();
    let settings: [(&str, &[&str]); 3] = [
        ("bcast4", &["learner.broadcast_every=4"]),
        (
            "bcast4-spi8",
            &["learner.broadcast_every=4", "replay.samples_per_insert=8.0"],
        ),
        ("spi05", &["replay.samples_per_insert=0.5"]),
    ];
    for (tag, sets) in settings {
        let id = unique_run_id(tag);
        let mut args = vec!["--duration-s", "40", "--no-eval"];
        for s in sets {
            args.extend(["--set", s]);
        }
        let mut run = LaunchedRun::start(&id, &args);
        let status = run.wait_exit(3 * MIN);
        assert!(
            status.success(),
            "{tag}: launcher failed: {status}\n{}\n{}",
            run.stdout().join("\n"),
            run.stderr()
        );
        let replay = run.summary_of("replay");
        let c = &replay["counts"];
        // Before the lag counted from the published weights, 41 of ~300 chunks arrived too old
        // at ratio 8. A chunk that waits at the rate limiter while the learner publishes can
        // still age past the bound on a loaded machine (1 of 300 seen once in CI-like runs):
        // the bound is 1 %, not 0, so that the test measures the design and not the load.
        let received = num(c, "received_chunks");
        assert!(received > 0.0, "{tag}: {c}");
        assert!(num(c, "too_old_chunks") <= 0.01 * received, "{tag}: {c}");
        assert!(
            num(c, "evicted_lag_at_insert") <= 0.01 * num(c, "stored_transitions"),
            "{tag}: {c}"
        );
        let accepted: Vec<f64> = replay["streams"]
            .as_array()
            .expect("streams")
            .iter()
            .map(|s| num(s, "accepted"))
            .collect();
        assert_eq!(accepted.len(), 2, "{tag}: {replay}");
        let (lo, hi) = (accepted[0].min(accepted[1]), accepted[0].max(accepted[1]));
        assert!(
            lo >= 0.7 * hi,
            "{tag}: actors served unequally: {accepted:?}"
        );
        // A sample that waits is one the learner could not train on at once. A few happen while
        // the run starts (the learner's first weights, the store filling to its minimum size).
        let ok = num(c, "batches_ok");
        let waits = num(c, "sample_waits");
        assert!(ok >= 10.0, "{tag}: too few batches to judge: {c}");
        assert!(
            waits <= 0.1 * ok + 5.0,
            "{tag}: {waits} of {ok} samples waited for data: {c}"
        );
        // Every lag counts from the weights the actors had, and stays within the limit.
        let log = std::fs::read_to_string(run.dir().join("train.jsonl")).expect("train log");
        for line in log.lines() {
            let v: Value = serde_json::from_str(line).expect("train.jsonl line");
            assert!(num(&v, "lag_max") <= 8.0, "{tag}: {line}");
            assert!(
                num(&v, "published_version") <= num(&v, "version"),
                "{tag}: {line}"
            );
        }
    }
}

/// The paper's switches act where they are implemented, across processes: one launch with
/// `--variant ppo` (all off) and one with `--variant hi-ppo` (all on), 40 s each. EEM is the
/// actors' (takeovers), RPA the replay server's (penalized rewards at insert), PER the replay
/// server's sampling seen in the learner's importance weights, BCS and KL the learner's loss.
/// Before, `hippo-learner --no-eem` changed a log line and nothing the actors did.
#[test]
fn each_paper_switch_acts_in_the_process_that_owns_it() {
    let _one_at_a_time = serial();
    for (variant, on) in [("ppo", false), ("hi-ppo", true)] {
        let id = unique_run_id(variant);
        let mut run = LaunchedRun::start(
            &id,
            &["--variant", variant, "--duration-s", "40", "--no-eval"],
        );
        let status = run.wait_exit(3 * MIN);
        assert!(
            status.success(),
            "{variant}: launcher failed: {status}\n{}\n{}",
            run.stdout().join("\n"),
            run.stderr()
        );
        let effective = std::fs::read_to_string(run.dir().join("config.toml")).expect("config");
        let algo: Value = toml::from_str::<toml::Table>(&effective)
            .ok()
            .and_then(|t| serde_json::to_value(&t["algo"]).ok())
            .expect("[algo] in the effective config");
        assert_eq!(algo["eem"], Value::Bool(on), "{variant}: {algo}");

        // EEM, in the actors.
        let progress = std::fs::read_to_string(run.dir().join("progress.jsonl")).expect("progress");
        let interventions: f64 = progress
            .lines()
            .filter_map(|l| serde_json::from_str::<Value>(l).ok())
            .filter_map(|v| v["intervention_rate"].as_f64())
            .sum();
        assert_eq!(
            interventions > 0.0,
            on,
            "{variant}: interventions {interventions}"
        );

        // RPA, in the replay server.
        let replay = run.summary_of("replay");
        let penalized = num(&replay["counts"], "rpa_penalized_steps");
        assert_eq!(
            penalized > 0.0,
            on,
            "{variant}: {penalized} penalized steps"
        );

        // PER, BCS and KL, in the learner's batches and loss.
        let log = std::fs::read_to_string(run.dir().join("train.jsonl")).expect("train log");
        let lines: Vec<Value> = log
            .lines()
            .map(|l| serde_json::from_str(l).expect("train.jsonl line"))
            .collect();
        assert!(lines.len() >= 5, "{variant}: {} updates", lines.len());
        let any = |key: &str, pred: &dyn Fn(f64) -> bool| lines.iter().any(|v| pred(num(v, key)));
        let all = |key: &str, pred: &dyn Fn(f64) -> bool| lines.iter().all(|v| pred(num(v, key)));
        if on {
            assert!(
                any("is_weight_min", &|w| w < 1.0),
                "{variant}: PER weights all 1"
            );
            assert!(
                any("bcs_similarity", &|x| x != 0.0),
                "{variant}: no BCS term"
            );
            assert!(any("kl_imitation", &|x| x != 0.0), "{variant}: no KL term");
        } else {
            assert!(
                all("is_weight_min", &|w| w == 1.0),
                "{variant}: non-uniform weights"
            );
            assert!(
                all("bcs_similarity", &|x| x == 0.0),
                "{variant}: a BCS term"
            );
            assert!(all("kl_imitation", &|x| x == 0.0), "{variant}: a KL term");
        }
    }
}
