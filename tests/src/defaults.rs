//! The whole run config with every default: what `deploy/configs/default.toml` must say.

use hippo_proto::config::{ConfigError, RunFile};
use serde::Serialize;

/// Every section of a run config, each at its default.
#[derive(Debug, Default, Serialize)]
pub struct FullConfig {
    pub run: hippo_proto::config::RunConfig,
    pub algo: hippo_proto::config::AlgoConfig,
    pub transport: hippo_proto::transport::TransportOptions,
    pub launch: hippo_launch::LaunchConfig,
    pub actor: hippo_actor::ActorConfig,
    pub supervisor: hippo_sim::supervisor::SupervisorConfig,
    pub sim: hippo_sim::env::EnvConfig,
    pub replay: hippo_replay::ReplayConfig,
    pub learner: hippo_learner::LearnerConfig,
}

impl FullConfig {
    /// Every section of `file` read by its strict type and checked as the process owning it
    /// checks it (what the launcher's `--check` of every binary amounts to).
    pub fn read(file: &RunFile) -> Result<FullConfig, ConfigError> {
        let c = FullConfig {
            run: file.section("run")?,
            algo: file.section("algo")?,
            transport: file.section("transport")?,
            launch: file.section("launch")?,
            actor: file.section("actor")?,
            supervisor: file.section("supervisor")?,
            sim: file.section("sim")?,
            replay: file.section("replay")?,
            learner: file.section("learner")?,
        };
        c.run.validate()?;
        c.algo.validate()?;
        c.transport.validate()?;
        c.launch.validate()?;
        c.actor.validate()?;
        c.supervisor.validate()?;
        c.sim.validate()?;
        c.replay
            .validate()
            .map_err(|e| ConfigError::invalid(format!("replay.{}", e.key), e.value, e.why))?;
        c.learner
            .validate()
            .map_err(|e| ConfigError::invalid(format!("learner.{}", e.key), e.value, e.why))?;
        Ok(c)
    }
}

/// The defaults as TOML.
pub fn default_toml() -> Result<String, toml::ser::Error> {
    toml::to_string(&FullConfig::default())
}
