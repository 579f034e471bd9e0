//! `[learner]`: the learner's own section of the run config (the shared `[run]` and `[algo]` live
//! in `hippo_proto::config`). Each field's doc comment gives its meaning and unit; its default is
//! written once, in `Default` (`deploy/configs/default.toml` shows it).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::adam::AdamConfig;
use crate::loss::LossConfig;
use hippo_model::{DevicePref, ModelConfig, PrecisionPref};
use hippo_proto::config::{AlgoConfig, ConfigError};

#[derive(Debug, Error)]
#[error("config value learner.{key} = {value}: {why}")]
pub struct LearnerConfigError {
    pub key: &'static str,
    pub value: String,
    pub why: &'static str,
}

/// `[learner]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// Network shape (`[learner.model]`), also broadcast to the actors with the weights.
    pub model: ModelConfig,
    /// Where tensors live: "auto" (CUDA if present, else CPU), "cpu", "cuda".
    pub device: DevicePref,
    /// libtorch intra-op threads, sized to this machine's cores.
    pub threads: usize,
    /// Arithmetic of the network's convolutions and feature layer in training: "f32", "bf16" (f32
    /// master weights and optimiser, f32 heads and loss; see `model::precision`) or "auto" (bf16 on
    /// a CPU with AMX-BF16 / AVX-512 BF16 or on CUDA, else f32).
    pub precision: PrecisionPref,
    /// Seed of the parameter initialisation and of the learner's RNG stream.
    pub seed: u64,
    /// Transitions per minibatch, 1..=256 (`hippo_proto::MAX_BATCH`).
    pub batch_size: u32,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam beta1.
    pub adam_beta1: f64,
    /// Adam beta2.
    pub adam_beta2: f64,
    /// Adam epsilon.
    pub adam_eps: f64,
    /// Global gradient L2-norm clip; <= 0 disables.
    pub max_grad_norm: f64,
    /// PPO clip epsilon of the ratio pi_theta / pi_b.
    pub clip_eps: f64,
    /// Dual-clip bound of the ratio for negative advantages (the truncated importance weight
    /// against stale data, see `loss`); must be > 1 + clip_eps.
    pub ratio_cap: f64,
    /// Value clipping around the behaviour value V_b (value units); <= 0 disables.
    pub value_clip_eps: f64,
    /// Value-loss coefficient c_v.
    pub value_coef: f64,
    /// Entropy-bonus coefficient c_H.
    pub entropy_coef: f64,
    /// Normalise A^RL over the batch's agent steps.
    pub normalize_advantages: bool,
    /// BCS weight alpha in [0, 1] (paper eq. 4).
    pub bcs_alpha: f64,
    /// KL imitation weight lambda (paper eq. 9).
    pub kl_lambda: f64,
    /// sigma_H of the human policy's Gaussian, pre-squash (atanh) units.
    pub human_sigma: f64,
    /// Label smoothing of the human bend distribution, in (0, 1].
    pub bend_smoothing: f64,
    /// Human translations are clamped to +-this before atanh (|a| = 1 has no pre-image).
    pub human_action_clamp: f64,
    /// Floor of omega's denominator sum |A^H| (return units).
    pub omega_eps: f64,
    /// Weight c_aux of the auxiliary axis-offset regression (our addition, not the paper's): a head
    /// on the CNN features regresses where the tip sits in the lumen, seen from the camera
    /// (`StepRecord::axis_offset`, a privileged label the sim knows and the policy never sees), so
    /// that the encoder learns how close the walls are, not only where the lumen ahead is. Measured
    /// in 15-minute learning benches (ARCHITECTURE.md, "Auxiliary axis offset"): 0.25 gave S 0.774
    /// against 0.757 without, within the evaluation's noise; 1.0 broke learning (0/3 on colon 3).
    /// Left off until a gain is shown beyond noise. 0 turns it off.
    pub aux_offset_coef: f64,
    /// Count the translation's log-probability only on agent steps where it acted (sampled bend
    /// "none", no safety override) and the human's translation only on human steps without a bend;
    /// false counts them on every row, as before (for ablations).
    pub mask_unacted_translation: bool,
    /// Demonstration rows appended to every batch from the learner's memory of human steps (`demo`:
    /// kept after the replay has evicted them, drawn uniformly; they count in BCS and KL only),
    /// 0..=256. The replay evicts data past `max_policy_lag`, demonstrations included, so without
    /// them imitation stops with the supervisor. Measured (ARCHITECTURE.md, "Demonstration
    /// memory"): colon 3 S 0.916 and ATE 2.3 mm against 0.757 and 5.2 mm without. 0 turns it off
    /// (the paper's data flow with our lag eviction).
    pub demo_rows: u32,
    /// Human steps the demonstration memory holds (about 49 KB each; the oldest go first).
    pub demo_capacity: u32,
    /// Initial importance-sampling exponent beta_IS sent to the replay server.
    pub beta_is_start: f32,
    /// Updates over which beta_IS is annealed linearly to 1 (used when `beta_is_anneal_s` is 0; 0
    /// here means beta_IS = 1 from the start). Sized to about one run of the default
    /// `launch.duration_s` (~3,300 updates), so the importance-sampling correction is complete by
    /// the run's end rather than at 3 % of the way (the earlier 100,000).
    pub beta_is_anneal_updates: u64,
    /// Seconds of wall time since the learner started over which beta_IS is annealed linearly to 1;
    /// when > 0 it replaces `beta_is_anneal_updates`. The launcher sets it to the run's planned
    /// duration, so beta_IS reaches 1 at the run's end whatever the update rate. A resumed learner
    /// starts the clock again. 0 uses the update count.
    pub beta_is_anneal_s: f64,
    /// Exploration annealing: the translation's pre-squash standard deviation is capped at a bound
    /// that falls from exp(`model.log_std_init`) at the start to this value at the end of the run
    /// (the beta_IS horizon), geometrically. A policy trained with large noise learns to rely on
    /// it: its mean action (the deterministic policy) drifted into the wall and parked there while
    /// the sampled one got through. 0 turns the cap off.
    pub exploration_std_final: f64,
    /// Learning-rate annealing: Adam's step size falls linearly from `lr` at the start to `lr x
    /// lr_final_fraction` at the end of the run (the beta_IS horizon), as PPO baselines anneal it.
    /// In (0, 1]; 1 keeps `lr` constant.
    pub lr_final_fraction: f64,
    /// Broadcast the weights every this many updates (and once at start).
    pub broadcast_every: u64,
    /// Write a checkpoint every this many updates (and on SIGTERM); 0: only on exit.
    pub checkpoint_every: u64,
    /// Checkpoint file (written atomically: `<path>.tmp`, fsync, rename).
    pub checkpoint_path: PathBuf,
    /// Training log, one JSON object per update; appended.
    pub log_path: PathBuf,
    /// How long to wait for the replay server's answer to one sample request, seconds. Must exceed
    /// the replay's `sample_timeout_s` so a `RateLimited` answer arrives before the learner gives
    /// up on it.
    pub sample_timeout_s: f64,
    /// Stop with an error when no batch arrived for this long, seconds; 0 waits forever (logging
    /// and counting every timeout).
    pub give_up_after_s: f64,
    /// A learner that got no batch for this long, seconds, is *starved*: it logs why (the
    /// replay's cause of its latest refusal: chunks dropped as too old, the store emptied by lag
    /// eviction, below its minimum size, the sample ratio, or no answer) every 10 s and shows it
    /// in `hippo_learner_starved{cause}` / `hippo_learner_starved_seconds` and in the next
    /// training-log line (`starved_by`, `starved_s`). 0 turns this off.
    pub starved_after_s: f64,
    /// Stop after this many updates in total (counting those before a resume); 0: no limit.
    pub max_updates: u64,
    /// TCP port of the Prometheus `/metrics` endpoint on `run.metrics_host`; 0 disables it (as in
    /// `[replay]`).
    pub metrics_port: u16,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            model: ModelConfig::default(),
            device: DevicePref::Auto,
            threads: 2,
            precision: PrecisionPref::Auto,
            seed: 0,
            batch_size: 256,
            lr: 3e-4,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-5,
            max_grad_norm: 0.5,
            clip_eps: 0.2,
            ratio_cap: 3.0,
            value_clip_eps: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.01,
            normalize_advantages: true,
            bcs_alpha: 0.5,
            kl_lambda: 0.1,
            human_sigma: 0.3,
            bend_smoothing: 0.1,
            human_action_clamp: 0.995,
            omega_eps: 1e-6,
            aux_offset_coef: 0.0,
            demo_rows: 32,
            demo_capacity: 4096,
            mask_unacted_translation: true,
            beta_is_start: 0.4,
            beta_is_anneal_updates: 3_000,
            beta_is_anneal_s: 0.0,
            exploration_std_final: 0.2,
            lr_final_fraction: 1.0,
            broadcast_every: 1,
            checkpoint_every: 500,
            checkpoint_path: PathBuf::from("runs/learner/checkpoint.hck"),
            log_path: PathBuf::from("runs/learner/train.jsonl"),
            sample_timeout_s: 5.0,
            give_up_after_s: 0.0,
            starved_after_s: 30.0,
            max_updates: 0,
            metrics_port: 9103,
        }
    }
}

