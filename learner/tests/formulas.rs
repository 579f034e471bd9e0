//! Distribution formulas and every loss term against values computed by hand (f64, written out
//! independently of the tensor code) on tiny inputs; gradient masks and switches.

mod common;

use common::*;
use hippo_learner::{Columns, Row};
use hippo_learner::{LossConfig, explained_variance, hi_ppo_loss, omega};
use hippo_model::dist;
use hippo_replay_client::human_gap;
use tch::{Kind, Tensor};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

macro_rules! assert_close {
    ($a:expr, $b:expr) => {
        assert_close!($a, $b, 2e-5)
    };
    ($a:expr, $b:expr, $tol:expr) => {{
        let (a, b) = ($a as f64, $b as f64);
        assert!(close(a, b, $tol), "{} = {a}, expected {b}", stringify!($a));
    }};
}

// --- distributions ----------------------------------------------------------------------------

#[test]
fn tanh_gaussian_log_prob_matches_hand_value() {
    // u = 0.5, mean 0.2, sigma 0.5 (one dimension):
    // log N = -0.5 * 0.6^2 - ln 0.5 - 0.5 ln 2pi = -0.405791;
    // log(1 - tanh(0.5)^2) = ln(0.786448) = -0.240229; log pi(a) = -0.405791 + 0.240229.
    let u = Tensor::from_slice(&[0.5f32]).view([1, 1]);
    let m = Tensor::from_slice(&[0.2f32]).view([1, 1]);
    let ls = Tensor::from_slice(&[0.5f32.ln()]);
    assert_close!(
        val(&dist::gaussian_log_prob(&u, &m, &ls).squeeze()),
        -0.405791,
        1e-5
    );
    assert_close!(
        val(&dist::tanh_gaussian_log_prob(&u, &m, &ls).squeeze()),
        -0.165562,
        1e-5
    );
}

#[test]
fn tanh_jacobian_is_stable_for_large_u() {
    // log(1 - tanh(u)^2) = ln 4 - 2|u| - 2 ln(1 + e^{-2|u|}) ~ ln 4 - 40 at u = +-20.
    let u = Tensor::from_slice(&[20.0f32, -20.0, 0.0]);
    let j = vals(&dist::log_tanh_jacobian(&u));
    assert_close!(j[0], 4f64.ln() - 40.0, 1e-6);
    assert_close!(j[1], 4f64.ln() - 40.0, 1e-6);
    assert_close!(j[2], 0.0, 1e-7);
}

#[test]
fn squashed_density_integrates_to_one() {
    // The density of a = tanh(u) over (-1, 1) integrates to 1 only with the Jacobian term.
    let n = 200_000i64;
    let h = 2.0 / n as f64;
    let a = Tensor::arange(n, (Kind::Double, tch::Device::Cpu)) * h + (-1.0 + h / 2.0);
    let u = a.atanh().to_kind(Kind::Float).view([n, 1]);
    let m = Tensor::from_slice(&[0.7f32]).view([1, 1]);
    let ls = Tensor::from_slice(&[0.8f32.ln()]);
    let p = dist::tanh_gaussian_log_prob(&u, &m, &ls)
        .to_kind(Kind::Double)
        .exp();
    let integral = val(&p.sum(Kind::Double)) * h;
    assert!((integral - 1.0).abs() < 1e-3, "integral {integral}");
    let without = dist::gaussian_log_prob(&u, &m, &ls)
        .to_kind(Kind::Double)
        .exp();
    let wrong = val(&without.sum(Kind::Double)) * h;
    assert!(
        (wrong - 1.0).abs() > 0.1,
        "the uncorrected density must not integrate to 1: {wrong}"
    );
}

#[test]
fn gaussian_kl_and_entropy_match_closed_forms() {
    // KL(N(0,1) || N(1,2)) = ln 2 + (1 + 1) / 8 - 1/2 = 0.443147.
    let kl = dist::gaussian_kl(
        &Tensor::from_slice(&[0.0f32]).view([1, 1]),
        &Tensor::from_slice(&[0.0f32]),
        &Tensor::from_slice(&[1.0f32]).view([1, 1]),
        &Tensor::from_slice(&[2f32.ln()]),
    );
    assert_close!(val(&kl.squeeze()), 0.443147, 1e-5);
    // Summed over dimensions; zero for identical distributions.
    let m = t2(&[[0.3, -0.1, 0.2]]);
    let ls = t1(&[-0.5, 0.0, 0.4]);
    assert_close!(
        val(&dist::gaussian_kl(&m, &ls, &m, &ls).squeeze()),
        0.0,
        1e-7
    );
    assert_close!(
        val(&dist::gaussian_entropy(&ls)),
        gauss_entropy([-0.5, 0.0, 0.4]),
        1e-6
    );
    // Entropy of N(0, 1) in one dimension: 0.5 ln(2 pi e) = 1.418939.
    assert_close!(
        val(&dist::gaussian_entropy(&Tensor::from_slice(&[0.0f32]))),
        1.418939,
        1e-6
    );
}

