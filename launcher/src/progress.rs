//! Progress lines and the end-of-run summary, from the processes' own metrics.
//!
//! Training episodes are supervisor-assisted: the scripted supervisor takes over when the tip
//! goes wrong, so "reached the cecum" over all of them is not what the policy can do. The line
//! keeps them apart: all episodes (assisted included), the unassisted ones (no intervention
//! step), and the policy-alone evaluation of the evaluator process (no supervisor at all).

use std::collections::BTreeMap;

use crate::scrape::{self, Sample};

/// The metric names the launcher reads. Each process's crate defines them; they are repeated
/// here (and only here) because the launcher links none of those crates. A missing one counts
/// as 0.
pub mod names {
    pub const ACTOR_ENV_STEPS: &str = "hippo_actor_env_steps_total";
    pub const ACTOR_EPISODES: &str = "hippo_actor_episodes_total";
    /// All episodes that reached the cecum, assisted ones included.
    pub const ACTOR_SUCCESSES: &str = "hippo_actor_successes_total";
    /// Episodes with no intervention step.
    pub const ACTOR_UNASSISTED_EPISODES: &str = "hippo_actor_unassisted_episodes_total";
    pub const ACTOR_UNASSISTED_SUCCESSES: &str = "hippo_actor_unassisted_successes_total";
    pub const ACTOR_INTERVENTION_STEPS: &str = "hippo_actor_intervention_steps_total";
    /// Steps on which the supervisor would have taken control (also after its budget is spent).
    pub const ACTOR_WOULD_INTERVENE_STEPS: &str = "hippo_actor_would_intervene_steps_total";
    pub const ACTOR_POLICY_VERSION: &str = "hippo_actor_policy_version";
    pub const ACTOR_REWARD: &str = "hippo_actor_reward_total";
    pub const ACTOR_MEAN_PROGRESS: &str = "hippo_actor_mean_progress";
    pub const REPLAY_INSERTED: &str = "hippo_replay_inserted_transitions_total";
    pub const REPLAY_CHUNK_LEN_SUM: &str = "hippo_replay_chunk_length_sum";
    pub const REPLAY_CHUNK_LEN_COUNT: &str = "hippo_replay_chunk_length_count";
    pub const ACTOR_PROGRESS_REWARD: &str = "hippo_actor_progress_reward_total";
    pub const REPLAY_SIZE: &str = "hippo_replay_size";
    pub const LEARNER_UPDATES: &str = "hippo_learner_updates_total";
    pub const LEARNER_SAMPLES: &str = "hippo_learner_samples_total";
    pub const LEARNER_VERSION: &str = "hippo_learner_policy_version";
    pub const LEARNER_WAIT_SECONDS: &str = "hippo_learner_wait_seconds_total";
    pub const LEARNER_LAG_SUM: &str = "hippo_learner_sample_lag_sum";
    pub const LEARNER_LAG_COUNT: &str = "hippo_learner_sample_lag_count";
    /// Seconds without a batch once past `learner.starved_after_s`, else 0.
    pub const LEARNER_STARVED_SECONDS: &str = "hippo_learner_starved_seconds";
    /// 1 for the cause (label `cause`) of the learner's current starvation.
    pub const LEARNER_STARVED: &str = "hippo_learner_starved";
    /// The evaluator's gauges, labelled {colon, mode}, of its last round.
    pub const EVAL_SUCCESS_RATE: &str = "hippo_eval_success_rate";
    pub const EVAL_PROGRESS: &str = "hippo_eval_progress";
    pub const EVAL_ATE_MM: &str = "hippo_eval_ate_mm";
    pub const EVAL_SECURITY: &str = "hippo_eval_security";
    pub const EVAL_POLICY_VERSION: &str = "hippo_eval_policy_version";
    pub const EVAL_ROUNDS: &str = "hippo_eval_rounds_total";
}

/// The evaluator's last round on one colon (mode deterministic).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EvalRound {
    pub success_rate: f64,
    pub progress: f64,
    pub ate_mm: f64,
    pub security: f64,
    pub version: f64,
}

