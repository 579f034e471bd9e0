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
//! - **Agent-only value loss: agent steps only.** The head V^A learns what the agent alone is
//!   expected to get; the replay server uses the behaviour network's V^A as the baseline of
//!   A^H = G - V^A on human steps (against the mixed critic V, the gap A^H - A^RL was mostly
//!   half-rectified critic noise).
//! - **BCS and KL imitation: human steps only (M_t = 1)**, where a^H exists.
//! - **Auxiliary axis offset: every row, lag and importance weight ignored.** A supervised
//!   regression of the privileged label `StepRecord::axis_offset` (where the tip sits in the
//!   lumen, seen from the camera) from the shared features: a stale row's label is as true as a
//!   fresh one's. Our addition, not the paper's (see `LearnerConfig::aux_offset_coef`).
//!
//! **The hybrid action.** Bends are mode-exclusive with translation: only bend code `BEND_NONE`
//! translates. The PPO ratio therefore counts the translation's log-probability only on rows
//! where the sampled translation acted (`TrainBatch::translation_acted`: agent step, sampled bend
//! `BEND_NONE`, safety override clear); elsewhere only the bend's:
//! `log pi = log pi(bend) + acted * log pi(trans)` for both the current and the behaviour
//! policy (`log pi_b(trans) = policy_logp - policy_logp_bend`). A bend step's translation sample
//! never reached the environment, so its gradient would be pure noise. Likewise BCS and KL count
//! the translation parts (the squared error, the Gaussian KL) only on human rows whose bend is
//! `BEND_NONE` (`TrainBatch::human_translation_valid`): on a human bend step the stored human
//! translation is a placeholder zero. Masks select with `where`, so a masked row contributes an
//! exact zero and an exact zero gradient.
//! - Every term is multiplied per sample by the prioritized-replay importance weight (1 when PER
//!   is off), and samples past `max_policy_lag` are dropped from every term.
//! - Bad rows (`TrainBatch::sound` = 0: a value not finite or beyond `batch::ROW_VALUE_LIMIT`,
//!   replaced by a neutral stand-in) are dropped from every term, every normalisation (the N,
//!   the advantage mean and variance) and every statistic: the batch trains as if they were not
//!   in it.
//! - Demonstration rows (`TrainBatch::demo`, old human steps from the learner's memory,
//!   [`crate::demo`]) enter BCS, KL and the auxiliary term only, whatever their lag: imitation
//!   needs no on-policy data, while their values and behaviour log-probabilities are stale.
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
//! **Where the inputs come from.** Every target is computed once, by the replay server when a
//! chunk arrives (`replay/src/targets.rs`), from the behaviour network's values the actor
//! recorded: A_i by GAE (paper eq. 7, `Trajectory::gae`), the lambda-return R, the n-step
//! V_target (sec. 3.3, `Trajectory::n_step`), A^H (eq. 6, `Trajectory::human_advantage_against`)
//! and the RPA reward r' (eq. 3, `rpa_reward`). The importance weight w_i comes with the sample
//! (eq. 8's p(i), `replay/src/store.rs`, `Store::sample`); the new priorities (eq. 5) are
//! computed after the update from this loss's value head (`hippo_replay_client::priority`).
//!
//! The loss minimised is
//! `L = -J_ppo + c_v (L_V + L_VA) - c_H H - alpha J_bcs + lambda L_KL + c_aux L_aux`, where
//! - `J_ppo = sum_agent w_i min(r_i A_i, clip(r_i) A_i) / N_agent` (the first term of eqs. 4 and
//!   9, dual-clipped, see above),
//!   `r_i = exp(log pi_theta - log pi_b)` with the hybrid log-probabilities above;
//! - `L_V = sum_all w_i 0.5 max((V - R)^2, (V_b + clip(V - V_b, +-eps_v) - R)^2) / N` with R the
//!   lambda-return;
//! - `L_VA = sum_agent w_i 0.5 (V^A_i - R_i)^2 / N_agent`, unclipped: value clipping is a trust
//!   region around the behaviour value that guards the critic whose V_b made the stored
//!   advantages; V^A's stored values are only the A^H baseline of future inserts, so there is
//!   nothing in flight for it to stay consistent with;
//! - `H = sum_all w_i (H_gauss + H_cat,i) / N` (pre-squash Gaussian entropy);
//! - `J_bcs = sum_human w_i sim_i / N_human` (eq. 4's `alpha sim(a^theta, a^H)`) with
//!   `sim_i = -v_i sum_d (tanh(mean_id) - a^H_id)^2 + log pi_theta(b^H_i | s_i)`: the negative
//!   squared error of the deterministic translation against the human's, per dimension (counted
//!   where v_i = `human_translation_valid` = 1), plus the log-likelihood of the human's bend;
//! - `L_KL = sum_human w_i omega_i (v_i KL_gauss + KL_cat)(pi_theta(.|s_i) || pi^H(.|s_i))`
//!   (eq. 9's `lambda omega_t D_KL`, its sign below) with
//!   `omega_i = min(1, gap_i / max(sum_human |A^H_j|, omega_eps))`, gap_i = max(0, A^H_i) (see
//!   `batch::human_gap`: A^H is already measured against the agent-only value, and the paper's
//!   A^RL term, the agent's advantage of its own unexecuted action, has expectation zero), pi^H a
//!   Gaussian N(atanh(clamp(a^H)), sigma_H^2) in pre-squash space times a smoothed one-hot
//!   over the bends. omega sums |A^H| rather than the paper's A^H: the plain sum can be zero or
//!   negative, which would flip the term's sign or divide by zero; the `min(1, .)` bounds a
//!   single sample's weight when the sum is tiny. omega already normalises by a batch sum, so the
//!   term is a sum, not a mean;
//! - `L_aux = sum_all 0.5 ||o_i - y_i||^2 / N_sound`, o the offset head's output, y the label.
//!
//! **KL sign.** The paper's eq. 9 *adds* `lambda omega D_KL(pi_theta || pi^H)` to the objective it
//! maximises, which would push the policy away from the expert. Its text says the term "aligns
//! policy updates with expert behavioral patterns", so the KL is *minimised* here (added to the
//! loss, pulling towards the expert).

