//! `[launch]`: what the launcher itself needs from the run's config file.

use serde::{Deserialize, Serialize};

use hippo_proto::config::ConfigError;

/// The `[launch]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LaunchConfig {
    /// Actor processes; 0 picks one per CPU core.
    pub actors: u32,
    /// Training time before an orderly stop, seconds; 0 runs until Ctrl-C.
    pub duration_s: f64,
    /// Seconds between progress lines.
    pub progress_interval_s: f64,
    /// First restart delay of a crashed process, seconds; doubles per crash.
    pub restart_backoff_initial_s: f64,
    /// Largest restart delay, seconds.
    pub restart_backoff_max_s: f64,
    /// Crashes of one process in a row after which the run is stopped.
    pub max_restarts: u32,
    /// A process that ran this long before it crashed starts a fresh count of crashes in a row,
    /// seconds.
    pub restart_reset_after_s: f64,
    /// Grace period after SIGTERM before SIGKILL, seconds.
    pub stop_timeout_s: f64,
    /// A process whose heartbeat (`hippo_transport_heartbeat_total` on its `/metrics`: turns of
    /// its loops) has not gone up for this long, or that does not answer, is stalled (stopped,
    /// deadlocked): it is SIGKILLed and restarted like a crash, seconds. Counted from its start,
    /// so it also bounds how long a process may take to come up. "off": never.
    #[schemars(with = "Option<f64>")]
    #[serde(with = "hippo_proto::config::off")]
    pub liveness_timeout_s: Option<f64>,
    /// Start a Prometheus server scraping every process when `prometheus` is on PATH.
    pub prometheus: bool,
    /// Colon the final evaluation runs on, by name: 1, 2, 3 (presets) or a bundled real colon
    /// (`hippo-sim colons`); the default is the paper's test colon. An integer is read as a
    /// preset's name.
    #[serde(deserialize_with = "colon_name")]
    #[schemars(with = "String")]
    pub eval_colon: String,
    /// Episodes of the final evaluation; 0 skips it.
    pub eval_episodes: u32,
    /// Seconds between the evaluator's rounds of the policy alone during training (no supervisor,
    /// deterministic policy, colons 1 and 3); 0 starts no evaluator.
    pub eval_interval_s: f64,
    /// Episodes per colon in each of those rounds; 0 starts no evaluator.
    pub eval_episodes_during: u32,
    /// Folder that holds one sub-folder per run.
    pub runs_dir: String,
    /// Start the live console (`hippo-console`, `[console]`) with the run and print its address:
    /// a person can watch any env and take over with the paper's keys.
    pub console: bool,
}

impl Default for LaunchConfig {
    fn default() -> Self {
        LaunchConfig {
            actors: 0,
            duration_s: 900.0,
            progress_interval_s: 10.0,
            restart_backoff_initial_s: 1.0,
            restart_backoff_max_s: 30.0,
            max_restarts: 20,
            restart_reset_after_s: 60.0,
            stop_timeout_s: 30.0,
            liveness_timeout_s: Some(60.0),
            prometheus: true,
            eval_colon: "3".into(),
            eval_episodes: 3,
            eval_interval_s: 180.0,
            eval_episodes_during: 1,
            runs_dir: "runs".into(),
            console: true,
        }
    }
}

