//! Prometheus metrics of the learner (served by proto's `MetricsServer` from the same registry
//! as the transport's counters) and the per-update JSON-lines training log.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;

use hippo_proto::metrics::register;
use prometheus::{
    Counter, Gauge, Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, IntGaugeVec,
    Opts, Registry,
};
use serde::Serialize;

use crate::learner::UpdateReport;

/// Every learner metric. Names are prefixed `hippo_learner_`.
#[derive(Clone)]
pub struct LearnerMetrics {
    pub updates: IntCounter,
    pub samples: IntCounter,
    pub human_samples: IntCounter,
    pub updates_per_s: Gauge,
    pub samples_per_s: Gauge,
    pub loss: Gauge,
    pub ppo_objective: Gauge,
    pub value_loss: Gauge,
    pub entropy: Gauge,
    pub bcs_similarity: Gauge,
    pub kl_imitation: Gauge,
    pub aux_offset_loss: Gauge,
    pub approx_kl: Gauge,
    pub clip_fraction: Gauge,
    pub ratio_capped_fraction: Gauge,
    pub explained_variance: Gauge,
    pub value_agent_loss: Gauge,
    pub explained_variance_agent: Gauge,
    pub translation_acted_fraction: Gauge,
    pub bc_bend_agreement: Gauge,
    pub bc_translation_cosine: Gauge,
    pub omega_sum: Gauge,
    pub human_gap_mean: Gauge,
    pub return_abs_mean: Gauge,
    pub reward_rpa_mean: Gauge,
    pub grad_norm: Gauge,
    pub policy_version: IntGauge,
    pub lag_mean: Gauge,
    pub lag: Histogram,
    /// Seconds spent waiting for the replay server (every sample request, answered or not): the
    /// launcher's idle fraction.
    pub wait_seconds: Counter,
    pub human_fraction: Gauge,
    /// Human steps in the demonstration memory (`learner.demo_capacity` at most).
    pub demo_memory_steps: Gauge,
    pub beta_is: Gauge,
    /// Requests without a batch, by cause: rate_limited, no_answer, bad_request.
    pub sample_failures: IntCounterVec,
    /// Link errors by cause (priority sends, weight publishes).
    pub link_errors: IntCounterVec,
    pub dropped_lag: IntCounter,
    pub future_version: IntCounter,
    pub weights_published: IntCounter,
    pub checkpoints: IntCounter,
    pub checkpoint_errors: IntCounter,
    /// Batches that took no step (every sampled row bad, or a non-finite loss or gradient).
    pub skipped_nonfinite: IntCounter,
    /// Bad rows (a value not finite or beyond `ROW_VALUE_LIMIT`) dropped from their batches.
    pub dropped_bad: IntCounter,
    /// Seconds without a batch, once past `learner.starved_after_s` (else 0).
    pub starved_seconds: Gauge,
    /// 1 for the cause of the current starvation (`trainer::Starvation::name`), 0 for the others.
    pub starved: IntGaugeVec,
}