#[test]
fn categorical_log_prob_entropy_kl_match_hand_values() {
    // logits ln[1, 2, 3, 4, 10]: p = [.05, .1, .15, .2, .5].
    let p = [0.05, 0.1, 0.15, 0.2, 0.5];
    let logits = t2k(&[[1f64.ln(), 2f64.ln(), 3f64.ln(), 4f64.ln(), 10f64.ln()]]);
    let idx = Tensor::from_slice(&[4i64, 0]);
    let two = Tensor::cat(&[&logits, &logits], 0);
    let lp = vals(&dist::categorical_log_prob(&two, &idx));
    assert_close!(lp[0], 0.5f64.ln(), 1e-6);
    assert_close!(lp[1], 0.05f64.ln(), 1e-6);
    let h: f64 = -p.iter().map(|x| x * f64::ln(*x)).sum::<f64>();
    assert_close!(val(&dist::categorical_entropy(&logits).squeeze()), h, 1e-6);
    // Smoothed one-hot on bend 4 with eps 0.1: q = [.02, .02, .02, .02, .92].
    let log_q = dist::smoothed_one_hot_log(&Tensor::from_slice(&[4i64]), 5, 0.1);
    let q = vals(&log_q.exp());
    for (j, qj) in q.iter().enumerate() {
        assert_close!(*qj, if j == 4 { 0.92 } else { 0.02 }, 1e-6);
    }
    let qv = [0.02, 0.02, 0.02, 0.02, 0.92];
    let kl: f64 = p.iter().zip(&qv).map(|(a, b)| a * (a / b).ln()).sum();
    assert_close!(
        val(&dist::categorical_kl(&logits, &log_q).squeeze()),
        kl,
        1e-5
    );
}

// --- the loss --------------------------------------------------------------------------------

const MEAN: [[f64; 3]; 4] = [
    [0.1, 0.2, -0.3],
    [0.0, -0.5, 0.4],
    [0.2, 0.1, 0.0],
    [-0.3, 0.3, 0.6],
];
const LOG_STD: [f64; 3] = [-0.5, -0.2, 0.1];
const LOGITS: [[f64; 5]; 4] = [
    [0.1, 0.5, -0.2, 0.3, 0.0],
    [0.0, 0.2, 0.4, -0.1, 0.3],
    [1.0, 0.0, -1.0, 0.5, 0.2],
    // Arg-max 4, the human's bend on row 3 (BC agreement 1 of the 2 human rows).
    [0.3, -0.3, 0.0, 0.1, 0.5],
];
const VALUE: [f64; 4] = [0.5, -0.2, 1.0, 0.3];
/// V^A; the human rows' values are far off on purpose: L_VA must not see them.
const VALUE_AGENT: [f64; 4] = [0.8, 0.4, 9.0, -9.0];
const W: [f64; 4] = [1.0, 0.5, 0.8, 0.6];
const U0: [f64; 3] = [0.3, -0.2, 0.5];
const U1: [f64; 3] = [-0.4, 0.1, 0.0];
const HUMAN2: [f64; 3] = [0.5, -0.9, 1.0];
const HUMAN3: [f64; 3] = [-0.2, 0.0, 0.3];

fn f3(a: [f64; 3]) -> [f32; 3] {
    a.map(|x| x as f32)
}

/// Rows 0, 1: agent steps whose behaviour log-probabilities make the ratios `r0`, `r1`.
/// Row 0 sampled a bend (1), so only its bend part counts: its stored translation part
/// (joint - bend = -3) is arbitrary on purpose. Row 1 sampled "none" (4): its translation acted,
/// so the joint counts; its stored split (bend part 0.25 below the current one) is arbitrary.
/// Rows 2, 3: human steps (their stored policy log-probabilities are garbage on purpose); row 2
/// bends (human bend 2, its translation a placeholder), row 3 translates (human bend 4).
fn rows(r0: f64, r1: f64, a0: f64, a1: f64) -> Vec<Row> {
    let lpb0 = log_softmax(&LOGITS[0])[1];
    let lp1 = joint_logp(U1, MEAN[1], LOG_STD, &LOGITS[1], 4);
    let lpb1 = log_softmax(&LOGITS[1])[4];
    vec![
        Row {
            policy_raw: f3(U0),
            policy_bend: 1,
            behaviour_logp_bend: (lpb0 - r0.ln()) as f32,
            behaviour_logp: (lpb0 - r0.ln() - 3.0) as f32,
            adv_rl: a0 as f32,
            ret: 1.0,
            v_target: 1.0,
            is_weight: W[0] as f32,
            behaviour_value: 0.0,
            human_bend: 4,
            reward_rpa: 0.5,
            ..Default::default()
        },
        Row {
            policy_raw: f3(U1),
            policy_bend: 4,
            behaviour_logp: (lp1 - r1.ln()) as f32,
            behaviour_logp_bend: (lpb1 - 0.25) as f32,
            adv_rl: a1 as f32,
            ret: 0.0,
            is_weight: W[1] as f32,
            behaviour_value: 0.0,
            human_bend: 4,
            reward_rpa: -0.25,
            ..Default::default()
        },
        Row {
            policy_raw: [2.0, -2.0, 1.0],
            policy_bend: 3,
            behaviour_logp: -100.0,
            behaviour_logp_bend: -1.0,
            human_translation: f3(HUMAN2),
            human_bend: 2,
            intervened: true,
            adv_rl: 0.5,
            adv_h: 2.0,
            ret: 0.5,
            is_weight: W[2] as f32,
            behaviour_value: 0.0,
            reward_rpa: 1.0,
            ..Default::default()
        },
        Row {
            policy_raw: [0.0, 0.0, 0.0],
            policy_bend: 0,
            behaviour_logp: 50.0,
            behaviour_logp_bend: -0.5,
            human_translation: f3(HUMAN3),
            human_bend: 4,
            intervened: true,
            adv_rl: 0.5,
            adv_h: 1.0,
            ret: 0.1,
            is_weight: W[3] as f32,
            behaviour_value: 0.4,
            reward_rpa: -1.0,
            ..Default::default()
        },
    ]
}

