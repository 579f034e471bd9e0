//! `[replay]`: the replay server's own section of the run config.
//!
//! The shared `[run]` and `[algo]` sections come from `hippo_proto::config`; the binary reads all
//! three from the run file (`hippo_proto::config::RunFile`) and applies its flags on top.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hippo_proto::{CHUNK_LEN, MAX_BATCH};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A value the server cannot run with.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("config value replay.{key} = {value}: {why}")]
pub struct ReplayConfigError {
    pub key: &'static str,
    pub value: String,
    pub why: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Store capacity, in transitions (one `StepRecord`, ~49 KB, each): sized so that with the
    /// default ratio and lag limits the learner rarely reaches the oldest data.
    pub capacity_transitions: usize,
    /// Refuse to start when the store would need more than this fraction of the machine's
    /// `MemAvailable` (/proc/meminfo).
    pub max_memory_fraction: f64,
    /// Transitions stored before the first sample is served. Later samples need only a non-empty
    /// store and the ratio: lag eviction shrinks the store in waves (a whole generation per weights
    /// broadcast), and gating every sample on this size made the learner stall whenever a wave
    /// dipped below it (at 256 a default run once fell into a limit cycle of one update per 2 s).
    pub min_size_to_sample: usize,
    /// Samples drawn per inserted transition on average (Reverb's samples-per-insert; PPO's
    /// epochs). 0 disables the ratio: only `min_size_to_sample` gates sampling and inserts never
    /// wait.
    pub samples_per_insert: f64,
    /// Tolerance of the ratio (Reverb's error buffer), in samples: how far the sample count may run
    /// ahead of or behind `samples_per_insert` x inserts. Must be at least (MAX_BATCH + CHUNK_LEN x
    /// samples_per_insert) / 2 = 160 at the default ratio, which makes a deadlock of the two sides
    /// impossible (see `limiter`).
    pub rate_tolerance_samples: f64,
    /// Longest time a sample request waits for the rate limiter before the learner gets
    /// `BatchStatus::RateLimited`, seconds.
    pub sample_timeout_s: f64,
    /// Longest time an insert waits while inserts are ahead of the ratio, seconds; then it is
    /// stored anyway and counted (`hippo_replay_rate_limiter_timeouts_total{side="insert"}`).
    pub insert_timeout_s: f64,
    /// Priority rho (before the exponent alpha) new data gets while the store is empty; after that
    /// new data enters at the current maximum.
    pub initial_priority: f32,
    /// Seed of the sampler's RNG (stratified sampling).
    pub seed: u64,
    /// TCP port of the Prometheus `/metrics` endpoint on `run.metrics_host`; 0 disables it.
    pub metrics_port: u16,
    /// Snapshot file: the checkpoint a restarted server continues from; `"off"`: none. Loaded at
    /// start when present. Written every `checkpoint_every_s`, when the server stops after a
    /// failure (a supervisor restarts it, and the new one loads it), and at a requested stop
    /// only with `snapshot_on_stop`; a requested stop without it removes the file (nothing will
    /// read it). Without periodic checkpoints a loaded file is consumed (renamed to
    /// `<path>.loaded`) so no later start loads the same, stale, contents again; with them it
    /// stays the newest checkpoint until the next replaces it. The launcher passes the run
    /// folder's `replay.snapshot`.
    #[schemars(with = "Option<PathBuf>")]
    #[serde(with = "hippo_proto::config::off")]
    pub snapshot_path: Option<PathBuf>,
    /// Write the snapshot at a requested stop (SIGTERM, SIGINT) too: for a stop that a later
    /// start with the same `snapshot_path` will follow. The launcher's runs never do (each run
    /// starts in a new folder), and the store is up to `capacity_transitions` x 49 KB of disk.
    pub snapshot_on_stop: bool,
    /// Seconds between periodic checkpoints to `snapshot_path` (store, actor streams, counts,
    /// limiter), so a SIGKILLed server loses at most what it took since the last one, and a
    /// restarted one counts that loss exactly (`lost_in_restart`); `"off"`: none. The store is
    /// locked while it is copied (`hippo_replay_checkpoint_locked_seconds`).
    #[schemars(with = "Option<f64>")]
    #[serde(with = "hippo_proto::config::off")]
    pub checkpoint_every_s: Option<f64>,
    /// Actor incarnations tracked for duplicate / gap counting; the least recently seen is
    /// forgotten beyond this (its later chunks count as a new incarnation).
    pub max_tracked_incarnations: usize,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            capacity_transitions: 32_768,
            max_memory_fraction: 0.8,
            min_size_to_sample: 128,
            samples_per_insert: 4.0,
            rate_tolerance_samples: 4096.0,
            sample_timeout_s: 1.0,
            insert_timeout_s: 2.0,
            initial_priority: 1.0,
            seed: 0,
            metrics_port: 9102,
            snapshot_path: None,
            snapshot_on_stop: false,
            checkpoint_every_s: Some(30.0),
            max_tracked_incarnations: 4096,
        }
    }
}

impl ReplayConfig {
    /// The smallest tolerance that keeps the limiter deadlock-free at ratio `spi`.
    pub fn min_tolerance(spi: f64) -> f64 {
        (MAX_BATCH as f64 + CHUNK_LEN as f64 * spi) / 2.0
    }

