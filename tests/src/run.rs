//! A whole training run started through `hippo-launch`, for the end-to-end tests of the system.
//!
//! The launcher's stdout is kept line by line; the tests read the pids, ports and restarts it
//! prints, and the files each process leaves in the run folder.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::time::Duration;

use hippo_testkit::Proc;
use serde_json::Value;

/// The folder holding the workspace's release binaries (next to this test's `deps/`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let deps = exe.parent().expect("deps folder");
    deps.parent().expect("profile folder").to_path_buf()
}

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// A running `hippo-launch` in its own temporary runs folder. Dropping it SIGKILLs the launcher
/// (its children get SIGTERM). A passing test's folder is removed; a failing test's is kept and
/// named on stderr, to read.
pub struct LaunchedRun {
    pub run_id: String,
    pub runs_dir: PathBuf,
    // Declared before the folder so that the launcher dies before its folder goes.
    proc: Proc,
    folder: Option<tempfile::TempDir>,
}

impl LaunchedRun {
    /// Starts `hippo-launch --config deploy/configs/ci.toml --run-id run_id` with `args`, in a
    /// fresh runs folder.
    pub fn start(run_id: &str, args: &[&str]) -> LaunchedRun {
        let folder = hippo_testkit::tempdir("e2e");
        let runs_dir = folder.path().to_path_buf();
        let mut cmd = Command::new(bin_dir().join("hippo-launch"));
        cmd.current_dir(workspace())
            .arg("--config")
            .arg(workspace().join("deploy/configs/ci.toml"))
            .arg("--run-id")
            .arg(run_id)
            .arg("--set")
            .arg(format!(
                "launch.runs_dir={:?}",
                runs_dir.display().to_string()
            ))
            .args(args)
            .env("RUST_LOG", "info");
        LaunchedRun {
            run_id: run_id.into(),
            runs_dir,
            proc: Proc::spawn("hippo-launch", &mut cmd),
            folder: Some(folder),
        }
    }

    /// The run's own folder.
    pub fn dir(&self) -> PathBuf {
        self.runs_dir.join(&self.run_id)
    }

    pub fn stdout(&self) -> Vec<String> {
        self.proc.stdout()
    }

    pub fn stderr(&self) -> String {
        self.proc.stderr()
    }

    /// Waits for a stdout line satisfying `pred`; panics with the output so far on timeout.
    pub fn wait_line(&self, timeout: Duration, what: &str, pred: impl Fn(&str) -> bool) -> String {
        self.proc.find_line(timeout, what, pred)
    }

    /// Counts stdout lines satisfying `pred`.
    pub fn count_lines(&self, pred: impl Fn(&str) -> bool) -> usize {
        self.stdout().iter().filter(|l| pred(l)).count()
    }

    /// The latest pid the launcher printed for process `name` ("<name> pid <n> ...").
    pub fn pid(&self, name: &str) -> Option<i32> {
        self.stdout()
            .iter()
            .rev()
            .filter_map(|l| {
                let mut w = l.split_whitespace();
                (w.next() == Some(name) && w.next() == Some("pid"))
                    .then(|| w.next()?.parse().ok())?
            })
            .next()
    }

    /// The metrics port the launcher printed for `name`.
    pub fn metrics_port(&self, name: &str) -> Option<u16> {
        self.stdout().iter().find_map(|l| {
            let mut w = l.split_whitespace();
            if w.next() != Some(name) {
                return None;
            }
            let url = w.find(|t| t.starts_with("http://"))?;
            url.trim_start_matches("http://")
                .split('/')
                .next()?
                .rsplit(':')
                .next()?
                .parse()
                .ok()
        })
    }

    /// The launcher's own pid.
    pub fn launcher_pid(&self) -> i32 {
        self.proc.pid()
    }

    /// Sends `sig` to the launcher.
    pub fn signal(&self, sig: i32) {
        self.proc.signal(sig);
    }

    /// Waits for the launcher to exit.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        self.proc.wait_exit(timeout)
    }

    /// The last JSON object a process printed to its log (its exit summary).
    pub fn summary_of(&self, name: &str) -> Value {
        let path = self.dir().join(format!("{name}.log"));
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        text.lines()
            .rev()
            .find_map(|l| {
                serde_json::from_str::<Value>(l.trim())
                    .ok()
                    .filter(|v| v.is_object())
            })
            .unwrap_or_else(|| panic!("{name} printed no JSON summary; log:\n{text}"))
    }

    /// Every JSON summary a process printed to its log over its restarts, oldest first.
    pub fn summaries_of(&self, name: &str) -> Vec<Value> {
        let path = self.dir().join(format!("{name}.log"));
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        text.lines()
            .filter_map(|l| {
                serde_json::from_str::<Value>(l.trim())
                    .ok()
                    .filter(|v| v.is_object())
            })
            .collect()
    }
}

impl Drop for LaunchedRun {
    fn drop(&mut self) {
        if std::thread::panicking()
            && let Some(folder) = self.folder.take()
        {
            eprintln!("run folder kept: {}", folder.keep().display());
        }
    }
}
