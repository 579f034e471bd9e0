//! Learning targets of one chunk, computed by the replay server at insert (ARCHITECTURE.md, data
//! flow step 3), and the paper's priority formula (sec. 3.3), which the learner calls with its
//! current value head.
//!
//! Conventions (all choices documented here are the ones the learner relies on):
//! - A chunk is `L <= CHUNK_LEN` consecutive steps of one episode. Its *tail value* V_L is the
//!   chunk's `bootstrap_value` unless the last step **terminated** the episode, in which case it is
//!   0 (no future). A **truncated** episode (time limit) and a chunk cut mid-episode both bootstrap:
//!   the state after the last step had a future the chunk does not show.
//! - Every target is truncated at the chunk end and closed with V_L, as in PPO's fixed-length
//!   rollouts. The values are the behaviour policy's V(s_t) stored by the actor.
//! - Rewards: r'_t = r_t + rpa_lambda * [onset_t] with the actor's `RPA_ONSET` flag (M_t = 1 and
//!   M_{t-1} = 0; the actor sees M_{t-1} across chunk boundaries, the server would not), or on every
//!   intervened step with `RpaMode::EveryStep`, and (`algo.rpa_shadow`) on the `SHADOW_ONSET`
//!   steps where the supervisor would have taken over but was not allowed to; r' = r when
//!   `algo.rpa` is off. All targets, including A^H, use r'.
//! - GAE: delta_t = r'_t + gamma V_{t+1} - V_t, A_t = delta_t + gamma lambda A_{t+1}, A_L = 0.
//!   The lambda-return is ret_t = A_t + V_t (the value-loss target).
//! - n-step: V_target_t = sum_{k<m} gamma^k r'_{t+k} + gamma^m V_{t+m}, m = min(n, L - t): near
//!   the chunk end fewer than n rewards exist, and the chunk's tail value closes the sum.
//! - A^H_t = (sum_{k=0}^{L-1-t} gamma^k r'_{t+k} + gamma^{L-t} V_L) - V^A_t on human steps
//!   (M_t = 1), 0 on agent steps: the discounted actual return of what followed the human action
//!   against V^A, the behaviour network's *agent-only* value head (trained on agent steps only).
//!   **Deviation from the paper's formula, on purpose.** The paper subtracts the one critic V
//!   that A^RL also uses, so on a human step A^H and A^RL were two estimates of the advantage of
//!   the same (human) action under the same critic, and max(0, A^H - A^RL) was half-rectified
//!   critic noise. Its intent is "how much better the human did than the agent would have done":
//!   A^H against V^A measures exactly that. The agent's own advantage at s_t (the advantage of its
//!   counterfactual, unexecuted action) has expectation zero under its own policy, so the paper's
//!   A^RL term becomes 0 and the human-RL gap is [`human_gap`] = max(0, A^H).
//! - Rewards are multiplied by the chunk's `reward_scale` (return normalisation, see
//!   [`crate::normalize`]) after RPA and before every target, so targets and the values the
//!   network predicts live in one normalised unit. Scale 1 leaves them as they are.
//! - Arithmetic is f64; results are rounded to f32 once, at the end.

use hippo_proto::config::{AlgoConfig, HumanAdvantageBaseline, RpaMode};
use hippo_proto::{CHUNK_LEN, Chunk, StepRecord, flags};
use thiserror::Error;

// Shared with the learner, which computes the new priorities with its current value head.
pub use hippo_replay_client::{human_gap, priority};

/// Why a trajectory cannot be evaluated.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TargetError {
    #[error("trajectory slices differ in length: rewards {rewards}, values {values}")]
    LengthMismatch { rewards: usize, values: usize },
    #[error("trajectory is empty")]
    Empty,
    #[error("non-finite input in the trajectory")]
    NotFinite,
}

/// What follows the last step of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Tail {
    /// The episode terminated: V_L = 0.
    Terminated,
    /// The trajectory was cut (time limit or chunk end): V_L = the given value estimate.
    Bootstrap(f64),
}

impl Tail {
    pub fn value(self) -> f64 {
        match self {
            Tail::Terminated => 0.0,
            Tail::Bootstrap(v) => v,
        }
    }
}