fn cfg() -> LossConfig {
    let mut c = LossConfig::default();
    c.learner.normalize_advantages = false;
    c
}

fn out() -> hippo_model::PolicyOutput {
    outputs_with_agent(&MEAN, LOG_STD, &LOGITS, &VALUE, &VALUE_AGENT)
}

/// BCS similarity of a human row, by hand: the translation's squared error only when the human
/// translated (bend 4).
fn sim(i: usize, human: [f64; 3], bend: usize) -> f64 {
    let sq: f64 = (0..3).map(|d| (MEAN[i][d].tanh() - human[d]).powi(2)).sum();
    log_softmax(&LOGITS[i])[bend] - if bend == 4 { sq } else { 0.0 }
}

/// The Gaussian part of KL(pi_theta || pi_H) of a human row, by hand.
fn kl_gauss(i: usize, human: [f64; 3], c: &LossConfig) -> f64 {
    let mut k = 0.0;
    for d in 0..3 {
        let mu_h = human[d]
            .clamp(-c.learner.human_action_clamp, c.learner.human_action_clamp)
            .atanh();
        let (s1, s2) = (LOG_STD[d].exp(), c.learner.human_sigma);
        k += (s2 / s1).ln() + (s1 * s1 + (MEAN[i][d] - mu_h).powi(2)) / (2.0 * s2 * s2) - 0.5;
    }
    k
}

/// KL(pi_theta || pi_H) of a human row, by hand: the Gaussian part only when the human
/// translated (bend 4).
fn kl_h(i: usize, human: [f64; 3], bend: usize, c: &LossConfig) -> f64 {
    let mut k = if bend == 4 {
        kl_gauss(i, human, c)
    } else {
        0.0
    };
    let lp = log_softmax(&LOGITS[i]);
    for (j, l) in lp.iter().enumerate() {
        let q = if j == bend {
            1.0 - c.learner.bend_smoothing
        } else {
            0.0
        } + c.learner.bend_smoothing / 5.0;
        k += l.exp() * (l - q.ln());
    }
    k
}

