//! hippo-tests: end-to-end tests across real processes, and the stand-in binaries they run.
//!
//! * [`content`]: deterministic chunk contents, so a receiver can check every byte it got.
//! * [`run`]: a whole run started through `hippo-launch`.
//! * [`defaults`]: the documented `default.toml`, generated from the code's defaults.
//! * [`bench_report`]: the benches' record and the section of `BENCHMARKS.md` written from it.
//!
//! Child processes, waits, ports, temporary folders and `/metrics` scrapes come from
//! `hippo-testkit`, which every crate's process tests share.

pub mod content;

/// A run id unique to this test process and call (tests run in parallel threads).
pub fn unique_run_id(tag: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let id = format!("t{}-{}-{tag}", std::process::id(), n);
    id.chars().take(32).collect()
}
pub mod bench_report;
pub mod defaults;
pub mod run;
