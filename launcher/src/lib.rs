//! hippo-launch: one training run on one machine.
//!
//! Starts the replay server, the learner and N actors (and Prometheus when it is installed),
//! each with its log under `runs/<run-id>/`; restarts crashed processes with back-off; prints
//! progress scraped from the processes' own `/metrics`; stops everything in order on Ctrl-C,
//! SIGTERM or the end of the run's time; then evaluates the last checkpoint. An evaluator
//! process measures the policy alone during training; `--learning-bench` (`bench`) evaluates
//! the final checkpoint alone on colons 1 and 3 and prints one JSON object.
//!
//! It knows the other binaries only by their command lines and metric names: of their libraries
//! it links only `hippo-sim`, for the colon names, so the launcher stays small and builds
//! without libtorch. Its modules are private; `lib.rs` exports what the binary and the tests use.

mod bench;
mod config;
mod launch;
mod liveness;
mod plan;
mod ports;
mod progress;
mod prometheus;
mod scrape;
mod signals;
mod supervise;

pub use config::LaunchConfig;
pub use launch::{LaunchRequest, RunOutcome, run, sweep};
pub use signals::install as install_signal_handlers;

/// The paper's variants (Table 3: PPO, each component alone, each pair, HI-PPO), each a preset
/// `deploy/configs/variants/<name>.toml` that sets `[algo]`'s switches, which every process of
/// the run reads.
pub const VARIANTS: &[&str] = &[
    "ppo", "eem", "rpa", "bcs", "eem-rpa", "eem-bcs", "rpa-bcs", "hi-ppo",
];
