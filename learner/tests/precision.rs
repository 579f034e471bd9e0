//! Mixed precision (`model::precision`): bf16 convolutions and feature layer against f32 on the
//! same parameters and batch. The loss terms and the gradient direction must agree within stated
//! tolerances, and the parameters stay f32 whatever the arithmetic.

use hippo_learner::AdamConfig;
use hippo_learner::LearnerConfig;
use hippo_learner::{Columns, Row, TrainBatch};
use hippo_learner::{Learner, PriorityParams};
use hippo_model::{ModelConfig, ObsBatch, Policy, Precision};
use hippo_proto::TARGET_DIM;
use hippo_proto::config::AlgoConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

/// 64 plausible rows (a quarter human) with smooth random images, as the camera gives.
fn batch(cfg: &ModelConfig, seed: u64) -> (TrainBatch, hippo_learner::BatchInfo) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = 64usize;
    let mut c = Columns::with_capacity(n);
    for i in 0..n {
        let raw = [0; 3].map(|_: i32| rng.random_range(-1.5f32..1.5));
        let logp_bend = rng.random_range(-1.6f32..-0.1);
        c.push(Row {
            axis_offset: [0.0; 2],
            target: [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(0.0..1.0),
                1.0,
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ],
            policy_raw: raw,
            policy_bend: rng.random_range(0..5),
            behaviour_logp: logp_bend + rng.random_range(-4.0f32..-0.5),
            behaviour_logp_bend: logp_bend,
            human_translation: [0; 3].map(|_: i32| rng.random_range(-0.9f32..0.9)),
            human_bend: 4,
            intervened: i % 4 == 0,
            safety_override: false,
            adv_rl: rng.random_range(-1.0..1.0),
            adv_h: rng.random_range(-1.0..2.0),
            v_target: rng.random_range(-1.0..1.0),
            ret: rng.random_range(-1.0..1.0),
            is_weight: rng.random_range(0.3..1.0),
            behaviour_value: rng.random_range(-0.5..0.5),
            reward_rpa: 0.0,
            lag: 0,
            demo: false,
        })
        .unwrap();
    }
    let side = cfg.obs_side;
    let rgb: Vec<u8> = (0..n * side * side * 3)
        .map(|k| {
            let (img, px) = (k / (side * side * 3), k % (side * side * 3));
            let (y, x) = (px / (side * 3), (px / 3) % side);
            ((x * 2 + y + img * 7) % 256) as u8
        })
        .collect();
    let obs = Tensor::from_slice(&rgb).view([n as i64, side as i64, side as i64, 3]);
    c.into_batch(obs, Device::Cpu).unwrap()
}

fn learner(cfg: &ModelConfig) -> Learner {
    let lcfg = LearnerConfig::default();
    Learner::new(
        cfg,
        Device::Cpu,
        3,
        AdamConfig::default(),
        lcfg.loss_config(&AlgoConfig::default()),
        lcfg.max_grad_norm,
    )
    .unwrap()
}

/// The flattened gradient of every parameter after one backward pass of the loss.
fn gradient(l: &Learner, b: &TrainBatch) -> Tensor {
    let out = l.net().forward(&b.obs, &b.target);
    let loss = hippo_learner::hi_ppo_loss(&out, b, &l.loss_cfg);
    for (_, v) in l.net().sorted_variables() {
        let mut g = v.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
    loss.total.backward();
    let parts: Vec<Tensor> = l
        .net()
        .sorted_variables()
        .into_iter()
        .map(|(_, v)| {
            let g = v.grad();
            if g.defined() {
                g.flatten(0, -1)
            } else {
                v.zeros_like().flatten(0, -1)
            }
        })
        .collect();
    Tensor::cat(&parts, 0)
}

#[test]
fn bf16_loss_terms_agree_with_f32() {
    let cfg = ModelConfig::default();
    let (b, _) = batch(&cfg, 1);
    let mut l = learner(&cfg);
    let f = l.evaluate_loss(&b).unwrap().terms();
    l.set_precision(Precision::Bf16);
    let h = l.evaluate_loss(&b).unwrap().terms();
    for (k, (f, h)) in f.iter().zip(h.iter()).enumerate() {
        let rel = (h - f).abs() / f.abs().max(0.01);
        // bf16 rounds each product to 8 mantissa bits (~0.4 %); summed over the layers the
        // features move by about 1 %: 3 % bounds every term with margin, and a wrong cast (u8
        // pixels not scaled, weights not cast back) is off by far more.
        assert!(rel < 0.03, "term {k}: f32 {f} bf16 {h} (rel {rel})");
    }
    // Not the same arithmetic: the check above is not comparing f32 with itself.
    assert_ne!(f, h);
}

#[test]
fn bf16_gradient_points_where_the_f32_one_does() {
    let cfg = ModelConfig::default();
    let (b, _) = batch(&cfg, 2);
    let mut l = learner(&cfg);
    let gf = gradient(&l, &b);
    l.set_precision(Precision::Bf16);
    let gh = gradient(&l, &b);
    assert_eq!(
        gh.kind(),
        Kind::Float,
        "gradients reach the f32 parameters in f32"
    );
    let cos = (&gf * &gh).sum(Kind::Double).double_value(&[])
        / (gf.norm().double_value(&[]) * gh.norm().double_value(&[]));
    let ratio = gh.norm().double_value(&[]) / gf.norm().double_value(&[]);
    assert!(cos > 0.99, "cosine {cos}");
    assert!((ratio - 1.0).abs() < 0.05, "norm ratio {ratio}");
}

#[test]
fn bf16_training_keeps_f32_parameters_and_moves_them() {
    let cfg = ModelConfig::tiny();
    let (b, info) = batch(&cfg, 3);
    let mut l = learner(&cfg);
    l.set_precision(Precision::Bf16);
    let before = l.weights_bytes().unwrap();
    let prio = PriorityParams {
        gap_beta: 0.5,
        epsilon: 1e-3,
    };
    let r = l.update(&b, &info, prio).unwrap();
    assert!(!r.skipped);
    assert_eq!(r.priorities.len(), 64);
    assert!(r.priorities.iter().all(|p| p.is_finite() && *p > 0.0));
    assert_ne!(l.weights_bytes().unwrap(), before);
    for (name, v) in l.net().sorted_variables() {
        assert_eq!(v.kind(), Kind::Float, "{name}");
    }
}

#[test]
fn bf16_inference_is_close_to_f32() {
    let cfg = ModelConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let rgb: Vec<u8> = (0..8 * cfg.obs_bytes()).map(|k| (k % 251) as u8).collect();
    let target: Vec<[f32; TARGET_DIM]> = (0..8)
        .map(|_| [rng.random_range(-1.0..1.0), 0.2, 0.5, 1.0, 0.3, -0.1, -0.5])
        .collect();
    let o = ObsBatch {
        rgb: &rgb,
        target: &target,
    };
    // Same RNG seed: the same noise, so the samples differ only by the arithmetic.
    let mut a = Policy::new(&cfg, Device::Cpu, 5, 9).unwrap();
    let mut h = Policy::new(&cfg, Device::Cpu, 5, 9).unwrap();
    h.set_precision(Precision::Bf16);
    let (fa, ha) = (a.act(&o).unwrap(), h.act(&o).unwrap());
    for i in 0..8 {
        assert!((fa.value[i] - ha.value[i]).abs() < 0.02, "value {i}");
        for d in 0..3 {
            assert!((fa.raw[i][d] - ha.raw[i][d]).abs() < 0.02, "raw {i} {d}");
        }
    }
}
