//! Evaluation of the policy alone (no supervisor, no takeovers) on one colon with the
//! simulator's metrics (paper Table 2 layout).
//!
//! Three ways to turn the policy into actions ([`EvalMode`]):
//! - `deterministic` (the default): tanh(mean) and the bend by error diffusion over the bend
//!   probabilities (`hippo_model::DriveState`). No noise, and the tip translates as often as
//!   under the sampled policy, so it measures the policy that was trained.
//! - `sampled`: [`Policy::act`], the training actors' stochastic policy, with the policy's own
//!   seeded RNG (reproducible for a seed).
//! - `argmax`: [`Policy::act_greedy`], tanh(mean) and the most likely bend. Bends are
//!   mode-exclusive with translation, so once a real bend is the most likely code this tip never
//!   moves forward: kept for comparison with older reports.
//!
//! Every mode uses the same episode seeds (start poses), so reports of different modes compare
//! the same episodes.

use std::fmt;
use std::str::FromStr;

use hippo_model::DriveState;
use hippo_model::{ObsBatch, Policy};
use hippo_sim::endoscope::Action;
use hippo_sim::env::{Env, EnvConfig};
use hippo_sim::metrics::{EpisodeMetrics, MetricsSummary};
use hippo_sim::segment_table::segment_table;
use serde::{Deserialize, Serialize};

use crate::error::ActorError;
use crate::seeds::episode_seed;

/// How evaluation turns the policy's output into an action (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EvalMode {
    /// tanh(mean), bend by error diffusion. Default.
    #[default]
    Deterministic,
    /// The stochastic training policy with a seeded RNG.
    Sampled,
    /// tanh(mean), the most likely bend (the old greedy evaluation).
    Argmax,
}

impl EvalMode {
    pub fn name(self) -> &'static str {
        match self {
            EvalMode::Deterministic => "deterministic",
            EvalMode::Sampled => "sampled",
            EvalMode::Argmax => "argmax",
        }
    }
}

impl fmt::Display for EvalMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for EvalMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "deterministic" => Ok(EvalMode::Deterministic),
            "sampled" => Ok(EvalMode::Sampled),
            "argmax" => Ok(EvalMode::Argmax),
            other => Err(format!(
                "unknown evaluation mode {other:?} (deterministic, sampled, argmax)"
            )),
        }
    }
}

/// One evaluated episode.
#[derive(Debug, Clone, Serialize)]
pub struct EvalEpisode {
    pub seed: u64,
    pub return_: f64,
    pub metrics: EpisodeMetrics,
}

/// One mode's evaluation on one colon.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub colon: String,
    pub mode: EvalMode,
    pub episodes: Vec<EvalEpisode>,
    pub summary: MetricsSummary,
    /// A stop request (SIGTERM) ended the evaluation before all episodes ran.
    pub stopped: bool,
}

/// What `hippo-actor --eval --report PATH` writes: every mode that ran, in order (one for a
/// single mode, deterministic then sampled for `--eval-mode both`).
#[derive(Debug, Clone, Serialize)]
pub struct EvalFile {
    pub checkpoint: String,
    /// Colon name (`1`, `2`, `3` or a bundled real colon's).
    pub colon: String,
    pub reports: Vec<EvalReport>,
}

/// Runs one episode of the policy alone from reset seed `seed`. `stop` is polled every few
/// steps; `Ok(None)` when it asked to stop before the episode ended.
pub fn run_episode(
    env: &mut Env,
    policy: &mut Policy,
    mode: EvalMode,
    seed: u64,
    stop: &dyn Fn() -> bool,
) -> Result<Option<EvalEpisode>, ActorError> {
    // Every 32 steps (3.2 s of simulated time, well under a second of wall time) is prompt
    // enough for a stop.
    const STOP_POLL_STEPS: u64 = 32;
    env.reset(seed);
    let mut drive = [DriveState::default()];
    let mut ret = 0.0;
    let mut steps: u64 = 0;
    loop {
        if steps.is_multiple_of(STOP_POLL_STEPS) && stop() {
            return Ok(None);
        }
        let obs = env.observation();
        let batch = ObsBatch {
            rgb: &obs.rgb,
            target: &[obs.target],
        };
        let a = match mode {
            EvalMode::Deterministic => policy.act_deterministic(&batch, &mut drive)?,
            EvalMode::Sampled => policy.act(&batch)?,
            EvalMode::Argmax => policy.act_greedy(&batch)?,
        };
        let action = Action {
            translation: a.action[0],
            bend: a.bend[0],
        };
        let step = env.step(&action, false)?;
        steps += 1;
        ret += step.reward as f64;
        if step.terminated || step.truncated {
            let metrics = match &step.episode {
                Some(m) => *m,
                None => env.episode_metrics(),
            };
            return Ok(Some(EvalEpisode {
                seed,
                return_: ret,
                metrics,
            }));
        }
    }
}