/// Rewards (already RPA-adjusted) and behaviour values of consecutive steps, and what follows.
#[derive(Debug, Clone, Copy)]
pub struct Trajectory<'a> {
    rewards: &'a [f64],
    values: &'a [f64],
    tail: Tail,
}

impl<'a> Trajectory<'a> {
    /// Checks the slices have one equal, non-zero length and finite entries.
    pub fn new(rewards: &'a [f64], values: &'a [f64], tail: Tail) -> Result<Self, TargetError> {
        if rewards.len() != values.len() {
            return Err(TargetError::LengthMismatch {
                rewards: rewards.len(),
                values: values.len(),
            });
        }
        if rewards.is_empty() {
            return Err(TargetError::Empty);
        }
        let finite =
            rewards.iter().chain(values).all(|x| x.is_finite()) && tail.value().is_finite();
        if !finite {
            return Err(TargetError::NotFinite);
        }
        Ok(Trajectory {
            rewards,
            values,
            tail,
        })
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// V_{t} for t in 0..=L (V_L is the tail value).
    #[inline]
    fn v(&self, t: usize) -> f64 {
        if t < self.values.len() {
            self.values[t]
        } else {
            self.tail.value()
        }
    }

    /// GAE(gamma, lambda) advantages A^RL_t into `out[..L]`.
    pub fn gae(&self, gamma: f64, lambda: f64, out: &mut [f64]) {
        let mut next = 0.0;
        for t in (0..self.len().min(out.len())).rev() {
            let delta = self.rewards[t] + gamma * self.v(t + 1) - self.values[t];
            next = delta + gamma * lambda * next;
            out[t] = next;
        }
    }

    /// n-step targets V_target_t into `out[..L]`, with m = min(n, L - t) rewards each.
    pub fn n_step(&self, gamma: f64, n: usize, out: &mut [f64]) {
        let len = self.len();
        for (t, slot) in out.iter_mut().enumerate().take(len) {
            let m = n.max(1).min(len - t);
            let mut acc = 0.0;
            let mut discount = 1.0;
            for k in 0..m {
                acc += discount * self.rewards[t + k];
                discount *= gamma;
            }
            *slot = acc + discount * self.v(t + m);
        }
    }

    /// Discounted returns G_t = sum_{k} gamma^k r'_{t+k} + gamma^{L-t} V_L into `out[..L]`.
    pub fn returns(&self, gamma: f64, out: &mut [f64]) {
        let mut next = self.tail.value();
        for t in (0..self.len().min(out.len())).rev() {
            next = self.rewards[t] + gamma * next;
            out[t] = next;
        }
    }

    /// A^H_t = G_t - V_t where `human[t]`, else 0, into `out[..L]` (the paper's form, with the
    /// trajectory's own values as the baseline).
    #[cfg(test)]
    pub fn human_advantage(&self, gamma: f64, human: &[bool], out: &mut [f64]) {
        self.human_advantage_against(gamma, human, self.values, out);
    }

    /// A^H_t = G_t - baseline_t where `human[t]`, else 0, into `out[..L]`; the returns G use the
    /// trajectory's rewards and tail. `baseline` is V^A (agent-only values) at insert.
    pub fn human_advantage_against(
        &self,
        gamma: f64,
        human: &[bool],
        baseline: &[f64],
        out: &mut [f64],
    ) {
        self.returns(gamma, out);
        for t in 0..self.len().min(out.len()) {
            out[t] = if human.get(t).copied().unwrap_or(false) {
                out[t] - baseline.get(t).copied().unwrap_or(0.0)
            } else {
                0.0
            };
        }
    }
}

/// The targets stored beside one transition.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepTargets {
    /// r'_t after RPA.
    pub reward_rpa: f32,
    /// A^RL_t (GAE).
    pub adv_rl: f32,
    /// lambda-return A^RL_t + V_t.
    pub ret: f32,
    /// n-step V_target_t.
    pub v_target: f32,
    /// A^H_t (0 on agent steps).
    pub adv_h: f32,
}

/// r'_t of one step (see the module docs).
pub fn rpa_reward(step: &StepRecord, algo: &AlgoConfig) -> f64 {
    let r = step.reward as f64;
    if !algo.rpa {
        return r;
    }
    let charged = match algo.rpa_mode {
        RpaMode::Onset => step.flags & flags::RPA_ONSET != 0,
        RpaMode::EveryStep => step.intervened(),
    } || (algo.rpa_shadow && step.flags & flags::SHADOW_ONSET != 0);
    if charged {
        r + algo.rpa_lambda as f64
    } else {
        r
    }
}