/// Totals over every process of the run at one moment.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    pub env_steps: f64,
    pub episodes: f64,
    /// Episodes that reached the cecum, assisted ones included.
    pub successes: f64,
    pub unassisted_episodes: f64,
    pub unassisted_successes: f64,
    pub intervention_steps: f64,
    pub would_intervene_steps: f64,
    pub reward: f64,
    /// Sum over actors of their running episodes' mean progress (divide by `actors`).
    pub progress_sum: f64,
    pub actors: f64,
    pub inserted: f64,
    /// Sum and count of the replay's chunk-length histogram (mean chunk length).
    pub chunk_len_sum: f64,
    pub chunk_len_count: f64,
    /// Reward of the actors' progress term, summed.
    pub progress_reward: f64,
    pub replay_size: f64,
    pub updates: f64,
    pub samples: f64,
    pub version: f64,
    pub learner_wait_s: f64,
    pub lag_sum: f64,
    pub lag_count: f64,
    /// Smallest policy version any actor acts with.
    pub min_actor_version: Option<f64>,
    /// Evaluator rounds completed; `None` when no evaluator answered.
    pub eval_rounds: Option<f64>,
    /// The evaluator's last deterministic round, by colon name.
    pub eval: BTreeMap<String, EvalRound>,
    /// Seconds the learner has been starved for (0: it is not).
    pub learner_starved_s: f64,
    /// Why, as the learner names it (its `hippo_learner_starved` label set to 1).
    pub learner_starved_by: Option<String>,
}

fn rate(num: f64, den: f64) -> f64 {
    if den > 0.0 { num / den } else { 0.0 }
}

impl Snapshot {
    /// Adds one process's samples: totals by name, plus the evaluator's labelled gauges.
    pub fn add_samples(&mut self, samples: &[Sample]) {
        self.add(&scrape::totals(samples));
        for s in samples {
            if s.name == names::LEARNER_STARVED && s.value > 0.0 {
                self.learner_starved_by = s.label("cause").map(str::to_string);
            }
            let field: fn(&mut EvalRound) -> &mut f64 = match s.name.as_str() {
                names::EVAL_SUCCESS_RATE => |r| &mut r.success_rate,
                names::EVAL_PROGRESS => |r| &mut r.progress,
                names::EVAL_ATE_MM => |r| &mut r.ate_mm,
                names::EVAL_SECURITY => |r| &mut r.security,
                names::EVAL_POLICY_VERSION => |r| &mut r.version,
                _ => continue,
            };
            if s.label("mode") != Some("deterministic") {
                continue;
            }
            let Some(colon) = s.label("colon").map(str::to_string) else {
                continue;
            };
            *field(self.eval.entry(colon).or_default()) = s.value;
        }
    }

    /// Adds one process's totals (metric name -> value summed over labels).
    pub fn add(&mut self, totals: &BTreeMap<String, f64>) {
        let get = |n: &str| totals.get(n).copied().unwrap_or(0.0);
        self.env_steps += get(names::ACTOR_ENV_STEPS);
        self.episodes += get(names::ACTOR_EPISODES);
        self.successes += get(names::ACTOR_SUCCESSES);
        self.unassisted_episodes += get(names::ACTOR_UNASSISTED_EPISODES);
        self.unassisted_successes += get(names::ACTOR_UNASSISTED_SUCCESSES);
        self.intervention_steps += get(names::ACTOR_INTERVENTION_STEPS);
        self.would_intervene_steps += get(names::ACTOR_WOULD_INTERVENE_STEPS);
        self.reward += get(names::ACTOR_REWARD);
        if let Some(p) = totals.get(names::ACTOR_MEAN_PROGRESS) {
            self.progress_sum += p;
            self.actors += 1.0;
        }
        self.inserted += get(names::REPLAY_INSERTED);
        self.chunk_len_sum += get(names::REPLAY_CHUNK_LEN_SUM);
        self.chunk_len_count += get(names::REPLAY_CHUNK_LEN_COUNT);
        self.progress_reward += get(names::ACTOR_PROGRESS_REWARD);
        self.replay_size += get(names::REPLAY_SIZE);
        self.updates += get(names::LEARNER_UPDATES);
        self.samples += get(names::LEARNER_SAMPLES);
        self.version = self.version.max(get(names::LEARNER_VERSION));
        self.learner_wait_s += get(names::LEARNER_WAIT_SECONDS);
        self.lag_sum += get(names::LEARNER_LAG_SUM);
        self.lag_count += get(names::LEARNER_LAG_COUNT);
        self.learner_starved_s = self
            .learner_starved_s
            .max(get(names::LEARNER_STARVED_SECONDS));
        if let Some(v) = totals.get(names::ACTOR_POLICY_VERSION) {
            self.min_actor_version = Some(self.min_actor_version.map_or(*v, |m: f64| m.min(*v)));
        }
        if let Some(r) = totals.get(names::EVAL_ROUNDS) {
            self.eval_rounds = Some(self.eval_rounds.unwrap_or(0.0) + r);
        }
    }

