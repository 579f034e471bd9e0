//! The learner's state and one update: forward, HI-PPO loss, backward, gradient clipping, Adam,
//! and the new priorities of the batch.

use std::time::Instant;

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::adam::{Adam, AdamConfig};
use crate::batch::{BatchInfo, TrainBatch};
use crate::loss::{LossConfig, LossStats, hi_ppo_loss};
use hippo_model::ModelError;
use hippo_model::to_vec;
use hippo_model::{ModelConfig, PolicyNet, encode_weights};

/// Counters that survive a resume.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Updates applied (every update makes a new version; see `version_offset`).
    pub updates: u64,
    /// The policy version minus `updates`: 0 for the first incarnation; a learner that resumes
    /// (or restarts) where an earlier incarnation may have published more versions continues
    /// above them ([`crate::versions`]), and the offset keeps that jump.
    #[serde(default)]
    pub version_offset: u64,
    /// Replay transitions trained on (kept and dropped; demonstration rows not counted).
    pub samples: u64,
    /// Of those, human-controlled (M_t = 1).
    pub human_samples: u64,
    /// Dropped by the learner for lag > max_policy_lag.
    pub dropped_lag: u64,
    /// Claimed a policy version newer than the learner's (treated as lag 0).
    pub future_version: u64,
    /// Batches that took no step: their loss or gradient was not finite, or every sampled row
    /// was bad (`batch` module docs).
    pub skipped_nonfinite: u64,
    /// Bad sampled rows (a value not finite or beyond `ROW_VALUE_LIMIT`): dropped from their
    /// batch, which trained on the rest.
    #[serde(default)]
    pub dropped_bad: u64,
    /// Demonstration rows trained on ([`crate::demo`]).
    #[serde(default)]
    pub demo_samples: u64,
}

/// Priority constants (shared `[algo]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorityParams {
    pub gap_beta: f32,
    pub epsilon: f32,
}

/// The result of one update.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct UpdateReport {
    #[serde(flatten)]
    pub stats: LossStats,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// rho_i for each sampled item (paper sec. 3.3) from the value head *before* this update; a
    /// bad row gets [`Learner::bad_row_priority`].
    #[serde(skip)]
    pub priorities: Vec<f32>,
    pub lag_mean: f64,
    pub lag_max: u64,
    pub human_fraction: f64,
    /// Smallest prioritized-replay importance weight in the batch: exactly 1 with `algo.per` off
    /// (uniform sampling), below 1 with it on (where the priorities differ).
    pub is_weight_min: f64,
    pub batch: usize,
    /// No step was taken: the parameters were left unchanged and the version did not move. Either
    /// every sampled row was bad (`priorities` then holds the low priority of each, so the replay
    /// stops drawing them), or the loss or the gradient norm was NaN / infinite (`priorities` is
    /// empty: which row caused it is unknown).
    pub skipped: bool,
    /// Where the update's time went (the training log's profile of every update).
    #[serde(flatten)]
    pub phases: UpdatePhases,
}

/// Milliseconds since `since` (the learner's and the trainer's phase timings).
pub(crate) fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

/// Milliseconds in each phase of one [`Learner::update`].
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct UpdatePhases {
    /// The network's forward pass over the batch.
    pub forward_ms: f64,
    /// The HI-PPO loss terms and their statistics.
    pub loss_ms: f64,
    /// Backpropagation.
    pub backward_ms: f64,
    /// Gradient clipping, the Adam step and the priorities.
    pub optimizer_ms: f64,
}

/// Network, optimizer, version and counters.
pub struct Learner {
    net: PolicyNet,
    adam: Adam,
    pub loss_cfg: LossConfig,
    pub max_grad_norm: f64,
    pub counters: Counters,
    /// Learner RNG: seeds libtorch's global generator at start and after a resume, so
    /// libtorch-side randomness (none in the current model, which has no dropout) would replay.
    /// Saved in checkpoints.
    pub rng: ChaCha8Rng,
}

