//! hippo-learner: the HI-PPO update around which the learner process is built, on the policy
//! network of hippo-model (which the actors run too, without gradients).
//!
//! - `batch`: a sampled minibatch as tensors; `loss`: the HI-PPO loss (which samples feed
//!   which term, lag handling, the KL sign); `adam`: Adam on plain tensors (its state is
//!   checkpointed); `learner`: one update and the new priorities; `demo`: the demonstration
//!   memory.
//! - `checkpoint`: atomic, checksummed checkpoints and resume (the file's framing is
//!   hippo-model's); `metrics`: Prometheus and the JSON-lines training log; `link`: the replay
//!   and weights connections (the replay through hippo-replay-client); `trainer`: the loop;
//!   `versions`: the ledger that keeps policy versions from repeating across incarnations.
//! - `config`: the `[learner]` config section; `app`: the process behind the binary (config
//!   resolution with flag overrides, wiring of transport, metrics, learner and loop).
//! - [`fuzz`]: the fuzz entry point of checkpoint loading.

mod adam;
mod app;
mod batch;
mod checkpoint;
mod config;
mod demo;
pub mod fuzz;
mod learner;
mod link;
mod loss;
mod metrics;
mod trainer;
mod versions;

pub use adam::{Adam, AdamConfig};
pub use app::{AppError, Resolved, build_learner, resolve as resolve_config, run};
pub use batch::{BatchInfo, Columns, PriorityInputs, ROW_VALUE_LIMIT, Row, TrainBatch};
pub use checkpoint::{
    Checkpoint, CheckpointConfig, CheckpointError, OPERATIONAL_KEYS, bit_equal,
    decode as decode_checkpoint, encode as encode_checkpoint, load as load_checkpoint,
    load_newest_good, previous_path as previous_checkpoint_path, same_parameters,
    save as save_checkpoint,
};
pub use config::{LearnerConfig, LearnerConfigError};
pub use learner::{Counters, Learner, PriorityParams, UpdatePhases, UpdateReport};
pub use link::{
    Answer, LinkError, RecordingWeights, ReplayLink, TransportReplay, TransportWeights, WeightsSink,
};
pub use loss::{LossConfig, LossOutput, LossStats, Terms, explained_variance, hi_ppo_loss, omega};
pub use metrics::{LearnerMetrics, LogLine, TrainLog};
pub use trainer::{RunSummary, Starvation, StepTimes, StopReason, TrainError, Trainer};
pub use versions::{RESERVATION as VERSION_RESERVATION, VersionLedger, VersionLedgerError};
