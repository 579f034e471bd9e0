//! Prometheus metrics of the replay server, in their own registry (served as text by the binary).
//!
//! Rates (inserts/s, samples/s) are the `rate()` of the `_total` counters. Priority gauges are
//! over the sampling mass p = rho^alpha held in the tree.

use hippo_proto::metrics::register;
use prometheus::core::{Atomic, GenericCounterVec};
use prometheus::{
    CounterVec, Gauge, Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, Opts,
    Registry,
};

/// Adds `n` to the counter of `family` labelled `label` (the families here have one label).
pub(crate) fn add<P: Atomic>(family: &GenericCounterVec<P>, label: &str, n: P::T) {
    family.with_label_values(&[label]).inc_by(n);
}

/// Every metric the server exports.
pub struct Metrics {
    pub registry: Registry,
    pub received_chunks: IntCounter,
    pub inserted_chunks: IntCounter,
    pub inserted_transitions: IntCounter,
    pub rpa_penalized_steps: IntCounter,
    pub sampled_transitions: IntCounter,
    /// Sample requests by outcome: ok, rate_limited, bad_request.
    pub batches: IntCounterVec,
    pub size: IntGauge,
    pub capacity: IntGauge,
    pub priority_sum: Gauge,
    pub priority_max: Gauge,
    pub priority_mean: Gauge,
    /// Return normalisation: the factor rewards are multiplied by before the targets (1 when off).
    pub return_scale: Gauge,
    /// Steps per inserted chunk (T = 16 is full length; shorter ones end an episode).
    pub chunk_length: Histogram,
    /// Learner version minus acting version of every sampled transition, versions.
    pub policy_lag: Histogram,
    /// Transitions evicted, by cause: fifo, lag, lag_at_insert.
    pub evicted: IntCounterVec,
    /// Messages refused, by cause (`WireError::cause`, `duplicate`, `targets`,
    /// `implausible_version`). Named apart from
    /// the transport's `hippo_rejected_total{service, cause}` (same registry): this one also
    /// counts the server's own refusals (duplicates).
    pub rejected: IntCounterVec,
    pub batch_send_timeouts: IntCounter,
    /// Chunks stored per actor id: at most `MAX_ACTORS` series, since `validate` refuses other
    /// ids.
    pub actor_chunks: IntCounterVec,
    /// Seqs skipped by actor streams and not arrived (lost or not yet), all streams.
    pub missing_chunks: IntGauge,
    /// Chunks earlier incarnations of the server took after their last checkpoint and lost.
    pub lost_in_restart_chunks: IntGauge,
    /// This server's incarnation in its run folder (0: the first start).
    pub incarnation: IntGauge,
    /// Periodic checkpoints, by result: ok, error.
    pub checkpoints: IntCounterVec,
    /// The last checkpoint's size and write time.
    pub checkpoint_bytes: IntGauge,
    pub checkpoint_seconds: Gauge,
    /// The part of it the store was locked (intake and sampling waited).
    pub checkpoint_locked_seconds: Gauge,
    /// Calls that had to wait for the rate limiter, by side: insert, sample.
    pub limiter_waits: IntCounterVec,
    /// Waits that ran out their timeout, by side.
    pub limiter_timeouts: IntCounterVec,
    /// Seconds spent waiting, by side.
    pub limiter_wait_seconds: CounterVec,
    /// Priority updates by result: applied, stale.
    pub priority_updates: IntCounterVec,
}

