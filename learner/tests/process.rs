//! The `hippo-learner` binary as a process: with no replay server it counts and logs timeouts
//! and never hangs; SIGTERM writes a checkpoint and exits 0 leaving no shared memory behind;
//! `--resume` continues from a checkpoint and refuses a mismatched one, naming the key.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use hippo_learner::CheckpointConfig;
use hippo_learner::Learner;
use hippo_learner::LearnerConfig;
use hippo_proto::config::AlgoConfig;
use hippo_testkit::{Proc, free_port, tempdir};

fn write_config(d: &Path, run_id: &str, hidden_dim: i64, metrics_port: u16) -> PathBuf {
    let text = format!(
        r#"
[run]
run_id = "{run_id}"

[algo]
max_policy_lag = 8

[transport]
send_deadline_ms = 300

[learner]
batch_size = 16
sample_timeout_s = 0.3
metrics_port = {metrics_port}
checkpoint_path = "{ck}"
log_path = "{log}"

[learner.model]
obs_side = 128
conv_channels = [4, 8, 8]
feature_dim = 16
hidden_dim = {hidden_dim}
log_std_init = -0.5
"#,
        ck = d.join("ck.hck").display(),
        log = d.join("train.jsonl").display(),
    );
    let p = d.join("run.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Starts the binary with its logs at `info` (the tests read its log lines).
fn spawn(args: &[&str]) -> Proc {
    Proc::spawn(
        "hippo-learner",
        Command::new(env!("CARGO_BIN_EXE_hippo-learner"))
            .args(args)
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1"),
    )
}

fn sigterm_and_wait(child: &mut Proc, within: Duration) -> std::process::ExitStatus {
    child.signal(libc::SIGTERM);
    child.wait_exit(within)
}

fn scrape(port: u16) -> String {
    hippo_testkit::metrics::scrape(&format!("127.0.0.1:{port}")).unwrap()
}

#[test]
fn without_a_replay_it_waits_counts_and_exits_cleanly_on_sigterm() {
    let folder = tempdir("learner-proc");
    let d = folder.path();
    let run_id = format!("lrn-proc-{}", std::process::id());
    let port = free_port();
    let cfg = write_config(d, &run_id, 32, port);
    let mut child = spawn(&[
        "--config",
        cfg.to_str().unwrap(),
        "--set",
        "algo.eem=false",
        "--set",
        "algo.rpa=false",
        "--set",
        "algo.per=false",
        "--set",
        "algo.kl=false",
    ]);
    let start = child.find_stderr(Duration::from_secs(60), "learner starting");
    assert!(
        start.contains("eem=false") && start.contains("bcs=true") && start.contains("kl=false"),
        "{start}"
    );
    child.find_stderr(
        Duration::from_secs(20),
        "no batch from the replay server yet",
    );
    let metrics = scrape(port);
    let failures = metrics
        .lines()
        .find(|l| l.starts_with("hippo_learner_sample_failures_total{cause=\"no_answer\"}"))
        .unwrap_or_else(|| panic!("no failure counter in:\n{metrics}"));
    let n: f64 = failures.rsplit(' ').next().unwrap().parse().unwrap();
    assert!(n >= 1.0, "{failures}");
    assert!(
        metrics.contains("hippo_learner_weights_published_total 1"),
        "{metrics}"
    );
    let st = sigterm_and_wait(&mut child, Duration::from_secs(10));
    assert!(st.success(), "exit status {st:?}");
    let ck = hippo_learner::load_checkpoint(&d.join("ck.hck")).unwrap();
    assert_eq!(ck.counters.updates, 0);
    assert!(!ck.config.algo.eem && ck.config.algo.bcs && !ck.config.algo.per);
    let left = hippo_proto::transport::leftovers(&run_id);
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn resume_continues_and_a_mismatched_checkpoint_is_refused_by_name() {
    let folder = tempdir("learner-resume");
    let d = folder.path();
    let run_id = format!("lrn-res-{}", std::process::id());
    let cfg_path = write_config(d, &run_id, 32, 0);
    // The checkpoint the binary will resume: same sections as the file, 0 updates, version 0,
    // but a distinctive counter.
    let file = hippo_proto::config::RunFile::load(&[&cfg_path], &[]).unwrap();
    let learner: LearnerConfig = file.section("learner").unwrap();
    let algo: AlgoConfig = file.section("algo").unwrap();
    let mut l = Learner::new(
        &learner.model,
        tch::Device::Cpu,
        learner.seed,
        learner.adam_config(),
        learner.loss_config(&algo),
        learner.max_grad_norm,
    )
    .unwrap();
    l.counters.updates = 7;
    l.counters.samples = 7 * 16;
    let ck_path = d.join("start.hck");
    hippo_learner::save_checkpoint(&ck_path, &l, &CheckpointConfig { algo, learner }).unwrap();

    let mut child = spawn(&[
        "--config",
        cfg_path.to_str().unwrap(),
        "--resume",
        ck_path.to_str().unwrap(),
    ]);
    child.find_stderr(Duration::from_secs(60), "learner starting");
    let resumed = child.find_stderr(Duration::from_secs(10), "resumed from checkpoint");
    assert!(resumed.contains("version=7"), "{resumed}");
    let st = sigterm_and_wait(&mut child, Duration::from_secs(10));
    assert!(
        st.success(),
        "exit status {st:?}; stderr:\n{}",
        child.stderr()
    );
    assert_eq!(
        hippo_learner::load_checkpoint(&d.join("ck.hck"))
            .unwrap()
            .counters
            .updates,
        7
    );

    // Another architecture in the config: refused at start, the key named, non-zero exit.
    let bad = write_config(d, &run_id, 64, 0);
    let mut child = spawn(&[
        "--config",
        bad.to_str().unwrap(),
        "--resume",
        ck_path.to_str().unwrap(),
    ]);
    let st = child.wait_exit(Duration::from_secs(60));
    assert!(!st.success());
    let text = child.stderr();
    assert!(
        text.contains("learner.model.hidden_dim: here 64, file 32"),
        "{text}"
    );
}

#[test]
fn check_refuses_a_config_that_cannot_make_progress() {
    let folder = tempdir("learner-check");
    let d = folder.path();
    let cfg_path = write_config(d, "lrn-check", 32, 0);
    let mut child = spawn(&[
        "--config",
        cfg_path.to_str().unwrap(),
        "--set",
        "learner.broadcast_every=16",
        "--check",
    ]);
    let st = child.wait_exit(Duration::from_secs(60));
    assert!(!st.success());
    let text = child.stderr();
    assert!(
        text.contains("learner.broadcast_every = 16")
            && text.contains("must be <= algo.max_policy_lag (8)"),
        "{text}"
    );
    let mut ok = spawn(&["--config", cfg_path.to_str().unwrap(), "--check"]);
    assert!(
        ok.wait_exit(Duration::from_secs(60)).success(),
        "{}",
        ok.stderr()
    );
}
