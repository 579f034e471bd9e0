//! hippo-actor: steps envs with the current policy, lets the supervisor (or a person) take over,
//! and sends the transitions to the replay server.
//!
//! One actor process runs E envs in lock-step: one batched forward pass of the policy
//! (hippo-model's, CPU, no gradients) per step, then each env's supervisor decides who acts
//! (M_t). Steps are cut into chunks (`chunker`) and queued in a bounded `outbox`; weights are
//! picked up between steps without blocking. [`run_actor`] is the actor process,
//! [`run_evaluator`] the periodic evaluator, [`evaluate`] a one-off evaluation.

mod actor;
mod chunker;
mod config;
mod console;
mod demo;
mod error;
mod eval;
mod evaluator;
mod files;
mod intervention;
mod metrics;
mod outbox;
mod person;
mod record;
mod seeds;

pub use actor::{ActorSetup, ActorSummary, run as run_actor};
pub use config::{ActorConfig, check_reward_bound};
pub use console::{ConsoleLink, FrameInfo};
pub use demo::{
    DEMO_VERSION, DemoError, DemoRecorder, DemoSource, DemoStep, Takeover, read as read_demo,
    takeovers, write as write_demo,
};
pub use error::ActorError;
pub use eval::{EvalFile, EvalMode, EvalReport, evaluate, table as eval_table};
pub use evaluator::{
    DURING_COLONS, EvaluatorMetrics, EvaluatorSetup, EvaluatorSummary, run as run_evaluator,
};
pub use metrics::ActorMetrics;
pub use seeds::episode_seed;