#[test]
fn every_term_matches_hand_computation() {
    let c = cfg();
    let (b, _) = batch_of(&rows(1.5, 0.5, 1.0, -1.0));
    let l = hi_ppo_loss(&out(), &b, &c);

    // PPO (agent rows only): row 0 (a bend: bend parts only) r = 1.5, A = 1 -> min(1.5, 1.2) =
    // 1.2; row 1 (translated: joint) r = 0.5, A = -1 -> min(-0.5, -0.8) = -0.8. Weighted mean
    // over 2 agent rows. Had row 0 counted its stored translation part (-3) against the current
    // one, its ratio would be far from 1.5.
    let ppo = (W[0] * 1.2 + W[1] * -0.8) / 2.0;
    assert_close!(val(&l.terms.ppo), ppo);

    // Clipped value loss, V_b = [0, 0, 0, 0.4], R = [1, 0, 0.5, 0.1], eps_v = 0.2:
    // row 0: max(0.25, (0.2 - 1)^2 = 0.64) / 2 = 0.32; row 1: 0.02; row 2: max(0.25, 0.09) / 2
    // = 0.125; row 3: 0.02 -> weighted mean over all 4.
    let value = (W[0] * 0.32 + W[1] * 0.02 + W[2] * 0.125 + W[3] * 0.02) / 4.0;
    assert_close!(val(&l.terms.value), value);

    // Agent value on the agent rows only: R = [1, 0], V^A = [0.8, 0.4]:
    // row 0: 0.5 * 0.2^2 = 0.02, row 1: 0.5 * 0.4^2 = 0.08 -> (1 * 0.02 + 0.5 * 0.08) / 2 = 0.03.
    // The human rows' V^A (9, -9) would add 0.5 * 8.5^2 and 0.5 * 9.1^2.
    let value_agent = (W[0] * 0.02 + W[1] * 0.08) / 2.0;
    assert_close!(value_agent, 0.03, 1e-12);
    assert_close!(val(&l.terms.value_agent), value_agent);
    assert_close!(l.stats.value_agent_loss, value_agent);

    let ent: f64 = (0..4)
        .map(|i| W[i] * (cat_entropy(&LOGITS[i]) + gauss_entropy(LOG_STD)))
        .sum::<f64>()
        / 4.0;
    assert_close!(val(&l.terms.entropy), ent);

    // BCS on the two human rows: row 2 bends (bend log-likelihood only), row 3 translates
    // (log-likelihood of bend 4 minus the squared error).
    let bcs = (W[2] * log_softmax(&LOGITS[2])[2] + W[3] * sim(3, HUMAN3, 4)) / 2.0;
    assert_close!(val(&l.terms.bcs), bcs);

    // omega: gaps max(0, A^H) = max(0, 2) = 2 and max(0, 1) = 1 (A^RL = 0.5 no longer enters);
    // sum |A^H| = 3 -> omega = [2/3, 1/3]. The KL term is the omega-weighted sum; row 2 has only
    // the bend KL, row 3 both parts.
    let kl =
        W[2] * (2.0 / 3.0) * kl_h(2, HUMAN2, 2, &c) + W[3] * (1.0 / 3.0) * kl_h(3, HUMAN3, 4, &c);
    assert_close!(val(&l.terms.kl), kl, 5e-5);
    assert_close!(l.stats.omega_sum, 1.0);
    assert_close!(l.stats.human_gap_mean, 1.5);

    let total = -ppo + c.learner.value_coef * (value + value_agent)
        - c.learner.entropy_coef * ent
        - c.learner.bcs_alpha * bcs
        + c.learner.kl_lambda * kl;
    assert_close!(val(&l.total), total, 5e-5);
    assert_close!(l.stats.loss, total, 5e-5);

    // Diagnostics: (r - 1) - ln r averaged over agent rows; both ratios are clipped.
    let k3 = ((0.5 - 1.5f64.ln()) + (-0.5 - 0.5f64.ln())) / 2.0;
    assert_close!(l.stats.approx_kl, k3, 1e-4);
    assert_close!(l.stats.clip_fraction, 1.0);
    assert_eq!(
        (
            l.stats.agent_steps,
            l.stats.human_steps,
            l.stats.human_translation_steps,
            l.stats.dropped_lag
        ),
        (2, 2, 1, 0)
    );
    // Row 1 of the 2 agent rows translated.
    assert_close!(l.stats.translation_acted_fraction, 0.5);
    // Arg-max bends of the human rows: row 2 -> 0 (human 2), row 3 -> 4 (human 4): 1 of 2.
    assert_close!(l.stats.bc_bend_agreement, 0.5);
    // Row 3 only: tanh([-0.3, 0.3, 0.6]) = [-0.291313, 0.291313, 0.537050], a^H = [-0.2, 0, 0.3]:
    // dot 0.219377, norms 0.676867 and 0.360555 -> cosine 0.898912.
    assert_close!(l.stats.bc_translation_cosine, 0.898912, 1e-5);
    // Agent rows: R = [1, 0], V^A = [0.8, 0.4]: R - V^A = [0.2, -0.4], variance 0.09; Var(R) =
    // 0.25 -> 1 - 0.09 / 0.25 = 0.64.
    assert_close!(l.stats.explained_variance_agent, 0.64, 1e-5);
    // |R| = [1, 0, 0.5, 0.1] -> 0.4; r' = [0.5, -0.25, 1, -1] -> 0.0625.
    assert_close!(l.stats.return_abs_mean, 0.4, 1e-6);
    assert_close!(l.stats.reward_rpa_mean, 0.0625, 1e-6);
}

#[test]
fn a_bend_rows_translation_sample_changes_neither_loss_nor_gradient() {
    // Ratio 1 on both agent rows so nothing is clipped away.
    let c = cfg();
    let base = rows(1.0, 1.0, 1.0, -1.0);
    let grads = |r: &[Row]| {
        let (b, _) = batch_of(r);
        let o = out();
        let l = hi_ppo_loss(&o, &b, &c);
        let g = Tensor::run_backward(&[&l.total], &[&o.mean, &o.log_std], false, false);
        (val(&l.total), vals(&g[0]), vals(&g[1]))
    };
    let (loss0, gm0, gs0) = grads(&base);
    // (a) Row 0 sampled bend 1: its translation sample and the translation part of its stored
    // log-probability are replaced by other numbers; loss and gradients stay bit-identical.
    let mut r = base.clone();
    r[0].policy_raw = [1.7, -0.9, 0.2];
    r[0].behaviour_logp = r[0].behaviour_logp_bend - 7.0;
    assert_eq!(grads(&r), (loss0, gm0.clone(), gs0.clone()));
    // Nothing else reads row 0's translation mean: its gradient is exactly 0, while row 1's
    // (translated) is not.
    assert!(gm0[0..3].iter().all(|x| *x == 0.0), "{gm0:?}");
    assert!(gm0[3..6].iter().any(|x| *x != 0.0), "{gm0:?}");
    // The same change on row 1, whose translation acted, does change the loss.
    let mut acted = base.clone();
    acted[1].policy_raw = [1.7, -0.9, 0.2];
    assert_ne!(grads(&acted).0, loss0);

    // A safety override on row 1 (bend "none") makes it a bend-part-only row too: the ratio is
    // exp(log pi(4) - (log pi(4) - 0.25)) = e^0.25 = 1.284025 > 1.2, A = -1:
    // min(-1.284025, -1.2) = -1.284025 (under the cap 3). PPO = (1 * 1 + 0.5 * -1.284025) / 2.
    let mut so = base.clone();
    so[1].safety_override = true;
    let (b, _) = batch_of(&so);
    let o = out();
    let l = hi_ppo_loss(&o, &b, &c);
    assert_close!(
        val(&l.terms.ppo),
        (W[0] * 1.0 + W[1] * -1.284025) / 2.0,
        1e-5
    );
    assert_close!(l.stats.translation_acted_fraction, 0.0);
    let g = Tensor::run_backward(&[&l.terms.ppo], &[&o.mean], false, false);
    assert!(vals(&g[0]).iter().all(|x| *x == 0.0));
}

