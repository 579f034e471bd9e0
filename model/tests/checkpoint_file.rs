//! The checkpoint framing and the policy-weights reader: the weights come out as the network's
//! own broadcast payload, optimiser state is skipped, and a damaged file is an error, never a
//! panic.

use std::path::{Path, PathBuf};

use hippo_model::{
    CheckpointReadError, DecodeError, ModelConfig, PolicyNet, checkpoint_policy_weights,
    decode_checkpoint, encode_checkpoint, encode_weights, policy_weights_from_checkpoint,
};
use tch::Device;

mod common;
use common::checkpoint_of;

/// A checkpoint path in a fresh folder, removed with the returned guard.
fn tmp(name: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::Builder::new()
        .prefix(&format!("hippo-model-ck-{name}-"))
        .tempdir()
        .unwrap();
    let path = dir.path().join("ck.hck");
    (dir, path)
}

#[test]
fn policy_weights_are_the_networks_broadcast_payload() {
    let net = PolicyNet::new(&ModelConfig::tiny(), Device::Cpu, 7).unwrap();
    let bytes = checkpoint_of(&net);
    let (_path_dir, path) = tmp("same");
    std::fs::write(&path, &bytes).unwrap();
    assert_eq!(
        checkpoint_policy_weights(&path).unwrap(),
        encode_weights(&net).unwrap()
    );
    // The full decode still sees every tensor.
    let all = decode_checkpoint(&bytes).unwrap();
    assert_eq!(all.tensors.len(), 2 * net.sorted_variables().len());
}

#[test]
fn damaged_checkpoints_are_errors() {
    let net = PolicyNet::new(&ModelConfig::tiny(), Device::Cpu, 7).unwrap();
    let bytes = checkpoint_of(&net);
    let p = Path::new("test.hck");
    // Every cut (a sample of them: the file is large) is refused, never a panic.
    let step = (bytes.len() / 257).max(1);
    for n in (0..bytes.len()).step_by(step) {
        assert!(
            policy_weights_from_checkpoint(p, &bytes[..n]).is_err(),
            "cut at {n}"
        );
    }
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x40;
    assert!(matches!(
        policy_weights_from_checkpoint(p, &flipped),
        Err(CheckpointReadError::Decode {
            source: DecodeError::Checksum { .. },
            ..
        })
    ));
    // A weights payload is not a checkpoint.
    assert!(matches!(
        policy_weights_from_checkpoint(p, &encode_weights(&net).unwrap()),
        Err(CheckpointReadError::Decode {
            source: DecodeError::Format { .. },
            ..
        })
    ));
    assert!(matches!(
        checkpoint_policy_weights(&tmp("missing").1.with_file_name("nope.hck")),
        Err(CheckpointReadError::Io { .. })
    ));
}

#[test]
fn a_checkpoint_without_its_architecture_or_parameters_is_refused() {
    let net = PolicyNet::new(&ModelConfig::tiny(), Device::Cpu, 7).unwrap();
    let p = Path::new("test.hck");
    let no_arch = encode_checkpoint(
        &serde_json::json!({ "config": {} }),
        &net.sorted_variables(),
    )
    .unwrap();
    assert!(matches!(
        policy_weights_from_checkpoint(p, &no_arch),
        Err(CheckpointReadError::Decode {
            source: DecodeError::Json(_),
            ..
        })
    ));
    let header = serde_json::json!({ "config": { "learner": { "model": net.config() } } });
    let mut vars = net.sorted_variables();
    vars.pop();
    let missing = encode_checkpoint(&header, &vars).unwrap();
    assert!(matches!(
        policy_weights_from_checkpoint(p, &missing),
        Err(CheckpointReadError::Decode {
            source: DecodeError::Architecture(_),
            ..
        })
    ));
}
