//! Stop signals through real processes: every long-running binary (replay server, learner,
//! actor) ends cleanly, with its summary or checkpoint, on a SIGTERM followed at once by a
//! SIGCONT, and on a SIGTERM that arrives before it is ready.
//!
//! "At once" is made exact by sending both while the process is stopped (SIGSTOP): the kernel
//! then delivers them together when SIGCONT resumes it. This is what a shell's `kill %job` does
//! to a stopped job. These tests show that every binary stops on it; they do not show the bug
//! of the flag that kept only the last signal: the binaries from before the fix pass them too
//! (the kernel hands the two to the process's threads in no order the test controls).
//! `proto/tests/stop_signals.rs` raises the losing order (SIGTERM handled, then SIGCONT) in one
//! process, and fails without the fix.
//!
//! "Before it is ready" is made exact by starting the child with SIGTERM blocked (a mask the
//! child inherits across exec) and sending it at once: it stays pending until the process
//! installs its stop handling, which must take it as a stop request.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use hippo_testkit::{Proc, tempdir, wait_until};
use hippo_tests::run::{bin_dir, workspace};
use hippo_tests::unique_run_id;
use serde_json::Value;

/// Long enough for a loaded 2-core machine; a hang fails the test instead of blocking CI.
const LONG: Duration = Duration::from_secs(120);
/// How long a stopped process may take to end (a checkpoint, a summary).
const STOP: Duration = Duration::from_secs(30);

fn bin(name: &str) -> PathBuf {
    bin_dir().join(name)
}

fn ci_config() -> PathBuf {
    workspace().join("deploy/configs/ci.toml")
}

/// Logs at info (the tests wait for log lines), no colours.
fn command(name: &str) -> Command {
    let mut c = Command::new(bin(name));
    c.env("RUST_LOG", "info").env("NO_COLOR", "1");
    c
}

/// Starts the child with SIGTERM blocked: one sent before the child installs its handling
/// stays pending instead of taking the default action.
fn with_sigterm_blocked(c: &mut Command) -> &mut Command {
    // SAFETY: sigemptyset, sigaddset and sigprocmask are async-signal-safe and touch only the
    // local set.
    unsafe {
        c.pre_exec(|| {
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            libc::sigaddset(&mut set, libc::SIGTERM);
            if libc::sigprocmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        })
    }
}

/// The state letter of `/proc/<pid>/stat` (`T` once stopped).
fn state(pid: i32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name is in parentheses and may hold spaces: the state follows the last ')'.
    stat.rsplit_once(')')?.1.trim_start().chars().next()
}

/// SIGSTOP, then SIGTERM and SIGCONT while stopped: both are delivered together on resume.
fn sigterm_then_sigcont(p: &Proc) {
    p.signal(libc::SIGSTOP);
    wait_until(STOP, "the process stopped", || state(p.pid()) == Some('T'));
    p.signal(libc::SIGTERM);
    p.signal(libc::SIGCONT);
}

fn last_json(p: &Proc) -> Value {
    let out = p.stdout();
    let line = out.last().cloned().unwrap_or_default();
    serde_json::from_str(&line).unwrap_or_else(|e| {
        panic!(
            "{}: last stdout line {line:?} is not JSON ({e}); stderr:\n{}",
            p.name,
            p.stderr()
        )
    })
}

/// Waits up to `within` for `p` to end and checks it ended with status 0.
fn exits_cleanly(p: &mut Proc, within: Duration) {
    let st = p.wait_exit(within);
    assert!(
        st.success(),
        "{} exit status {st:?}:\n{}",
        p.name,
        p.stderr()
    );
}

/// The replay server's summary (its last stdout line) says it stored nothing: it was stopped
/// before any actor ran.
fn replay_stored_nothing(p: &Proc) {
    let summary = last_json(p);
    assert_eq!(
        summary["counts"]["stored_chunks"].as_u64(),
        Some(0),
        "{summary}"
    );
}

fn no_leftovers(run_id: &str) {
    let left = hippo_proto::transport::leftovers(run_id);
    assert!(left.is_empty(), "left behind: {left:?}");
}