impl Metrics {
    /// Fails only on an invalid or duplicate metric name (a programming error, caught by tests).
    pub fn new() -> prometheus::Result<Metrics> {
        let r = Registry::new();
        let counter = |name: &str, help: &str| register(&r, IntCounter::new(name, help)?);
        let vec = |name: &str, help: &str, label: &str| {
            register(&r, IntCounterVec::new(Opts::new(name, help), &[label])?)
        };
        let gauge = |name: &str, help: &str| register(&r, Gauge::new(name, help)?);
        let igauge = |name: &str, help: &str| register(&r, IntGauge::new(name, help)?);
        let m = Metrics {
            received_chunks: counter(
                "hippo_replay_received_chunks_total",
                "Chunks received (before validation)",
            )?,
            inserted_chunks: counter("hippo_replay_inserted_chunks_total", "Chunks stored")?,
            inserted_transitions: counter(
                "hippo_replay_inserted_transitions_total",
                "Transitions stored",
            )?,
            rpa_penalized_steps: counter(
                "hippo_replay_rpa_penalized_steps_total",
                "Stored steps whose reward carries the RPA penalty (intervention or shadow onsets)",
            )?,
            sampled_transitions: counter(
                "hippo_replay_sampled_transitions_total",
                "Transitions sampled",
            )?,
            batches: vec(
                "hippo_replay_batches_total",
                "Sample requests by outcome",
                "status",
            )?,
            size: igauge("hippo_replay_size", "Transitions stored now")?,
            capacity: igauge("hippo_replay_capacity", "Store capacity, transitions")?,
            priority_sum: gauge(
                // Not `_sum`: Prometheus keeps that suffix for histograms and summaries.
                "hippo_replay_priority_mass",
                "Sum of sampling mass rho^alpha over the store",
            )?,
            priority_max: gauge(
                "hippo_replay_priority_max",
                "Largest sampling mass rho^alpha",
            )?,
            priority_mean: gauge("hippo_replay_priority_mean", "Mean sampling mass rho^alpha")?,
            return_scale: gauge(
                "hippo_replay_return_scale",
                "Factor on rewards before the targets (1 / running std of the discounted return)",
            )?,
            chunk_length: register(
                &r,
                Histogram::with_opts(
                    HistogramOpts::new(
                        "hippo_replay_chunk_length",
                        "Steps per chunk received (T = 16 is full length)",
                    )
                    .buckets(vec![1.0, 2.0, 4.0, 8.0, 12.0, 15.0, 16.0]),
                )?,
            )?,
            policy_lag: register(
                &r,
                Histogram::with_opts(
                    HistogramOpts::new(
                        "hippo_replay_policy_lag",
                        "Learner version minus acting version of sampled transitions, versions",
                    )
                    .buckets(vec![0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 32.0]),
                )?,
            )?,
            evicted: vec(
                "hippo_replay_evicted_total",
                "Transitions evicted by cause",
                "cause",
            )?,
            rejected: vec(
                "hippo_replay_rejected_total",
                "Messages the server refused or saw the transport refuse, by cause",
                "cause",
            )?,
            batch_send_timeouts: counter(
                "hippo_replay_batch_send_timeouts_total",
                "Minibatches the learner did not take before the send deadline",
            )?,
            actor_chunks: vec(
                "hippo_replay_actor_inserted_chunks_total",
                "Chunks stored per actor id",
                "actor",
            )?,
            missing_chunks: igauge(
                "hippo_replay_missing_chunks",
                "Sequence numbers skipped by actors, not arrived",
            )?,
            lost_in_restart_chunks: igauge(
                "hippo_replay_lost_in_restart_chunks",
                "Chunks earlier incarnations took after their last checkpoint and lost",
            )?,
            incarnation: igauge(
                "hippo_replay_incarnation",
                "This server's incarnation in its run folder (0: the first start)",
            )?,
            checkpoints: vec(
                "hippo_replay_checkpoints_total",
                "Periodic checkpoints written, by result",
                "result",
            )?,
            checkpoint_bytes: igauge(
                "hippo_replay_checkpoint_bytes",
                "Size of the last checkpoint written",
            )?,
            checkpoint_seconds: gauge(
                "hippo_replay_checkpoint_seconds",
                "Write time of the last checkpoint",
            )?,
            checkpoint_locked_seconds: gauge(
                "hippo_replay_checkpoint_locked_seconds",
                "Part of the last checkpoint's time the store was locked",
            )?,
            limiter_waits: vec(
                "hippo_replay_rate_limiter_waits_total",
                "Calls that waited for the rate limiter",
                "side",
            )?,
            limiter_timeouts: vec(
                "hippo_replay_rate_limiter_timeouts_total",
                "Rate-limiter waits that ran out their timeout",
                "side",
            )?,
            limiter_wait_seconds: register(
                &r,
                CounterVec::new(
                    Opts::new(
                        "hippo_replay_rate_limiter_wait_seconds_total",
                        "Seconds waited for the rate limiter",
                    ),
                    &["side"],
                )?,
            )?,
            priority_updates: vec(
                "hippo_replay_priority_updates_total",
                "Priority updates by result",
                "result",
            )?,
            registry: r,
        };
        // Create the labelled series up front so they read 0 instead of being absent.
        for s in ["ok", "rate_limited", "bad_request"] {
            m.batches.with_label_values(&[s]);
        }
        for c in ["fifo", "lag", "lag_at_insert"] {
            m.evicted.with_label_values(&[c]);
        }
        for s in ["insert", "sample"] {
            m.limiter_waits.with_label_values(&[s]);
            m.limiter_timeouts.with_label_values(&[s]);
            m.limiter_wait_seconds.with_label_values(&[s]);
        }
        for s in ["applied", "stale"] {
            m.priority_updates.with_label_values(&[s]);
        }
        Ok(m)
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> String {
        hippo_proto::metrics::encode(&self.registry)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_metric_registers_and_renders() {
        let m = Metrics::new().unwrap();
        m.inserted_transitions.inc_by(3);
        m.rejected.with_label_values(&["not_finite"]).inc();
        let text = m.render();
        assert!(
            text.contains("hippo_replay_inserted_transitions_total 3"),
            "{text}"
        );
        assert!(
            text.contains("hippo_replay_rejected_total{cause=\"not_finite\"} 1"),
            "{text}"
        );
        assert!(
            text.contains("hippo_replay_evicted_total{cause=\"lag\"} 0"),
            "{text}"
        );
    }
}