impl Learner {
    /// A fresh learner: parameters from `seed`, version 0.
    pub fn new(
        model: &ModelConfig,
        device: Device,
        seed: u64,
        adam: AdamConfig,
        loss_cfg: LossConfig,
        max_grad_norm: f64,
    ) -> Result<Learner, ModelError> {
        let net = PolicyNet::new(model, device, seed)?;
        let adam = Adam::new(net.sorted_variables(), adam);
        let rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6c65_6172_6e65_7221);
        let l = Learner {
            net,
            adam,
            loss_cfg,
            max_grad_norm,
            counters: Counters::default(),
            rng,
        };
        l.seed_libtorch();
        Ok(l)
    }

    /// Seeds libtorch's global generator from the learner RNG without advancing it (so a resumed
    /// run's stream continues exactly where the checkpoint left it).
    pub fn seed_libtorch(&self) {
        tch::manual_seed(self.rng.clone().next_u64() as i64);
    }

    pub fn net(&self) -> &PolicyNet {
        &self.net
    }

    /// Computes forward and backward passes in `p` from now on; the parameters and the
    /// optimiser state stay f32 (see hippo-model's `precision` module).
    pub fn set_precision(&mut self, p: hippo_model::Precision) {
        self.net.set_precision(p);
    }

    pub fn adam(&self) -> &Adam {
        &self.adam
    }

    pub fn adam_mut(&mut self) -> &mut Adam {
        &mut self.adam
    }

    /// The version of the current weights: one more with every update, never repeated across
    /// incarnations ([`crate::versions`]).
    pub fn version(&self) -> u64 {
        self.counters.updates + self.counters.version_offset
    }

    /// Makes the current weights version `v` (> the current version), the next update v + 1:
    /// a new incarnation's start above every version an earlier one may have published.
    pub fn continue_versions_at(&mut self, v: u64) {
        self.counters.version_offset = v.saturating_sub(self.counters.updates);
    }

    /// The current weights as a broadcast payload.
    pub fn weights_bytes(&self) -> Result<Vec<u8>, tch::TchError> {
        encode_weights(&self.net)
    }

    /// The loss terms of `batch` under the current parameters, without a gradient or a step
    /// (the precision check of `learner-bench` and the tests).
    pub fn evaluate_loss(&self, batch: &TrainBatch) -> Result<LossStats, ModelError> {
        self.net.check_input(&batch.obs, &batch.target)?;
        let _guard = tch::no_grad_guard();
        let out = self.net.forward(&batch.obs, &batch.target);
        Ok(hi_ppo_loss(&out, batch, &self.loss_cfg).stats)
    }

    /// The priority a bad row goes back with: the lowest of the batch's sound rows' new
    /// priorities, or epsilon (the formula's floor) when there is none. Not the top priority
    /// new data gets, which made the replay draw the row into every batch; not below the batch's
    /// own least useful row either, since the store's smallest priority scales every importance
    /// weight ((p_i / p_min)^-beta): a bad row must not shrink them.
    pub fn bad_row_priority(sound: &[f32], prio: PriorityParams) -> f32 {
        sound
            .iter()
            .copied()
            .reduce(f32::min)
            .unwrap_or(prio.epsilon)
    }

    /// One gradient step on `batch`. `info` is the host side of the same batch.
    pub fn update(
        &mut self,
        batch: &TrainBatch,
        info: &BatchInfo,
        prio: PriorityParams,
    ) -> Result<UpdateReport, ModelError> {
        self.net.check_input(&batch.obs, &batch.target)?;
        let bad = info.bad_rows();
        self.counters.dropped_bad += bad as u64;
        if bad > 0 && bad == info.keys.len() {
            // Nothing sound to learn from (demonstration rows alone do not make an update).
            self.counters.skipped_nonfinite += 1;
            return Ok(UpdateReport {
                stats: LossStats {
                    dropped_bad: bad,
                    ..Default::default()
                },
                priorities: vec![Self::bad_row_priority(&[], prio); bad],
                batch: batch.len(),
                skipped: true,
                ..Default::default()
            });
        }
        let mut phases = UpdatePhases::default();
        let t = Instant::now();
        self.adam.zero_grad();
        let out = self.net.forward(&batch.obs, &batch.target);
        phases.forward_ms = ms(t);
        let t = Instant::now();
        let loss = hi_ppo_loss(&out, batch, &self.loss_cfg);
        phases.loss_ms = ms(t);
        let t = Instant::now();
        loss.total.f_backward()?;
        phases.backward_ms = ms(t);
        let t = Instant::now();
        let grad_norm = self.adam.clip_grad_norm(self.max_grad_norm);
        let b = batch.len();
        if !(grad_norm.is_finite() && loss.stats.loss.is_finite()) {
            // One bad batch (or a numerical blow-up) must not poison the weights every actor
            // receives: skip the step, keep the version, and let the caller count it.
            self.adam.zero_grad();
            self.counters.skipped_nonfinite += 1;
            return Ok(UpdateReport {
                stats: loss.stats,
                grad_norm,
                batch: b,
                skipped: true,
                phases,
                ..Default::default()
            });
        }
        // Priorities from the value head that was just evaluated (before the step): the paper's
        // |V_theta(s_i) - V_target| with the learner's current theta.
        let values = to_vec(&out.value)?;
        self.adam.step();

        let mut priorities: Vec<f32> = info
            .prio
            .iter()
            .zip(&values)
            .map(|(p, v)| {
                hippo_replay_client::priority(
                    *v,
                    p.v_target,
                    p.adv_h,
                    p.adv_rl,
                    p.intervened,
                    prio.gap_beta,
                    prio.epsilon,
                )
            })
            .collect();
        if bad > 0 {
            let sound: Vec<f32> = priorities
                .iter()
                .zip(&info.bad)
                .filter(|(_, b)| !**b)
                .map(|(p, _)| *p)
                .collect();
            let low = Self::bad_row_priority(&sound, prio);
            for (p, b) in priorities.iter_mut().zip(&info.bad) {
                if *b {
                    *p = low;
                }
            }
        }
        let lag_max = info.lags.iter().copied().max().unwrap_or(0);
        let is_weight_min = batch.is_weight.min().f_double_value(&[])?;
        // Over the sampled rows: demonstration rows have no lag or key (`BatchInfo::demo`).
        let sampled = info.keys.len();
        let lag_mean = if sampled > 0 {
            info.lags.iter().sum::<u64>() as f64 / sampled as f64
        } else {
            0.0
        };
        self.counters.updates += 1;
        self.counters.samples += sampled as u64;
        self.counters.demo_samples += info.demo as u64;
        self.counters.human_samples += info.human as u64;
        self.counters.dropped_lag += loss.stats.dropped_lag as u64;
        self.counters.future_version += info.future_version as u64;
        Ok(UpdateReport {
            stats: loss.stats,
            grad_norm,
            priorities,
            lag_mean,
            lag_max,
            human_fraction: if sampled > 0 {
                info.human as f64 / sampled as f64
            } else {
                0.0
            },
            is_weight_min,
            batch: b,
            skipped: false,
            phases: UpdatePhases {
                optimizer_ms: ms(t),
                ..phases
            },
        })
    }
}
