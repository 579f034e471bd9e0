//! Fuzz entry point of checkpoint loading (ARCHITECTURE.md, "Fuzzing"), shared by the property
//! tests (`learner/tests/fuzz_checkpoint.rs`) and the cargo-fuzz target `learner_checkpoint`
//! (`fuzz/`). The framing and its checksum are hippo-model's (`hippo_model::fuzz`); this is the
//! learner's content: the header, the config comparison and the restore.

use std::path::Path;

use hippo_model::ModelConfig;
use hippo_proto::config::AlgoConfig;

use crate::checkpoint::{CheckpointConfig, decode};
use crate::config::LearnerConfig;

/// The config in force the fuzzed checkpoint is resumed into: the tiny network, so that a file
/// of its architecture gets as far as the restore.
pub fn resume_config() -> CheckpointConfig {
    CheckpointConfig {
        algo: AlgoConfig::default(),
        learner: LearnerConfig {
            model: ModelConfig::tiny(),
            ..LearnerConfig::default()
        },
    }
}

/// `data` as a checkpoint resumed with `--allow-config-change` into [`resume_config`]: decoded,
/// compared, restored on the CPU; true when the learner was rebuilt. Must never panic.
pub fn checkpoint(data: &[u8]) -> bool {
    let Ok(ck) = decode(Path::new("<fuzz>"), data) else {
        return false;
    };
    let current = resume_config();
    if ck.check_config(&current, true).is_err() {
        return false;
    }
    let l = &current.learner;
    ck.restore(
        tch::Device::Cpu,
        l.adam_config(),
        l.loss_config(&current.algo),
        l.max_grad_norm,
    )
    .is_ok()
}

/// [`checkpoint`] of `data` with a valid checksum (`hippo_model::fuzz::restamp`).
pub fn checkpoint_restamped(data: &[u8]) -> bool {
    let mut v = data.to_vec();
    hippo_model::fuzz::restamp(&mut v);
    checkpoint(&v)
}