impl LearnerConfig {
    /// Range checks serde cannot express.
    pub fn validate(&self) -> Result<(), LearnerConfigError> {
        fn bad<T: ToString>(
            key: &'static str,
            v: T,
            why: &'static str,
        ) -> Result<(), LearnerConfigError> {
            Err(LearnerConfigError {
                key,
                value: v.to_string(),
                why,
            })
        }
        self.model.validate().map_err(|_| LearnerConfigError {
            key: "model",
            value: format!("{:?}", self.model),
            why: "invalid model shape",
        })?;
        if self.batch_size == 0 || self.batch_size as usize > hippo_proto::MAX_BATCH {
            return bad("batch_size", self.batch_size, "must be in 1..=256");
        }
        if self.threads == 0 {
            return bad("threads", self.threads, "must be >= 1");
        }
        if self.demo_rows as usize > hippo_proto::MAX_BATCH {
            return bad("demo_rows", self.demo_rows, "must be in 0..=256");
        }
        if self.demo_rows > 0 && self.demo_capacity == 0 {
            return bad(
                "demo_capacity",
                self.demo_capacity,
                "must be >= 1 when demo_rows > 0",
            );
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr", self.lr, "must be > 0");
        }
        if !(0.0..1.0).contains(&self.adam_beta1) || !(0.0..1.0).contains(&self.adam_beta2) {
            return bad(
                "adam_beta1/adam_beta2",
                self.adam_beta1,
                "must be in [0, 1)",
            );
        }
        if self.adam_eps.is_nan() || self.adam_eps <= 0.0 {
            return bad("adam_eps", self.adam_eps, "must be > 0");
        }
        if !(self.clip_eps > 0.0 && self.clip_eps < 1.0) {
            return bad("clip_eps", self.clip_eps, "must be in (0, 1)");
        }
        if self.ratio_cap.is_nan() || self.ratio_cap <= 1.0 + self.clip_eps {
            return bad("ratio_cap", self.ratio_cap, "must be > 1 + clip_eps");
        }
        for (k, v) in [
            ("value_coef", self.value_coef),
            ("entropy_coef", self.entropy_coef),
            ("kl_lambda", self.kl_lambda),
            ("omega_eps", self.omega_eps),
            ("aux_offset_coef", self.aux_offset_coef),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(k, v, "must be finite and >= 0");
            }
        }
        if !(0.0..=1.0).contains(&self.bcs_alpha) {
            return bad("bcs_alpha", self.bcs_alpha, "must be in [0, 1]");
        }
        if !(self.human_sigma > 0.0 && self.human_sigma.is_finite()) {
            return bad("human_sigma", self.human_sigma, "must be > 0");
        }
        if !(self.bend_smoothing > 0.0 && self.bend_smoothing <= 1.0) {
            return bad("bend_smoothing", self.bend_smoothing, "must be in (0, 1]");
        }
        if !(self.human_action_clamp > 0.0 && self.human_action_clamp < 1.0) {
            return bad(
                "human_action_clamp",
                self.human_action_clamp,
                "must be in (0, 1)",
            );
        }
        if !(0.0..=1.0).contains(&self.beta_is_start) {
            return bad("beta_is_start", self.beta_is_start, "must be in [0, 1]");
        }
        if !(self.beta_is_anneal_s >= 0.0 && self.beta_is_anneal_s.is_finite()) {
            return bad(
                "beta_is_anneal_s",
                self.beta_is_anneal_s,
                "must be finite and >= 0",
            );
        }
        if !(self.lr_final_fraction > 0.0 && self.lr_final_fraction <= 1.0) {
            return bad(
                "lr_final_fraction",
                self.lr_final_fraction,
                "must be in (0, 1]",
            );
        }
        if !(self.exploration_std_final >= 0.0 && self.exploration_std_final.is_finite()) {
            return bad(
                "exploration_std_final",
                self.exploration_std_final,
                "must be finite and >= 0",
            );
        }
        if self.broadcast_every == 0 {
            return bad("broadcast_every", self.broadcast_every, "must be >= 1");
        }
        if !(self.sample_timeout_s > 0.0 && self.sample_timeout_s.is_finite()) {
            return bad("sample_timeout_s", self.sample_timeout_s, "must be > 0");
        }
        if !(self.give_up_after_s >= 0.0 && self.give_up_after_s.is_finite()) {
            return bad("give_up_after_s", self.give_up_after_s, "must be >= 0");
        }
        if !(self.starved_after_s >= 0.0 && self.starved_after_s.is_finite()) {
            return bad("starved_after_s", self.starved_after_s, "must be >= 0");
        }
        Ok(())
    }

    /// Settings each section accepts alone but under which the run cannot make progress,
    /// across `[learner]` and `[algo]` (`--check` runs this, so the launcher refuses them before
    /// a run starts).
    pub fn validate_with(&self, algo: &AlgoConfig) -> Result<(), ConfigError> {
        // Lags count from the published weights, so a broadcast ages every stored transition by
        // `broadcast_every` versions at once: beyond the limit, each broadcast evicts the whole
        // store and every chunk still on its way (acted by the previous weights) arrives too
        // old (issue 13's run, 16 against 8: 9,644 of 9,760 chunks dropped as too old).
        if self.broadcast_every > algo.max_policy_lag {
            return Err(ConfigError::invalid(
                "learner.broadcast_every",
                self.broadcast_every,
                format!(
                    "must be <= algo.max_policy_lag ({}): every broadcast would age all stored data \
                     past the lag limit, so the replay would evict its whole store and drop every \
                     chunk in flight as too old at each broadcast",
                    algo.max_policy_lag
                ),
            ));
        }
        Ok(())
    }

    /// The loss configuration for these settings and the run's switches.
    pub fn loss_config(&self, algo: &AlgoConfig) -> LossConfig {
        LossConfig {
            learner: self.clone(),
            algo: algo.clone(),
        }
    }

    pub fn adam_config(&self) -> AdamConfig {
        AdamConfig {
            lr: self.lr,
            beta1: self.adam_beta1,
            beta2: self.adam_beta2,
            eps: self.adam_eps,
        }
    }

    /// beta_IS after `updates` updates and `elapsed_s` seconds since the learner started: linear
    /// from `beta_is_start` to 1 over `beta_is_anneal_s` seconds when that is > 0, else over
    /// `beta_is_anneal_updates` updates. The caller passes the time so tests need no clock.
    pub fn beta_is(&self, updates: u64, elapsed_s: f64) -> f32 {
        let Some(f) = self.run_fraction(updates, elapsed_s) else {
            return 1.0;
        };
        (self.beta_is_start as f64 + (1.0 - self.beta_is_start as f64) * f) as f32
    }

    /// How far through the planned run the learner is, in [0, 1]: elapsed seconds over
    /// `beta_is_anneal_s` when that is set, else updates over `beta_is_anneal_updates`; `None`
    /// when neither is set (no horizon).
    pub fn run_fraction(&self, updates: u64, elapsed_s: f64) -> Option<f64> {
        let f = if self.beta_is_anneal_s > 0.0 {
            elapsed_s.max(0.0) / self.beta_is_anneal_s
        } else if self.beta_is_anneal_updates > 0 {
            updates as f64 / self.beta_is_anneal_updates as f64
        } else {
            return None;
        };
        Some(f.min(1.0))
    }

    /// Adam's learning rate now: linear from `lr` to `lr x lr_final_fraction` over the run's
    /// horizon (see [`run_fraction`](Self::run_fraction)); `lr` without a horizon.
    pub fn lr_at(&self, updates: u64, elapsed_s: f64) -> f64 {
        match self.run_fraction(updates, elapsed_s) {
            Some(f) => self.lr * (1.0 - (1.0 - self.lr_final_fraction) * f),
            None => self.lr,
        }
    }

    /// The upper bound of the policy's log standard deviation now: from `model.log_std_init`
    /// at the start to ln(`exploration_std_final`) at the end of the run's horizon (see
    /// [`run_fraction`](Self::run_fraction)), linear in log space; `None` when the cap is off
    /// (`exploration_std_final` = 0) or there is no horizon.
    pub fn log_std_cap(&self, updates: u64, elapsed_s: f64) -> Option<f64> {
        if self.exploration_std_final <= 0.0 {
            return None;
        }
        let f = self.run_fraction(updates, elapsed_s)?;
        let start = f64::from(self.model.log_std_init);
        let end = self.exploration_std_final.ln();
        Some(start + (end - start) * f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learning_rate_anneals_linearly_over_the_horizon() {
        let cfg = LearnerConfig {
            lr: 3e-4,
            lr_final_fraction: 0.1,
            beta_is_anneal_s: 900.0,
            ..LearnerConfig::default()
        };
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(cfg.lr_at(0, 0.0), 3e-4));
        // Half way: 3e-4 x (1 - 0.9 x 0.5) = 1.65e-4; at and past the end: 3e-5.
        assert!(close(cfg.lr_at(0, 450.0), 1.65e-4));
        assert!(close(cfg.lr_at(0, 900.0), 3e-5));
        assert!(close(cfg.lr_at(0, 5000.0), 3e-5));
        // By updates when no time horizon is set.
        let by_updates = LearnerConfig {
            beta_is_anneal_s: 0.0,
            beta_is_anneal_updates: 1000,
            ..cfg.clone()
        };
        assert!(close(by_updates.lr_at(250, 1e9), 3e-4 * (1.0 - 0.9 * 0.25)));
        // No horizon, or the default fraction 1: constant.
        let none = LearnerConfig {
            beta_is_anneal_s: 0.0,
            beta_is_anneal_updates: 0,
            ..cfg.clone()
        };
        assert_eq!(none.lr_at(10_000, 1e9), 3e-4);
        assert_eq!(LearnerConfig::default().lr_at(2_000, 0.0), 3e-4);
        // Out of range is refused.
        for bad in [0.0, -0.5, 1.5, f64::NAN] {
            let c = LearnerConfig {
                lr_final_fraction: bad,
                ..LearnerConfig::default()
            };
            assert!(c.validate().is_err(), "{bad}");
        }
    }
}
