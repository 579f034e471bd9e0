//! The learning bench (`--learning-bench`): does the policy learn to drive alone?
//!
//! The run trains as configured; afterwards the final checkpoint is evaluated with the policy
//! alone (no supervisor) on colon 1 (training) and colon 3 (test), deterministic and sampled
//! ([`plan::eval_args`](crate::plan::eval_args) with mode `both`). This module turns those
//! reports, the counter snapshots the launcher scraped during the run, and the actors' episode
//! logs into one JSON object (the bench's last stdout line and `learning_bench.json`).
//!
//! Every figure here is plain arithmetic on given inputs, so it is tested with hand values.

use std::collections::BTreeMap;

use hippo_sim::metrics::MetricsSummary;
use serde::Deserialize;
use serde_json::{Value, json};
use thiserror::Error;

use crate::progress::Snapshot;

/// Length of the first and last windows of the would-intervene fraction, s.
pub const EDGE_WINDOW_S: f64 = 60.0;

#[derive(Debug, Error)]
pub enum BenchError {
    #[error("evaluation report: {0}")]
    Report(#[from] serde_json::Error),
}

/// Counters at one moment of the run (one per progress scrape, plus the start and the end).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SeriesPoint {
    /// Seconds since the run started.
    pub t_s: f64,
    pub env_steps: f64,
    pub would_intervene_steps: f64,
    pub intervention_steps: f64,
    /// The learner's policy version.
    pub version: f64,
}

impl SeriesPoint {
    pub fn of(t_s: f64, s: &Snapshot) -> SeriesPoint {
        SeriesPoint {
            t_s,
            env_steps: s.env_steps,
            would_intervene_steps: s.would_intervene_steps,
            intervention_steps: s.intervention_steps,
            version: s.version,
        }
    }
}

/// The point nearest in time to `t_s` (the earlier one on a tie).
pub fn nearest(series: &[SeriesPoint], t_s: f64) -> Option<&SeriesPoint> {
    series
        .iter()
        .fold(None, |best: Option<&SeriesPoint>, p| match best {
            Some(b) if (b.t_s - t_s).abs() <= (p.t_s - t_s).abs() => Some(b),
            _ => Some(p),
        })
}

/// delta would-intervene steps / delta env steps between the points nearest to `from_s` and
/// `to_s`; `None` when they are one point or no env step lies between them (no figure is
/// better than a 0 that reads as "needs no help"). Counter resets (a restarted actor) can make
/// a delta negative; the fraction is then clamped to [0, 1].
pub fn would_intervene_fraction(series: &[SeriesPoint], from_s: f64, to_s: f64) -> Option<f64> {
    let a = nearest(series, from_s)?;
    let b = nearest(series, to_s)?;
    let steps = b.env_steps - a.env_steps;
    if b.t_s <= a.t_s || steps <= 0.0 {
        return None;
    }
    Some(((b.would_intervene_steps - a.would_intervene_steps) / steps).clamp(0.0, 1.0))
}

/// The fractions over the first and the last [`EDGE_WINDOW_S`] of a run that ended at `end_s`.
pub fn edge_fractions(series: &[SeriesPoint], end_s: f64) -> (Option<f64>, Option<f64>) {
    (
        would_intervene_fraction(series, 0.0, EDGE_WINDOW_S),
        would_intervene_fraction(series, end_s - EDGE_WINDOW_S, end_s),
    )
}

/// The learner's version at about `t_s` (the scrape nearest to it).
pub fn version_at(series: &[SeriesPoint], t_s: f64) -> Option<f64> {
    nearest(series, t_s).map(|p| p.version)
}

/// Training episodes (assisted or not) of the last quarter of the run, from the actors' episode
/// logs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainingTail {
    /// Episodes count when their `policy_version` is at least this: the learner's version at
    /// 3/4 of the run (episode lines carry no clock; a version is the update count, so it
    /// stands for the time it was published).
    pub from_version: f64,
    pub episodes: u64,
    pub unassisted_episodes: u64,
    pub unassisted_successes: u64,
    /// Sum of the unassisted episodes' progress (divide by `unassisted_episodes`).
    pub unassisted_progress_sum: f64,
    /// Lines that were not an episode record (skipped).
    pub bad_lines: u64,
}

