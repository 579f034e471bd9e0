//! The HI-PPO loss (paper sec. 3.2-3.3) on one prioritized minibatch.
//!
//! Which samples feed which term:
//! - **PPO clipped surrogate: agent steps only (M_t = 0).** Its ratio pi_theta / pi_b needs the
//!   probability of the *executed* action under the behaviour policy; on a human step the
//!   executed action is the human's (EEM: pi_b = delta(a^H), eq. 2), so the stored policy sample
//!   and its log-probability say nothing about it. Advantages are normalised over the batch's
//!   agent steps only.
//! - **Clipped value loss and entropy bonus: all steps** (a state's value and the policy's
//!   entropy there do not depend on who acted).
//! - **BCS and KL imitation: human steps only (M_t = 1)**, where a^H exists.
//! - Every term is multiplied per sample by the prioritized-replay importance weight (1 when PER
//!   is off), and samples past `max_policy_lag` are dropped from every term.
//!
//! Policy lag (actors act with older weights): the ratio is taken against the behaviour policy
//! that actually acted (as APPO does), clipped to [1 - eps, 1 + eps] as in PPO, and for negative
//! advantages additionally truncated at `ratio_cap` ("dual clip", Ye et al. 2020): the unclipped
//! branch min(r A, clip(r) A) = r A grows without bound as stale data drifts (r >> 1 with A < 0),
//! and capping it is the truncated importance weight of V-trace / IMPALA applied to the only
//! branch PPO leaves unbounded. Data older than `max_policy_lag` versions is dropped outright
//! (the replay server also evicts it; the learner re-checks because the version moved on while
//! the batch was in flight).
//!
//! The loss minimised is
//! `L = -J_ppo + c_v L_V - c_H H - alpha J_bcs + lambda L_KL`, where
//! - `J_ppo = sum_agent w_i min(r_i A_i, clip(r_i) A_i) / N_agent` (dual-clipped, see above);
//! - `L_V = sum_all w_i 0.5 max((V - R)^2, (V_b + clip(V - V_b, +-eps_v) - R)^2) / N` with R the
//!   lambda-return;
//! - `H = sum_all w_i (H_gauss + H_cat,i) / N` (pre-squash Gaussian entropy);
//! - `J_bcs = sum_human w_i sim_i / N_human` with
//!   `sim_i = -sum_d (tanh(mean_id) - a^H_id)^2 + log pi_theta(b^H_i | s_i)`: the negative
//!   squared error of the deterministic translation against the human's, per dimension, plus the
//!   log-likelihood of the human's bend;
//! - `L_KL = sum_human w_i omega_i KL(pi_theta(.|s_i) || pi^H(.|s_i))` with
//!   `omega_i = min(1, max(0, A^H_i - A^RL_i) / max(sum_human |A^H_j|, omega_eps))`, pi^H a
//!   Gaussian N(atanh(clamp(a^H)), sigma_H^2) in pre-squash space times a smoothed one-hot
//!   over the bends. omega sums |A^H| rather than the paper's A^H: the plain sum can be zero or
//!   negative, which would flip the term's sign or divide by zero; the `min(1, .)` bounds a
//!   single sample's weight when the sum is tiny. omega already normalises by a batch sum, so the
//!   term is a sum, not a mean.
//!
//! **KL sign.** The paper's eq. 9 *adds* `lambda omega D_KL(pi_theta || pi^H)` to the objective it
//! maximises, which would push the policy away from the expert. Its text says the term "aligns
//! policy updates with expert behavioral patterns", so the KL is *minimised* here (added to the
//! loss, pulling towards the expert).

use tch::{Kind, Tensor};

use crate::batch::TrainBatch;
use crate::model::PolicyOutput;
use crate::model::dist;
use hippo_proto::NUM_BENDS;

/// Loss coefficients and switches. Built from `[learner]` and `[algo]`; see their docs.
#[derive(Debug, Clone, PartialEq)]
pub struct LossConfig {
    /// PPO clip epsilon.
    pub clip_eps: f64,
    /// Dual-clip bound of the ratio for negative advantages (> 1; `f64::INFINITY` disables).
    pub ratio_cap: f64,
    /// Value clipping around the behaviour value; <= 0 disables clipping.
    pub value_clip_eps: f64,
    pub value_coef: f64,
    pub entropy_coef: f64,
    /// Normalise advantages over the batch's agent steps.
    pub normalize_advantages: bool,
    /// BCS weight alpha.
    pub bcs_alpha: f64,
    /// KL imitation weight lambda.
    pub kl_lambda: f64,
    /// sigma_H of the human Gaussian, pre-squash units.
    pub human_sigma: f64,
    /// Label smoothing of the human bend distribution, in (0, 1].
    pub bend_smoothing: f64,
    /// Clamp of human actions before atanh, < 1.
    pub human_action_clamp: f64,
    /// Floor of the omega denominator sum |A^H|.
    pub omega_eps: f64,
    /// Switches: BCS and KL terms (gate them), PER (off: importance weights taken as 1).
    pub bcs: bool,
    pub kl: bool,
    pub per: bool,
    /// Samples with lag > this are dropped.
    pub max_policy_lag: u64,
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig {
            clip_eps: 0.2,
            ratio_cap: 3.0,
            value_clip_eps: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.01,
            normalize_advantages: true,
            bcs_alpha: 0.5,
            kl_lambda: 0.1,
            human_sigma: 0.3,
            bend_smoothing: 0.1,
            human_action_clamp: 0.995,
            omega_eps: 1e-6,
            bcs: true,
            kl: true,
            per: true,
            max_policy_lag: 8,
        }
    }
}

