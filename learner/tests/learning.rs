//! Learning checks at fixed seeds on a tiny synthetic task (no simulator): a contextual bandit
//! whose context is the 4-d target vector. The expert's bend is the quadrant of (x0, x1), or
//! "none" when x2 > 0.5; its translation is (0.8 x0, -0.5 x1, 0.3). As in the simulator, bends
//! are mode-exclusive with translation: the executed translation is tanh(u) when the bend is
//! "none" and zero otherwise. Reward: 1 for the expert's bend plus 1 - ||a_exec - a*||^2.
//! Translation quality is measured where the expert translates (bend "none").

use hippo_learner::AdamConfig;
use hippo_learner::LossConfig;
use hippo_learner::{Columns, Row};
use hippo_learner::{Learner, PriorityParams};
use hippo_model::{ModelConfig, ObsBatch, Policy, set_threads};
use hippo_proto::BEND_NONE;
use hippo_proto::TARGET_DIM;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

const PRIO: PriorityParams = PriorityParams {
    gap_beta: 1.0,
    epsilon: 0.01,
};

fn expert(x: &[f32; TARGET_DIM]) -> (u8, [f32; 3]) {
    let bend = if x[2] > 0.5 {
        4
    } else {
        match (x[0] > 0.0, x[1] > 0.0) {
            (true, true) => 0,
            (false, true) => 1,
            (false, false) => 2,
            (true, false) => 3,
        }
    };
    (bend, [0.8 * x[0], -0.5 * x[1], 0.3])
}

fn reward(x: &[f32; TARGET_DIM], a: &[f32; 3], b: u8) -> f32 {
    let (eb, ea) = expert(x);
    let exec = if b == BEND_NONE { *a } else { [0.0; 3] };
    let err: f32 = (0..3).map(|d| (exec[d] - ea[d]).powi(2)).sum();
    (b == eb) as u8 as f32 + 1.0 - err
}

fn contexts(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f32; TARGET_DIM]> {
    // Every entry of the state vector varies; the expert reads the first three only, so the
    // others are distractors the policy must learn to ignore.
    (0..n)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0f32..1.0)))
        .collect()
}

struct Eval {
    reward: f64,
    bend_agreement: f64,
    translation_mae: f64,
}

/// Greedy policy on fixed contexts.
fn evaluate(policy: &Policy, xs: &[[f32; TARGET_DIM]], rgb: &[u8]) -> Eval {
    let g = policy.act_greedy(&ObsBatch { rgb, target: xs }).unwrap();
    let n = xs.len() as f64;
    let n_none = xs.iter().filter(|x| expert(x).0 == BEND_NONE).count() as f64;
    let mut e = Eval {
        reward: 0.0,
        bend_agreement: 0.0,
        translation_mae: 0.0,
    };
    for (i, x) in xs.iter().enumerate() {
        let (eb, ea) = expert(x);
        e.reward += reward(x, &g.action[i], g.bend[i]) as f64 / n;
        e.bend_agreement += (g.bend[i] == eb) as u8 as f64 / n;
        if eb == BEND_NONE {
            e.translation_mae += (0..3)
                .map(|d| (g.action[i][d] - ea[d]).abs() as f64)
                .sum::<f64>()
                / (3.0 * n_none);
        }
    }
    e
}

fn learner(loss: LossConfig, lr: f64, seed: u64) -> Learner {
    let adam = AdamConfig {
        lr,
        ..AdamConfig::default()
    };
    Learner::new(&ModelConfig::tiny(), Device::Cpu, seed, adam, loss, 0.5).unwrap()
}

fn zero_obs(n: usize) -> Tensor {
    Tensor::zeros([n as i64, 36, 36, 3], (Kind::Uint8, Device::Cpu))
}