impl TrainingTail {
    pub fn unassisted_success_rate(&self) -> Option<f64> {
        (self.unassisted_episodes > 0)
            .then(|| self.unassisted_successes as f64 / self.unassisted_episodes as f64)
    }
    pub fn unassisted_mean_progress(&self) -> Option<f64> {
        (self.unassisted_episodes > 0)
            .then(|| self.unassisted_progress_sum / self.unassisted_episodes as f64)
    }
}

#[derive(Deserialize)]
struct EpisodeLine {
    policy_version: f64,
    success: bool,
    progress: f64,
    intervention_steps: u64,
}

/// Counts the episode lines whose policy version is at least `from_version`. An episode is
/// unassisted when it had no intervention step.
pub fn training_tail<'a>(lines: impl Iterator<Item = &'a str>, from_version: f64) -> TrainingTail {
    let mut t = TrainingTail {
        from_version,
        ..Default::default()
    };
    for l in lines.filter(|l| !l.trim().is_empty()) {
        let Ok(e) = serde_json::from_str::<EpisodeLine>(l) else {
            t.bad_lines += 1;
            continue;
        };
        if e.policy_version < from_version {
            continue;
        }
        t.episodes += 1;
        if e.intervention_steps == 0 {
            t.unassisted_episodes += 1;
            t.unassisted_progress_sum += e.progress;
            if e.success {
                t.unassisted_successes += 1;
            }
        }
    }
    t
}

#[derive(Deserialize)]
struct ReportFile {
    reports: Vec<ReportEntry>,
}

#[derive(Deserialize)]
struct ReportEntry {
    mode: String,
    summary: MetricsSummary,
}

/// The summaries of an evaluation file, by mode name.
pub fn read_eval_file(text: &str) -> Result<BTreeMap<String, MetricsSummary>, BenchError> {
    let f: ReportFile = serde_json::from_str(text)?;
    Ok(f.reports.into_iter().map(|r| (r.mode, r.summary)).collect())
}

/// Everything the bench's JSON is made of.
#[derive(Debug, Clone, Default)]
pub struct LearningInputs {
    pub wall_s: f64,
    pub end: Snapshot,
    pub series: Vec<SeriesPoint>,
    /// Colon preset id -> (mode -> summary) of the final checkpoint's evaluation.
    pub eval: BTreeMap<u8, BTreeMap<String, MetricsSummary>>,
    pub bench_episodes: u32,
    pub tail: TrainingTail,
}

fn opt(x: Option<f64>) -> Value {
    x.map_or(Value::Null, |v| json!(v))
}

