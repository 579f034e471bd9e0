//! hippo-actor: steps envs with the current policy, lets the supervisor (or a person) take over,
//! and sends the transitions to the replay server.
//!
//! One actor process runs E envs in lock-step: one batched forward pass of the policy (the
//! learner's model module, CPU, no gradients) per step, then each env's supervisor decides who
//! acts (M_t). Steps are cut into chunks ([`chunker`]) and queued in a bounded [`outbox`];
//! weights are picked up between steps without blocking.

pub mod actor;
pub mod chunker;
pub mod config;
pub mod error;
pub mod eval;
pub mod evaluator;
pub mod files;
pub mod intervention;
pub mod metrics;
pub mod outbox;
pub mod record;
pub mod seeds;

pub use config::ActorConfig;
pub use error::ActorError;