impl LearnerMetrics {
    /// Creates the metrics and registers them in `registry`.
    pub fn register(registry: &Registry) -> Result<Self, prometheus::Error> {
        fn g(r: &Registry, name: &str, help: &str) -> Result<Gauge, prometheus::Error> {
            register(r, Gauge::new(format!("hippo_learner_{name}"), help)?)
        }
        fn c(r: &Registry, name: &str, help: &str) -> Result<IntCounter, prometheus::Error> {
            register(r, IntCounter::new(format!("hippo_learner_{name}"), help)?)
        }
        fn cv(
            r: &Registry,
            name: &str,
            help: &str,
            l: &[&str],
        ) -> Result<IntCounterVec, prometheus::Error> {
            register(
                r,
                IntCounterVec::new(Opts::new(format!("hippo_learner_{name}"), help), l)?,
            )
        }
        let policy_version = register(
            registry,
            IntGauge::new(
                "hippo_learner_policy_version",
                "version of the current weights",
            )?,
        )?;
        let wait_seconds = register(
            registry,
            Counter::new(
                "hippo_learner_wait_seconds_total",
                "seconds spent waiting for the replay server's answers",
            )?,
        )?;
        let lag = register(
            registry,
            Histogram::with_opts(
                HistogramOpts::new(
                    "hippo_learner_sample_lag",
                    "policy versions between the learner and the policy that acted, per sample \
                 (unit: versions)",
                )
                .buckets(vec![0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 32.0]),
            )?,
        )?;
        let starved = register(
            registry,
            IntGaugeVec::new(
                Opts::new(
                    "hippo_learner_starved",
                    "1 for the replay's cause of the current starvation (no batch for longer than \
                     learner.starved_after_s), 0 for the others",
                ),
                &["cause"],
            )?,
        )?;
        for name in crate::trainer::Starvation::NAMES {
            starved.with_label_values(&[name]).set(0);
        }
        let r = registry;
        Ok(LearnerMetrics {
            updates: c(r, "updates_total", "gradient updates applied")?,
            samples: c(r, "samples_total", "transitions trained on")?,
            human_samples: c(
                r,
                "human_samples_total",
                "human-controlled transitions trained on",
            )?,
            updates_per_s: g(
                r,
                "updates_per_second",
                "updates per second over the last interval",
            )?,
            samples_per_s: g(
                r,
                "samples_per_second",
                "samples per second over the last interval",
            )?,
            loss: g(r, "loss", "total loss of the last update")?,
            ppo_objective: g(r, "ppo_objective", "clipped surrogate (agent steps)")?,
            value_loss: g(r, "value_loss", "clipped value loss")?,
            entropy: g(r, "entropy", "policy entropy (pre-squash Gaussian + bend)")?,
            bcs_similarity: g(r, "bcs_similarity", "BCS similarity on human steps")?,
            kl_imitation: g(r, "kl_imitation", "omega-weighted KL to the human policy")?,
            aux_offset_loss: g(
                r,
                "aux_offset_loss",
                "auxiliary axis-offset regression loss (all rows)",
            )?,
            approx_kl: g(
                r,
                "approx_kl",
                "approximate KL(pi_b || pi_theta) on agent steps",
            )?,
            clip_fraction: g(
                r,
                "clip_fraction",
                "fraction of agent steps with a clipped ratio",
            )?,
            ratio_capped_fraction: g(
                r,
                "ratio_capped_fraction",
                "fraction hitting the dual-clip cap",
            )?,
            explained_variance: g(r, "explained_variance", "1 - Var(R - V) / Var(R)")?,
            value_agent_loss: g(
                r,
                "value_agent_loss",
                "agent-only value loss L_VA (agent steps)",
            )?,
            explained_variance_agent: g(
                r,
                "explained_variance_agent",
                "1 - Var(R - V^A) / Var(R) over agent steps",
            )?,
            translation_acted_fraction: g(
                r,
                "translation_acted_fraction",
                "fraction of agent steps whose translation acted (bend none, no safety override)",
            )?,
            bc_bend_agreement: g(
                r,
                "bc_bend_agreement",
                "fraction of human steps whose most likely bend is the human's",
            )?,
            bc_translation_cosine: g(
                r,
                "bc_translation_cosine",
                "mean cosine of tanh(mean) and the human translation (human steps, bend none)",
            )?,
            omega_sum: g(
                r,
                // Not `_sum`: Prometheus keeps that suffix for histograms and summaries.
                "omega_in_batch",
                "sum of the KL weights omega over the batch's human steps",
            )?,
            human_gap_mean: g(
                r,
                "human_gap_mean",
                "mean human-RL gap max(0, A^H) over human steps",
            )?,
            return_abs_mean: g(
                r,
                "return_abs_mean",
                "mean |lambda-return| of the batch (value target scale)",
            )?,
            reward_rpa_mean: g(r, "reward_rpa_mean", "mean reward after RPA of the batch")?,
            grad_norm: g(r, "grad_norm", "global gradient norm before clipping")?,
            policy_version,
            lag_mean: g(r, "lag_mean_versions", "mean policy lag of the last batch")?,
            lag,
            wait_seconds,
            human_fraction: g(
                r,
                "human_fraction",
                "fraction of human samples in the last batch",
            )?,
            demo_memory_steps: g(
                r,
                "demo_memory_steps",
                "human steps held in the learner's demonstration memory",
            )?,
            beta_is: g(r, "beta_is", "importance-sampling exponent requested")?,
            sample_failures: cv(
                r,
                "sample_failures_total",
                "requests that got no batch",
                &["cause"],
            )?,
            link_errors: cv(r, "link_errors_total", "failed sends", &["what", "cause"])?,
            dropped_lag: c(
                r,
                "dropped_lag_total",
                "samples dropped for lag > max_policy_lag",
            )?,
            future_version: c(
                r,
                "future_version_total",
                "samples with a version newer than the learner's",
            )?,
            weights_published: c(r, "weights_published_total", "weights broadcasts")?,
            checkpoints: c(r, "checkpoints_total", "checkpoints written")?,
            checkpoint_errors: c(
                r,
                "checkpoint_errors_total",
                "checkpoint writes that failed",
            )?,
            skipped_nonfinite: c(
                r,
                "skipped_nonfinite_total",
                "batches that took no step: every row bad, or a non-finite loss or gradient",
            )?,
            dropped_bad: c(
                r,
                "dropped_bad_rows_total",
                "rows with a non-finite or absurd value dropped from their batch",
            )?,
            starved_seconds: g(
                r,
                "starved_seconds",
                "seconds without a batch, once past learner.starved_after_s (else 0)",
            )?,
            starved,
        })
    }

