//! Checkpoints: bit-identical round trip of parameters and Adam state, identical continuation
//! after a resume, and clear refusals of corrupt or mismatched files.

use std::path::PathBuf;

use hippo_learner::LearnerConfig;
use hippo_learner::{BatchInfo, Columns, Row, TrainBatch};
use hippo_learner::{CheckpointConfig, CheckpointError, bit_equal, same_parameters};
use hippo_learner::{Learner, PriorityParams};
use hippo_model::{CheckpointReadError, DecodeError};
use hippo_model::{ModelConfig, set_threads};
use hippo_proto::config::AlgoConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

const PRIO: PriorityParams = PriorityParams {
    gap_beta: 1.0,
    epsilon: 0.01,
};

/// A checkpoint path in a fresh folder, removed with the returned guard.
fn tmp(name: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::Builder::new()
        .prefix(&format!("hippo-learner-ckpt-{name}-"))
        .tempdir()
        .unwrap();
    let path = dir.path().join("ck.hck");
    (dir, path)
}

fn config() -> CheckpointConfig {
    let learner = LearnerConfig {
        model: ModelConfig::tiny(),
        lr: 1e-3,
        ..Default::default()
    };
    CheckpointConfig {
        algo: AlgoConfig::default(),
        learner,
    }
}

fn new_learner(c: &CheckpointConfig) -> Learner {
    Learner::new(
        &c.learner.model,
        Device::Cpu,
        c.learner.seed,
        c.learner.adam_config(),
        c.learner.loss_config(&c.algo),
        c.learner.max_grad_norm,
    )
    .unwrap()
}

/// Batch `k` of a deterministic sequence: random images, mixed agent / human rows.
fn batch(k: u64) -> (TrainBatch, BatchInfo) {
    let mut rng = ChaCha8Rng::seed_from_u64(1000 + k);
    let n = 32;
    let mut cols = Columns::with_capacity(n);
    for i in 0..n {
        let human = i % 3 == 0;
        cols.push(Row {
            target: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            policy_raw: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            policy_bend: rng.random_range(0..5),
            behaviour_logp: rng.random_range(-5.0..-2.0),
            // Bend part in [-1.6, 0]: the translation part is the (negative) rest.
            behaviour_logp_bend: rng.random_range(-1.6..0.0),
            human_translation: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            human_bend: rng.random_range(0..5),
            intervened: human,
            safety_override: i % 7 == 3,
            reward_rpa: rng.random_range(-0.5..1.0),
            adv_rl: rng.random_range(-1.0..1.0),
            adv_h: if human {
                rng.random_range(-1.0..2.0)
            } else {
                0.0
            },
            v_target: rng.random_range(-1.0..1.0),
            ret: rng.random_range(-1.0..1.0),
            is_weight: rng.random_range(0.3..1.0),
            behaviour_value: rng.random_range(-1.0..1.0),
            lag: rng.random_range(0..4),
            axis_offset: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            demo: false,
        })
        .unwrap();
    }
    let rgb: Vec<u8> = (0..n * 36 * 36 * 3).map(|_| rng.random()).collect();
    let obs = Tensor::from_slice(&rgb).view([n as i64, 36, 36, 3]);
    cols.into_batch(obs, Device::Cpu).unwrap()
}

fn train(l: &mut Learner, range: std::ops::Range<u64>) {
    for k in range {
        let (b, i) = batch(k);
        l.update(&b, &i, PRIO).unwrap();
    }
}

fn same_adam(a: &Learner, b: &Learner) -> bool {
    let (sa, sb) = (a.adam().state_tensors(), b.adam().state_tensors());
    a.adam().step == b.adam().step
        && sa.len() == sb.len()
        && sa
            .iter()
            .zip(&sb)
            .all(|((na, ta), (nb, tb))| na == nb && bit_equal(ta, tb))
}