    /// Fraction of all episodes (assisted included) that reached the cecum, 0 when none ended.
    pub fn assisted_success_rate(&self) -> f64 {
        rate(self.successes, self.episodes)
    }

    /// Fraction of the unassisted episodes (no intervention step) that reached the cecum.
    pub fn unassisted_success_rate(&self) -> f64 {
        rate(self.unassisted_successes, self.unassisted_episodes)
    }

    /// The training episodes, assisted ones apart from the policy's own: `episodes N reached X%
    /// with help | unassisted M success Y%`.
    pub fn episodes_text(&self) -> String {
        format!(
            "episodes {:>4.0} reached {:>5.1}% with help | unassisted {:.0} success {:>5.1}%",
            self.episodes,
            100.0 * self.assisted_success_rate(),
            self.unassisted_episodes,
            100.0 * self.unassisted_success_rate(),
        )
    }

    /// Fraction of env steps under a takeover.
    pub fn intervention_fraction(&self) -> f64 {
        rate(self.intervention_steps, self.env_steps)
    }

    /// Fraction of env steps on which the supervisor would have taken control.
    pub fn would_intervene_fraction(&self) -> f64 {
        rate(self.would_intervene_steps, self.env_steps)
    }

    /// "policy alone v12: colon1 40.0% success 0% | colon3 ...", or `None` without an evaluator.
    pub fn eval_text(&self) -> Option<String> {
        self.eval_rounds?;
        if self.eval.is_empty() {
            return Some("policy alone: no round yet".into());
        }
        let version = self.eval.values().map(|r| r.version).fold(0.0, f64::max);
        let per: Vec<String> = self
            .eval
            .iter()
            .map(|(c, r)| {
                format!(
                    "colon{c} progress {:.1}% success {:.0}%",
                    100.0 * r.progress,
                    100.0 * r.success_rate
                )
            })
            .collect();
        Some(format!("policy alone v{version:.0}: {}", per.join(", ")))
    }

    /// The figures of one progress line as one JSON object (a line of `progress.jsonl`): the
    /// learning diagnostics that live in the actors and the replay (reward per step, progress,
    /// intervention and would-intervene rates of the interval, chunk length), beside the
    /// learner's own in `train.jsonl`.
    pub fn json(&self, elapsed_s: f64, prev: &Snapshot) -> serde_json::Value {
        let steps = self.env_steps - prev.env_steps;
        let eval: serde_json::Map<String, serde_json::Value> = self
            .eval
            .iter()
            .map(|(c, r)| {
                (
                    format!("colon{c}"),
                    serde_json::json!({
                        "policy_version": r.version,
                        "success_rate": r.success_rate,
                        "progress": r.progress,
                        "ate_mm": r.ate_mm,
                        "security": r.security,
                    }),
                )
            })
            .collect();
        serde_json::json!({
            "t_s": elapsed_s,
            "env_steps": self.env_steps,
            "updates": self.updates,
            "policy_version": self.version,
            "reward_per_step": rate(self.reward - prev.reward, steps),
            "progress_reward_per_step": rate(self.progress_reward - prev.progress_reward, steps),
            "mean_progress": rate(self.progress_sum, self.actors),
            "intervention_rate": rate(self.intervention_steps - prev.intervention_steps, steps),
            "would_intervene_rate": rate(
                self.would_intervene_steps - prev.would_intervene_steps,
                steps
            ),
            "mean_chunk_length": rate(
                self.chunk_len_sum - prev.chunk_len_sum,
                self.chunk_len_count - prev.chunk_len_count
            ),
            "episodes": self.episodes,
            "episodes_reached_cecum_incl_assisted": self.successes,
            "unassisted_episodes": self.unassisted_episodes,
            "unassisted_successes": self.unassisted_successes,
            "policy_alone_deterministic": eval,
        })
    }

