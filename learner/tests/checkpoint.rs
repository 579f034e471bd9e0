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

mod common;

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
    common::learner_for(c)
}

/// The rows and images of batch `k` of a deterministic sequence: random images, mixed agent /
/// human rows.
fn rows(k: u64) -> (Vec<Row>, Vec<u8>) {
    let mut rng = ChaCha8Rng::seed_from_u64(1000 + k);
    let n = 32;
    let rows = (0..n)
        .map(|i| {
            let human = i % 3 == 0;
            Row {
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
            }
        })
        .collect();
    let rgb: Vec<u8> = (0..n * 36 * 36 * 3).map(|_| rng.random()).collect();
    (rows, rgb)
}

/// The batch of `rows` (keyed by their index) with `rgb`, one 36x36 image per row.
fn build(rows: &[(usize, Row)], rgb: &[u8]) -> (TrainBatch, BatchInfo) {
    let px = 36 * 36 * 3;
    let mut cols = Columns::with_capacity(rows.len());
    let mut images = Vec::with_capacity(rows.len() * px);
    for (i, r) in rows {
        let key = hippo_proto::TransitionKey {
            slot: *i as u64,
            generation: 1,
        };
        cols.push_keyed(*r, key, false).unwrap();
        images.extend_from_slice(&rgb[i * px..(i + 1) * px]);
    }
    let obs = Tensor::from_slice(&images).view([rows.len() as i64, 36, 36, 3]);
    cols.into_batch(obs, Device::Cpu).unwrap()
}

