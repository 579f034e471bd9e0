//! The stable-CI half of fuzzing: a decoder's fuzz entry point (`<crate>::fuzz::*`, the same
//! functions the cargo-fuzz targets in `fuzz/` call) run over generated inputs with a fixed case
//! count and a fixed seed, so every run tries the same inputs and a failure reproduces.
//!
//! A panic in the entry fails the test with the smallest input proptest shrinks it to; keep that
//! input as a named regression case.

use std::cell::Cell;
use std::time::{Duration, Instant};

use proptest::strategy::Strategy;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed, TestRunner};

/// What one property run did.
#[derive(Debug, Clone, Copy)]
pub struct FuzzRun {
    /// Inputs the entry ran on.
    pub cases: u32,
    /// Inputs the entry accepted (decoded and checked as valid): shows how deep a generator gets.
    pub accepted: u32,
    pub elapsed: Duration,
}

/// Runs `entry` on `cases` inputs of `strategy` (seeded from `name`), prints the counts and the
/// time (`cargo test -- --nocapture` shows them) and returns them. Panics with the shrunk input
/// when the entry panics.
pub fn fuzz<S: Strategy>(
    name: &str,
    cases: u32,
    strategy: S,
    entry: impl Fn(&S::Value) -> bool,
) -> FuzzRun {
    // FNV-1a of the name: a fixed seed per target that does not change when targets are added.
    let seed = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    let config = Config {
        cases,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        // A shrink step re-runs the entry; bounded so a failure on big inputs still reports soon.
        max_shrink_iters: 2_000,
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    let (ran, accepted) = (Cell::new(0u32), Cell::new(0u32));
    let start = Instant::now();
    let result = runner.run(&strategy, |input| {
        ran.set(ran.get() + 1);
        if entry(&input) {
            accepted.set(accepted.get() + 1);
        }
        Ok(())
    });
    let run = FuzzRun {
        cases: ran.get(),
        accepted: accepted.get(),
        elapsed: start.elapsed(),
    };
    if let Err(e) = result {
        panic!("fuzz target {name} failed: {e}");
    }
    eprintln!(
        "fuzz {name}: {} cases, {} accepted, {:.3} s",
        run.cases,
        run.accepted,
        run.elapsed.as_secs_f64()
    );
    run
}