use tch::{Kind, Tensor};

use crate::batch::TrainBatch;
use crate::config::LearnerConfig;
use hippo_model::PolicyOutput;
use hippo_model::dist;
use hippo_proto::NUM_BENDS;
use hippo_proto::config::AlgoConfig;

/// Floor of the norms in the BC translation cosine (a zero human translation gives cosine 0).
const COSINE_EPS: f64 = 1e-8;

/// What the loss reads: its coefficients from `[learner]` (`clip_eps`, `ratio_cap`,
/// `value_clip_eps`, `value_coef`, `entropy_coef`, `normalize_advantages`, `bcs_alpha`,
/// `kl_lambda`, `human_sigma`, `bend_smoothing`, `human_action_clamp`, `omega_eps`,
/// `mask_unacted_translation`, `aux_offset_coef`) and its switches from `[algo]` (`bcs`, `kl`,
/// `per`, `max_policy_lag`). Their meanings, units and defaults are those config types' own.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LossConfig {
    pub learner: LearnerConfig,
    pub algo: AlgoConfig,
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
    /// L_VA, the agent-only value loss.
    pub value_agent: Tensor,
    pub entropy: Tensor,
    pub bcs: Tensor,
    pub kl: Tensor,
    /// L_aux, the auxiliary axis-offset regression.
    pub aux_offset: Tensor,
}