/// Computes every step's targets of a (validated) chunk into `out[..len]`; returns len.
/// `reward_scale` (> 0, finite; 1 = none) multiplies r' before every target (module docs).
pub fn chunk_targets(
    chunk: &Chunk,
    algo: &AlgoConfig,
    reward_scale: f64,
    out: &mut [StepTargets; CHUNK_LEN],
) -> Result<usize, TargetError> {
    if !(reward_scale > 0.0 && reward_scale.is_finite()) {
        return Err(TargetError::NotFinite);
    }
    let steps = chunk.valid_steps();
    let len = steps.len();
    let mut rewards = [0.0f64; CHUNK_LEN];
    let mut values = [0.0f64; CHUNK_LEN];
    let mut values_agent = [0.0f64; CHUNK_LEN];
    let mut human = [false; CHUNK_LEN];
    for (i, s) in steps.iter().enumerate() {
        rewards[i] = rpa_reward(s, algo) * reward_scale;
        values[i] = s.value as f64;
        values_agent[i] = s.value_agent as f64;
        human[i] = s.intervened();
    }
    if !values_agent[..len].iter().all(|v| v.is_finite()) {
        return Err(TargetError::NotFinite);
    }
    let terminated = steps
        .last()
        .is_some_and(|s| s.flags & flags::TERMINATED != 0);
    let tail = if terminated {
        Tail::Terminated
    } else {
        Tail::Bootstrap(chunk.bootstrap_value as f64)
    };
    let traj = Trajectory::new(&rewards[..len], &values[..len], tail)?;
    let (gamma, lambda) = (algo.gamma as f64, algo.gae_lambda as f64);
    let mut adv = [0.0f64; CHUNK_LEN];
    let mut vt = [0.0f64; CHUNK_LEN];
    let mut ah = [0.0f64; CHUNK_LEN];
    traj.gae(gamma, lambda, &mut adv);
    traj.n_step(gamma, algo.n_step as usize, &mut vt);
    let baseline = match algo.human_advantage_baseline {
        HumanAdvantageBaseline::AgentValue => &values_agent[..len],
        HumanAdvantageBaseline::Value => &values[..len],
    };
    traj.human_advantage_against(gamma, &human[..len], baseline, &mut ah);
    for i in 0..len {
        let t = StepTargets {
            reward_rpa: rewards[i] as f32,
            adv_rl: adv[i] as f32,
            ret: (adv[i] + values[i]) as f32,
            v_target: vt[i] as f32,
            adv_h: ah[i] as f32,
        };
        // Finite f32 inputs can still sum past f32::MAX; such a transition would make every
        // minibatch holding it fail the learner's validation, so the chunk is refused instead.
        if ![t.reward_rpa, t.adv_rl, t.ret, t.v_target, t.adv_h]
            .iter()
            .all(|x| x.is_finite())
        {
            return Err(TargetError::NotFinite);
        }
        out[i] = t;
    }
    Ok(len)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pod::boxed_zeroed;

    fn close(a: &[f64], b: &[f64]) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() < 1e-12,
                "index {i}: {x} vs {y} (all {a:?} vs {b:?})"
            );
        }
    }

    // gamma = 0.5 and lambda = 0.5 keep every hand-computed number a short dyadic fraction.
    const G: f64 = 0.5;
    const L: f64 = 0.5;

    #[test]
    fn gae_truncated_chunk_bootstraps() {
        // r = [1, 0, 2], V = [1, 2, 1], V_3 = 4 (cut mid-episode / truncated).
        // delta_2 = 2 + 0.5*4 - 1 = 3
        // delta_1 = 0 + 0.5*1 - 2 = -1.5
        // delta_0 = 1 + 0.5*2 - 1 = 1
        // A_2 = 3; A_1 = -1.5 + 0.25*3 = -0.75; A_0 = 1 + 0.25*(-0.75) = 0.8125
        let t = Trajectory::new(&[1.0, 0.0, 2.0], &[1.0, 2.0, 1.0], Tail::Bootstrap(4.0)).unwrap();
        let mut a = [0.0; 3];
        t.gae(G, L, &mut a);
        close(&a, &[0.8125, -0.75, 3.0]);
    }

    #[test]
    fn gae_terminated_chunk_has_no_bootstrap() {
        // Same, but terminated: V_3 = 0 whatever the chunk says.
        // delta_2 = 2 - 1 = 1; A_2 = 1; A_1 = -1.5 + 0.25 = -1.25; A_0 = 1 - 0.3125 = 0.6875
        let t = Trajectory::new(&[1.0, 0.0, 2.0], &[1.0, 2.0, 1.0], Tail::Terminated).unwrap();
        let mut a = [0.0; 3];
        t.gae(G, L, &mut a);
        close(&a, &[0.6875, -1.25, 1.0]);
    }

    #[test]
    fn gae_lambda_one_is_return_minus_value_and_lambda_zero_is_td() {
        let t = Trajectory::new(&[1.0, 0.0, 2.0], &[1.0, 2.0, 1.0], Tail::Bootstrap(4.0)).unwrap();
        let mut a = [0.0; 3];
        // lambda = 1: G = [1 + 0.5*(0 + 0.5*(2 + 0.5*4)), 0 + 0.5*4, 4] = [2, 2, 4]; minus V.
        t.gae(G, 1.0, &mut a);
        close(&a, &[1.0, 0.0, 3.0]);
        // lambda = 0: the one-step TD errors.
        t.gae(G, 0.0, &mut a);
        close(&a, &[1.0, -1.5, 3.0]);
    }

    #[test]
    fn n_step_truncates_at_chunk_end() {
        // r = [1, 2, 3, 4], V = [10, 20, 30, 40], tail 8, gamma 0.5, n = 2.
        // t0: 1 + 0.5*2 + 0.25*V2 = 2 + 7.5 = 9.5
        // t1: 2 + 0.5*3 + 0.25*V3 = 3.5 + 10 = 13.5
        // t2: 3 + 0.5*4 + 0.25*tail = 5 + 2 = 7
        // t3 (one reward left): 4 + 0.5*tail = 8
        let t = Trajectory::new(
            &[1.0, 2.0, 3.0, 4.0],
            &[10.0, 20.0, 30.0, 40.0],
            Tail::Bootstrap(8.0),
        )
        .unwrap();
        let mut v = [0.0; 4];
        t.n_step(G, 2, &mut v);
        close(&v, &[9.5, 13.5, 7.0, 8.0]);
        // n = 1 is the TD target; n >= L is the full bootstrapped return.
        t.n_step(G, 1, &mut v);
        close(&v, &[11.0, 17.0, 23.0, 8.0]);
        t.n_step(G, 10, &mut v);
        // G3 = 4 + 4 = 8; G2 = 3 + 4 = 7; G1 = 2 + 3.5 = 5.5; G0 = 1 + 2.75 = 3.75
        close(&v, &[3.75, 5.5, 7.0, 8.0]);
    }

    #[test]
    fn n_step_terminated_drops_the_tail() {
        let t = Trajectory::new(
            &[1.0, 2.0, 3.0, 4.0],
            &[10.0, 20.0, 30.0, 40.0],
            Tail::Terminated,
        )
        .unwrap();
        let mut v = [0.0; 4];
        t.n_step(G, 2, &mut v);
        // t2: 3 + 0.5*4 + 0.25*0 = 5; t3: 4
        close(&v, &[9.5, 13.5, 5.0, 4.0]);
    }

    #[test]
    fn human_advantage_only_on_human_steps() {
        // r = [1, 2, 3, 4], V = [1, 1, 1, 1], tail 8: G = [3.75, 5.5, 7, 8].
        let t = Trajectory::new(&[1.0, 2.0, 3.0, 4.0], &[1.0; 4], Tail::Bootstrap(8.0)).unwrap();
        let mut a = [0.0; 4];
        t.human_advantage(G, &[false, true, true, false], &mut a);
        close(&a, &[0.0, 4.5, 6.0, 0.0]);
        // Terminated: G = [1 + 0.5*(2 + 0.5*(3 + 0.5*4)), 2 + 0.5*5, 3 + 2, 4] = [3.25, 4.5, 5, 4]
        let t = Trajectory::new(&[1.0, 2.0, 3.0, 4.0], &[1.0; 4], Tail::Terminated).unwrap();
        t.human_advantage(G, &[true, false, false, true], &mut a);
        close(&a, &[2.25, 0.0, 0.0, 3.0]);
    }

    #[test]
    fn trajectory_refuses_bad_input() {
        assert_eq!(
            Trajectory::new(&[1.0], &[1.0, 2.0], Tail::Terminated).unwrap_err(),
            TargetError::LengthMismatch {
                rewards: 1,
                values: 2
            }
        );
        assert_eq!(
            Trajectory::new(&[], &[], Tail::Terminated).unwrap_err(),
            TargetError::Empty
        );
        assert_eq!(
            Trajectory::new(&[f64::NAN], &[1.0], Tail::Terminated).unwrap_err(),
            TargetError::NotFinite
        );
        assert_eq!(
            Trajectory::new(&[1.0], &[1.0], Tail::Bootstrap(f64::INFINITY)).unwrap_err(),
            TargetError::NotFinite
        );
    }

    #[test]
    fn priority_formula_by_hand() {
        // Agent step: |1.0 - 3.0| + 0.01 = 2.01; the gap is ignored even though A^RL < 0.
        assert!((priority(1.0, 3.0, 0.0, -5.0, false, 1.0, 0.01) - 2.01).abs() < 1e-6);
        // Human step: |2 - 1.5| + 2 * max(0, A^H = 4) + 0.5 = 0.5 + 8 + 0.5 = 9, whatever A^RL
        // (A^H is already measured against the agent-only value).
        assert_eq!(priority(2.0, 1.5, 4.0, 1.0, true, 2.0, 0.5), 9.0);
        assert_eq!(priority(2.0, 1.5, 4.0, 100.0, true, 2.0, 0.5), 9.0);
        // Human step, A^H < 0: the gap clips at 0: 0.5 + 0 + 0.5 = 1.
        assert_eq!(priority(2.0, 1.5, -1.0, 4.0, true, 2.0, 0.5), 1.0);
        // Perfect critic, no gap: epsilon alone.
        assert_eq!(priority(1.0, 1.0, 0.0, 0.0, true, 1.0, 0.25), 0.25);
    }

    /// A step whose agent-only value equals its value (the paper's A^H); see
    /// `human_advantage_uses_the_agent_only_value` for the two apart.
    fn step(reward: f32, value: f32, fl: u8) -> StepRecord {
        let mut s = *boxed_zeroed::<StepRecord>();
        s.reward = reward;
        s.value = value;
        s.value_agent = value;
        s.flags = fl;
        s
    }

    #[test]
    fn human_advantage_uses_the_agent_only_value() {
        use flags::*;
        // Agent, human onset, human; r = [1, 1, 1], V = [0, 0, 0], V^A = [5, 3, -1], tail 2,
        // gamma 0.5, rpa onset -2: r' = [1, -1, 1].
        // G2 = 1 + 0.5*2 = 2; G1 = -1 + 0.5*2 = 0.
        // A^H against V^A: [0 (agent), 0 - 3, 2 - (-1)] = [0, -3, 3].
        // A^RL (GAE with V) does not change: [0.875, -0.5, 2] as in the RPA test above.
        let mut steps = [
            step(1.0, 0.0, 0),
            step(1.0, 0.0, INTERVENTION | RPA_ONSET),
            step(1.0, 0.0, INTERVENTION | TRUNCATED),
        ];
        for (s, va) in steps.iter_mut().zip([5.0, 3.0, -1.0]) {
            s.value_agent = va;
        }
        let c = chunk(&steps, 2.0);
        let mut out = [StepTargets::default(); CHUNK_LEN];
        chunk_targets(&c, &algo(), 1.0, &mut out).unwrap();
        let ah: Vec<_> = out[..3].iter().map(|t| t.adv_h).collect();
        assert_eq!(ah, [0.0, -3.0, 3.0]);
        let adv: Vec<_> = out[..3].iter().map(|t| t.adv_rl).collect();
        assert_eq!(adv, [0.875, -0.5, 2.0]);
        // The gap: max(0, A^H) on human steps only.
        let gaps: Vec<_> = out[..3]
            .iter()
            .zip(&steps)
            .map(|(t, s)| human_gap(t.adv_h, s.intervened()))
            .collect();
        assert_eq!(gaps, [0.0, 0.0, 3.0]);
        assert_eq!(human_gap(-7.0, true), 0.0);
        assert_eq!(human_gap(7.0, false), 0.0, "agent steps have no gap");
        // The paper's baseline (ablation): A^H against V = 0: [0, 0 - 0, 2 - 0].
        let paper = AlgoConfig {
            human_advantage_baseline: HumanAdvantageBaseline::Value,
            ..algo()
        };
        chunk_targets(&c, &paper, 1.0, &mut out).unwrap();
        let ah: Vec<_> = out[..3].iter().map(|t| t.adv_h).collect();
        assert_eq!(ah, [0.0, 0.0, 2.0]);
    }

    #[test]
    fn reward_scale_multiplies_rewards_before_every_target() {
        use flags::*;
        // The RPA test's chunk with scale 0.5: r' = 0.5 * [1, -1, 1] = [0.5, -0.5, 0.5]; V = 0,
        // tail 2 (already in value units, not scaled).
        // delta = [0.5, -0.5, 0.5 + 1] ; A_2 = 1.5; A_1 = -0.5 + 0.375 = -0.125;
        // A_0 = 0.5 - 0.03125 = 0.46875. G2 = 0.5 + 1 = 1.5; G1 = -0.5 + 0.75 = 0.25.
        let c = chunk(
            &[
                step(1.0, 0.0, 0),
                step(1.0, 0.0, INTERVENTION | RPA_ONSET),
                step(1.0, 0.0, INTERVENTION | TRUNCATED),
            ],
            2.0,
        );
        let mut out = [StepTargets::default(); CHUNK_LEN];
        chunk_targets(&c, &algo(), 0.5, &mut out).unwrap();
        let r: Vec<_> = out[..3].iter().map(|t| t.reward_rpa).collect();
        assert_eq!(r, [0.5, -0.5, 0.5]);
        let adv: Vec<_> = out[..3].iter().map(|t| t.adv_rl).collect();
        assert_eq!(adv, [0.46875, -0.125, 1.5]);
        let ah: Vec<_> = out[..3].iter().map(|t| t.adv_h).collect();
        assert_eq!(ah, [0.0, 0.25, 1.5]);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(
                chunk_targets(&c, &algo(), bad, &mut out),
                Err(TargetError::NotFinite)
            );
        }
    }

    fn chunk(steps: &[StepRecord], bootstrap: f32) -> Box<Chunk> {
        let mut c = boxed_zeroed::<Chunk>();
        c.header.protocol = hippo_proto::PROTOCOL_VERSION;
        c.header.len = steps.len() as u32;
        c.bootstrap_value = bootstrap;
        c.steps[..steps.len()].copy_from_slice(steps);
        c
    }

    fn algo() -> AlgoConfig {
        AlgoConfig {
            gamma: 0.5,
            gae_lambda: 0.5,
            n_step: 2,
            rpa_lambda: -2.0,
            ..AlgoConfig::default()
        }
    }

    #[test]
    fn chunk_targets_with_rpa_onset_and_truncation() {
        use flags::*;
        // Steps: agent, human onset, human (truncated end). Rewards 1, 1, 1; V = 0, 0, 0; tail 2.
        // r' (onset, lambda -2) = [1, -1, 1].
        let c = chunk(
            &[
                step(1.0, 0.0, 0),
                step(1.0, 0.0, INTERVENTION | RPA_ONSET),
                step(1.0, 0.0, INTERVENTION | TRUNCATED),
            ],
            2.0,
        );
        c.validate().unwrap();
        let mut out = [StepTargets::default(); CHUNK_LEN];
        assert_eq!(chunk_targets(&c, &algo(), 1.0, &mut out).unwrap(), 3);
        // V = 0 so delta_t = r'_t + 0.5 V_{t+1}: [1, -1, 1 + 1] = [1, -1, 2].
        // A_2 = 2; A_1 = -1 + 0.25*2 = -0.5; A_0 = 1 - 0.125 = 0.875.
        // n = 2: t0 = 1 - 0.5 + 0 = 0.5; t1 = -1 + 0.5 + 0.25*2 = 0; t2 = 1 + 0.5*2 = 2.
        // G: G2 = 1 + 1 = 2; G1 = -1 + 1 = 0; A^H = [0 (agent), 0, 2].
        let want = [
            StepTargets {
                reward_rpa: 1.0,
                adv_rl: 0.875,
                ret: 0.875,
                v_target: 0.5,
                adv_h: 0.0,
            },
            StepTargets {
                reward_rpa: -1.0,
                adv_rl: -0.5,
                ret: -0.5,
                v_target: 0.0,
                adv_h: 0.0,
            },
            StepTargets {
                reward_rpa: 1.0,
                adv_rl: 2.0,
                ret: 2.0,
                v_target: 2.0,
                adv_h: 2.0,
            },
        ];
        assert_eq!(&out[..3], &want);
    }

    #[test]
    fn chunk_targets_every_step_rpa_and_termination() {
        use flags::*;
        let mut a = algo();
        a.rpa_mode = RpaMode::EveryStep;
        // Human, human, agent (terminated). r = [0, 0, 4], V = [1, 1, 1]; bootstrap 100 ignored.
        // r' = [-2, -2, 4].
        let c = chunk(
            &[
                step(0.0, 1.0, INTERVENTION | RPA_ONSET),
                step(0.0, 1.0, INTERVENTION),
                step(4.0, 1.0, TERMINATED),
            ],
            100.0,
        );
        c.validate().unwrap();
        let mut out = [StepTargets::default(); CHUNK_LEN];
        chunk_targets(&c, &a, 1.0, &mut out).unwrap();
        // delta = [-2 + 0.5 - 1, -2 + 0.5 - 1, 4 + 0 - 1] = [-2.5, -2.5, 3]
        // A_2 = 3; A_1 = -2.5 + 0.75 = -1.75; A_0 = -2.5 - 0.4375 = -2.9375
        // G2 = 4; G1 = -2 + 2 = 0; G0 = -2 + 0 = -2; A^H = [-3, -1, 0 (agent)]
        // n = 2: t0 = -2 - 1 + 0.25*1 = -2.75; t1 = -2 + 2 + 0 = 0; t2 = 4
        let r: Vec<_> = out[..3].iter().map(|t| t.reward_rpa).collect();
        assert_eq!(r, [-2.0, -2.0, 4.0]);
        let adv: Vec<_> = out[..3].iter().map(|t| t.adv_rl).collect();
        assert_eq!(adv, [-2.9375, -1.75, 3.0]);
        let ret: Vec<_> = out[..3].iter().map(|t| t.ret).collect();
        assert_eq!(ret, [-1.9375, -0.75, 4.0]);
        let ah: Vec<_> = out[..3].iter().map(|t| t.adv_h).collect();
        assert_eq!(ah, [-3.0, -1.0, 0.0]);
        let vt: Vec<_> = out[..3].iter().map(|t| t.v_target).collect();
        assert_eq!(vt, [-2.75, 0.0, 4.0]);
    }

    #[test]
    fn shadow_onsets_are_charged_like_onsets_when_asked() {
        use flags::*;
        let shadow = step(1.0, 0.0, SHADOW_ONSET);
        let mut a = algo();
        // algo(): rpa on with lambda -2.
        assert_eq!(rpa_reward(&shadow, &a), -1.0);
        a.rpa_shadow = false;
        assert_eq!(rpa_reward(&shadow, &a), 1.0);
        a.rpa_shadow = true;
        a.rpa = false;
        assert_eq!(rpa_reward(&shadow, &a), 1.0, "rpa off: nothing is charged");
        // A plain agent step is never charged.
        assert_eq!(rpa_reward(&step(1.0, 0.0, 0), &algo()), 1.0);
    }

    #[test]
    fn rpa_off_leaves_rewards_and_onset_mode_ignores_continuing_interventions() {
        use flags::*;
        let onset = step(1.0, 0.0, INTERVENTION | RPA_ONSET);
        let cont = step(1.0, 0.0, INTERVENTION);
        let mut a = algo();
        assert_eq!(rpa_reward(&onset, &a), -1.0);
        assert_eq!(rpa_reward(&cont, &a), 1.0);
        a.rpa_mode = RpaMode::EveryStep;
        assert_eq!(rpa_reward(&cont, &a), -1.0);
        a.rpa = false;
        assert_eq!(rpa_reward(&onset, &a), 1.0);
        assert_eq!(rpa_reward(&cont, &a), 1.0);
    }

    #[test]
    fn overflowing_targets_refuse_the_chunk() {
        let c = chunk(&[step(3e38, 0.0, 0), step(3e38, 0.0, 0)], 3e38);
        // `validate` refuses such magnitudes now (`MAX_ABS_REWARD`); the targets still refuse
        // what overflows on their own, whoever calls them.
        assert_eq!(c.validate().unwrap_err().cause(), "out_of_range");
        let mut out = [StepTargets::default(); CHUNK_LEN];
        assert_eq!(
            chunk_targets(&c, &algo(), 1.0, &mut out),
            Err(TargetError::NotFinite)
        );
    }

    #[test]
    fn chunk_boundaries_leave_td_errors_unchanged() {
        // One 6-step episode, whole or cut 4 + 2 with the first part bootstrapping from V(s_4):
        // with lambda = 0 (one-step TD) and n = 1 every target is the same either way.
        let r = [1.0, -1.0, 0.5, 2.0, 0.0, 3.0];
        let v = [0.5, 1.5, -0.5, 1.0, 2.0, 0.25];
        let whole = Trajectory::new(&r, &v, Tail::Terminated).unwrap();
        let first = Trajectory::new(&r[..4], &v[..4], Tail::Bootstrap(v[4])).unwrap();
        let second = Trajectory::new(&r[4..], &v[4..], Tail::Terminated).unwrap();
        let (mut a, mut b1, mut b2) = ([0.0; 6], [0.0; 4], [0.0; 2]);
        whole.gae(0.9, 0.0, &mut a);
        first.gae(0.9, 0.0, &mut b1);
        second.gae(0.9, 0.0, &mut b2);
        close(&a, &[b1.as_slice(), b2.as_slice()].concat());
        whole.n_step(0.9, 1, &mut a);
        first.n_step(0.9, 1, &mut b1);
        second.n_step(0.9, 1, &mut b2);
        close(&a, &[b1.as_slice(), b2.as_slice()].concat());
        // With lambda > 0 the cut matters only through the truncation: the second part is the
        // whole episode's tail exactly.
        whole.gae(0.9, 0.95, &mut a);
        second.gae(0.9, 0.95, &mut b2);
        close(&a[4..], &b2);
    }

    #[test]
    fn full_chunk_matches_reference_recursion() {
        // A 16-step chunk against a direct, quadratic evaluation of each definition.
        let algo = AlgoConfig {
            gamma: 0.9,
            gae_lambda: 0.8,
            n_step: 5,
            rpa: false,
            ..AlgoConfig::default()
        };
        let steps: Vec<StepRecord> = (0..CHUNK_LEN)
            .map(|i| {
                let fl = if i % 3 == 0 { flags::INTERVENTION } else { 0 };
                step((i as f32 * 0.37).sin(), (i as f32 * 0.11).cos(), fl)
            })
            .collect();
        let c = chunk(&steps, 0.75);
        c.validate().unwrap();
        let mut out = [StepTargets::default(); CHUNK_LEN];
        chunk_targets(&c, &algo, 1.0, &mut out).unwrap();
        let (g, l) = (0.9f64, 0.8f64);
        let r: Vec<f64> = steps.iter().map(|s| s.reward as f64).collect();
        let v: Vec<f64> = steps
            .iter()
            .map(|s| s.value as f64)
            .chain([0.75f32 as f64])
            .collect();
        let n = CHUNK_LEN;
        for t in 0..n {
            let adv: f64 = (t..n)
                .map(|k| (g * l).powi((k - t) as i32) * (r[k] + g * v[k + 1] - v[k]))
                .sum();
            let m = 5.min(n - t);
            let vt: f64 = (0..m).map(|k| g.powi(k as i32) * r[t + k]).sum::<f64>()
                + g.powi(m as i32) * v[t + m];
            let ret: f64 = (t..n).map(|k| g.powi((k - t) as i32) * r[k]).sum::<f64>()
                + g.powi((n - t) as i32) * v[n];
            let ah = if t % 3 == 0 { ret - v[t] } else { 0.0 };
            assert!((out[t].adv_rl as f64 - adv).abs() < 1e-5, "adv t={t}");
            assert!((out[t].v_target as f64 - vt).abs() < 1e-5, "vt t={t}");
            assert!((out[t].adv_h as f64 - ah).abs() < 1e-5, "ah t={t}");
            assert!((out[t].ret as f64 - (adv + v[t])).abs() < 1e-5, "ret t={t}");
        }
    }
}
