//! Shared by the model's integration tests: hand formulas in f64, independent of the tensor
//! code, and a checkpoint framed as the learner writes one.
#![allow(dead_code)]

use hippo_model::{PolicyNet, encode_checkpoint};
use tch::{Kind, Tensor};

pub fn vals(t: &Tensor) -> Vec<f64> {
    let t = t.to_kind(Kind::Double).contiguous().view([-1]);
    Vec::<f64>::try_from(&t).unwrap()
}

pub const LN_2PI: f64 = 1.8378770664093453;

pub fn log_softmax(l: &[f64; 5]) -> [f64; 5] {
    let m = l.iter().cloned().fold(f64::MIN, f64::max);
    let z: f64 = l.iter().map(|x| (x - m).exp()).sum::<f64>().ln() + m;
    l.map(|x| x - z)
}

/// log N(u; m, s) + bend log-prob, with the tanh correction.
pub fn joint_logp(u: [f64; 3], m: [f64; 3], ls: [f64; 3], logits: &[f64; 5], bend: usize) -> f64 {
    let mut lp = 0.0;
    for d in 0..3 {
        let s = ls[d].exp();
        let z = (u[d] - m[d]) / s;
        lp += -0.5 * z * z - ls[d] - 0.5 * LN_2PI;
        lp -= (1.0 - u[d].tanh().powi(2)).ln();
    }
    lp + log_softmax(logits)[bend]
}

/// A checkpoint as the learner frames it: the architecture at `config.learner.model`, the
/// parameters, then optimiser state named `<state>/<parameter>` (all ones, unlike any
/// parameter).
pub fn checkpoint_of(net: &PolicyNet) -> Vec<u8> {
    let header = serde_json::json!({
        "config": { "algo": {}, "learner": { "model": net.config() } },
        "counters": {},
    });
    let mut tensors = net.sorted_variables();
    let state: Vec<(String, Tensor)> = tensors
        .iter()
        .map(|(n, t)| (format!("adam_m/{n}"), t.ones_like()))
        .collect();
    tensors.extend(state);
    encode_checkpoint(&header, &tensors).unwrap()
}
