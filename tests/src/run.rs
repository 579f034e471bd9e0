//! A whole training run started through `hippo-launch`, for the end-to-end tests of the system.
//!
//! The launcher's stdout is kept line by line; the tests read the pids, ports and restarts it
//! prints, and the files each process leaves in the run folder.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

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

/// A running `hippo-launch`. Dropping it SIGKILLs the launcher (its children get SIGTERM).
pub struct LaunchedRun {
    pub run_id: String,
    pub runs_dir: PathBuf,
    child: Child,
    out: Arc<Mutex<Vec<String>>>,
    err: Arc<Mutex<Vec<String>>>,
    exited: Option<ExitStatus>,
}

fn collect(pipe: impl std::io::Read + Send + 'static, into: Arc<Mutex<Vec<String>>>) {
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines().map_while(Result::ok) {
            if let Ok(mut v) = into.lock() {
                v.push(line);
            }
        }
    });
}

impl LaunchedRun {
    /// Starts `hippo-launch --config deploy/configs/ci.toml` with `args` in a fresh runs folder.
    pub fn start(run_id: &str, args: &[&str]) -> LaunchedRun {
        LaunchedRun::start_in(run_id, run_id, args)
    }

    /// As `start`, in the runs folder named by `folder` (two launches of one run id).
    pub fn start_in(run_id: &str, folder: &str, args: &[&str]) -> LaunchedRun {
        let runs_dir = std::env::temp_dir().join(format!("hippo-e2e-{folder}"));
        let _ = std::fs::remove_dir_all(&runs_dir);
        std::fs::create_dir_all(&runs_dir).expect("runs dir");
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
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().expect("start hippo-launch");
        let out = Arc::new(Mutex::new(Vec::new()));
        let err = Arc::new(Mutex::new(Vec::new()));
        collect(child.stdout.take().expect("stdout"), out.clone());
        collect(child.stderr.take().expect("stderr"), err.clone());
        LaunchedRun {
            run_id: run_id.into(),
            runs_dir,
            child,
            out,
            err,
            exited: None,
        }
    }

    /// The run's own folder.
    pub fn dir(&self) -> PathBuf {
        self.runs_dir.join(&self.run_id)
    }

    pub fn stdout(&self) -> Vec<String> {
        self.out.lock().map(|v| v.clone()).unwrap_or_default()
    }

    pub fn stderr(&self) -> String {
        self.err.lock().map(|v| v.join("\n")).unwrap_or_default()
    }

    /// Waits for a stdout line satisfying `pred`; panics with the output so far on timeout.
    pub fn wait_line(&self, timeout: Duration, what: &str, pred: impl Fn(&str) -> bool) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self.stdout().into_iter().find(|l| pred(l)) {
                return l;
            }
            if t0.elapsed() > timeout {
                panic!(
                    "no line {what} within {timeout:?}\nstdout:\n{}\nstderr:\n{}",
                    self.stdout().join("\n"),
                    self.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(200));
        }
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

    /// Sends `sig` to the launcher.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    /// Waits for the launcher to exit.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        if let Some(s) = self.exited {
            return s;
        }
        let t0 = Instant::now();
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                self.exited = Some(s);
                // Let the reader threads drain the pipes.
                std::thread::sleep(Duration::from_millis(300));
                return s;
            }
            if t0.elapsed() > timeout {
                let _ = self.child.kill();
                panic!(
                    "hippo-launch did not exit within {timeout:?}\nstdout:\n{}",
                    self.stdout().join("\n")
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        }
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
        if self.exited.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        // A passing test cleans up after itself; a failing one leaves the run folder to read.
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.runs_dir);
        }
    }
}

/// Sends `sig` to `pid`.
pub fn kill(pid: i32, sig: i32) {
    // SAFETY: kill(2) with a pid the launcher reported for this run.
    unsafe {
        libc::kill(pid, sig);
    }
}

/// True while `pid` exists.
pub fn alive(pid: i32) -> bool {
    // SAFETY: signal 0 only checks for existence.
    unsafe { libc::kill(pid, 0) == 0 }
}

/// Polls `f` until it returns `Some`, or panics after `timeout`.
pub fn eventually<T>(timeout: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        if t0.elapsed() > timeout {
            panic!("timed out after {timeout:?} waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// Scrapes `127.0.0.1:port/metrics` and returns metric totals by name.
pub fn scrape_totals(port: u16) -> Option<std::collections::BTreeMap<String, f64>> {
    let text = crate::prom::scrape(&format!("127.0.0.1:{port}")).ok()?;
    let samples = crate::prom::parse(&text).ok()?;
    let mut m = std::collections::BTreeMap::new();
    for s in samples {
        *m.entry(s.name.clone()).or_insert(0.0) += s.value;
    }
    Some(m)
}
