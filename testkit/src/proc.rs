//! A child process under test.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

const POLL: Duration = Duration::from_millis(20);

/// A running child. Its stdout and stderr are read line by line into memory on two threads,
/// so a chatty child never blocks on a full pipe. Dropping it SIGKILLs the child if it is
/// still alive.
pub struct Proc {
    pub name: String,
    child: Child,
    out: Arc<Mutex<Vec<String>>>,
    err: Arc<Mutex<Vec<String>>>,
    /// Pipes read to their end (2 once both are closed).
    closed: Arc<AtomicUsize>,
    /// How many stdout lines [`Proc::next_json`] has looked at.
    cursor: usize,
    exited: Option<ExitStatus>,
}

fn collect(
    pipe: impl std::io::Read + Send + 'static,
    into: Arc<Mutex<Vec<String>>>,
    closed: Arc<AtomicUsize>,
) {
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines().map_while(Result::ok) {
            if let Ok(mut v) = into.lock() {
                v.push(line);
            }
        }
        closed.fetch_add(1, Ordering::SeqCst);
    });
}

impl Proc {
    /// Starts `cmd` with stdin closed and stdout and stderr captured.
    pub fn spawn(name: &str, cmd: &mut Command) -> Proc {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} ({:?}): {e}", cmd.get_program()));
        let out = Arc::new(Mutex::new(Vec::new()));
        let err = Arc::new(Mutex::new(Vec::new()));
        let closed = Arc::new(AtomicUsize::new(0));
        collect(
            child.stdout.take().expect("piped stdout"),
            out.clone(),
            closed.clone(),
        );
        collect(
            child.stderr.take().expect("piped stderr"),
            err.clone(),
            closed.clone(),
        );
        Proc {
            name: name.to_string(),
            child,
            out,
            err,
            closed,
            cursor: 0,
            exited: None,
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Every stdout line so far.
    pub fn stdout(&self) -> Vec<String> {
        self.out.lock().map(|v| v.clone()).unwrap_or_default()
    }

    /// Every stderr line so far, joined by newlines.
    pub fn stderr(&self) -> String {
        self.err.lock().map(|v| v.join("\n")).unwrap_or_default()
    }

    /// Both pipes are closed: no line will come any more.
    fn silent(&self) -> bool {
        self.closed.load(Ordering::SeqCst) == 2
    }

    fn report(&self) -> String {
        let out = self.stdout();
        let tail = &out[out.len().saturating_sub(20)..];
        format!(
            "{}: last stdout lines:\n{}\nstderr:\n{}",
            self.name,
            tail.join("\n"),
            self.stderr()
        )
    }

    /// Waits for any stdout line (from the first) that satisfies `pred`, and returns it.
    pub fn find_line(&self, timeout: Duration, what: &str, pred: impl Fn(&str) -> bool) -> String {
        self.find_in(&self.out, timeout, what, pred)
    }

    /// Waits for a stderr line (from the first) containing `needle`, and returns it.
    pub fn find_stderr(&self, timeout: Duration, needle: &str) -> String {
        self.find_in(&self.err, timeout, needle, |l| l.contains(needle))
    }

    fn find_in(
        &self,
        lines: &Mutex<Vec<String>>,
        timeout: Duration,
        what: &str,
        pred: impl Fn(&str) -> bool,
    ) -> String {
        let end = Instant::now() + timeout;
        loop {
            // Read `silent` before the lines: a line pushed before the pipe closed is seen.
            let silent = self.silent();
            let hit = lines
                .lock()
                .ok()
                .and_then(|v| v.iter().find(|l| pred(l)).cloned());
            if let Some(l) = hit {
                return l;
            }
            if silent {
                panic!("exited before a line {what:?}; {}", self.report());
            }
            if Instant::now() > end {
                panic!("no line {what:?} within {timeout:?}; {}", self.report());
            }
            std::thread::sleep(POLL);
        }
    }

    /// Waits for the next stdout line, not yet returned by this method, that is a JSON object
    /// satisfying `pred` (lines that are not JSON are passed over).
    pub fn next_json(&mut self, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Value {
        let end = Instant::now() + timeout;
        loop {
            let silent = self.silent();
            let fresh: Vec<String> = self
                .out
                .lock()
                .map(|v| v[self.cursor.min(v.len())..].to_vec())
                .unwrap_or_default();
            for line in fresh {
                self.cursor += 1;
                if let Ok(v) = serde_json::from_str::<Value>(&line)
                    && pred(&v)
                {
                    return v;
                }
            }
            if silent {
                panic!("exited before a matching JSON line; {}", self.report());
            }
            if Instant::now() > end {
                panic!(
                    "no matching JSON line within {timeout:?}; {}",
                    self.report()
                );
            }
            std::thread::sleep(POLL);
        }
    }

    /// Waits for the next JSON line whose `"event"` is `event`.
    pub fn wait_event(&mut self, event: &str, timeout: Duration) -> Value {
        self.next_json(timeout, |v| v["event"] == event)
    }

    /// Sends `sig` (e.g. `libc::SIGTERM`).
    pub fn signal(&self, sig: i32) {
        kill(self.pid(), sig);
    }

    /// SIGKILLs the child and reaps it.
    pub fn sigkill(&mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.wait_exit(Duration::from_secs(30));
    }

    /// The exit status, if the child has exited.
    pub fn try_exit(&mut self) -> Option<ExitStatus> {
        if self.exited.is_none() {
            self.exited = self.child.try_wait().ok().flatten();
        }
        self.exited
    }

    /// Waits for the child to exit and its pipes to drain; panics after `timeout`.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_exit() {
                // The pipes close with the child (unless it left a grandchild holding them):
                // give the readers a moment to take the last lines.
                let drained = Instant::now() + Duration::from_secs(2);
                while !self.silent() && Instant::now() < drained {
                    std::thread::sleep(POLL);
                }
                return s;
            }
            if Instant::now() > end {
                let _ = self.child.kill();
                panic!("did not exit within {timeout:?}; {}", self.report());
            }
            std::thread::sleep(POLL);
        }
    }

    /// Waits for the next `event` line and a clean exit (status 0); returns the line.
    pub fn finish(&mut self, event: &str, timeout: Duration) -> Value {
        let v = self.wait_event(event, timeout);
        let status = self.wait_exit(timeout);
        assert!(status.success(), "exited with {status}; {}", self.report());
        v
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.try_exit().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Sends `sig` to `pid` (a process this test started or was told of).
pub fn kill(pid: i32, sig: i32) {
    // SAFETY: kill(2) has no memory effects; a stale pid gets ESRCH.
    unsafe {
        libc::kill(pid, sig);
    }
}

/// True while `pid` exists.
pub fn alive(pid: i32) -> bool {
    // SAFETY: signal 0 only checks for existence.
    unsafe { libc::kill(pid, 0) == 0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(script: &str) -> Proc {
        Proc::spawn("sh", Command::new("sh").args(["-c", script]))
    }

    #[test]
    fn lines_are_found_in_order_and_json_lines_one_after_another() {
        let mut p = sh(
            r#"echo plain; echo '{"event":"a","n":1}'; echo '{"event":"a","n":2}'; echo oops >&2"#,
        );
        assert_eq!(
            p.find_line(Duration::from_secs(10), "plain", |l| l == "plain"),
            "plain"
        );
        assert_eq!(p.wait_event("a", Duration::from_secs(10))["n"], 1);
        assert_eq!(p.wait_event("a", Duration::from_secs(10))["n"], 2);
        assert_eq!(p.find_stderr(Duration::from_secs(10), "oops"), "oops");
        assert!(p.wait_exit(Duration::from_secs(10)).success());
        assert_eq!(p.stdout().len(), 3);
    }

    #[test]
    fn a_child_that_exits_without_the_line_is_reported_at_once() {
        let p = sh("echo only; exit 3");
        let err = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            p.find_line(Duration::from_secs(600), "never", |l| l == "never")
        }))
        .expect_err("must panic");
        let msg = err.downcast_ref::<String>().cloned().unwrap_or_default();
        assert!(
            msg.contains("exited before") && msg.contains("only"),
            "{msg}"
        );
    }

    #[test]
    fn dropping_kills_a_live_child() {
        let p = sh("sleep 600");
        let pid = p.pid();
        assert!(alive(pid));
        drop(p);
        assert!(!alive(pid), "the child outlived its guard");
    }
}
