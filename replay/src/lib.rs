//! hippo-replay: the prioritized replay server (library; the `hippo-replay` binary is a thin
//! shell over [`service`]) and the pieces the learner shares with it ([`targets::priority`]).
//!
//! Data flow (ARCHITECTURE.md): actors' chunks arrive, are validated and de-duplicated per actor
//! stream ([`actors`]), get their learning targets computed ([`targets`]) and are written into
//! a preallocated ring ([`store`]) at the current maximum priority of the sum tree ([`tree`]).
//! The learner's requests carry its policy version (lag eviction) and get stratified
//! prioritized minibatches with keys, importance weights and targets; its priority updates come
//! back by key. A samples-per-insert limiter ([`limiter`]) paces both sides with timeouts.
//! [`server::ReplayServer`] ties these together behind one lock, transport-free.

pub mod actors;
pub mod cli;
pub mod client;
pub mod config;
pub mod limiter;
pub mod memory;
pub mod metrics;
pub mod normalize;
pub mod pod;
pub mod server;
pub mod service;
pub mod snapshot;
pub mod store;
pub mod targets;
pub mod testkit;
pub mod tree;

pub use config::ReplayConfig;
pub use server::{InsertError, Inserted, ReplayServer, Summary};
pub use targets::{human_gap, priority};