impl LaunchConfig {
    /// Range checks serde cannot express.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, value: f64, why: &str| Err(ConfigError::invalid(key, value, why));
        if !(self.duration_s >= 0.0 && self.duration_s.is_finite()) {
            return bad("launch.duration_s", self.duration_s, "must be >= 0");
        }
        if self.progress_interval_s.is_nan() || self.progress_interval_s <= 0.0 {
            return bad(
                "launch.progress_interval_s",
                self.progress_interval_s,
                "must be > 0",
            );
        }
        if !(self.restart_backoff_initial_s > 0.0
            && self.restart_backoff_max_s >= self.restart_backoff_initial_s)
        {
            return bad(
                "launch.restart_backoff_max_s",
                self.restart_backoff_max_s,
                "must be >= restart_backoff_initial_s > 0",
            );
        }
        if self.stop_timeout_s.is_nan() || self.stop_timeout_s <= 0.0 {
            return bad("launch.stop_timeout_s", self.stop_timeout_s, "must be > 0");
        }
        if let Some(t) = self.liveness_timeout_s
            && !(t.is_finite() && t >= 1.0)
        {
            return bad(
                "launch.liveness_timeout_s",
                t,
                "must be a finite number >= 1 or \"off\"",
            );
        }
        if !(self.restart_reset_after_s.is_finite() && self.restart_reset_after_s >= 0.0) {
            return bad(
                "launch.restart_reset_after_s",
                self.restart_reset_after_s,
                "must be a finite number >= 0",
            );
        }
        if self.actors > 16 {
            return bad(
                "launch.actors",
                self.actors as f64,
                "at most 16 (the transport's publisher limit)",
            );
        }
        if hippo_sim::env::ColonSpec::from_name(&self.eval_colon).is_err() {
            return Err(ConfigError::invalid(
                "launch.eval_colon",
                &self.eval_colon,
                "a colon name: 1, 2, 3 or a bundled real colon (hippo-sim colons)",
            ));
        }
        if !(self.eval_interval_s >= 0.0 && self.eval_interval_s.is_finite()) {
            return bad(
                "launch.eval_interval_s",
                self.eval_interval_s,
                "must be >= 0 (0: no evaluation during training)",
            );
        }
        Ok(())
    }

    /// True when the run starts an evaluator of the policy alone.
    pub fn evaluator_enabled(&self) -> bool {
        self.eval_interval_s > 0.0 && self.eval_episodes_during > 0
    }

    /// Actor count after resolving 0 to the number of cores.
    pub fn actor_count(&self) -> u32 {
        if self.actors > 0 {
            self.actors
        } else {
            std::thread::available_parallelism()
                .map(|n| n.get() as u32)
                .unwrap_or(1)
                .clamp(1, 16)
        }
    }
}

/// A colon name from TOML: a string, or an integer (a preset's id, as older configs wrote it).
fn colon_name<'de, D: serde::Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Name {
        Id(u64),
        Name(String),
    }
    Ok(match Name::deserialize(d)? {
        Name::Id(i) => i.to_string(),
        Name::Name(s) => s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_do_not() {
        LaunchConfig::default().validate().unwrap();
        let c = LaunchConfig {
            duration_s: -1.0,
            ..Default::default()
        };
        assert!(c.validate().is_err());
        let c = LaunchConfig {
            eval_colon: "7".into(),
            ..Default::default()
        };
        assert!(c.validate().is_err());
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let c = LaunchConfig {
                eval_interval_s: bad,
                ..Default::default()
            };
            assert!(c.validate().is_err(), "eval_interval_s {bad} accepted");
        }
    }

    #[test]
    fn evaluation_during_training_keys_parse_with_defaults() {
        let d = LaunchConfig::default();
        assert_eq!((d.eval_interval_s, d.eval_episodes_during), (180.0, 1));
        assert!(d.evaluator_enabled());
        let c: LaunchConfig =
            toml::from_str("eval_interval_s = 60.0\neval_episodes_during = 2").unwrap();
        assert_eq!((c.eval_interval_s, c.eval_episodes_during), (60.0, 2));
        // The final evaluation's colon by name, or by a preset's id as older configs wrote it.
        let c: LaunchConfig = toml::from_str("eval_colon = \"gca20\"").unwrap();
        assert_eq!(c.eval_colon, "gca20");
        c.validate().unwrap();
        let c: LaunchConfig = toml::from_str("eval_colon = 2").unwrap();
        assert_eq!(c.eval_colon, "2");
        let c = LaunchConfig {
            eval_colon: "gca99".into(),
            ..Default::default()
        };
        assert!(c.validate().is_err());
        assert_eq!(c.duration_s, 900.0, "unset keys keep their defaults");
        let off: LaunchConfig = toml::from_str("eval_interval_s = 0.0").unwrap();
        off.validate().unwrap();
        assert!(!off.evaluator_enabled());
        let off: LaunchConfig = toml::from_str("eval_episodes_during = 0").unwrap();
        assert!(!off.evaluator_enabled());
        let off: LaunchConfig = toml::from_str("liveness_timeout_s = \"off\"").unwrap();
        assert_eq!(off.liveness_timeout_s, None);
        let set: LaunchConfig = toml::from_str("liveness_timeout_s = 5.0").unwrap();
        assert_eq!(set.liveness_timeout_s, Some(5.0));
        set.validate().unwrap();
        let bad = LaunchConfig {
            liveness_timeout_s: Some(0.0),
            ..Default::default()
        };
        assert!(bad.validate().is_err());
        assert!(toml::from_str::<LaunchConfig>("eval_intervals = 1.0").is_err());
    }
}