#[test]
fn round_trip_is_bit_identical() {
    set_threads(2);
    let c = config();
    let mut l = new_learner(&c);
    train(&mut l, 0..3);
    let (_path_dir, path) = tmp("roundtrip");
    hippo_learner::save_checkpoint(&path, &l, &c).unwrap();
    // The temporary was renamed into place: no other file beside it, owner-only.
    let dir = path.parent().unwrap();
    let tmps: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(tmps.is_empty(), "{tmps:?}");
    use std::os::unix::fs::MetadataExt;
    assert_eq!(std::fs::metadata(&path).unwrap().mode() & 0o777, 0o600);
    let ck = hippo_learner::load_checkpoint(&path).unwrap();
    assert!(ck.check_config(&c, false).unwrap().is_empty());
    let r = ck
        .restore(
            Device::Cpu,
            c.learner.adam_config(),
            c.learner.loss_config(&c.algo),
            0.5,
        )
        .unwrap();
    assert!(same_parameters(l.net(), r.net()));
    assert!(same_adam(&l, &r));
    assert_eq!(r.adam().step, 3);
    assert!(
        r.adam()
            .state_tensors()
            .iter()
            .any(|(_, t)| t.abs().sum(Kind::Double).double_value(&[]) > 0.0)
    );
    assert_eq!(r.counters, l.counters);
    assert_eq!(r.counters.updates, 3);
    assert_eq!(r.version(), 3);
    assert_eq!(
        hippo_model::RngState::capture(&r.rng),
        hippo_model::RngState::capture(&l.rng)
    );
    // Re-encoding the restored learner gives the same bytes.
    assert_eq!(
        hippo_learner::encode_checkpoint(&r, &c).unwrap(),
        hippo_learner::encode_checkpoint(&l, &c).unwrap()
    );
}

#[test]
fn resume_continues_identically() {
    set_threads(2);
    let c = config();
    let mut straight = new_learner(&c);
    train(&mut straight, 0..6);

    let mut first = new_learner(&c);
    train(&mut first, 0..3);
    let (_path_dir, path) = tmp("resume");
    hippo_learner::save_checkpoint(&path, &first, &c).unwrap();
    drop(first);
    let ck = hippo_learner::load_checkpoint(&path).unwrap();
    let mut resumed = ck
        .restore(
            Device::Cpu,
            c.learner.adam_config(),
            c.learner.loss_config(&c.algo),
            0.5,
        )
        .unwrap();
    train(&mut resumed, 3..6);
    assert!(
        same_parameters(straight.net(), resumed.net()),
        "parameters diverged after resume"
    );
    assert!(
        same_adam(&straight, &resumed),
        "optimizer state diverged after resume"
    );
    assert_eq!(straight.counters, resumed.counters);
}

#[test]
fn corrupt_files_are_refused_with_the_reason() {
    let c = config();
    let l = new_learner(&c);
    let bytes = hippo_learner::encode_checkpoint(&l, &c).unwrap();
    let p = PathBuf::from("x.hck");
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 3] ^= 1;
    let e = hippo_learner::decode_checkpoint(&p, &flipped).unwrap_err();
    assert!(
        matches!(
            e,
            CheckpointError::Read(CheckpointReadError::Decode {
                source: DecodeError::Checksum { .. },
                ..
            })
        ),
        "{e}"
    );
    assert!(e.to_string().contains("checksum"), "{e}");
    let e = hippo_learner::decode_checkpoint(&p, &bytes[..bytes.len() - 10]).unwrap_err();
    assert!(
        matches!(e, CheckpointError::Read(CheckpointReadError::Decode { .. })),
        "{e}"
    );
    let e = hippo_learner::decode_checkpoint(&p, b"HIPPOCKP\x01\x00\x00\x00garbage").unwrap_err();
    assert!(
        e.to_string()
            .contains("checkpoint of format 1 (pre-safetensors), which is no longer read"),
        "{e}"
    );
    let weights = l.weights_bytes().unwrap();
    let e = hippo_learner::decode_checkpoint(&p, &weights).unwrap_err();
    assert!(e.to_string().contains("format \"hippo-weights/2\""), "{e}");
    let e =
        hippo_learner::load_checkpoint(&tmp("missing").1.with_file_name("nope.hck")).unwrap_err();
    assert!(
        matches!(e, CheckpointError::Read(CheckpointReadError::Io { .. })),
        "{e}"
    );
}