/// Scalar diagnostics (f64 on the host).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LossStats {
    pub loss: f64,
    pub ppo_objective: f64,
    pub value_loss: f64,
    /// L_VA (agent steps).
    pub value_agent_loss: f64,
    pub entropy: f64,
    pub bcs_similarity: f64,
    pub kl_imitation: f64,
    /// L_aux (all rows): 0.5 x the mean squared error of the offset head; computed (and
    /// reported) also when its weight is 0.
    pub aux_offset_loss: f64,
    /// Mean over agent steps of (r - 1) - log r (unbiased estimator of KL(pi_b || pi_theta)).
    pub approx_kl: f64,
    /// Fraction of agent steps with |r - 1| > clip_eps.
    pub clip_fraction: f64,
    /// Fraction of agent steps with A < 0 and r > ratio_cap.
    pub ratio_capped_fraction: f64,
    /// 1 - Var(R - V) / Var(R) over kept steps.
    pub explained_variance: f64,
    /// The same for the agent value head V^A over kept agent steps.
    pub explained_variance_agent: f64,
    /// Fraction of kept agent steps whose translation acted (counted in the PPO ratio).
    pub translation_acted_fraction: f64,
    /// Fraction of kept human steps whose most likely bend under the current policy is the
    /// human's bend (0 without human steps).
    pub bc_bend_agreement: f64,
    /// Mean over kept human steps with bend `BEND_NONE` of cos(tanh(mean), a^H) (0 without such
    /// steps; a zero vector has cosine 0).
    pub bc_translation_cosine: f64,
    /// Sum over human steps of omega (how much the KL term weighs in total; 0 with `kl` off).
    pub omega_sum: f64,
    /// Mean over kept human steps of the gap max(0, A^H) (0 without human steps).
    pub human_gap_mean: f64,
    /// Mean |R| over kept steps: the scale of the value targets.
    pub return_abs_mean: f64,
    /// Mean r' (reward after RPA) over the batch's sound rows.
    pub reward_rpa_mean: f64,
    pub agent_steps: usize,
    pub human_steps: usize,
    /// Kept human steps with bend `BEND_NONE` (whose translation BCS and KL use).
    pub human_translation_steps: usize,
    /// Rows from the demonstration memory (counted in `human_steps` too).
    pub demo_steps: usize,
    /// Sound sampled rows past `max_policy_lag`.
    pub dropped_lag: usize,
    /// Bad rows (`TrainBatch::sound` = 0), in no term.
    pub dropped_bad: usize,
}

impl LossStats {
    /// The loss terms (total, PPO, value, agent value, entropy, BCS, KL, auxiliary offset), the
    /// figures two evaluations of one batch are compared on.
    pub fn terms(&self) -> [f64; 8] {
        [
            self.loss,
            self.ppo_objective,
            self.value_loss,
            self.value_agent_loss,
            self.entropy,
            self.bcs_similarity,
            self.kl_imitation,
            self.aux_offset_loss,
        ]
    }
}

fn scalar(t: &Tensor) -> f64 {
    t.double_value(&[])
}