/// Batch `k` of a deterministic sequence: random images, mixed agent / human rows.
fn batch(k: u64) -> (TrainBatch, BatchInfo) {
    let (rows, rgb) = rows(k);
    build(&rows.into_iter().enumerate().collect::<Vec<_>>(), &rgb)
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

/// The largest absolute difference between two learners' parameters, and the largest
/// parameter move of `b` from `before`.
fn parameter_gaps(a: &Learner, b: &Learner, before: &Learner) -> (f64, f64) {
    let (va, vb, v0) = (
        a.net().sorted_variables(),
        b.net().sorted_variables(),
        before.net().sorted_variables(),
    );
    let mut gap: f64 = 0.0;
    let mut moved: f64 = 0.0;
    for (((_, ta), (_, tb)), (_, t0)) in va.iter().zip(&vb).zip(&v0) {
        gap = gap.max((ta - tb).abs().max().double_value(&[]));
        moved = moved.max((tb - t0).abs().max().double_value(&[]));
    }
    (gap, moved)
}

#[test]
fn bad_rows_are_dropped_and_the_batch_trains_as_without_them() {
    set_threads(2);
    let c = config();
    let (mut rows, rgb) = rows(0);
    // Row 5 (an agent step) has a NaN return; row 9 (a human step) a finite but absurd r' of
    // 1e30 (beyond ROW_VALUE_LIMIT, which would overflow the loss in f32).
    rows[5].ret = f32::NAN;
    rows[9].reward_rpa = 1e30;
    rows[9].adv_h = 1e30;
    let all: Vec<(usize, Row)> = rows.iter().copied().enumerate().collect();
    let clean: Vec<(usize, Row)> = all
        .iter()
        .copied()
        .filter(|(i, _)| *i != 5 && *i != 9)
        .collect();
    let (bad_batch, bad_info) = build(&all, &rgb);
    let (clean_batch, clean_info) = build(&clean, &rgb);
    assert_eq!(bad_info.bad_rows(), 2);
    assert_eq!(
        (bad_info.bad[5], bad_info.bad[9], bad_info.bad[4]),
        (true, true, false)
    );

    let start = new_learner(&c);
    let mut with_bad = new_learner(&c);
    let mut without = new_learner(&c);
    let r_bad = with_bad.update(&bad_batch, &bad_info, PRIO).unwrap();
    let r_clean = without.update(&clean_batch, &clean_info, PRIO).unwrap();
    assert!(!r_bad.skipped && !r_clean.skipped);

    // The same update as on the 30 clean rows alone: every loss term, every count and the
    // gradient norm (the sums differ only by the bad rows' exact zeros, whose order of
    // summation may round the last bit).
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-5 * (1.0 + a.abs().max(b.abs()));
    for (x, y) in r_bad.stats.terms().iter().zip(r_clean.stats.terms()) {
        assert!(close(*x, y), "{:?} vs {:?}", r_bad.stats, r_clean.stats);
    }
    assert!(close(r_bad.grad_norm, r_clean.grad_norm));
    assert!(close(
        r_bad.stats.explained_variance,
        r_clean.stats.explained_variance
    ));
    assert!(close(
        r_bad.stats.reward_rpa_mean,
        r_clean.stats.reward_rpa_mean
    ));
    assert!(close(
        r_bad.stats.human_gap_mean,
        r_clean.stats.human_gap_mean
    ));
    assert_eq!(
        (r_bad.stats.agent_steps, r_bad.stats.human_steps),
        (r_clean.stats.agent_steps, r_clean.stats.human_steps)
    );
    assert_eq!((r_bad.stats.dropped_bad, r_clean.stats.dropped_bad), (2, 0));
    assert_eq!(r_bad.stats.dropped_lag, r_clean.stats.dropped_lag);
    assert_eq!(r_bad.is_weight_min, r_clean.is_weight_min);
    // The same parameters after the step, which moved them by far more than the gap (Adam's
    // first step moves a parameter by up to lr = 1e-3).
    let (gap, moved) = parameter_gaps(&with_bad, &without, &start);
    assert!(gap < 1e-6 && moved > 1e-4, "gap {gap}, moved {moved}");
    assert_eq!(
        (with_bad.counters.dropped_bad, without.counters.dropped_bad),
        (2, 0)
    );
    assert_eq!(
        (with_bad.version(), with_bad.counters.skipped_nonfinite),
        (1, 0)
    );

    // Priorities: the clean rows' as without the bad ones; each bad row gets the lowest of
    // the sound rows' (not the replay's top priority for new data).
    assert_eq!(r_bad.priorities.len(), 32);
    let sound: Vec<f32> = (0..32)
        .filter(|i| *i != 5 && *i != 9)
        .map(|i| r_bad.priorities[i])
        .collect();
    for (p, q) in sound.iter().zip(&r_clean.priorities) {
        assert!((p - q).abs() <= 1e-5, "{p} vs {q}");
    }
    let low = sound.iter().copied().fold(f32::INFINITY, f32::min);
    assert_eq!((r_bad.priorities[5], r_bad.priorities[9]), (low, low));
    assert!(low >= PRIO.epsilon && sound.iter().any(|p| *p > low));
}

#[test]
fn a_batch_of_bad_rows_only_takes_no_step_and_sends_them_the_floor_priority() {
    set_threads(2);
    let c = config();
    let mut l = new_learner(&c);
    train(&mut l, 0..1);
    let before = hippo_learner::encode_checkpoint(&l, &c).unwrap();
    // Every row has a NaN return: nothing sound to learn from.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut cols = Columns::with_capacity(4);
    for _ in 0..4 {
        cols.push(Row {
            ret: f32::NAN,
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
    // No step; each row goes back with epsilon, the formula's floor (no sound row to take the
    // lowest of), so the replay stops drawing them.
    assert!(r.skipped);
    assert_eq!(r.priorities, vec![PRIO.epsilon; 4]);
    assert_eq!(
        (
            l.counters.updates,
            l.counters.skipped_nonfinite,
            l.counters.dropped_bad
        ),
        (1, 1, 4)
    );
    let mut after_l = l;
    after_l.counters.skipped_nonfinite = 0;
    after_l.counters.dropped_bad = 0;
    assert_eq!(
        hippo_learner::encode_checkpoint(&after_l, &c).unwrap(),
        before,
        "parameters or Adam state moved"
    );
}

#[test]
fn a_corrupt_newest_checkpoint_resumes_from_the_previous_one() {
    set_threads(2);
    let c = config();
    let (_dir, path) = tmp("previous");
    let previous = hippo_learner::previous_checkpoint_path(&path);
    assert_eq!(previous, path.with_file_name("ck.previous.hck"));
    let mut l = new_learner(&c);
    train(&mut l, 0..1);
    hippo_learner::save_checkpoint(&path, &l, &c).unwrap();
    assert!(
        !previous.exists(),
        "nothing to keep before the first checkpoint"
    );
    train(&mut l, 1..2);
    hippo_learner::save_checkpoint(&path, &l, &c).unwrap();
    let updates = |p: &std::path::Path| hippo_learner::load_checkpoint(p).unwrap().counters.updates;
    assert_eq!((updates(&path), updates(&previous)), (2, 1));

    // A flipped bit in the newest: the resume reads the previous one.
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10;
    std::fs::write(&path, &bytes).unwrap();
    assert!(hippo_learner::load_checkpoint(&path).is_err());
    let ck = hippo_learner::load_newest_good(&path).unwrap();
    assert_eq!(
        (ck.counters.updates, ck.path.clone()),
        (1, previous.clone())
    );

    // The damaged newest is not kept as the previous one when the next checkpoint replaces it.
    train(&mut l, 2..3);
    hippo_learner::save_checkpoint(&path, &l, &c).unwrap();
    assert_eq!((updates(&path), updates(&previous)), (3, 1));
    // A missing newest reads the previous too; with neither, the newest's error.
    std::fs::remove_file(&path).unwrap();
    assert_eq!(
        hippo_learner::load_newest_good(&path)
            .unwrap()
            .counters
            .updates,
        1
    );
    std::fs::remove_file(&previous).unwrap();
    assert!(matches!(
        hippo_learner::load_newest_good(&path),
        Err(CheckpointError::Read(CheckpointReadError::Io { .. }))
    ));
}
