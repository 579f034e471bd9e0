//! Evaluation of a policy on one colon with the simulator's metrics (paper Table 2 layout).

use hippo_learner::model::policy::{ObsBatch, Policy};
use hippo_sim::colon::Segment;
use hippo_sim::endoscope::Action;
use hippo_sim::env::{Env, EnvConfig};
use hippo_sim::metrics::EpisodeMetrics;
use serde::Serialize;

use crate::error::ActorError;
use crate::seeds::episode_seed;

/// One evaluated episode.
#[derive(Debug, Clone, Serialize)]
pub struct EvalEpisode {
    pub seed: u64,
    pub return_: f64,
    pub metrics: EpisodeMetrics,
}

/// The whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub colon: String,
    pub policy: &'static str,
    pub episodes: Vec<EvalEpisode>,
}

/// Runs `episodes` greedy episodes (mean translation, most likely bend), no takeovers.
pub fn evaluate(
    policy: &Policy,
    env_cfg: &EnvConfig,
    episodes: u32,
    seed: u64,
) -> Result<EvalReport, ActorError> {
    let mut env = Env::new(env_cfg.clone())?;
    let mut out = Vec::new();
    for k in 0..episodes {
        let s = episode_seed(seed, u32::MAX, 0, k as u64);
        env.reset(s);
        let mut ret = 0.0;
        loop {
            let obs = env.observation();
            let a = policy.act_greedy(&ObsBatch {
                rgb: &obs.rgb,
                target: &[obs.target],
            })?;
            let action = Action {
                translation: a.action[0],
                bend: a.bend[0],
            };
            let step = env.step(&action, false)?;
            ret += step.reward as f64;
            if step.terminated || step.truncated {
                let metrics = step.episode.unwrap_or_else(|| env.episode_metrics());
                out.push(EvalEpisode {
                    seed: s,
                    return_: ret,
                    metrics,
                });
                break;
            }
        }
    }
    Ok(EvalReport {
        colon: format!("{:?}", env_cfg.colon),
        policy: "greedy",
        episodes: out,
    })
}

/// The per-segment table: ATE mean (std) in mm, Security, Jerk in mm/s^3, collisions, over all
/// episodes (segment figures averaged over the episodes that visited the segment).
pub fn table(report: &EvalReport) -> String {
    let mut s = format!(
        "{:<11} {:>8} {:>16} {:>9} {:>12} {:>10}\n",
        "segment", "episodes", "ATE mm (std)", "S", "Jerk mm/s^3", "collisions"
    );
    let rows = Segment::ALL
        .iter()
        .enumerate()
        .map(|(k, seg)| (format!("{seg:?}"), Some(k)));
    for (name, idx) in rows.chain(std::iter::once(("total".to_string(), None))) {
        let ms: Vec<_> = report
            .episodes
            .iter()
            .map(|e| match idx {
                Some(k) => e.metrics.per_segment[k],
                None => e.metrics.total,
            })
            .filter(|m| m.steps > 0)
            .collect();
        if ms.is_empty() {
            s.push_str(&format!("{name:<11} {:>8}\n", 0));
            continue;
        }
        let n = ms.len() as f64;
        let mean = |f: &dyn Fn(&hippo_sim::metrics::SegmentMetrics) -> f64| {
            ms.iter().map(f).sum::<f64>() / n
        };
        s.push_str(&format!(
            "{name:<11} {:>8} {:>8.2} ({:>5.2}) {:>9.3} {:>12.2} {:>10.1}\n",
            ms.len(),
            mean(&|m| m.ate_m * 1e3),
            mean(&|m| m.ate_std_m * 1e3),
            mean(&|m| m.security),
            mean(&|m| m.jerk_m_per_s3 * 1e3),
            mean(&|m| m.collisions as f64),
        ));
    }
    let ok = report.episodes.iter().filter(|e| e.metrics.success).count();
    let prog = report
        .episodes
        .iter()
        .map(|e| e.metrics.progress)
        .sum::<f64>()
        / report.episodes.len().max(1) as f64;
    s.push_str(&format!(
        "success {ok}/{} episodes, mean progress {:.1}%\n",
        report.episodes.len(),
        100.0 * prog
    ));
    s
}
