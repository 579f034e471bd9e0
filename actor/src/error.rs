//! Errors of the actor library.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum ActorError {
    #[error(transparent)]
    Config(#[from] hippo_proto::config::ConfigError),
    #[error("transport: {0}")]
    Transport(#[from] hippo_proto::transport::TransportError),
    #[error("simulator: {0}")]
    Env(#[from] hippo_sim::vecenv::VecEnvError),
    #[error("simulator: {0}")]
    SingleEnv(#[from] hippo_sim::env::EnvError),
    #[error("policy: {0}")]
    Model(#[from] hippo_model::ModelError),
    #[error("weights: {0}")]
    Weights(#[from] hippo_model::DecodeError),
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] hippo_model::CheckpointReadError),
    #[error("weights encoding: {0}")]
    Torch(#[from] tch::TchError),
    #[error("no weights from the learner within {0:.0} s")]
    NoWeights(f64),
    #[error("metrics: {0}")]
    Metrics(#[from] prometheus::Error),
    #[error(transparent)]
    Demo(#[from] crate::demo::DemoError),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}
