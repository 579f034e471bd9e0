//! The paper's priority (sec. 3.3) and the human-RL gap it uses: the learner computes new
//! priorities with them after each update (and the gap feeds its omega), and the replay crate's
//! target conventions, stand-in and tests are stated in their terms, so both read this one
//! definition. Why the gap is max(0, A^H) rather than the paper's max(0, A^H - A^RL): see the
//! replay server's `targets` module docs.

/// The human-RL advantage gap of one transition: max(0, A^H) on human steps, 0 on agent steps.
///
/// A^H is the human's return against the agent-only value V^A (module docs): how much better the
/// human did than the agent would have done from s_t. The paper writes max(0, A^H - A^RL); with
/// A^H measured against V^A, the agent's own term is the advantage of its counterfactual action,
/// whose expectation under its own policy is zero. Used by the priority and by the learner's omega.
pub fn human_gap(adv_h: f32, intervened: bool) -> f32 {
    if intervened { adv_h.max(0.0) } else { 0.0 }
}

/// The paper's priority (sec. 3.3) with the gap of [`human_gap`]:
/// rho = |V(s) - V_target| + beta * M * max(0, A^H) + eps.
///
/// `value` is the *current* value head's V(s) (the learner's), the rest come with the sampled
/// transition. M (= `intervened`) gates the gap. `adv_rl` is accepted for the paper's formula's
/// shape and ignored (see [`human_gap`]). The result is >= eps > 0 for finite inputs; a non-finite
/// input gives a non-finite result, which `PriorityUpdate::validate` refuses.
pub fn priority(
    value: f32,
    v_target: f32,
    adv_h: f32,
    _adv_rl: f32,
    intervened: bool,
    beta: f32,
    eps: f32,
) -> f32 {
    let critic = (value - v_target).abs();
    critic + beta * human_gap(adv_h, intervened) + eps
}
