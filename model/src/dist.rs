//! Log-probabilities, entropies and KL divergences of the policy's two action branches.
//!
//! Translation: a Gaussian N(mean, sigma^2) per dimension over the pre-squash sample u, executed
//! as a = tanh(u) in [-1, 1]. The density of a is the Gaussian's times the Jacobian of tanh^-1:
//! log pi(a) = log N(u; mean, sigma) - sum_d log(1 - tanh(u_d)^2), computed stably as
//! log(1 - tanh(u)^2) = 2 (ln 2 - u - softplus(-2u)). Since tanh is a bijection the KL between two
//! squashed Gaussians equals the KL between the pre-squash ones, so KL terms need no correction.
//!
//! Bend: a categorical over the 5 bends from logits.

use tch::{Kind, Tensor};

const LN_2PI: f64 = 1.837_877_066_409_345_5;
const LN_2: f64 = std::f64::consts::LN_2;

/// log(1 - tanh(u)^2), elementwise, without cancellation for large |u|.
pub fn log_tanh_jacobian(u: &Tensor) -> Tensor {
    (LN_2 - u - (u * -2.0).softplus()) * 2.0
}

/// log N(u; mean, exp(log_std)) summed over the last dimension: [B, D] -> [B].
pub fn gaussian_log_prob(u: &Tensor, mean: &Tensor, log_std: &Tensor) -> Tensor {
    let z = (u - mean) * (-log_std).exp();
    ((z.square() + LN_2PI) * -0.5 - log_std).sum_dim_intlist(-1, false, Kind::Float)
}

/// log-density of the squashed action tanh(u) given the pre-squash sample u: [B, D] -> [B].
pub fn tanh_gaussian_log_prob(u: &Tensor, mean: &Tensor, log_std: &Tensor) -> Tensor {
    gaussian_log_prob(u, mean, log_std)
        - log_tanh_jacobian(u).sum_dim_intlist(-1, false, Kind::Float)
}

/// Entropy of the pre-squash Gaussian, summed over dimensions (the squashed distribution has no
/// closed form; the pre-squash entropy is the usual bonus): [D] -> scalar.
pub fn gaussian_entropy(log_std: &Tensor) -> Tensor {
    (log_std + 0.5 * (1.0 + LN_2PI)).sum(Kind::Float)
}

/// KL( N(m1, s1) || N(m2, s2) ) summed over the last dimension. Arguments broadcast.
pub fn gaussian_kl(m1: &Tensor, log_s1: &Tensor, m2: &Tensor, log_s2: &Tensor) -> Tensor {
    let var_ratio = (log_s1 - log_s2).exp().square();
    let d = ((m1 - m2) * (-log_s2).exp()).square();
    ((var_ratio + d - 1.0) * 0.5 - (log_s1 - log_s2)).sum_dim_intlist(-1, false, Kind::Float)
}

/// log-probability of `index` (i64 [B]) under the categorical of `logits` [B, K]: [B].
pub fn categorical_log_prob(logits: &Tensor, index: &Tensor) -> Tensor {
    logits
        .log_softmax(-1, Kind::Float)
        .gather(1, &index.unsqueeze(1), false)
        .squeeze_dim(1)
}

/// Entropy of the categorical of `logits` [B, K]: [B].
pub fn categorical_entropy(logits: &Tensor) -> Tensor {
    let logp = logits.log_softmax(-1, Kind::Float);
    -(logp.exp() * &logp).sum_dim_intlist(-1, false, Kind::Float)
}

/// KL( Cat(logits) || Cat(q) ) with q given as log-probabilities [B, K]: [B].
pub fn categorical_kl(logits: &Tensor, log_q: &Tensor) -> Tensor {
    let logp = logits.log_softmax(-1, Kind::Float);
    (logp.exp() * (&logp - log_q)).sum_dim_intlist(-1, false, Kind::Float)
}

/// Log-probabilities of a smoothed one-hot over `k` classes: (1 - eps) on `index` plus eps / k
/// everywhere. `eps` must be in (0, 1] so every class has positive mass: [B] -> [B, K].
pub fn smoothed_one_hot_log(index: &Tensor, k: i64, eps: f64) -> Tensor {
    let one_hot = index.one_hot(k).to_kind(Kind::Float);
    (one_hot * (1.0 - eps) + eps / k as f64).log()
}

/// atanh of `a` clamped to [-bound, bound] (bound < 1): the pre-squash point of an executed
/// action (human actions reach +-1 exactly, whose atanh is infinite).
pub fn atanh_clamped(a: &Tensor, bound: f64) -> Tensor {
    a.clamp(-bound, bound).atanh()
}