    /// Records one update.
    pub fn observe(&self, r: &UpdateReport, version: u64, lags: &[u64], beta_is: f32) {
        let s = &r.stats;
        self.updates.inc();
        // Sampled rows only: demonstration rows (`stats.demo_steps`) are not replay samples.
        let sampled = r.batch.saturating_sub(s.demo_steps);
        self.samples.inc_by(sampled as u64);
        self.human_samples
            .inc_by((r.human_fraction * sampled as f64).round() as u64);
        self.loss.set(s.loss);
        self.ppo_objective.set(s.ppo_objective);
        self.value_loss.set(s.value_loss);
        self.entropy.set(s.entropy);
        self.bcs_similarity.set(s.bcs_similarity);
        self.kl_imitation.set(s.kl_imitation);
        self.aux_offset_loss.set(s.aux_offset_loss);
        self.approx_kl.set(s.approx_kl);
        self.clip_fraction.set(s.clip_fraction);
        self.ratio_capped_fraction.set(s.ratio_capped_fraction);
        self.explained_variance.set(s.explained_variance);
        self.value_agent_loss.set(s.value_agent_loss);
        self.explained_variance_agent
            .set(s.explained_variance_agent);
        self.translation_acted_fraction
            .set(s.translation_acted_fraction);
        self.bc_bend_agreement.set(s.bc_bend_agreement);
        self.bc_translation_cosine.set(s.bc_translation_cosine);
        self.omega_sum.set(s.omega_sum);
        self.human_gap_mean.set(s.human_gap_mean);
        self.return_abs_mean.set(s.return_abs_mean);
        self.reward_rpa_mean.set(s.reward_rpa_mean);
        self.grad_norm.set(r.grad_norm);
        self.policy_version.set(version as i64);
        self.lag_mean.set(r.lag_mean);
        for l in lags {
            self.lag.observe(*l as f64);
        }
        self.human_fraction.set(r.human_fraction);
        self.beta_is.set(beta_is as f64);
        self.dropped_lag.inc_by(s.dropped_lag as u64);
    }
}

/// One line of the training log.
#[derive(Debug, Clone, Serialize)]
pub struct LogLine<'a> {
    pub update: u64,
    pub version: u64,
    /// Seconds since the learner started.
    pub time_s: f64,
    pub samples_total: u64,
    pub updates_per_s: f64,
    pub samples_per_s: f64,
    pub beta_is: f32,
    /// Adam's learning rate of this update (see `LearnerConfig::lr_at`).
    pub lr: f64,
    #[serde(flatten)]
    pub times: crate::trainer::StepTimes,
    #[serde(flatten)]
    pub report: &'a UpdateReport,
}

/// Appends JSON lines to a file (flushed per line, so a crash loses at most the line in flight).
pub struct TrainLog {
    out: BufWriter<File>,
}

impl TrainLog {
    pub fn open(path: &Path) -> std::io::Result<Self> {
        if let Some(d) = path.parent()
            && !d.as_os_str().is_empty()
        {
            std::fs::create_dir_all(d)?;
        }
        let f = OpenOptions::new().create(true).append(true).open(path)?;
        Ok(TrainLog {
            out: BufWriter::new(f),
        })
    }

    pub fn write(&mut self, line: &LogLine) -> std::io::Result<()> {
        serde_json::to_writer(&mut self.out, line)?;
        self.out.write_all(b"\n")?;
        self.out.flush()
    }
}
