//! hippo-learner: the policy network (also run by the actors, without gradients) and the HI-PPO
//! update around which the learner process is built.
//!
//! - [`model`]: the network, its distributions, the actors' inference API ([`model::Policy`])
//!   and the weights broadcast format.
//! - [`batch`]: a sampled minibatch as tensors; [`loss`]: the HI-PPO loss (which samples feed
//!   which term, lag handling, the KL sign); [`adam`]: Adam on plain tensors (its state is
//!   checkpointed); [`learner`]: one update and the new priorities.
//! - [`checkpoint`]: atomic, checksummed checkpoints and resume; [`metrics`]: Prometheus and the
//!   JSON-lines training log; [`link`]: the replay and weights connections; [`trainer`]: the loop.
//! - [`config`]: the `[learner]` config section; [`app`]: the process behind the binary (config
//!   resolution with flag overrides, wiring of transport, metrics, learner and loop).

pub mod adam;
pub mod app;
pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod demo;
pub mod error;
pub mod learner;
pub mod link;
pub mod loss;
pub mod metrics;
pub mod model;
pub mod tensor_io;
pub mod trainer;

pub use config::LearnerConfig;
pub use learner::Learner;
pub use model::{ModelConfig, Policy};
