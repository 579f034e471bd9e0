//! hippo-replay: the prioritized replay server (library; the `hippo-replay` binary is a thin
//! shell over [`Service`]). What the learner shares with it (the client, [`priority`]) lives in
//! hippo-replay-client, so the learner does not link the server.
//!
//! Data flow (ARCHITECTURE.md): actors' chunks arrive, are validated and de-duplicated per actor
//! stream (`actors`), get their learning targets computed (`targets`) and are written into
//! a preallocated ring (`store`) at the current maximum priority of the sum tree (`tree`).
//! The learner's requests carry its policy version (lag eviction; a version implausibly far ahead
//! is refused, `versions`) and get stratified
//! prioritized minibatches with keys, importance weights and targets; its priority updates come
//! back by key. A samples-per-insert limiter (`limiter`) paces both sides with timeouts.
//! [`ReplayServer`] ties these together behind one lock, transport-free. [`fuzz`]: the snapshot
//! reader's fuzz entry points.

mod actors;
mod cli;
mod config;
pub mod fuzz;
mod incarnation;
mod limiter;
mod memory;
mod metrics;
mod normalize;
mod pod;
mod server;
mod service;
mod snapshot;
mod store;
mod targets;
// Synthetic chunks: for this crate's tests, its bench and stand-in, and other crates' tests
// (feature `testkit`); never part of the server a process links.
#[cfg(any(test, feature = "testkit"))]
pub mod testkit;
mod tree;
mod versions;

pub use cli::Args as CliArgs;
pub use config::{ReplayConfig, ReplayConfigError};
pub use incarnation::{IncarnationError, next as next_incarnation, path_for as incarnation_path};
pub use normalize::ReturnScaler;
pub use server::{
    Counts, InsertError, Inserted, ReplayServer, Restored, StartError, StreamSummary, Summary,
    UpdateReport,
};
pub use service::{Service, ServiceError};
pub use snapshot::{
    SnapshotError, SnapshotState, loaded_path as snapshot_loaded_path, read as read_snapshot,
    write as write_snapshot,
};
pub use store::SlotMeta;
pub use targets::{StepTargets, chunk_targets, human_gap, priority, rpa_reward};
pub use tree::SumTree;
pub use versions::{ImplausibleVersion, MAX_VERSION_LEAD};
