//! Keeps the run's processes alive and stops them in order.

use std::fs::OpenOptions;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::liveness::Heartbeat;
use crate::plan::{ProcSpec, Role};

#[derive(Debug, Error)]
pub enum SuperviseError {
    #[error("cannot start {name} ({program}): {source}")]
    Spawn {
        name: String,
        program: String,
        source: std::io::Error,
    },
    #[error("cannot open log {path}: {source}")]
    Log {
        path: String,
        source: std::io::Error,
    },
    #[error("{name} crashed {count} times in a row; giving up")]
    TooManyRestarts { name: String, count: u32 },
}

/// Restart delays: doubling from `initial_s` up to `max_s`.
#[derive(Debug, Clone, Copy)]
pub struct Backoff {
    pub initial_s: f64,
    pub max_s: f64,
}

impl Backoff {
    /// Delay before restart number `n` (1 for the first restart).
    pub fn delay(&self, n: u32) -> Duration {
        let d = self.initial_s * 2f64.powi(n.saturating_sub(1).min(30) as i32);
        Duration::from_secs_f64(d.min(self.max_s))
    }
}

/// One supervised process.
pub struct Managed {
    pub spec: ProcSpec,
    child: Option<Child>,
    /// Restarts over the whole run (reports).
    pub restarts: u32,
    /// Failures since the process last ran for `healthy_after` (what the limit counts, as
    /// RLlib's consecutive-failure tolerance: crashes spread over days do not add up).
    pub consecutive_failures: u32,
    started_at: Option<Instant>,
    restart_at: Option<Instant>,
    pub last_exit: Option<ExitStatus>,
    /// Times the process was found stalled and killed for it (each also counts as a restart).
    pub stalls: u32,
    /// The watch of the running incarnation; `None` while stopped, after a stall kill, or with
    /// liveness off.
    pub heartbeat: Option<Heartbeat>,
    liveness_timeout: Option<Duration>,
}

impl Managed {
    pub fn new(spec: ProcSpec) -> Self {
        Managed {
            spec,
            child: None,
            restarts: 0,
            consecutive_failures: 0,
            started_at: None,
            restart_at: None,
            last_exit: None,
            stalls: 0,
            heartbeat: None,
            liveness_timeout: None,
        }
    }

    /// Watches the heartbeat of every incarnation from its start on, stalled after `timeout`.
    /// Prometheus exports none: it is never watched.
    pub fn with_liveness(mut self, timeout: Option<Duration>) -> Self {
        self.liveness_timeout = timeout.filter(|_| self.spec.role != Role::Prometheus);
        self
    }

    /// SIGKILLs a stalled process (a stopped one too); the exit is then restarted like a crash.
    pub fn kill_stalled(&mut self) {
        self.heartbeat = None;
        self.stalls += 1;
        self.signal(libc::SIGKILL);
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(|c| c.id())
    }

    pub fn running(&self) -> bool {
        self.child.is_some()
    }

