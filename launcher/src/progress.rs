//! Progress lines and the end-of-run summary, from the processes' own metrics.

use std::collections::BTreeMap;

/// The metric names the launcher reads. Each process's crate defines them; they are repeated
/// here (and only here) because the launcher links none of those crates.
pub mod names {
    pub const ACTOR_ENV_STEPS: &str = "hippo_actor_env_steps_total";
    pub const ACTOR_EPISODES: &str = "hippo_actor_episodes_total";
    pub const ACTOR_SUCCESSES: &str = "hippo_actor_successes_total";
    pub const ACTOR_INTERVENTION_STEPS: &str = "hippo_actor_intervention_steps_total";
    pub const ACTOR_POLICY_VERSION: &str = "hippo_actor_policy_version";
    pub const ACTOR_REWARD: &str = "hippo_actor_reward_total";
    pub const ACTOR_MEAN_PROGRESS: &str = "hippo_actor_mean_progress";
    pub const REPLAY_INSERTED: &str = "hippo_replay_inserted_transitions_total";
    pub const REPLAY_SIZE: &str = "hippo_replay_size";
    pub const LEARNER_UPDATES: &str = "hippo_learner_updates_total";
    pub const LEARNER_SAMPLES: &str = "hippo_learner_samples_total";
    pub const LEARNER_VERSION: &str = "hippo_learner_policy_version";
    pub const LEARNER_WAIT_SECONDS: &str = "hippo_learner_wait_seconds_total";
    pub const LEARNER_LAG_SUM: &str = "hippo_learner_sample_lag_sum";
    pub const LEARNER_LAG_COUNT: &str = "hippo_learner_sample_lag_count";
}

/// Totals over every process of the run at one moment.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    pub env_steps: f64,
    pub episodes: f64,
    pub successes: f64,
    pub intervention_steps: f64,
    pub reward: f64,
    /// Sum over actors of their running episodes' mean progress (divide by `actors`).
    pub progress_sum: f64,
    pub actors: f64,
    pub inserted: f64,
    pub replay_size: f64,
    pub updates: f64,
    pub samples: f64,
    pub version: f64,
    pub learner_wait_s: f64,
    pub lag_sum: f64,
    pub lag_count: f64,
    /// Smallest policy version any actor acts with.
    pub min_actor_version: Option<f64>,
}

impl Snapshot {
    /// Adds one process's totals (metric name -> value summed over labels).
    pub fn add(&mut self, totals: &BTreeMap<String, f64>) {
        let get = |n: &str| totals.get(n).copied().unwrap_or(0.0);
        self.env_steps += get(names::ACTOR_ENV_STEPS);
        self.episodes += get(names::ACTOR_EPISODES);
        self.successes += get(names::ACTOR_SUCCESSES);
        self.intervention_steps += get(names::ACTOR_INTERVENTION_STEPS);
        self.reward += get(names::ACTOR_REWARD);
        if let Some(p) = totals.get(names::ACTOR_MEAN_PROGRESS) {
            self.progress_sum += p;
            self.actors += 1.0;
        }
        self.inserted += get(names::REPLAY_INSERTED);
        self.replay_size += get(names::REPLAY_SIZE);
        self.updates += get(names::LEARNER_UPDATES);
        self.samples += get(names::LEARNER_SAMPLES);
        self.version = self.version.max(get(names::LEARNER_VERSION));
        self.learner_wait_s += get(names::LEARNER_WAIT_SECONDS);
        self.lag_sum += get(names::LEARNER_LAG_SUM);
        self.lag_count += get(names::LEARNER_LAG_COUNT);
        if let Some(v) = totals.get(names::ACTOR_POLICY_VERSION) {
            self.min_actor_version = Some(self.min_actor_version.map_or(*v, |m: f64| m.min(*v)));
        }
    }

    /// Success rate over all episodes so far, 0 when none ended.
    pub fn success_rate(&self) -> f64 {
        if self.episodes > 0.0 {
            self.successes / self.episodes
        } else {
            0.0
        }
    }

    /// Fraction of env steps under a takeover.
    pub fn intervention_fraction(&self) -> f64 {
        if self.env_steps > 0.0 {
            self.intervention_steps / self.env_steps
        } else {
            0.0
        }
    }

    /// One progress line; `prev` is the previous line's snapshot, for the reward per step of
    /// the interval (the figure that shows learning before episodes end).
    pub fn line(&self, elapsed_s: f64, prev: &Snapshot) -> String {
        let steps = self.env_steps - prev.env_steps;
        let reward_per_step = if steps > 0.0 {
            (self.reward - prev.reward) / steps
        } else {
            0.0
        };
        let progress = if self.actors > 0.0 {
            self.progress_sum / self.actors
        } else {
            0.0
        };
        format!(
            "[{:>6.0}s] env steps {:>8.0} | reward/step {:>6.3} | progress {:>5.1}% | updates {:>6.0} (v{:.0}) | \
             samples {:>9.0} | episodes {:>4.0} success {:>5.1}% | interventions {:>5.1}% of steps",
            elapsed_s,
            self.env_steps,
            reward_per_step,
            100.0 * progress,
            self.updates,
            self.version,
            self.samples,
            self.episodes,
            100.0 * self.success_rate(),
            100.0 * self.intervention_fraction(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_processes_and_rates() {
        let mut a = BTreeMap::new();
        a.insert(names::ACTOR_ENV_STEPS.to_string(), 100.0);
        a.insert(names::ACTOR_EPISODES.to_string(), 4.0);
        a.insert(names::ACTOR_SUCCESSES.to_string(), 1.0);
        a.insert(names::ACTOR_INTERVENTION_STEPS.to_string(), 25.0);
        a.insert(names::ACTOR_POLICY_VERSION.to_string(), 7.0);
        let mut b = a.clone();
        b.insert(names::ACTOR_POLICY_VERSION.to_string(), 5.0);
        let mut s = Snapshot::default();
        s.add(&a);
        s.add(&b);
        assert_eq!(s.env_steps, 200.0);
        assert_eq!(s.success_rate(), 0.25);
        assert_eq!(s.intervention_fraction(), 0.25);
        assert_eq!(s.min_actor_version, Some(5.0));
        assert!(s.line(1.0, &Snapshot::default()).contains("success  25.0%"));
    }
}