/// The loss and everything the metrics report about it. Scalars are 0-d tensors; `total` keeps
/// the graph, the others are detached.
#[derive(Debug)]
pub struct LossOutput {
    pub total: Tensor,
    /// Each term with its graph (for gradient tests); `total` is their signed, weighted sum.
    pub terms: Terms,
    pub stats: LossStats,
}

/// The loss terms as defined in the module docs (un-weighted by their coefficients).
#[derive(Debug)]
pub struct Terms {
    pub ppo: Tensor,
    pub value: Tensor,
    pub entropy: Tensor,
    pub bcs: Tensor,
    pub kl: Tensor,
}

/// Scalar diagnostics (f64 on the host).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LossStats {
    pub loss: f64,
    pub ppo_objective: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub bcs_similarity: f64,
    pub kl_imitation: f64,
    /// Mean over agent steps of (r - 1) - log r (unbiased estimator of KL(pi_b || pi_theta)).
    pub approx_kl: f64,
    /// Fraction of agent steps with |r - 1| > clip_eps.
    pub clip_fraction: f64,
    /// Fraction of agent steps with A < 0 and r > ratio_cap.
    pub ratio_capped_fraction: f64,
    /// 1 - Var(R - V) / Var(R) over kept steps.
    pub explained_variance: f64,
    /// Sum over human steps of omega (how much the KL term weighs in total).
    pub omega_sum: f64,
    pub agent_steps: usize,
    pub human_steps: usize,
    pub dropped_lag: usize,
}

fn scalar(t: &Tensor) -> f64 {
    t.double_value(&[])
}