    /// Starts the process with stdout and stderr appended to its log.
    pub fn start(&mut self) -> Result<(), SuperviseError> {
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.spec.log)
            .map_err(|source| SuperviseError::Log {
                path: self.spec.log.display().to_string(),
                source,
            })?;
        let err = log.try_clone().map_err(|source| SuperviseError::Log {
            path: self.spec.log.display().to_string(),
            source,
        })?;
        let mut cmd = Command::new(&self.spec.program);
        cmd.args(&self.spec.args)
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err);
        // Own process group: a terminal's Ctrl-C reaches only the launcher, which stops the
        // children in order. Parent-death signal: if the launcher itself is killed, the children
        // get SIGTERM instead of running on unsupervised.
        cmd.process_group(0);
        // Niceness (the evaluator): set in the child before exec, so the process runs at the
        // lower priority from its first instruction and its threads inherit it.
        let nice = self.spec.nice;
        // SAFETY: prctl and setpriority are async-signal-safe and touch no memory of the parent.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                if nice != 0 && libc::setpriority(libc::PRIO_PROCESS, 0, nice) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd.spawn().map_err(|source| SuperviseError::Spawn {
            name: self.spec.name.clone(),
            program: self.spec.program.display().to_string(),
            source,
        })?;
        tracing::info!(name = %self.spec.name, pid = child.id(), "started");
        self.child = Some(child);
        self.started_at = Some(Instant::now());
        self.heartbeat = self
            .liveness_timeout
            .map(|t| Heartbeat::new(t, Instant::now()));
        self.restart_at = None;
        Ok(())
    }

    /// Reaps the process if it exited; returns its status once.
    pub fn poll_exit(&mut self) -> Option<ExitStatus> {
        let child = self.child.as_mut()?;
        match child.try_wait() {
            Ok(Some(status)) => {
                self.child = None;
                self.heartbeat = None;
                self.last_exit = Some(status);
                Some(status)
            }
            Ok(None) => None,
            Err(e) => {
                tracing::warn!(name = %self.spec.name, error = %e, "wait failed");
                None
            }
        }
    }

    /// Schedules a restart after the back-off. A process that ran for at least
    /// `healthy_after` before this exit starts a fresh count; past `max_restarts` consecutive
    /// failures it is an error.
    pub fn schedule_restart(
        &mut self,
        backoff: Backoff,
        max_restarts: u32,
        healthy_after: Duration,
    ) -> Result<Duration, SuperviseError> {
        if self
            .started_at
            .is_some_and(|t| t.elapsed() >= healthy_after)
        {
            self.consecutive_failures = 0;
        }
        self.started_at = None;
        self.restarts += 1;
        self.consecutive_failures += 1;
        if self.consecutive_failures > max_restarts {
            return Err(SuperviseError::TooManyRestarts {
                name: self.spec.name.clone(),
                count: self.consecutive_failures,
            });
        }
        let d = backoff.delay(self.consecutive_failures);
        self.restart_at = Some(Instant::now() + d);
        Ok(d)
    }

    /// True when a scheduled restart is due.
    pub fn restart_due(&self, now: Instant) -> bool {
        self.child.is_none() && self.restart_at.is_some_and(|t| now >= t)
    }

    /// Sends `sig` to the process (no-op when not running).
    pub fn signal(&self, sig: i32) {
        if let Some(pid) = self.pid() {
            // SAFETY: kill(2) on a pid we spawned and have not reaped yet.
            unsafe {
                libc::kill(pid as i32, sig);
            }
        }
    }

    /// SIGTERM, wait up to `grace`, then SIGKILL. Returns the exit status if it was reaped.
    pub fn stop(&mut self, grace: Duration) -> Option<ExitStatus> {
        self.restart_at = None;
        self.child.as_ref()?;
        self.signal(libc::SIGTERM);
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if let Some(st) = self.poll_exit() {
                return Some(st);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        tracing::warn!(name = %self.spec.name, "did not stop in {:?}; SIGKILL", grace);
        self.signal(libc::SIGKILL);
        let child = self.child.as_mut()?;
        let st = child.wait().ok();
        self.child = None;
        self.last_exit = st;
        st
    }
}