/// The bench's JSON object (see README, Benchmarks). Deterministic-mode figures have no prefix
/// (`eval_success_colon1`), sampled ones `eval_sampled_`; a missing report gives nulls.
pub fn learning_json(i: &LearningInputs) -> Value {
    let e = &i.end;
    let (first, last) = edge_fractions(&i.series, i.wall_s);
    let mut v = json!({
        "wall_s": i.wall_s,
        "env_steps": e.env_steps,
        "updates": e.updates,
        "final_policy_version": e.version,
        "bench_episodes": i.bench_episodes,
        "episodes": e.episodes,
        "episodes_reached_cecum_incl_assisted": e.successes,
        "unassisted_episodes": e.unassisted_episodes,
        "unassisted_successes": e.unassisted_successes,
        "intervention_fraction": e.intervention_fraction(),
        "would_intervene_fraction": e.would_intervene_fraction(),
        "would_intervene_fraction_first_60s": opt(first),
        "would_intervene_fraction_last_60s": opt(last),
        "train_last_quarter_from_version": i.tail.from_version,
        "train_last_quarter_episodes": i.tail.episodes,
        "train_last_quarter_unassisted_episodes": i.tail.unassisted_episodes,
        "train_last_quarter_unassisted_successes": i.tail.unassisted_successes,
        "train_last_quarter_unassisted_success_rate": opt(i.tail.unassisted_success_rate()),
        "train_last_quarter_unassisted_mean_progress": opt(i.tail.unassisted_mean_progress()),
    });
    if let Value::Object(map) = &mut v {
        for colon in [1u8, 3] {
            for (mode, prefix) in [("deterministic", "eval_"), ("sampled", "eval_sampled_")] {
                let s = i.eval.get(&colon).and_then(|m| m.get(mode));
                let fields: [(&str, Option<f64>); 4] = [
                    ("success", s.map(|s| s.success_rate)),
                    ("progress", s.map(|s| s.mean_progress)),
                    ("ate_mm", s.map(|s| s.mean_ate_mm)),
                    ("security", s.map(|s| s.mean_security)),
                ];
                for (name, x) in fields {
                    map.insert(format!("{prefix}{name}_colon{colon}"), opt(x));
                }
            }
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(t_s: f64, env_steps: f64, would: f64, version: f64) -> SeriesPoint {
        SeriesPoint {
            t_s,
            env_steps,
            would_intervene_steps: would,
            intervention_steps: 0.0,
            version,
        }
    }

    /// Scrapes every 10 s (a little late each time) of a 120 s run.
    fn series() -> Vec<SeriesPoint> {
        vec![
            p(0.0, 0.0, 0.0, 0.0),
            p(10.1, 0.0, 0.0, 0.0),
            p(20.1, 100.0, 80.0, 1.0),
            p(30.1, 300.0, 200.0, 3.0),
            p(40.2, 500.0, 300.0, 5.0),
            p(50.2, 700.0, 400.0, 7.0),
            p(60.2, 900.0, 500.0, 9.0),
            p(70.2, 1100.0, 560.0, 11.0),
            p(80.3, 1300.0, 620.0, 13.0),
            p(90.3, 1500.0, 660.0, 15.0),
            p(100.3, 1700.0, 700.0, 17.0),
            p(110.3, 1900.0, 720.0, 19.0),
            p(120.4, 2100.0, 740.0, 21.0),
        ]
    }

    #[test]
    fn would_intervene_windows_by_hand() {
        let s = series();
        // First 60 s: points 0.0 and 60.2: 500 / 900.
        // Last 60 s of a run that ended at 120.4: 60.4 -> point 60.2, 120.4 -> point 120.4:
        // (740 - 500) / (2100 - 900) = 240 / 1200 = 0.2.
        let (first, last) = edge_fractions(&s, 120.4);
        assert!((first.unwrap() - 500.0 / 900.0).abs() < 1e-12);
        assert!((last.unwrap() - 0.2).abs() < 1e-12);
        // A run shorter than the window: both windows are the whole run.
        let short = &s[..4];
        let (f, l) = edge_fractions(short, 30.1);
        assert_eq!(f, Some(200.0 / 300.0));
        assert_eq!(l, Some(200.0 / 300.0));
        // No steps in the window: no figure.
        assert_eq!(would_intervene_fraction(&s, 0.0, 10.0), None);
        assert_eq!(would_intervene_fraction(&[], 0.0, 60.0), None);
        assert_eq!(would_intervene_fraction(&s[..1], 0.0, 60.0), None);
        // The learner's version at 3/4 of the run: 90.3 s is nearest to 90.3.
        assert_eq!(version_at(&s, 0.75 * 120.4), Some(15.0));
    }

    #[test]
    fn nearest_prefers_the_earlier_point_on_a_tie() {
        let s = [p(0.0, 0.0, 0.0, 0.0), p(10.0, 1.0, 0.0, 0.0)];
        assert_eq!(nearest(&s, 5.0).unwrap().t_s, 0.0);
        assert_eq!(nearest(&s, 5.1).unwrap().t_s, 10.0);
        assert_eq!(nearest(&s, -3.0).unwrap().t_s, 0.0);
    }

    #[test]
    fn training_tail_counts_unassisted_episodes_of_recent_versions() {
        let lines = [
            r#"{"policy_version": 3, "success": true, "progress": 1.0, "intervention_steps": 0}"#,
            r#"{"policy_version": 15, "success": true, "progress": 1.0, "intervention_steps": 0}"#,
            r#"{"policy_version": 16, "success": false, "progress": 0.5, "intervention_steps": 0}"#,
            r#"{"policy_version": 17, "success": true, "progress": 1.0, "intervention_steps": 12}"#,
            r#"{"policy_version": 20, "success": false, "progress": 0.25, "intervention_steps": 0, "assisted": false}"#,
            "",
            "not json",
        ];
        let t = training_tail(lines.iter().copied(), 15.0);
        assert_eq!(t.episodes, 4);
        assert_eq!(t.unassisted_episodes, 3);
        assert_eq!(t.unassisted_successes, 1);
        assert_eq!(t.bad_lines, 1);
        assert_eq!(t.unassisted_success_rate(), Some(1.0 / 3.0));
        assert_eq!(t.unassisted_mean_progress(), Some(1.75 / 3.0));
        assert_eq!(
            training_tail([].into_iter(), 0.0).unassisted_success_rate(),
            None
        );
    }

    fn report(det: (f64, f64, f64, f64), sam: (f64, f64, f64, f64)) -> String {
        let one = |mode: &str, (s, pr, a, sec): (f64, f64, f64, f64)| {
            json!({"colon": "Preset { id: 1 }", "mode": mode, "episodes": [], "stopped": false,
                   "summary": {"episodes": 3, "successes": (s * 3.0).round() as u32,
                               "success_rate": s, "mean_progress": pr, "mean_ate_mm": a,
                               "mean_security": sec, "mean_jerk_mm_s3": 1.0, "collisions": 0,
                               "mean_length_steps": 10.0}})
        };
        json!({"checkpoint": "c", "colon": 1,
               "reports": [one("deterministic", det), one("sampled", sam)]})
        .to_string()
    }

    #[test]
    fn assembles_the_bench_json_from_reports_and_snapshots() {
        let c1 =
            read_eval_file(&report((1.0 / 3.0, 0.5, 2.0, 0.9), (0.0, 0.25, 3.0, 0.8))).unwrap();
        assert_eq!(c1["deterministic"].episodes, 3);
        let c3 = read_eval_file(&report((0.0, 0.125, 4.0, 0.7), (0.0, 0.0625, 5.0, 0.6))).unwrap();
        let end = Snapshot {
            env_steps: 2100.0,
            episodes: 10.0,
            successes: 6.0,
            unassisted_episodes: 4.0,
            unassisted_successes: 1.0,
            intervention_steps: 525.0,
            would_intervene_steps: 740.0,
            version: 21.0,
            ..Default::default()
        };
        let inputs = LearningInputs {
            wall_s: 120.4,
            end,
            series: series(),
            eval: [(1u8, c1), (3u8, c3)].into_iter().collect(),
            bench_episodes: 3,
            tail: TrainingTail {
                from_version: 15.0,
                episodes: 4,
                unassisted_episodes: 2,
                unassisted_successes: 1,
                unassisted_progress_sum: 1.5,
                bad_lines: 0,
            },
        };
        let v = learning_json(&inputs);
        assert_eq!(v["wall_s"], 120.4);
        assert_eq!(v["env_steps"], 2100.0);
        assert_eq!(v["eval_success_colon1"], 1.0 / 3.0);
        assert_eq!(v["eval_progress_colon1"], 0.5);
        assert_eq!(v["eval_ate_mm_colon1"], 2.0);
        assert_eq!(v["eval_security_colon1"], 0.9);
        assert_eq!(v["eval_progress_colon3"], 0.125);
        assert_eq!(v["eval_sampled_progress_colon1"], 0.25);
        assert_eq!(v["eval_sampled_ate_mm_colon3"], 5.0);
        assert_eq!(v["eval_sampled_security_colon3"], 0.6);
        assert_eq!(v["intervention_fraction"], 0.25);
        assert_eq!(v["unassisted_episodes"], 4.0);
        assert_eq!(v["unassisted_successes"], 1.0);
        assert_eq!(v["would_intervene_fraction_last_60s"], 0.2);
        assert_eq!(v["train_last_quarter_unassisted_success_rate"], 0.5);
        assert_eq!(v["train_last_quarter_unassisted_mean_progress"], 0.75);
        // A colon without a report gives nulls, not zeros.
        let partial = LearningInputs {
            eval: BTreeMap::new(),
            ..inputs
        };
        let v = learning_json(&partial);
        assert!(v["eval_success_colon3"].is_null());
        assert!(v["eval_sampled_progress_colon1"].is_null());
    }

    #[test]
    fn reads_what_the_actor_writes_and_refuses_garbage() {
        assert!(read_eval_file("{}").is_err());
        assert!(read_eval_file("not json").is_err());
        let m = read_eval_file(r#"{"reports": []}"#).unwrap();
        assert!(m.is_empty());
    }
}