/// The reset seed of evaluation episode `k` (the same for every mode and every round).
pub fn eval_seed(base: u64, k: u32) -> u64 {
    episode_seed(base, u32::MAX, 0, k as u64)
}

/// Runs `episodes` episodes of the policy alone in `env` (whose colon is named `colon`).
pub fn evaluate_in(
    env: &mut Env,
    colon: &str,
    policy: &mut Policy,
    episodes: u32,
    seed: u64,
    mode: EvalMode,
    stop: &dyn Fn() -> bool,
) -> Result<EvalReport, ActorError> {
    let mut out = Vec::new();
    let mut stopped = false;
    for k in 0..episodes {
        match run_episode(env, policy, mode, eval_seed(seed, k), stop)? {
            Some(e) => out.push(e),
            None => {
                stopped = true;
                break;
            }
        }
    }
    Ok(EvalReport {
        colon: colon.to_string(),
        mode,
        summary: MetricsSummary::of(out.iter().map(|e| &e.metrics)),
        episodes: out,
        stopped,
    })
}

/// Runs `episodes` episodes on the colon of `env_cfg`, never stopping early.
pub fn evaluate(
    policy: &mut Policy,
    env_cfg: &EnvConfig,
    episodes: u32,
    seed: u64,
    mode: EvalMode,
) -> Result<EvalReport, ActorError> {
    let mut env = Env::new(env_cfg.clone())?;
    let colon = env_cfg
        .colon
        .short_name()
        .unwrap_or_else(|| format!("{:?}", env_cfg.colon));
    evaluate_in(&mut env, &colon, policy, episodes, seed, mode, &|| false)
}

/// The per-segment table (`hippo_sim::segment_table`) over all episodes, then the summary line.
pub fn table(report: &EvalReport) -> String {
    let episodes: Vec<_> = report.episodes.iter().map(|e| &e.metrics).collect();
    let mut s = segment_table(&episodes);
    let m = &report.summary;
    s.push_str(&format!(
        "{} policy alone: success {}/{} episodes ({:.0}%), mean progress {:.1}%, ATE {:.2} mm, S {:.3}, Jerk {:.2} mm/s^3, {} collisions\n",
        report.mode,
        m.successes,
        m.episodes,
        100.0 * m.success_rate,
        100.0 * m.mean_progress,
        m.mean_ate_mm,
        m.mean_security,
        m.mean_jerk_mm_s3,
        m.collisions,
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use hippo_sim::metrics::SegmentMetrics;

    fn ep(success: bool, progress: f64, ate_m: f64, security: f64, collisions: u32) -> EvalEpisode {
        let total = SegmentMetrics {
            steps: 10,
            ate_m,
            security,
            jerk_m_per_s3: 0.002,
            collisions,
            ..Default::default()
        };
        EvalEpisode {
            seed: 0,
            return_: 0.0,
            metrics: EpisodeMetrics {
                total,
                per_segment: Default::default(),
                success,
                progress,
                length_steps: 100,
            },
        }
    }

    #[test]
    fn summary_averages_hand_values() {
        let eps = [
            ep(true, 1.0, 0.002, 0.9, 1),
            ep(false, 0.5, 0.004, 0.5, 3),
            ep(false, 0.0, 0.003, 0.7, 0),
            ep(true, 0.9, 0.003, 0.8, 0),
        ];
        let s = MetricsSummary::of(eps.iter().map(|e| &e.metrics));
        assert_eq!((s.episodes, s.successes, s.collisions), (4, 2, 4));
        assert_eq!(s.success_rate, 0.5);
        assert!((s.mean_progress - 0.6).abs() < 1e-12);
        assert!((s.mean_ate_mm - 3.0).abs() < 1e-12);
        assert!((s.mean_security - 0.725).abs() < 1e-12);
        assert!((s.mean_jerk_mm_s3 - 2.0).abs() < 1e-12);
        assert_eq!(s.mean_length_steps, 100.0);
        assert_eq!(MetricsSummary::of([]), MetricsSummary::default());
    }

    #[test]
    fn modes_parse_and_print() {
        for m in [EvalMode::Deterministic, EvalMode::Sampled, EvalMode::Argmax] {
            assert_eq!(m.name().parse::<EvalMode>(), Ok(m));
        }
        assert!("greedy".parse::<EvalMode>().is_err());
        assert_eq!(EvalMode::default(), EvalMode::Deterministic);
        assert_eq!(
            serde_json::to_string(&EvalMode::Sampled).unwrap(),
            "\"sampled\""
        );
    }
}