/// The order processes stop in: the evaluator first (it holds no data; stopping it frees its
/// CPU for the others' orderly stop), the learner (it writes its checkpoint), then the actors,
/// then the replay server (it stores what the actors sent last), then Prometheus.
pub fn stop_rank(role: Role) -> u8 {
    match role {
        Role::Evaluator | Role::Console => 0,
        Role::Learner => 1,
        Role::Actor(_) => 2,
        Role::Replay => 3,
        Role::Prometheus => 4,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::Role;

    fn spec(prog: &str, args: &[&str], log: &std::path::Path) -> ProcSpec {
        ProcSpec {
            name: "t".into(),
            role: Role::Actor(0),
            program: prog.into(),
            args: args.iter().map(|s| s.to_string()).collect(),
            log: log.to_path_buf(),
            metrics_port: None,
            nice: 0,
        }
    }

    #[test]
    fn backoff_doubles_and_saturates() {
        let b = Backoff {
            initial_s: 1.0,
            max_s: 5.0,
        };
        assert_eq!(b.delay(1), Duration::from_secs(1));
        assert_eq!(b.delay(2), Duration::from_secs(2));
        assert_eq!(b.delay(3), Duration::from_secs(4));
        assert_eq!(b.delay(4), Duration::from_secs(5));
        assert_eq!(b.delay(400), Duration::from_secs(5));
    }

    #[test]
    fn restarts_a_crashed_process_and_gives_up_after_the_limit() {
        let guard = tempfile::tempdir().unwrap();
        let dir = guard.path();
        let log = dir.join("t.log");
        let mut m = Managed::new(spec("/bin/sh", &["-c", "echo ran; exit 3"], &log));
        let b = Backoff {
            initial_s: 0.01,
            max_s: 0.01,
        };
        for round in 0..3 {
            m.start().unwrap();
            let st = loop {
                if let Some(st) = m.poll_exit() {
                    break st;
                }
                std::thread::sleep(Duration::from_millis(5));
            };
            assert_eq!(st.code(), Some(3));
            if round < 2 {
                m.schedule_restart(b, 2, Duration::from_secs(3600)).unwrap();
                std::thread::sleep(Duration::from_millis(20));
                assert!(m.restart_due(Instant::now()));
            } else {
                assert!(matches!(
                    m.schedule_restart(b, 2, Duration::from_secs(3600)),
                    Err(SuperviseError::TooManyRestarts { .. })
                ));
            }
        }
        let text = std::fs::read_to_string(&log).unwrap();
        assert_eq!(text.matches("ran").count(), 3);
    }

    #[test]
    fn failures_count_in_a_row_and_a_healthy_run_resets_the_count() {
        let guard = tempfile::tempdir().unwrap();
        let dir = guard.path();
        let log = dir.join("r.log");
        let b = Backoff {
            initial_s: 0.01,
            max_s: 0.01,
        };
        let run_once = |m: &mut Managed, script: &str| {
            m.spec.args = vec!["-c".into(), script.into()];
            m.start().unwrap();
            while m.poll_exit().is_none() {
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        let mut m = Managed::new(spec("/bin/sh", &["-c", "exit 1"], &log));
        // Healthy after 150 ms: a crash after a long run starts a fresh count, so 5 crashes
        // with a limit of 2 are fine as long as no three come quickly in a row.
        let healthy = Duration::from_millis(150);
        for round in 0..5 {
            run_once(
                &mut m,
                if round % 2 == 0 {
                    "exit 1"
                } else {
                    "sleep 0.3; exit 1"
                },
            );
            m.schedule_restart(b, 2, healthy).unwrap();
        }
        // Quick, long, quick, long, quick: each long run reset the count, so the last quick
        // crash is the second in a row.
        assert_eq!(m.restarts, 5);
        assert_eq!(m.consecutive_failures, 2);
        // A third quick crash in a row exceeds the limit of 2.
        run_once(&mut m, "exit 1");
        let e = m.schedule_restart(b, 2, healthy).unwrap_err();
        assert!(e.to_string().contains("3 times in a row"), "{e}");
    }

    #[test]
    fn a_niced_process_runs_at_the_lower_priority() {
        let guard = tempfile::tempdir().unwrap();
        let dir = guard.path();
        let log = dir.join("n.log");
        // Field 19 of /proc/self/stat is the niceness (the command name in field 2 has no
        // spaces here: "sh"); `nice` is not needed on PATH.
        let mut m = Managed::new(ProcSpec {
            nice: 7,
            ..spec("/bin/sh", &["-c", "cut -d' ' -f19 /proc/$$/stat"], &log)
        });
        // SAFETY: getpriority has no memory effects; errno is not consulted (niceness >= 0 here
        // unless the test runner itself is niced, which the subtraction accounts for).
        let own = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        m.start().unwrap();
        while m.poll_exit().is_none() {
            std::thread::sleep(Duration::from_millis(5));
        }
        let text = std::fs::read_to_string(&log).unwrap();
        let got: i32 = text.trim().parse().unwrap();
        assert_eq!(got, (own + 7).min(19));
    }

    #[test]
    fn the_evaluator_stops_first_and_prometheus_last() {
        let mut roles = [
            Role::Prometheus,
            Role::Actor(0),
            Role::Replay,
            Role::Evaluator,
            Role::Learner,
        ];
        roles.sort_by_key(|r| stop_rank(*r));
        assert_eq!(
            roles,
            [
                Role::Evaluator,
                Role::Learner,
                Role::Actor(0),
                Role::Replay,
                Role::Prometheus
            ]
        );
    }

    #[test]
    fn stop_escalates_to_sigkill() {
        let guard = tempfile::tempdir().unwrap();
        let dir = guard.path();
        let mut m = Managed::new(spec(
            "/bin/sh",
            &["-c", "trap '' TERM; exec sleep 30"],
            &dir.join("l"),
        ));
        m.start().unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let st = m.stop(Duration::from_millis(300)).unwrap();
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(st.signal(), Some(libc::SIGKILL));
        assert!(!m.running());
    }
}