#[test]
fn a_human_bend_row_gives_the_translation_mean_no_gradient_through_bcs_and_kl() {
    let c = cfg();
    let (b, _) = batch_of(&rows(1.0, 1.0, 1.0, -1.0));
    let o = out();
    let l = hi_ppo_loss(&o, &b, &c);
    for (name, term) in [("bcs", &l.terms.bcs), ("kl", &l.terms.kl)] {
        let g = Tensor::run_backward(&[term], &[&o.mean, &o.logits], true, false);
        let (gm, gl) = (vals(&g[0]), vals(&g[1]));
        // Row 2 (human bend 2): no translation gradient, but the bend part still pulls.
        assert!(gm[6..9].iter().all(|x| *x == 0.0), "{name}: {gm:?}");
        assert!(gl[10..15].iter().any(|x| *x != 0.0), "{name}: {gl:?}");
        // Row 3 (human bend 4) keeps its translation gradient.
        assert!(gm[9..12].iter().any(|x| *x != 0.0), "{name}: {gm:?}");
    }
    // By hand, d J_bcs / d mean of row 3 = -(W3 / N_human) * 2 (tanh m - a^H) (1 - tanh^2 m).
    // Dimension 1: m = 0.3, a^H = 0: -(0.6 / 2) * 2 * 0.291313 * (1 - 0.084863) = -0.159955.
    let g = Tensor::run_backward(&[&l.terms.bcs], &[&o.mean], false, false);
    let gm = vals(&g[0]);
    for d in 0..3 {
        let t = MEAN[3][d].tanh();
        let want = -(W[3] / 2.0) * 2.0 * (t - HUMAN3[d]) * (1.0 - t * t);
        assert_close!(gm[9 + d], want, 1e-5);
    }
    assert_close!(gm[10], -0.159955, 1e-5);
    // Row 2's placeholder translation changes nothing.
    let mut r = rows(1.0, 1.0, 1.0, -1.0);
    r[2].human_translation = [0.0, 0.0, 0.0];
    let (b2, _) = batch_of(&r);
    assert_eq!(val(&hi_ppo_loss(&out(), &b2, &c).total), val(&l.total));
}

#[test]
fn dual_clip_caps_the_ratio_for_negative_advantages() {
    // r = 5, A = -1: PPO alone gives min(-5, -1.2) = -5; the cap 3 gives max(-5, -3) = -3.
    // r = 1, A = 0.5 is unaffected.
    let c = cfg();
    let (b, _) = batch_of(&rows(1.0, 5.0, 0.5, -1.0));
    let l = hi_ppo_loss(&out(), &b, &c);
    assert_close!(val(&l.terms.ppo), (W[0] * 0.5 + W[1] * -3.0) / 2.0);
    assert_close!(l.stats.ratio_capped_fraction, 0.5);
    let no_cap = {
        let mut c = cfg();
        c.learner.ratio_cap = f64::INFINITY;
        c
    };
    let l = hi_ppo_loss(&out(), &b, &no_cap);
    assert_close!(val(&l.terms.ppo), (W[0] * 0.5 + W[1] * -5.0) / 2.0);
}

#[test]
fn advantages_are_normalised_over_agent_steps_only() {
    // Agent advantages [3, 1]: mean 2, population std 1 -> [1, -1]. The human rows' A^RL (0.5)
    // must not enter the statistics: the result equals the un-normalised case with [1, -1].
    let (b, _) = batch_of(&rows(1.5, 0.5, 3.0, 1.0));
    let norm = {
        let mut c = cfg();
        c.learner.normalize_advantages = true;
        c
    };
    let got = val(&hi_ppo_loss(&out(), &b, &norm).terms.ppo);
    let (b2, _) = batch_of(&rows(1.5, 0.5, 1.0, -1.0));
    let want = val(&hi_ppo_loss(&out(), &b2, &cfg()).terms.ppo);
    assert_close!(got, want, 1e-5);
}