#[test]
fn the_policy_weights_of_a_checkpoint_are_the_learners_broadcast() {
    // What an actor or evaluator reads from a checkpoint (hippo-model, no learner built) is
    // byte for byte what the learner broadcast for the same network.
    let c = config();
    let l = new_learner(&c);
    let (_path_dir, path) = tmp("weights");
    hippo_learner::save_checkpoint(&path, &l, &c).unwrap();
    assert_eq!(
        hippo_model::checkpoint_policy_weights(&path).unwrap(),
        l.weights_bytes().unwrap()
    );
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    assert!(matches!(
        hippo_model::checkpoint_policy_weights(&path),
        Err(hippo_model::CheckpointReadError::Decode { .. })
    ));
}

#[test]
fn mismatched_configs_name_the_differing_keys() {
    let c = config();
    let l = new_learner(&c);
    let (_path_dir, path) = tmp("mismatch");
    hippo_learner::save_checkpoint(&path, &l, &c).unwrap();
    let ck = hippo_learner::load_checkpoint(&path).unwrap();

    // Architecture: always refused, with the key.
    let mut arch = c.clone();
    arch.learner.model.hidden_dim = 64;
    match ck.check_config(&arch, true) {
        Err(CheckpointError::Architecture { diffs, .. }) => {
            assert_eq!(
                diffs,
                vec!["learner.model.hidden_dim: here 64, file 32".to_string()]
            )
        }
        other => panic!("expected an architecture error, got {other:?}"),
    }
    // Other settings: refused unless allowed; then returned for a warning.
    let mut other = c.clone();
    other.learner.lr = 5e-4;
    other.algo.kl = false;
    match ck.check_config(&other, false) {
        Err(CheckpointError::Config { diffs, .. }) => {
            assert_eq!(diffs.len(), 2, "{diffs:?}");
            assert!(
                diffs[0].starts_with("algo.kl: here false, file true"),
                "{diffs:?}"
            );
            assert!(
                diffs[1].starts_with("learner.lr: here 0.0005, file 0.001"),
                "{diffs:?}"
            );
        }
        other => panic!("expected a config error, got {other:?}"),
    }
    assert_eq!(ck.check_config(&other, true).unwrap().len(), 2);
    // Operational keys may change freely.
    let mut ops = c.clone();
    ops.learner.max_updates = 99;
    ops.learner.checkpoint_path = "elsewhere.hck".into();
    ops.learner.threads = 1;
    assert!(ck.check_config(&ops, false).unwrap().is_empty());
    // A checkpoint's tensors that do not fit the network are named too.
    let mut short = ck.clone();
    short
        .tensors
        .retain(|t| !t.name.starts_with("adam_v/value"));
    match short.restore(
        Device::Cpu,
        c.learner.adam_config(),
        c.learner.loss_config(&c.algo),
        0.5,
    ) {
        Err(CheckpointError::Architecture { diffs, .. }) => {
            assert!(
                diffs.iter().any(|d| d.contains("adam_v/value.weight")),
                "{diffs:?}"
            )
        }
        Err(e) => panic!("expected an architecture error, got {e}"),
        Ok(_) => panic!("expected an architecture error"),
    }
}

#[test]
fn a_non_finite_batch_leaves_the_weights_and_version_alone() {
    set_threads(2);
    let c = config();
    let mut l = new_learner(&c);
    train(&mut l, 0..1);
    let before = hippo_learner::encode_checkpoint(&l, &c).unwrap();
    // A NaN return makes the value loss and every gradient NaN.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut cols = Columns::with_capacity(4);
    for i in 0..4 {
        cols.push(Row {
            ret: if i == 2 { f32::NAN } else { 0.5 },
            is_weight: 1.0,
            policy_bend: rng.random_range(0..5),
            behaviour_logp: -3.0,
            behaviour_logp_bend: -1.0,
            human_bend: 4,
            ..Default::default()
        })
        .unwrap();
    }
    let obs = Tensor::zeros([4, 36, 36, 3], (Kind::Uint8, Device::Cpu));
    let (b, i) = cols.into_batch(obs, Device::Cpu).unwrap();
    let r = l.update(&b, &i, PRIO).unwrap();
    assert!(r.skipped && r.priorities.is_empty());
    assert_eq!((l.counters.updates, l.counters.skipped_nonfinite), (1, 1));
    let mut after_l = l;
    after_l.counters.skipped_nonfinite = 0;
    assert_eq!(
        hippo_learner::encode_checkpoint(&after_l, &c).unwrap(),
        before,
        "parameters or Adam state moved"
    );
}