fn replay(run_id: &str) -> Command {
    let mut c = command("hippo-replay");
    c.args([
        "--run-id",
        run_id,
        "--capacity",
        "2048",
        "--metrics-port",
        "0",
    ]);
    c
}

fn learner(run_id: &str, dir: &Path) -> Command {
    let mut c = command("hippo-learner");
    c.arg("--config")
        .arg(ci_config())
        .args(["--run-id", run_id, "--metrics-port", "0"])
        .arg("--set")
        .arg(format!(
            "learner.checkpoint_path=\"{}\"",
            dir.join("ck.hck").display()
        ))
        .arg("--set")
        .arg(format!(
            "learner.log_path=\"{}\"",
            dir.join("train.jsonl").display()
        ));
    c
}

fn actor(run_id: &str) -> Command {
    let mut c = command("hippo-actor");
    c.arg("--config")
        .arg(ci_config())
        .args(["--run-id", run_id, "--actor-id", "1", "--envs", "1"]);
    c
}

#[test]
fn replay_stops_cleanly_on_sigterm_then_sigcont() {
    let run_id = unique_run_id("sig-replay");
    let mut p = Proc::spawn("hippo-replay", &mut replay(&run_id));
    p.find_stderr(LONG, "replay server running");
    sigterm_then_sigcont(&p);
    exits_cleanly(&mut p, STOP);
    replay_stored_nothing(&p);
    no_leftovers(&run_id);
}

#[test]
fn replay_sigterm_during_start_up_is_a_clean_stop() {
    let run_id = unique_run_id("sig-replay-early");
    let mut p = Proc::spawn("hippo-replay", with_sigterm_blocked(&mut replay(&run_id)));
    p.signal(libc::SIGTERM);
    exits_cleanly(&mut p, LONG);
    replay_stored_nothing(&p);
    no_leftovers(&run_id);
}

#[test]
fn learner_checkpoints_and_exits_on_sigterm_then_sigcont() {
    let folder = tempdir("sig-learner");
    let run_id = unique_run_id("sig-learner");
    let mut p = Proc::spawn("hippo-learner", &mut learner(&run_id, folder.path()));
    // Past its start-up: it has published its first weights and asks the (absent) replay.
    p.find_stderr(LONG, "no batch from the replay server yet");
    sigterm_then_sigcont(&p);
    exits_cleanly(&mut p, STOP);
    let ck = hippo_learner::load_checkpoint(&folder.path().join("ck.hck")).unwrap();
    assert_eq!(ck.counters.updates, 0);
    no_leftovers(&run_id);
}

#[test]
fn learner_sigterm_during_start_up_is_a_clean_stop() {
    let folder = tempdir("sig-learner-early");
    let run_id = unique_run_id("sig-learner-early");
    let mut p = Proc::spawn(
        "hippo-learner",
        with_sigterm_blocked(&mut learner(&run_id, folder.path())),
    );
    p.signal(libc::SIGTERM);
    exits_cleanly(&mut p, LONG);
    no_leftovers(&run_id);
}

#[test]
fn acting_actor_reports_and_exits_on_sigterm_then_sigcont() {
    let folder = tempdir("sig-actor");
    let run_id = unique_run_id("sig-actor");
    // The learner publishes the weights the actor waits for; no replay: the chunks queue.
    let mut l = Proc::spawn("hippo-learner", &mut learner(&run_id, folder.path()));
    let mut a = Proc::spawn("hippo-actor", &mut actor(&run_id));
    a.find_stderr(LONG, "weights loaded; stepping");
    sigterm_then_sigcont(&a);
    exits_cleanly(&mut a, STOP);
    let summary = last_json(&a);
    assert_eq!(summary["actor_id"], 1, "{summary}");
    assert!(summary["env_steps"].as_u64().is_some(), "{summary}");
    l.signal(libc::SIGTERM);
    exits_cleanly(&mut l, STOP);
    no_leftovers(&run_id);
}

#[test]
fn actor_sigterm_during_start_up_is_a_clean_stop() {
    let run_id = unique_run_id("sig-actor-early");
    let mut a = Proc::spawn("hippo-actor", with_sigterm_blocked(&mut actor(&run_id)));
    a.signal(libc::SIGTERM);
    exits_cleanly(&mut a, LONG);
    no_leftovers(&run_id);
}