    /// Where and how often to checkpoint: both a path and an interval, or nothing.
    pub fn checkpoints(&self) -> Option<(&Path, Duration)> {
        let every = self.checkpoint_every_s?;
        Some((
            self.snapshot_path.as_deref()?,
            Duration::from_secs_f64(every),
        ))
    }

    /// The snapshot to write at shutdown: only where a later start reads it (see
    /// `snapshot_path`). `failed`: the service stopped on an error, not on request.
    pub fn snapshot_to_write(&self, failed: bool) -> Option<&Path> {
        self.snapshot_path
            .as_deref()
            .filter(|_| failed || self.snapshot_on_stop)
    }

    /// Range checks that serde cannot express.
    pub fn validate(&self) -> Result<(), ReplayConfigError> {
        let bad = |key, value: String, why: &str| {
            Err(ReplayConfigError {
                key,
                value,
                why: why.into(),
            })
        };
        if self.capacity_transitions == 0 {
            return bad("capacity_transitions", "0".into(), "must be >= 1");
        }
        // The store never holds more than its capacity, so a larger minimum would hold the
        // first sample back for ever.
        if self.min_size_to_sample > self.capacity_transitions {
            return bad(
                "min_size_to_sample",
                self.min_size_to_sample.to_string(),
                &format!(
                    "must be <= replay.capacity_transitions ({}): the store never holds more, so \
                     the first sample would never be served",
                    self.capacity_transitions
                ),
            );
        }
        if !(self.max_memory_fraction > 0.0 && self.max_memory_fraction <= 1.0) {
            return bad(
                "max_memory_fraction",
                self.max_memory_fraction.to_string(),
                "must be in (0, 1]",
            );
        }
        if !(self.samples_per_insert.is_finite() && self.samples_per_insert >= 0.0) {
            return bad(
                "samples_per_insert",
                self.samples_per_insert.to_string(),
                "must be finite and >= 0",
            );
        }
        let min_tol = Self::min_tolerance(self.samples_per_insert);
        if self.samples_per_insert > 0.0
            && !(self.rate_tolerance_samples.is_finite() && self.rate_tolerance_samples >= min_tol)
        {
            return bad(
                "rate_tolerance_samples",
                self.rate_tolerance_samples.to_string(),
                &format!("must be >= (MAX_BATCH + CHUNK_LEN * samples_per_insert) / 2 = {min_tol}"),
            );
        }
        for (key, v) in [
            ("sample_timeout_s", self.sample_timeout_s),
            ("insert_timeout_s", self.insert_timeout_s),
        ] {
            if !(v.is_finite() && (0.0..=3600.0).contains(&v)) {
                return bad(key, v.to_string(), "must be in [0, 3600] seconds");
            }
        }
        if !(self.initial_priority.is_finite() && self.initial_priority > 0.0) {
            return bad(
                "initial_priority",
                self.initial_priority.to_string(),
                "must be finite and > 0",
            );
        }
        if let Some(v) = self.checkpoint_every_s
            && !(v.is_finite() && (0.1..=86_400.0).contains(&v))
        {
            return bad(
                "checkpoint_every_s",
                v.to_string(),
                "must be in [0.1, 86400] seconds, or \"off\"",
            );
        }
        if self.max_tracked_incarnations == 0 {
            return bad("max_tracked_incarnations", "0".into(), "must be >= 1");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_parse_round_trip() {
        let c = ReplayConfig::default();
        c.validate().unwrap();
        let text = toml::to_string(&c).unwrap();
        let back: ReplayConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
        // An empty section is all defaults.
        let empty: ReplayConfig = toml::from_str("").unwrap();
        assert_eq!(empty, c);
    }

    #[test]
    fn the_snapshot_is_written_after_a_failure_and_on_request_only() {
        let off = ReplayConfig::default();
        assert_eq!(
            (off.snapshot_to_write(true), off.snapshot_to_write(false)),
            (None, None)
        );
        let path = PathBuf::from("/x/replay.snapshot");
        let c = ReplayConfig {
            snapshot_path: Some(path.clone()),
            ..ReplayConfig::default()
        };
        assert_eq!(c.snapshot_to_write(true), Some(path.as_path()));
        assert_eq!(c.snapshot_to_write(false), None);
        let c = ReplayConfig {
            snapshot_on_stop: true,
            ..c
        };
        assert_eq!(c.snapshot_to_write(false), Some(path.as_path()));
    }

    #[test]
    fn unknown_keys_are_errors() {
        let e = toml::from_str::<ReplayConfig>("capacity = 10").unwrap_err();
        assert!(e.to_string().contains("unknown field"), "{e}");
    }

    #[test]
    fn a_minimum_size_the_store_cannot_reach_is_refused_naming_both_keys() {
        let c = ReplayConfig {
            capacity_transitions: 1000,
            min_size_to_sample: 1001,
            ..Default::default()
        };
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "min_size_to_sample");
        assert!(
            e.to_string()
                .contains("must be <= replay.capacity_transitions (1000)"),
            "{e}"
        );
        ReplayConfig {
            min_size_to_sample: 1000,
            ..c
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn too_small_tolerance_is_refused() {
        let c = ReplayConfig {
            rate_tolerance_samples: 100.0,
            ..Default::default()
        };
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "rate_tolerance_samples");
        // Ratio off: the tolerance is unused.
        let c = ReplayConfig {
            rate_tolerance_samples: 0.0,
            samples_per_insert: 0.0,
            ..Default::default()
        };
        c.validate().unwrap();
    }
}