#[test]
fn human_steps_contribute_nothing_to_the_ppo_term() {
    // Ratio 1 on the agent rows so their gradient is not clipped away.
    let (b, _) = batch_of(&rows(1.0, 1.0, 1.0, -1.0));
    let o = out();
    let l = hi_ppo_loss(&o, &b, &cfg());
    let g = Tensor::run_backward(&[&l.terms.ppo], &[&o.mean, &o.logits], false, false);
    for (k, t) in g.iter().enumerate() {
        let rows: Vec<Vec<f64>> = (0..4).map(|i| vals(&t.get(i))).collect();
        // Row 0 sampled a bend: no translation-mean gradient (k = 0), but a logits one.
        assert!(
            rows[0].iter().any(|x| *x != 0.0) == (k == 1),
            "row 0: {rows:?}"
        );
        assert!(rows[1].iter().any(|x| *x != 0.0));
        assert!(
            rows[2].iter().chain(&rows[3]).all(|x| *x == 0.0),
            "human rows: {rows:?}"
        );
    }
    // The stored behaviour log-probabilities of human rows are garbage (-100, 50) on purpose:
    // changing them changes nothing.
    let mut r = rows(1.0, 1.0, 1.0, -1.0);
    r[2].behaviour_logp = 7.0;
    r[3].behaviour_logp = -7.0;
    r[2].behaviour_logp_bend = -3.0;
    r[3].behaviour_logp_bend = -0.1;
    let (b2, _) = batch_of(&r);
    assert_eq!(val(&hi_ppo_loss(&out(), &b2, &cfg()).total), val(&l.total));
}

/// d total / d (human-row means) and d total / d (human translations).
fn human_grads(bcs: bool, kl: bool) -> (Vec<f64>, Vec<f64>) {
    let c = {
        let mut c = cfg();
        c.algo.bcs = bcs;
        c.algo.kl = kl;
        c
    };
    let (mut b, _) = batch_of(&rows(1.0, 1.0, 1.0, -1.0));
    b.human_translation = b.human_translation.set_requires_grad(true);
    let o = out();
    let l = hi_ppo_loss(&o, &b, &c);
    let g = Tensor::run_backward(&[&l.total], &[&o.mean, &b.human_translation], false, false);
    // An undefined gradient means the input is not in the graph at all: exactly zero.
    let dense = |t: &Tensor, like: &Tensor| {
        if t.defined() {
            t.shallow_clone()
        } else {
            like.zeros_like()
        }
    };
    let gm = dense(&g[0], &o.mean);
    let gh = dense(&g[1], &b.human_translation);
    let mean_rows: Vec<f64> = [2, 3].iter().flat_map(|i| vals(&gm.get(*i))).collect();
    (mean_rows, vals(&gh))
}

#[test]
fn switching_a_term_off_makes_its_gradient_exactly_zero() {
    // Only BCS and KL read human actions and human-row means (PPO masks human rows, value and
    // entropy do not depend on the mean), so with both off these gradients are exactly zero...
    let (m, h) = human_grads(false, false);
    assert!(m.iter().chain(&h).all(|x| *x == 0.0), "{m:?} {h:?}");
    // ...and each switch alone brings its gradient back.
    let (m, h) = human_grads(true, false);
    assert!(m.iter().any(|x| *x != 0.0) && h.iter().any(|x| *x != 0.0));
    let (m, h) = human_grads(false, true);
    assert!(m.iter().any(|x| *x != 0.0) && h.iter().any(|x| *x != 0.0));
    // Off also means the term is reported as 0.
    let (b, _) = batch_of(&rows(1.0, 1.0, 1.0, -1.0));
    let l = hi_ppo_loss(&out(), &b, &{
        let mut c = cfg();
        c.algo.bcs = false;
        c.algo.kl = false;
        c
    });
    assert_eq!((val(&l.terms.bcs), val(&l.terms.kl)), (0.0, 0.0));
    // Entropy coefficient 0: the log-std gradient is PPO's alone.
    let o = out();
    let l0 = hi_ppo_loss(&o, &b, &{
        let mut c = cfg();
        c.algo.bcs = false;
        c.algo.kl = false;
        c.learner.entropy_coef = 0.0;
        c
    });
    let g0 = Tensor::run_backward(&[&l0.total], &[&o.log_std], false, false);
    let o2 = out();
    let lp = hi_ppo_loss(&o2, &b, &{
        let mut c = cfg();
        c.algo.bcs = false;
        c.algo.kl = false;
        c
    });
    let gp = Tensor::run_backward(&[&(-&lp.terms.ppo)], &[&o2.log_std], false, false);
    assert_eq!(vals(&g0[0]), vals(&gp[0]));
}

#[test]
fn samples_past_the_lag_limit_are_dropped_from_every_term() {
    let c = cfg();
    let mut r = rows(1.0, 1.0, 1.0, -1.0);
    let (b_ref, _) = batch_of(&r[..3]);
    let o_ref = outputs_with_agent(
        &MEAN[..3],
        LOG_STD,
        &LOGITS[..3],
        &VALUE[..3],
        &VALUE_AGENT[..3],
    );
    let want = val(&hi_ppo_loss(&o_ref, &b_ref, &c).total);
    r[3].lag = c.algo.max_policy_lag + 1;
    let (b, info) = batch_of(&r);
    assert_eq!(info.lags[3], c.algo.max_policy_lag + 1);
    let o = out();
    let l = hi_ppo_loss(&o, &b, &c);
    assert_eq!(l.stats.dropped_lag, 1);
    assert_close!(val(&l.total), want, 1e-6);
    let g = Tensor::run_backward(&[&l.total], &[&o.mean, &o.logits, &o.value], false, false);
    for t in &g {
        assert!(vals(&t.get(3)).iter().all(|x| *x == 0.0));
    }
    // A lag exactly at the limit is kept.
    r[3].lag = c.algo.max_policy_lag;
    let (b, _) = batch_of(&r);
    assert_eq!(hi_ppo_loss(&out(), &b, &c).stats.dropped_lag, 0);
}