/// Computes the loss of `out` (the network's forward pass on `batch.obs` / `batch.target`).
pub fn hi_ppo_loss(out: &PolicyOutput, batch: &TrainBatch, cfg: &LossConfig) -> LossOutput {
    let fresh = batch
        .lag
        .le(cfg.algo.max_policy_lag as f64)
        .to_kind(Kind::Float);
    // `keep`: the sound sampled rows within the lag limit (value, entropy, PPO); `imitate`: those
    // plus the demonstration rows (BCS, KL). The two row kinds are exclusive.
    let sound = &batch.sound;
    let keep = &fresh * (batch.demo.ones_like() - &batch.demo) * sound;
    let imitate = &keep + &batch.demo * sound;
    let human = &batch.intervened * &imitate;
    let agent: Tensor = (batch.intervened.ones_like() - &batch.intervened) * &keep;
    let w = if cfg.algo.per {
        batch.is_weight.shallow_clone()
    } else {
        batch.is_weight.ones_like()
    };
    let n_sound = scalar(&sound.sum(Kind::Float));
    let n_keep = scalar(&keep.sum(Kind::Float));
    let n_agent = scalar(&agent.sum(Kind::Float));
    let n_human = scalar(&human.sum(Kind::Float));
    let zero = || out.value.sum(Kind::Float) * 0.0;
    // Translation masks (module docs). `acted` is 0 on human rows by construction, and
    // `trans_valid` 0 on agent rows.
    let (acted, trans_valid) = if cfg.learner.mask_unacted_translation {
        (
            batch.translation_acted.gt(0.5),
            batch
                .human_translation_valid
                .gt(0.5)
                .logical_and(&imitate.gt(0.5)),
        )
    } else {
        // The old form, for ablations: every agent row's and every human row's translation.
        (agent.gt(0.5), human.gt(0.5))
    };

    // --- PPO on agent steps --------------------------------------------------------------
    // The hybrid log-probability: the translation part only where the translation acted. `where`
    // (not a product) so a masked row's value is exactly the bend part and its translation
    // gradient exactly 0.
    let logp_trans = dist::tanh_gaussian_log_prob(&batch.policy_raw, &out.mean, &out.log_std);
    let logp = dist::categorical_log_prob(&out.logits, &batch.policy_bend)
        + logp_trans.where_self(&acted, &logp_trans.zeros_like());
    let logp_b_trans = &batch.behaviour_logp - &batch.behaviour_logp_bend;
    let logp_b =
        &batch.behaviour_logp_bend + logp_b_trans.where_self(&acted, &logp_b_trans.zeros_like());
    // Multiplying by the mask (not indexing) keeps shapes static; on a human row the log-ratio is
    // exactly 0 and its gradient is exactly 0. The clamp only guards exp() against overflow.
    let log_ratio = ((&logp - &logp_b) * &agent).clamp(-20.0, 20.0);
    let ratio = log_ratio.exp();
    let adv = if cfg.learner.normalize_advantages && n_agent > 0.0 {
        let mean = (&batch.adv_rl * &agent).sum(Kind::Float) / n_agent;
        let var = ((&batch.adv_rl - &mean).square() * &agent).sum(Kind::Float) / n_agent;
        (&batch.adv_rl - mean) / (var.sqrt() + 1e-8)
    } else {
        batch.adv_rl.shallow_clone()
    };
    let adv = adv * &agent;
    let surr1 = &ratio * &adv;
    let surr2 = ratio.clamp(1.0 - cfg.learner.clip_eps, 1.0 + cfg.learner.clip_eps) * &adv;
    let clipped = surr1.minimum(&surr2);
    let surrogate = if cfg.learner.ratio_cap.is_finite() {
        let neg = adv.lt(0.0);
        clipped.where_self(
            &neg.logical_not(),
            &clipped.maximum(&(&adv * cfg.learner.ratio_cap)),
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
    let value_elem = if cfg.learner.value_clip_eps > 0.0 {
        let v_clip = &batch.behaviour_value
            + (v - &batch.behaviour_value)
                .clamp(-cfg.learner.value_clip_eps, cfg.learner.value_clip_eps);
        err.maximum(&(v_clip - &batch.ret).square())
    } else {
        err
    } * 0.5;
    let value = if n_keep > 0.0 {
        (&value_elem * &w * &keep).sum(Kind::Float) / n_keep
    } else {
        zero()
    };

    // --- agent-only value on kept agent steps (unclipped, see the module docs) ---------------
    let value_agent = if n_agent > 0.0 {
        let elem = (&out.value_agent - &batch.ret).square() * 0.5;
        (elem * &w * &agent).sum(Kind::Float) / n_agent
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
    let bcs = if cfg.algo.bcs && n_human > 0.0 {
        let trans = (out.mean.tanh() - &batch.human_translation)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float);
        let trans = trans.where_self(&trans_valid, &trans.zeros_like());
        let sim = dist::categorical_log_prob(&out.logits, &batch.human_bend) - trans;
        (sim * &w * &human).sum(Kind::Float) / n_human
    } else {
        zero()
    };

    // --- KL imitation on human steps ---------------------------------------------------------
    let (kl, omega_sum) = if cfg.algo.kl && n_human > 0.0 {
        let omega = omega(
            &batch.human_gap,
            &batch.adv_h,
            &human,
            cfg.learner.omega_eps,
        );
        let mu_h = dist::atanh_clamped(&batch.human_translation, cfg.learner.human_action_clamp);
        let log_sh = out.log_std.full_like(cfg.learner.human_sigma.ln());
        let kl_g = dist::gaussian_kl(&out.mean, &out.log_std, &mu_h, &log_sh);
        let kl_g = kl_g.where_self(&trans_valid, &kl_g.zeros_like());
        let log_q = dist::smoothed_one_hot_log(
            &batch.human_bend,
            NUM_BENDS as i64,
            cfg.learner.bend_smoothing,
        );
        let kl_c = dist::categorical_kl(&out.logits, &log_q);
        let term = ((kl_g + kl_c) * &omega * &w * &human).sum(Kind::Float);
        (term, scalar(&omega.sum(Kind::Float)))
    } else {
        (zero(), 0.0)
    };

    // --- auxiliary axis offset on every sound row ----------------------------------------------
    let aux_offset = if n_sound > 0.0 {
        ((&out.axis_offset - &batch.axis_offset)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            * sound)
            .sum(Kind::Float)
            / n_sound
            * 0.5
    } else {
        zero()
    };

    // Always in the graph (weight 0 gives the head an exact zero gradient, not a missing one).
    let mut total = -&ppo + (&value + &value_agent) * cfg.learner.value_coef
        - &entropy * cfg.learner.entropy_coef
        + &aux_offset * cfg.learner.aux_offset_coef;
    if cfg.algo.bcs {
        total -= &bcs * cfg.learner.bcs_alpha;
    }
    if cfg.algo.kl {
        total += &kl * cfg.learner.kl_lambda;
    }

    let stats = tch::no_grad(|| {
        let (approx_kl, clip_fraction, capped) = if n_agent > 0.0 {
            let k3 = ((&ratio - 1.0) - &log_ratio) * &agent;
            let clip = (&ratio - 1.0)
                .abs()
                .gt(cfg.learner.clip_eps)
                .to_kind(Kind::Float)
                * &agent;
            let cap = (ratio.gt(cfg.learner.ratio_cap).logical_and(&adv.lt(0.0)))
                .to_kind(Kind::Float)
                * &agent;
            (
                scalar(&k3.sum(Kind::Float)) / n_agent,
                scalar(&clip.sum(Kind::Float)) / n_agent,
                scalar(&cap.sum(Kind::Float)) / n_agent,
            )
        } else {
            (0.0, 0.0, 0.0)
        };
        let mean_over = |x: &Tensor, mask: &Tensor, n: f64| {
            if n > 0.0 {
                scalar(&(x * mask).sum(Kind::Float)) / n
            } else {
                0.0
            }
        };
        let acted_f = acted.to_kind(Kind::Float) * &agent;
        let agree = out
            .logits
            .argmax(-1, false)
            .eq_tensor(&batch.human_bend)
            .to_kind(Kind::Float);
        let valid_f = trans_valid.to_kind(Kind::Float);
        let n_valid = scalar(&valid_f.sum(Kind::Float));
        let a = out.mean.tanh();
        let dot = (&a * &batch.human_translation).sum_dim_intlist(-1, false, Kind::Float);
        let norm = |x: &Tensor| {
            x.square()
                .sum_dim_intlist(-1, false, Kind::Float)
                .sqrt()
                .clamp_min(COSINE_EPS)
        };
        let cosine = dot / (norm(&a) * norm(&batch.human_translation));
        LossStats {
            loss: scalar(&total),
            ppo_objective: scalar(&ppo),
            value_loss: scalar(&value),
            value_agent_loss: scalar(&value_agent),
            entropy: scalar(&entropy),
            bcs_similarity: scalar(&bcs),
            kl_imitation: scalar(&kl),
            aux_offset_loss: scalar(&aux_offset),
            approx_kl,
            clip_fraction,
            ratio_capped_fraction: capped,
            explained_variance: explained_variance(v, &batch.ret, &keep),
            explained_variance_agent: explained_variance(&out.value_agent, &batch.ret, &agent),
            translation_acted_fraction: mean_over(&acted_f, &agent, n_agent),
            bc_bend_agreement: mean_over(&agree, &human, n_human),
            bc_translation_cosine: mean_over(&cosine, &valid_f, n_valid),
            omega_sum,
            human_gap_mean: mean_over(&batch.human_gap, &human, n_human),
            return_abs_mean: mean_over(&batch.ret.abs(), &keep, n_keep),
            reward_rpa_mean: mean_over(&batch.reward_rpa, sound, n_sound),
            agent_steps: n_agent as usize,
            human_steps: n_human as usize,
            human_translation_steps: n_valid as usize,
            dropped_lag: n_sound as usize - scalar(&imitate.sum(Kind::Float)) as usize,
            dropped_bad: batch.len() - n_sound as usize,
            demo_steps: scalar(&batch.demo.sum(Kind::Float)) as usize,
        }
    });

    LossOutput {
        total,
        terms: Terms {
            ppo,
            value,
            value_agent,
            entropy,
            bcs,
            kl,
            aux_offset,
        },
        stats,
    }
}

/// omega_i = min(1, gap_i / max(sum_human |A^H|, eps)) on human rows, 0 on others, with
/// gap_i = max(0, A^H_i) on human rows (`batch::human_gap`, computed on the host). Data only: no
/// gradient.
pub fn omega(gap: &Tensor, adv_h: &Tensor, human: &Tensor, eps: f64) -> Tensor {
    let denom = (adv_h.abs() * human).sum(Kind::Float).clamp_min(eps);
    (gap.clamp_min(0.0) / denom).clamp_max(1.0) * human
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
