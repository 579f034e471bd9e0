//! Helpers shared by the learner's integration tests.
#![allow(dead_code)]

use hippo_learner::{BatchInfo, Columns, Row, TrainBatch};
use hippo_model::PolicyOutput;
use tch::{Device, Kind, Tensor};

// The hand formulas the model's tests check the network with (`vals`, `LN_2PI`,
// `log_softmax`, `joint_logp`): one copy, shared.
#[path = "../../../model/tests/common/mod.rs"]
mod hand;
pub use hand::*;

pub fn t1(v: &[f64]) -> Tensor {
    let v: Vec<f32> = v.iter().map(|x| *x as f32).collect();
    Tensor::from_slice(&v)
}

pub fn t2(v: &[[f64; 3]]) -> Tensor {
    let flat: Vec<f32> = v.iter().flatten().map(|x| *x as f32).collect();
    Tensor::from_slice(&flat).view([v.len() as i64, 3])
}

pub fn t2k(v: &[[f64; 5]]) -> Tensor {
    let flat: Vec<f32> = v.iter().flatten().map(|x| *x as f32).collect();
    Tensor::from_slice(&flat).view([v.len() as i64, 5])
}

pub fn val(t: &Tensor) -> f64 {
    t.double_value(&[])
}

/// A batch of `rows` with a dummy 1x1 image per row (the loss never looks at images).
pub fn batch_of(rows: &[Row]) -> (TrainBatch, BatchInfo) {
    let mut c = Columns::with_capacity(rows.len());
    for r in rows {
        c.push(*r).unwrap();
    }
    let obs = Tensor::zeros([rows.len() as i64, 1, 1, 3], (Kind::Uint8, Device::Cpu));
    c.into_batch(obs, Device::Cpu).unwrap()
}

/// Leaf tensors for the network outputs, with gradients; V^A equals V (see
/// [`outputs_with_agent`]).
pub fn outputs(
    mean: &[[f64; 3]],
    log_std: [f64; 3],
    logits: &[[f64; 5]],
    value: &[f64],
) -> PolicyOutput {
    outputs_with_agent(mean, log_std, logits, value, value)
}

/// Leaf tensors for the network outputs, with gradients, and a separate agent value V^A.
pub fn outputs_with_agent(
    mean: &[[f64; 3]],
    log_std: [f64; 3],
    logits: &[[f64; 5]],
    value: &[f64],
    value_agent: &[f64],
) -> PolicyOutput {
    PolicyOutput {
        mean: t2(mean).set_requires_grad(true),
        log_std: t1(&log_std).set_requires_grad(true),
        logits: t2k(logits).set_requires_grad(true),
        value: t1(value).set_requires_grad(true),
        value_agent: t1(value_agent).set_requires_grad(true),
        axis_offset: Tensor::zeros([value.len() as i64, 2], (Kind::Float, Device::Cpu))
            .set_requires_grad(true),
    }
}

/// The translation part of `joint_logp`: log N(u; m, s) with the tanh correction.
pub fn trans_logp(u: [f64; 3], m: [f64; 3], ls: [f64; 3]) -> f64 {
    let mut lp = 0.0;
    for d in 0..3 {
        let s = ls[d].exp();
        let z = (u[d] - m[d]) / s;
        lp += -0.5 * z * z - ls[d] - 0.5 * LN_2PI;
        lp -= (1.0 - u[d].tanh().powi(2)).ln();
    }
    lp
}

// --- hand formulas in f64, independent of the tensor code ---------------------------------

pub fn cat_entropy(l: &[f64; 5]) -> f64 {
    let lp = log_softmax(l);
    -lp.iter().map(|x| x.exp() * x).sum::<f64>()
}

pub fn gauss_entropy(ls: [f64; 3]) -> f64 {
    ls.iter().map(|l| 0.5 + 0.5 * LN_2PI + l).sum()
}

/// A fresh learner on the CPU as `c` configures it (model, seed, Adam, loss, clipping).
pub fn learner_for(c: &hippo_learner::CheckpointConfig) -> hippo_learner::Learner {
    hippo_learner::Learner::new(
        &c.learner.model,
        tch::Device::Cpu,
        c.learner.seed,
        c.learner.adam_config(),
        c.learner.loss_config(&c.algo),
        c.learner.max_grad_norm,
    )
    .unwrap()
}
