//! `[actor]`: the actor process's own settings.

use serde::{Deserialize, Serialize};

use hippo_model::PrecisionPref;
use hippo_proto::config::ConfigError;

/// The `[actor]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ActorConfig {
    /// Environments stepped in lock-step by one actor (one batched forward pass per step).
    pub envs: u32,
    /// libtorch intra-op threads for inference.
    pub torch_threads: u32,
    /// rayon threads stepping the envs; actors are already one process per core.
    pub sim_threads: u32,
    /// Arithmetic of inference (acting, the evaluator, `--eval`): "f32", "bf16" or "auto" (bf16 on
    /// a CPU with AMX-BF16 / AVX-512 BF16, else f32), as `learner.precision`.
    pub precision: PrecisionPref,
    /// Chunks an actor keeps while the replay server cannot take them; when full, the actor stops
    /// stepping and waits (nothing is dropped). Small on purpose: a deep queue only ages the data
    /// past the learner's lag limit (with 8, and 8 more in the transport's buffer, two actors'
    /// queues held more than 8 updates' worth of data and most of it arrived too old).
    pub send_buffer_chunks: u32,
    /// How long one send may block on back-pressure before the actor goes on stepping, ms.
    pub send_deadline_ms: u64,
    /// How long a starting actor waits for the learner's first weights, s.
    pub first_weights_timeout_s: f64,
    /// Base seed; env i of actor a resets with seeds derived from (seed, a, i, episode).
    pub seed: u64,
    /// Close a chunk whenever a new policy version arrives, so one chunk has one version (the old
    /// behaviour, for ablations: chunks then shrink to about 64 / envs-in-the-run steps). Without
    /// it chunks span versions and every step records its own.
    pub cut_chunks_at_version_change: bool,
    /// After a person at the console releases every key, they keep the env this long (the tip
    /// holds still, M_t = 1) before the policy is back, s; a key pressed again within it goes on
    /// without a hand-back.
    pub person_grace_s: f64,
    /// A held key whose commands stop coming for this long (the console died) hands the env back
    /// to the policy at once, s. The console repeats a held key's command far more often.
    pub person_lapse_s: f64,
    /// An env's frames go to the console this long after its last watch heartbeat, s; the console
    /// repeats the heartbeat while anyone watches, so frames stop soon after nobody does.
    pub watch_lapse_s: f64,
    /// Save a person's takeovers as a demonstration file in the run folder (`demo-actor<i>.hdemo`).
    pub record_demos: bool,
    /// Replay this demonstration file as the intervention source: its takeovers are executed at
    /// the same steps of every episode (before the scripted supervisor, after a person). "off":
    /// none.
    #[schemars(with = "Option<String>")]
    #[serde(with = "hippo_proto::config::off")]
    pub demo_source: Option<std::path::PathBuf>,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            envs: 4,
            torch_threads: 1,
            sim_threads: 1,
            precision: PrecisionPref::Auto,
            send_buffer_chunks: 2,
            send_deadline_ms: 200,
            first_weights_timeout_s: 300.0,
            seed: 1,
            cut_chunks_at_version_change: false,
            person_grace_s: 0.3,
            person_lapse_s: 1.0,
            watch_lapse_s: 2.0,
            record_demos: true,
            demo_source: None,
        }
    }
}

impl ActorConfig {
    /// The arithmetic of inference on the actors' device (the CPU): `precision` resolved.
    pub fn inference_precision(&self) -> hippo_model::Precision {
        self.precision.resolve(tch::Device::Cpu)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, v: String, why: &str| Err(ConfigError::invalid(key, v, why));
        if self.envs == 0 || self.envs > 64 {
            return bad("actor.envs", self.envs.to_string(), "must be 1..=64");
        }
        if self.torch_threads == 0 || self.sim_threads == 0 {
            return bad(
                "actor.torch_threads",
                self.torch_threads.to_string(),
                "threads must be >= 1",
            );
        }
        if self.send_buffer_chunks == 0 {
            return bad("actor.send_buffer_chunks", "0".into(), "must be >= 1");
        }
        if self.first_weights_timeout_s.is_nan() || self.first_weights_timeout_s <= 0.0 {
            return bad(
                "actor.first_weights_timeout_s",
                self.first_weights_timeout_s.to_string(),
                "must be > 0",
            );
        }
        for (key, v) in [
            ("actor.person_grace_s", self.person_grace_s),
            ("actor.person_lapse_s", self.person_lapse_s),
            ("actor.watch_lapse_s", self.watch_lapse_s),
        ] {
            if !(v.is_finite() && (0.0..=60.0).contains(&v)) {
                return bad(key, v.to_string(), "must be within 0..=60 s");
            }
        }
        if self.person_lapse_s < 0.05 {
            return bad(
                "actor.person_lapse_s",
                self.person_lapse_s.to_string(),
                "must be >= 0.05 s (the console repeats a held key every 50 ms)",
            );
        }
        Ok(())
    }
}

/// Refuses `[sim]` reward settings under which one step could pay more than the wire carries
/// (`hippo_proto::MAX_ABS_REWARD`): the replay would refuse every chunk holding such a step, so
/// the run would lose the very steps the weights were raised for. Checked here, where both the
/// simulator's settings and the wire's bound are known (`hippo-sim` knows nothing of the wire).
pub fn check_reward_bound(reward: &hippo_sim::reward::RewardConfig) -> Result<(), ConfigError> {
    let bound = reward.max_abs_step_reward();
    if bound.is_nan() || bound > f64::from(hippo_proto::MAX_ABS_REWARD) {
        return Err(ConfigError::invalid(
            "sim.reward",
            format!("{bound}"),
            format!(
                "one step could pay |reward| up to {bound} (the sum of the terms' magnitudes), \
                 beyond the wire's limit of {}",
                hippo_proto::MAX_ABS_REWARD
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hippo_sim::reward::RewardConfig;

    #[test]
    fn reward_settings_beyond_the_wire_bound_are_refused() {
        let ok = RewardConfig::default();
        // The defaults: at most 2.41 (dense) + 10 + 600 + 2 + 0.5 per step.
        assert!((ok.max_abs_step_reward() - 614.9).abs() < 0.1);
        assert!(check_reward_bound(&ok).is_ok());
        for bad in [
            RewardConfig {
                progress_reward_total: 2e4,
                ..ok.clone()
            },
            RewardConfig {
                goal_reward: 9_990.0,
                ..ok.clone()
            },
            RewardConfig {
                d_max_px: 1e-3,
                ..ok.clone()
            },
        ] {
            let e = check_reward_bound(&bad).unwrap_err().to_string();
            assert!(e.contains("sim.reward"), "{e}");
        }
        // The paper's reward pays neither progress nor wall terms, whatever their weights.
        let paper = RewardConfig {
            paper: true,
            progress_reward_total: 2e4,
            ..ok
        };
        assert!(check_reward_bound(&paper).is_ok());
    }
}
