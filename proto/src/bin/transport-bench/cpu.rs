//! CPU time of child processes, and the figures of a throughput phase.

use std::time::Duration;

/// User + system CPU of all waited-for children so far (`getrusage(RUSAGE_CHILDREN)`).
pub fn children_cpu() -> Duration {
    // SAFETY: getrusage writes into the zeroed struct we pass; no other memory is touched.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru) };
    if rc != 0 {
        return Duration::ZERO;
    }
    let tv = |t: libc::timeval| Duration::new(t.tv_sec as u64, (t.tv_usec as u32) * 1000);
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// What a throughput phase measured.
pub struct Throughput {
    pub bytes: u64,
    /// From the first message received to the last.
    pub wall: Duration,
    /// CPU of every process of the phase, start to exit.
    pub cpu: Duration,
    pub timeouts: u64,
}

impl Throughput {
    /// The subscriber's result line (`bytes`, `secs`) with the phase's CPU and timeouts.
    pub fn of(result: &serde_json::Value, cpu: Duration, timeouts: u64) -> Throughput {
        Throughput {
            bytes: result["bytes"].as_u64().unwrap_or(0),
            wall: Duration::from_secs_f64(result["secs"].as_f64().unwrap_or(f64::NAN)),
            cpu,
            timeouts,
        }
    }

    pub fn gb_per_s(&self) -> f64 {
        self.bytes as f64 / 1e9 / self.wall.as_secs_f64()
    }
    pub fn cpu_s_per_gb(&self) -> f64 {
        self.cpu.as_secs_f64() / (self.bytes as f64 / 1e9)
    }
}