#[test]
fn per_off_ignores_importance_weights() {
    let mut r = rows(1.2, 0.9, 1.0, -1.0);
    let (b, _) = batch_of(&r);
    let off = val(&hi_ppo_loss(&out(), &b, &{
        let mut c = cfg();
        c.algo.per = false;
        c
    })
    .total);
    for x in &mut r {
        x.is_weight = 1.0;
    }
    let (b1, _) = batch_of(&r);
    let ones = val(&hi_ppo_loss(&out(), &b1, &cfg()).total);
    assert_eq!(off, ones);
    let on = val(&hi_ppo_loss(&out(), &b, &cfg()).total);
    assert_ne!(on, ones);
}

#[test]
fn omega_is_guarded_and_normalised_by_absolute_human_advantages() {
    // The gap is max(0, A^H) on human steps, 0 on agent steps, whatever A^H says there.
    assert_eq!(human_gap(2.5, true), 2.5);
    assert_eq!(human_gap(-1.0, true), 0.0);
    assert_eq!(human_gap(10.0, false), 0.0);
    let adv_h = [1.0, -3.0, 3.0, 10.0];
    let human = [true, true, true, false];
    let gap: Vec<f64> = adv_h
        .iter()
        .zip(human)
        .map(|(a, h)| human_gap(*a as f32, h) as f64)
        .collect();
    assert_eq!(gap, vec![1.0, 0.0, 3.0, 0.0]);
    // sum |A^H| over human rows = |1| + |-3| + |3| = 7 (the agent row's 10 is ignored) ->
    // omega = [1/7, 0, 3/7, 0].
    let hm = t1(&[1.0, 1.0, 1.0, 0.0]);
    let w = vals(&omega(&t1(&gap), &t1(&adv_h), &hm, 1e-6));
    assert_close!(w[0], 1.0 / 7.0, 1e-6);
    assert_eq!(w[1], 0.0);
    assert_close!(w[2], 3.0 / 7.0, 1e-6);
    assert_eq!(w[3], 0.0);
    // All A^H zero: the denominator is floored (never inf / NaN) and every gap is 0.
    let w = vals(&omega(&t1(&[0.0; 4]), &t1(&[0.0; 4]), &hm, 1e-6));
    assert_eq!(w, vec![0.0; 4]);
    // A gap larger than the floored sum (possible only if the caller's columns disagree) is
    // capped at 1.
    let w = vals(&omega(
        &t1(&[0.5, 0.0]),
        &t1(&[0.0, 0.0]),
        &t1(&[1.0, 1.0]),
        1e-6,
    ));
    assert_eq!(w, vec![1.0, 0.0]);
}

#[test]
fn explained_variance_matches_hand_value() {
    // V = [1, 2, 3], R = [1, 2, 4]: Var(R - V) = 2/9, Var(R) = 14/9 -> 1 - 1/7.
    let ev = explained_variance(
        &t1(&[1.0, 2.0, 3.0]),
        &t1(&[1.0, 2.0, 4.0]),
        &t1(&[1.0, 1.0, 1.0]),
    );
    assert_close!(ev, 6.0 / 7.0, 1e-6);
    // Masked rows do not count; constant returns explain nothing.
    let ev = explained_variance(
        &t1(&[1.0, 2.0, 9.0]),
        &t1(&[1.0, 1.0, 4.0]),
        &t1(&[1.0, 1.0, 0.0]),
    );
    assert_eq!(ev, 0.0);
}

#[test]
fn a_batch_without_agent_or_human_steps_gives_finite_zero_terms() {
    let r = rows(1.0, 1.0, 1.0, -1.0);
    let (b, _) = batch_of(&r[2..]);
    let o = outputs(&MEAN[2..], LOG_STD, &LOGITS[2..], &VALUE[2..]);
    let l = hi_ppo_loss(&o, &b, &cfg());
    assert_eq!(val(&l.terms.ppo), 0.0);
    assert!(val(&l.total).is_finite());
    let (b, _) = batch_of(&r[..2]);
    let o = outputs(&MEAN[..2], LOG_STD, &LOGITS[..2], &VALUE[..2]);
    let l = hi_ppo_loss(&o, &b, &cfg());
    assert_eq!((val(&l.terms.bcs), val(&l.terms.kl)), (0.0, 0.0));
    assert!(val(&l.total).is_finite());
}

