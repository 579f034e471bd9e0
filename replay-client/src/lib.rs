//! hippo-replay-client: what a process needs to talk to the replay server, without the server.
//!
//! - [`ReplayClient`]: the learner's side of the replay protocol over proto's transport (request
//!   a minibatch, get the matching answer, send priorities back);
//! - [`priority`] and [`human_gap`]: the paper's priority formula, shared with the server so
//!   insert-time and learner-time priorities are one definition.

mod client;
mod priority;

pub use client::{ClientError, Draw, ReplayClient};
pub use priority::{human_gap, priority};