/// Computes the loss of `out` (the network's forward pass on `batch.obs` / `batch.target`).
pub fn hi_ppo_loss(out: &PolicyOutput, batch: &TrainBatch, cfg: &LossConfig) -> LossOutput {
    let keep = batch.lag.le(cfg.max_policy_lag as f64).to_kind(Kind::Float);
    let human = &batch.intervened * &keep;
    let agent: Tensor = (batch.intervened.ones_like() - &batch.intervened) * &keep;
    let w = if cfg.per {
        batch.is_weight.shallow_clone()
    } else {
        batch.is_weight.ones_like()
    };
    let n_keep = scalar(&keep.sum(Kind::Float));
    let n_agent = scalar(&agent.sum(Kind::Float));
    let n_human = scalar(&human.sum(Kind::Float));
    let zero = || out.value.sum(Kind::Float) * 0.0;

    // --- PPO on agent steps --------------------------------------------------------------
    let logp = dist::tanh_gaussian_log_prob(&batch.policy_raw, &out.mean, &out.log_std)
        + dist::categorical_log_prob(&out.logits, &batch.policy_bend);
    // Multiplying by the mask (not indexing) keeps shapes static; on a human row the log-ratio is
    // exactly 0 and its gradient is exactly 0. The clamp only guards exp() against overflow.
    let log_ratio = ((&logp - &batch.behaviour_logp) * &agent).clamp(-20.0, 20.0);
    let ratio = log_ratio.exp();
    let adv = if cfg.normalize_advantages && n_agent > 0.0 {
        let mean = (&batch.adv_rl * &agent).sum(Kind::Float) / n_agent;
        let var = ((&batch.adv_rl - &mean).square() * &agent).sum(Kind::Float) / n_agent;
        (&batch.adv_rl - mean) / (var.sqrt() + 1e-8)
    } else {
        batch.adv_rl.shallow_clone()
    };
    let adv = adv * &agent;
    let surr1 = &ratio * &adv;
    let surr2 = ratio.clamp(1.0 - cfg.clip_eps, 1.0 + cfg.clip_eps) * &adv;
    let clipped = surr1.minimum(&surr2);
    let surrogate = if cfg.ratio_cap.is_finite() {
        let neg = adv.lt(0.0);
        clipped.where_self(
            &neg.logical_not(),
            &clipped.maximum(&(&adv * cfg.ratio_cap)),
        )
    } else {
        clipped
    };
    let ppo = if n_agent > 0.0 {
        (&surrogate * &w * &agent).sum(Kind::Float) / n_agent
    } else {
        zero()
    };

    // --- value on all kept steps -----------------------------------------------------------
    let v = &out.value;
    let err = (v - &batch.ret).square();
    let value_elem = if cfg.value_clip_eps > 0.0 {
        let v_clip = &batch.behaviour_value
            + (v - &batch.behaviour_value).clamp(-cfg.value_clip_eps, cfg.value_clip_eps);
        err.maximum(&(v_clip - &batch.ret).square())
    } else {
        err
    } * 0.5;
    let value = if n_keep > 0.0 {
        (&value_elem * &w * &keep).sum(Kind::Float) / n_keep
    } else {
        zero()
    };

    // --- entropy on all kept steps -----------------------------------------------------------
    let ent_elem = dist::categorical_entropy(&out.logits) + dist::gaussian_entropy(&out.log_std);
    let entropy = if n_keep > 0.0 {
        (&ent_elem * &w * &keep).sum(Kind::Float) / n_keep
    } else {
        zero()
    };

    // --- BCS on human steps -------------------------------------------------------------------
    let bcs = if cfg.bcs && n_human > 0.0 {
        let trans = (out.mean.tanh() - &batch.human_translation)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float);
        let sim = dist::categorical_log_prob(&out.logits, &batch.human_bend) - trans;
        (sim * &w * &human).sum(Kind::Float) / n_human
    } else {
        zero()
    };

    // --- KL imitation on human steps ---------------------------------------------------------
    let (kl, omega_sum) = if cfg.kl && n_human > 0.0 {
        let omega = omega(&batch.adv_h, &batch.adv_rl, &human, cfg.omega_eps);
        let mu_h = dist::atanh_clamped(&batch.human_translation, cfg.human_action_clamp);
        let log_sh = out.log_std.full_like(cfg.human_sigma.ln());
        let kl_g = dist::gaussian_kl(&out.mean, &out.log_std, &mu_h, &log_sh);
        let log_q =
            dist::smoothed_one_hot_log(&batch.human_bend, NUM_BENDS as i64, cfg.bend_smoothing);
        let kl_c = dist::categorical_kl(&out.logits, &log_q);
        let term = ((kl_g + kl_c) * &omega * &w * &human).sum(Kind::Float);
        (term, scalar(&omega.sum(Kind::Float)))
    } else {
        (zero(), 0.0)
    };

    let mut total = -&ppo + &value * cfg.value_coef - &entropy * cfg.entropy_coef;
    if cfg.bcs {
        total -= &bcs * cfg.bcs_alpha;
    }
    if cfg.kl {
        total += &kl * cfg.kl_lambda;
    }

    let stats = tch::no_grad(|| {
        let (approx_kl, clip_fraction, capped) = if n_agent > 0.0 {
            let k3 = ((&ratio - 1.0) - &log_ratio) * &agent;
            let clip = (&ratio - 1.0).abs().gt(cfg.clip_eps).to_kind(Kind::Float) * &agent;
            let cap =
                (ratio.gt(cfg.ratio_cap).logical_and(&adv.lt(0.0))).to_kind(Kind::Float) * &agent;
            (
                scalar(&k3.sum(Kind::Float)) / n_agent,
                scalar(&clip.sum(Kind::Float)) / n_agent,
                scalar(&cap.sum(Kind::Float)) / n_agent,
            )
        } else {
            (0.0, 0.0, 0.0)
        };
        LossStats {
            loss: scalar(&total),
            ppo_objective: scalar(&ppo),
            value_loss: scalar(&value),
            entropy: scalar(&entropy),
            bcs_similarity: scalar(&bcs),
            kl_imitation: scalar(&kl),
            approx_kl,
            clip_fraction,
            ratio_capped_fraction: capped,
            explained_variance: explained_variance(v, &batch.ret, &keep),
            omega_sum,
            agent_steps: n_agent as usize,
            human_steps: n_human as usize,
            dropped_lag: batch.len() - n_keep as usize,
        }
    });

    LossOutput {
        total,
        terms: Terms {
            ppo,
            value,
            entropy,
            bcs,
            kl,
        },
        stats,
    }
}

/// omega_i = min(1, max(0, A^H_i - A^RL_i) / max(sum_human |A^H|, eps)) on human rows, 0 on
/// others. Data only: no gradient.
pub fn omega(adv_h: &Tensor, adv_rl: &Tensor, human: &Tensor, eps: f64) -> Tensor {
    let denom = (adv_h.abs() * human).sum(Kind::Float).clamp_min(eps);
    ((adv_h - adv_rl).clamp_min(0.0) / denom).clamp_max(1.0) * human
}

/// 1 - Var(R - V) / Var(R) over the rows where `mask` = 1 (population variances); 0 when R is
/// constant over them (nothing to explain) or fewer than 2 rows.
pub fn explained_variance(v: &Tensor, ret: &Tensor, mask: &Tensor) -> f64 {
    let n = scalar(&mask.sum(Kind::Float));
    if n < 2.0 {
        return 0.0;
    }
    let var = |x: &Tensor| {
        let m = (x * mask).sum(Kind::Float) / n;
        scalar(&((x - m).square() * mask).sum(Kind::Float)) / n
    };
    let var_r = var(ret);
    if var_r <= 0.0 {
        return 0.0;
    }
    1.0 - var(&(ret - v.detach())) / var_r
}