#[test]
fn the_auxiliary_offset_term_matches_hand_computation() {
    // Labels y and head outputs o on the four rows (human rows and a stale row count too).
    let y = [[0.5, -0.25], [0.0, 0.0], [1.5, 1.0], [-2.0, 0.5]];
    let o = [[0.25, -0.25], [1.0, 0.0], [1.5, 0.0], [-1.0, 1.5]];
    let mut r = rows(1.0, 1.0, 1.0, -1.0);
    for (row, label) in r.iter_mut().zip(y) {
        row.axis_offset = label.map(|v| v as f32);
    }
    r[1].lag = 1_000;
    let (b, _) = batch_of(&r);
    // 0.5 * mean over rows of the squared error: (0.0625 + 1 + 1 + 2) / 4 / 2.
    let want = 0.5 * (0.0625 + 1.0 + 1.0 + 2.0) / 4.0;
    let flat: Vec<f32> = o.iter().flatten().map(|v| *v as f32).collect();
    let run = |coef: f64| {
        let mut out = out();
        out.axis_offset = Tensor::from_slice(&flat)
            .view([4, 2])
            .set_requires_grad(true);
        let l = hi_ppo_loss(&out, &b, &{
            let mut c = cfg();
            c.learner.aux_offset_coef = coef;
            c
        });
        let g = Tensor::run_backward(&[&l.total], &[&out.axis_offset], false, false);
        (l.stats, vals(&g[0]))
    };
    let (off, g_off) = run(0.0);
    let (on, g_on) = run(2.0);
    assert!(
        close(off.aux_offset_loss, want, 1e-6),
        "{}",
        off.aux_offset_loss
    );
    assert!(close(on.aux_offset_loss, want, 1e-6));
    // Weight 0 leaves the total and the head without gradient; weight 2 adds 2 L_aux.
    assert!(g_off.iter().all(|g| *g == 0.0), "{g_off:?}");
    assert!(
        close(on.loss - off.loss, 2.0 * want, 1e-5),
        "{} {}",
        on.loss,
        off.loss
    );
    // d(2 L_aux)/do = 2 * (o - y) / B.
    for (i, (oi, yi)) in o.iter().flatten().zip(y.iter().flatten()).enumerate() {
        assert!(
            close(g_on[i], 2.0 * (oi - yi) / 4.0, 1e-6),
            "{i}: {}",
            g_on[i]
        );
    }
}

#[test]
fn demonstration_rows_count_in_the_imitation_terms_only() {
    // The two human rows again, as demonstration rows far past the lag limit, with values and
    // value targets that would change the value loss if they counted.
    let c = cfg();
    let r = rows(1.2, 0.9, 1.0, -1.0);
    let (b_ref, _) = batch_of(&r);
    let reference = hi_ppo_loss(&out(), &b_ref, &c);
    let mut with_demos = r.clone();
    for k in [2, 3] {
        let mut d = r[k];
        d.demo = true;
        d.lag = c.algo.max_policy_lag + 1000;
        d.ret = 50.0;
        d.behaviour_value = -50.0;
        with_demos.push(d);
    }
    let (b, info) = batch_of(&with_demos);
    assert_eq!((info.keys.len(), info.prio.len(), info.demo), (4, 4, 2));
    assert_eq!(info.human, 2, "the sampled human rows only");
    let idx = [0, 1, 2, 3, 2, 3];
    let o = outputs_with_agent(
        &idx.map(|i| MEAN[i]),
        LOG_STD,
        &idx.map(|i| LOGITS[i]),
        &idx.map(|i| VALUE[i] + if i >= 2 { 7.0 } else { 0.0 }),
        &idx.map(|i| VALUE_AGENT[i]),
    );
    // Rows 4 and 5 have their own (wrong) values: the value terms must not read them. Rebuild the
    // reference with the same value outputs on rows 0..4.
    let o_ref = outputs_with_agent(
        &MEAN,
        LOG_STD,
        &LOGITS,
        &[0, 1, 2, 3].map(|i| VALUE[i] + if i >= 2 { 7.0 } else { 0.0 }),
        &VALUE_AGENT,
    );
    let reference_v = hi_ppo_loss(&o_ref, &b_ref, &c);
    let l = hi_ppo_loss(&o, &b, &c);
    assert_eq!(l.stats.demo_steps, 2);
    assert_eq!(l.stats.human_steps, 4);
    assert_eq!(l.stats.dropped_lag, 0, "a demo row is not a dropped row");
    let v = val;
    // PPO, value, entropy: as without the demo rows.
    assert_close!(v(&l.terms.ppo), v(&reference_v.terms.ppo), 1e-6);
    assert_close!(v(&l.terms.value), v(&reference_v.terms.value), 1e-6);
    assert_close!(
        v(&l.terms.value_agent),
        v(&reference_v.terms.value_agent),
        1e-6
    );
    assert_close!(v(&l.terms.entropy), v(&reference_v.terms.entropy), 1e-6);
    // BCS is a mean over human rows and KL a sum weighted by omega, which is normalised over the
    // human rows: duplicating both human rows leaves both unchanged.
    assert_close!(v(&l.terms.bcs), v(&reference.terms.bcs), 1e-6);
    assert_close!(v(&l.terms.kl), v(&reference.terms.kl), 1e-6);
    assert!(v(&reference.terms.bcs) != 0.0 && v(&reference.terms.kl) != 0.0);
    // Without the demo flag the same rows are past the lag limit: dropped from every term.
    for d in &mut with_demos[4..] {
        d.demo = false;
    }
    let (b2, _) = batch_of(&with_demos);
    let l2 = hi_ppo_loss(&o, &b2, &c);
    assert_eq!((l2.stats.dropped_lag, l2.stats.human_steps), (2, 2));
    // A demonstration row must be a human step.
    let mut bad = r.clone();
    bad[0].demo = true;
    let mut cols = Columns::with_capacity(1);
    assert!(cols.push(bad[0]).is_err());
}
