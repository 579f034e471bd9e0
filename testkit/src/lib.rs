//! hippo-testkit: what every crate's process tests need, written once.
//!
//! * [`Proc`]: a child process whose stdout and stderr lines are kept, with waits on them,
//!   signals and a kill on drop (a failing test leaves no process behind).
//! * [`eventually`], [`wait_until`]: polling with a deadline that panics with what it waited for.
//! * [`free_port`], [`tempdir`]: a port to bind and a folder removed when the test is done.
//! * [`metrics`]: `GET /metrics` over HTTP, parsed, and checked with `promtool`.
//! * [`fuzz::fuzz`]: a decoder's fuzz entry point over generated inputs, fixed seed and count.
//!
//! Timeouts here are bounds on a loaded 2-core machine (slow is never wrong), not assertions
//! on speed.

pub mod fuzz;
pub mod metrics;
mod proc;
mod wait;

pub use proc::{Proc, alive, kill};
pub use wait::{eventually, wait_until};

/// A port that was free a moment ago (the process under test binds it right after).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free local port")
}

/// A fresh folder under the system temporary folder, named after `tag` for a person reading
/// `/tmp`; it is removed when the returned guard drops (see [`tempfile::TempDir::keep`] to keep
/// one for a failing test).
pub fn tempdir(tag: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("hippo-{tag}-"))
        .tempdir()
        .expect("a temporary folder")
}