#[test]
fn ppo_raises_the_return_of_a_continuous_and_discrete_task() {
    set_threads(1);
    let cfg = ModelConfig::tiny();
    let loss = {
        let mut c = LossConfig::default();
        c.algo.bcs = false;
        c.algo.kl = false;
        c.algo.per = false;
        c.learner.entropy_coef = 0.0;
        c
    };
    let mut l = learner(loss, 3e-3, 1);
    let mut actor = Policy::new(&cfg, Device::Cpu, 0, 2).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let eval_x = contexts(&mut ChaCha8Rng::seed_from_u64(99), 512);
    let eval_rgb = vec![0u8; 512 * cfg.obs_bytes()];
    actor.load_weights(&l.weights_bytes().unwrap()).unwrap();
    let before = evaluate(&actor, &eval_x, &eval_rgb);
    let n = 256;
    let rgb = vec![0u8; n * cfg.obs_bytes()];
    for _ in 0..100 {
        // The actor acts with the broadcast weights; PPO runs 4 epochs on the batch, so the
        // ratio moves away from 1 and clipping is exercised.
        actor.load_weights(&l.weights_bytes().unwrap()).unwrap();
        let xs = contexts(&mut rng, n);
        let out = actor
            .act(&ObsBatch {
                rgb: &rgb,
                target: &xs,
            })
            .unwrap();
        let mut cols = Columns::with_capacity(n);
        for (i, x) in xs.iter().enumerate() {
            let r = reward(x, &out.action[i], out.bend[i]);
            cols.push(Row {
                target: *x,
                policy_raw: out.raw[i],
                policy_bend: out.bend[i],
                behaviour_logp: out.logp[i],
                behaviour_logp_bend: out.logp_bend[i],
                adv_rl: r - out.value[i],
                v_target: r,
                ret: r,
                is_weight: 1.0,
                behaviour_value: out.value[i],
                human_bend: 4,
                ..Default::default()
            })
            .unwrap();
        }
        let (batch, info) = cols.into_batch(zero_obs(n), Device::Cpu).unwrap();
        for _ in 0..4 {
            l.update(&batch, &info, PRIO).unwrap();
        }
    }
    actor.load_weights(&l.weights_bytes().unwrap()).unwrap();
    let after = evaluate(&actor, &eval_x, &eval_rgb);
    eprintln!(
        "PPO: reward {:.3} -> {:.3}, bend agreement {:.3} -> {:.3}, translation MAE {:.3} -> {:.3}",
        before.reward,
        after.reward,
        before.bend_agreement,
        after.bend_agreement,
        before.translation_mae,
        after.translation_mae
    );
    // +0.4 (was +0.5 over 60 updates when every step's translation earned reward): now the
    // translation earns reward only on "none" steps (a quarter of the contexts), so nearly all of
    // the gain is the bend's (+1 per newly agreeing context: 0.23 -> 0.72 agreement ~ +0.49).
    assert!(
        after.reward > before.reward + 0.4,
        "{} -> {}",
        before.reward,
        after.reward
    );
    assert!(
        after.bend_agreement > 0.7,
        "bend agreement {}",
        after.bend_agreement
    );
    assert!(
        after.translation_mae < before.translation_mae,
        "translation did not improve"
    );
}

/// A batch of expert (human) demonstrations.
fn expert_batch(
    rng: &mut ChaCha8Rng,
    n: usize,
) -> (hippo_learner::TrainBatch, hippo_learner::BatchInfo) {
    let xs = contexts(rng, n);
    let mut cols = Columns::with_capacity(n);
    for x in &xs {
        let (b, a) = expert(x);
        // A human bend step carries a placeholder zero translation (`Action::bend`).
        let a = if b == BEND_NONE { a } else { [0.0; 3] };
        cols.push(Row {
            target: *x,
            human_translation: a,
            human_bend: b,
            intervened: true,
            adv_h: 1.0,
            adv_rl: 0.0,
            v_target: 1.0,
            ret: 1.0,
            is_weight: 1.0,
            ..Default::default()
        })
        .unwrap();
    }
    cols.into_batch(zero_obs(n), Device::Cpu).unwrap()
}

fn imitate(loss: LossConfig, updates: usize) -> (Eval, Learner) {
    set_threads(1);
    let cfg = ModelConfig::tiny();
    let mut l = learner(loss, 3e-3, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for _ in 0..updates {
        let (b, i) = expert_batch(&mut rng, 128);
        l.update(&b, &i, PRIO).unwrap();
    }
    let p = Policy::new(&cfg, Device::Cpu, 0, 0).unwrap();
    p.load_weights(&l.weights_bytes().unwrap()).unwrap();
    let xs = contexts(&mut ChaCha8Rng::seed_from_u64(77), 1000);
    (evaluate(&p, &xs, &vec![0u8; 1000 * cfg.obs_bytes()]), l)
}

#[test]
fn behaviour_cloning_matches_the_expert() {
    let loss = {
        let mut c = LossConfig::default();
        c.algo.bcs = true;
        c.algo.kl = false;
        c.learner.bcs_alpha = 1.0;
        c
    };
    let (e, _) = imitate(loss, 800);
    eprintln!(
        "BC: bend agreement {:.3}, translation MAE {:.4}",
        e.bend_agreement, e.translation_mae
    );
    assert!(
        e.bend_agreement > 0.95,
        "bend agreement {}",
        e.bend_agreement
    );
    assert!(
        e.translation_mae < 0.05,
        "translation MAE {}",
        e.translation_mae
    );
}

#[test]
fn kl_imitation_pulls_towards_the_expert() {
    // With the KL term minimised (the stated intent of paper eq. 9, not its literal sign), the
    // policy converges on the expert: its mean on atanh(a*), its sigma on sigma_H.
    let loss = {
        let mut c = LossConfig::default();
        c.algo.bcs = false;
        c.algo.kl = true;
        c.learner.kl_lambda = 1.0;
        c
    };
    let (e, l) = imitate(loss.clone(), 500);
    let log_std: Vec<f64> = {
        let t = l.net().var_store().variables()["log_std"].to_kind(Kind::Double);
        Vec::<f64>::try_from(&t).unwrap()
    };
    eprintln!(
        "KL: bend agreement {:.3}, translation MAE {:.4}, log_std {log_std:?}",
        e.bend_agreement, e.translation_mae
    );
    assert!(
        e.bend_agreement > 0.95,
        "bend agreement {}",
        e.bend_agreement
    );
    assert!(
        e.translation_mae < 0.05,
        "translation MAE {}",
        e.translation_mae
    );
    // log_std started at -0.5 and moves towards ln 0.3 = -1.204.
    for s in log_std {
        assert!(s < -0.8, "log_std {s} did not move towards ln sigma_H");
    }
}