    /// One progress line; `prev` is the previous line's snapshot, for the figures of the
    /// interval (reward per step shows learning before episodes end; the would-intervene rate
    /// is the policy's need for help now).
    pub fn line(&self, elapsed_s: f64, prev: &Snapshot) -> String {
        let steps = self.env_steps - prev.env_steps;
        let reward_per_step = rate(self.reward - prev.reward, steps);
        let progress = rate(self.progress_sum, self.actors);
        let mut line = format!(
            "[{:>6.0}s] env steps {:>8.0} | reward/step {:>6.3} | progress {:>5.1}% | updates {:>6.0} (v{:.0}) | \
             samples {:>9.0} | {} | \
             interventions {:>5.1}% would-intervene {:>5.1}% of steps (interval)",
            elapsed_s,
            self.env_steps,
            reward_per_step,
            100.0 * progress,
            self.updates,
            self.version,
            self.samples,
            self.episodes_text(),
            100.0 * rate(self.intervention_steps - prev.intervention_steps, steps),
            100.0
                * rate(
                    self.would_intervene_steps - prev.would_intervene_steps,
                    steps
                ),
        );
        if let Some(e) = self.eval_text() {
            line.push_str(" | ");
            line.push_str(&e);
        }
        if self.learner_starved_s > 0.0 {
            line.push_str(&format!(
                " | learner starved {:.0}s: {}",
                self.learner_starved_s,
                self.learner_starved_by
                    .as_deref()
                    .unwrap_or("cause unknown")
            ));
        }
        line
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_json_line_has_the_interval_rates() {
        let prev = Snapshot {
            env_steps: 100.0,
            reward: 50.0,
            would_intervene_steps: 10.0,
            intervention_steps: 5.0,
            chunk_len_sum: 160.0,
            chunk_len_count: 10.0,
            ..Default::default()
        };
        let now = Snapshot {
            env_steps: 300.0,
            reward: 150.0,
            would_intervene_steps: 60.0,
            intervention_steps: 25.0,
            chunk_len_sum: 160.0 + 16.0 * 3.0 + 4.0,
            chunk_len_count: 14.0,
            ..prev.clone()
        };
        let j = now.json(12.5, &prev);
        // 100 reward over 200 steps; 50 / 200 would-intervene; 20 / 200 intervened; chunks
        // (48 + 4) / 4 = 13 steps.
        assert_eq!(j["reward_per_step"], 0.5);
        assert_eq!(j["would_intervene_rate"], 0.25);
        assert_eq!(j["intervention_rate"], 0.1);
        assert_eq!(j["mean_chunk_length"], 13.0);
        assert_eq!(j["t_s"], 12.5);
    }

    #[test]
    fn a_starved_learner_shows_on_the_progress_line_with_its_cause() {
        let page = "# TYPE hippo_learner_starved gauge\n\
            hippo_learner_starved{cause=\"lag_evicted\"} 0\n\
            hippo_learner_starved{cause=\"too_old_chunks\"} 1\n\
            # TYPE hippo_learner_starved_seconds gauge\n\
            hippo_learner_starved_seconds 42.4\n";
        let mut s = Snapshot::default();
        s.add_samples(&crate::scrape::parse(page));
        assert_eq!(s.learner_starved_s, 42.4);
        assert_eq!(s.learner_starved_by.as_deref(), Some("too_old_chunks"));
        let line = s.line(10.0, &Snapshot::default());
        assert!(
            line.ends_with(" | learner starved 42s: too_old_chunks"),
            "{line}"
        );
        // Not starved: nothing on the line.
        let fed = Snapshot::default().line(10.0, &Snapshot::default());
        assert!(!fed.contains("starved"), "{fed}");
    }

    fn actor_totals(steps: f64, version: f64) -> BTreeMap<String, f64> {
        let mut a = BTreeMap::new();
        a.insert(names::ACTOR_ENV_STEPS.to_string(), steps);
        a.insert(names::ACTOR_EPISODES.to_string(), 4.0);
        a.insert(names::ACTOR_SUCCESSES.to_string(), 1.0);
        a.insert(names::ACTOR_UNASSISTED_EPISODES.to_string(), 2.0);
        a.insert(names::ACTOR_UNASSISTED_SUCCESSES.to_string(), 1.0);
        a.insert(names::ACTOR_INTERVENTION_STEPS.to_string(), 25.0);
        a.insert(names::ACTOR_WOULD_INTERVENE_STEPS.to_string(), 40.0);
        a.insert(names::ACTOR_POLICY_VERSION.to_string(), version);
        a
    }

    #[test]
    fn sums_processes_and_rates() {
        let mut s = Snapshot::default();
        s.add(&actor_totals(100.0, 7.0));
        s.add(&actor_totals(100.0, 5.0));
        assert_eq!(s.env_steps, 200.0);
        assert_eq!(s.assisted_success_rate(), 0.25);
        // 2 of 4 unassisted episodes succeeded.
        assert_eq!(s.unassisted_success_rate(), 0.5);
        assert_eq!(s.intervention_fraction(), 0.25);
        assert_eq!(s.would_intervene_fraction(), 0.4);
        assert_eq!(s.min_actor_version, Some(5.0));
        assert_eq!(s.eval_rounds, None);
        let line = s.line(1.0, &Snapshot::default());
        assert!(line.contains("reached  25.0% with help"), "{line}");
        assert!(line.contains("unassisted 4 success  50.0%"), "{line}");
        assert!(
            !line.contains("policy alone"),
            "no evaluator, no section: {line}"
        );
    }

    #[test]
    fn missing_new_counters_count_as_zero() {
        // An actor that exports only the old series.
        let mut t = BTreeMap::new();
        t.insert(names::ACTOR_ENV_STEPS.to_string(), 10.0);
        let mut s = Snapshot::default();
        s.add(&t);
        assert_eq!(s.unassisted_episodes, 0.0);
        assert_eq!(s.would_intervene_fraction(), 0.0);
        assert_eq!(s.unassisted_success_rate(), 0.0);
    }

    #[test]
    fn interval_rates_use_the_deltas() {
        let mut prev = Snapshot::default();
        prev.add(&actor_totals(100.0, 1.0));
        let mut now = Snapshot::default();
        let mut t = actor_totals(300.0, 2.0);
        // 200 new steps: 50 more interventions (25%), 100 more would-intervene steps (50%).
        t.insert(names::ACTOR_INTERVENTION_STEPS.to_string(), 75.0);
        t.insert(names::ACTOR_WOULD_INTERVENE_STEPS.to_string(), 140.0);
        now.add(&t);
        let line = now.line(20.0, &prev);
        assert!(
            line.contains("interventions  25.0% would-intervene  50.0%"),
            "{line}"
        );
    }

    #[test]
    fn reads_the_evaluator_gauges_by_colon_and_mode() {
        let text = "hippo_eval_rounds_total 2\n\
            hippo_eval_progress{colon=\"1\",mode=\"deterministic\"} 0.5\n\
            hippo_eval_success_rate{colon=\"1\",mode=\"deterministic\"} 1\n\
            hippo_eval_policy_version{colon=\"1\",mode=\"deterministic\"} 12\n\
            hippo_eval_progress{colon=\"3\",mode=\"deterministic\"} 0.125\n\
            hippo_eval_ate_mm{colon=\"3\",mode=\"deterministic\"} 2.5\n\
            hippo_eval_policy_version{colon=\"3\",mode=\"deterministic\"} 12\n\
            hippo_eval_progress{colon=\"3\",mode=\"sampled\"} 0.9\n";
        let mut s = Snapshot::default();
        s.add_samples(&scrape::parse(text));
        assert_eq!(s.eval_rounds, Some(2.0));
        assert_eq!(s.eval["1"].progress, 0.5);
        assert_eq!(s.eval["1"].success_rate, 1.0);
        // The sampled gauge does not overwrite the deterministic one.
        assert_eq!(s.eval["3"].progress, 0.125);
        assert_eq!(s.eval["3"].ate_mm, 2.5);
        assert_eq!(
            s.eval_text().unwrap(),
            "policy alone v12: colon1 progress 50.0% success 100%, colon3 progress 12.5% success 0%"
        );
        let mut none_yet = Snapshot::default();
        none_yet.add_samples(&scrape::parse("hippo_eval_rounds_total 0\n"));
        assert_eq!(none_yet.eval_text().unwrap(), "policy alone: no round yet");
    }
}
