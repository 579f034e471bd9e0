//! The whole run config with every default: what `deploy/configs/default.toml` must say.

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

/// The defaults as TOML.
pub fn default_toml() -> Result<String, toml::ser::Error> {
    toml::to_string(&FullConfig::default())
}
