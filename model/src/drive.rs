//! A deterministic action that drives: the policy alone, without sampling noise, moving forward
//! as often as the sampled policy does.
//!
//! *Why not the argmax bend.* Bends are mode-exclusive with translation: a step with a real bend
//! (codes 0..=3) does not translate; only code 4 ("none") moves the tip. The greedy action
//! ([`crate::Policy::act_greedy`]) executes the most likely code every step, so as soon as one
//! real bend is the most likely (say p = 0.4 against 0.35 for "none") the greedy tip never moves
//! forward again, while the sampled policy it is meant to measure translates on 35 % of its
//! steps. Evaluating the argmax therefore measures a different policy from the one trained.
//!
//! *Error diffusion.* The bend is chosen by error diffusion over the bend probabilities (as in
//! dithering, or a Sigma-Delta modulator): each env keeps an accumulator `acc[k]`, zero at the
//! start of an episode. Every step adds the probabilities, `acc[k] += p_k`, executes the code
//! `k* = argmax_k acc[k]` and subtracts one unit from it, `acc[k*] -= 1`. No random numbers are
//! drawn; the same inputs give the same codes. After `n` steps, `acc[k] = sum_t p_k(t) - n_k`
//! exactly (`n_k` = times `k` was executed), and the accumulator stays bounded, so every code's
//! frequency tracks its probability: the deterministic policy translates as often as the sampled
//! one would, in a regular rhythm instead of a random one.
//!
//! *Ties* (equal accumulator values, e.g. at the first step of uniform probabilities) go to
//! "none" (code 4) first, then to the lowest index: between equally owed codes, the one that
//! moves the tip forward comes first.
//!
//! Pure Rust, no torch: the probabilities come from [`softmax`] of the network's bend logits.

use hippo_proto::{BEND_NONE, NUM_BENDS};
use thiserror::Error;

const K: usize = NUM_BENDS as usize;

/// A bend probability vector the diffusion cannot use.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DriveError {
    #[error("bend probabilities must be finite and >= 0 with a positive sum, got {0:?}")]
    BadProbabilities([f64; K]),
}

/// One env's error-diffusion accumulator. [`DriveState::default`] (all zero) is the state at the
/// start of an episode; call [`DriveState::reset`] when the env resets.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DriveState {
    /// Probability mass owed to each bend code and not yet executed (may be negative: executed
    /// ahead of its probability).
    acc: [f64; K],
}

impl DriveState {
    /// Back to the start-of-episode state.
    pub fn reset(&mut self) {
        self.acc = [0.0; K];
    }

    /// The accumulator (for tests and logs).
    pub fn accumulator(&self) -> [f64; K] {
        self.acc
    }

    /// Adds this step's probabilities and returns the code to execute (see the module doc).
    /// The probabilities are renormalised to sum to 1 (a softmax in f32 is off by rounding;
    /// without it the accumulator's sum would drift by that error every step).
    pub fn choose(&mut self, probs: &[f64; K]) -> Result<u8, DriveError> {
        let sum: f64 = probs.iter().sum();
        // Every entry finite and >= 0 makes the sum finite (or +inf on overflow) and never NaN.
        if probs.iter().any(|p| !p.is_finite() || *p < 0.0) || sum <= 0.0 || !sum.is_finite() {
            return Err(DriveError::BadProbabilities(*probs));
        }
        for (a, p) in self.acc.iter_mut().zip(probs) {
            *a += p / sum;
        }
        // "none" first, then 0, 1, 2, 3: a later code wins only when strictly larger.
        let none = BEND_NONE as usize;
        let mut best = none;
        for k in 0..K {
            if k != none && self.acc[k] > self.acc[best] {
                best = k;
            }
        }
        self.acc[best] -= 1.0;
        Ok(best as u8)
    }
}

/// Softmax of one row of bend logits, in f64 (max subtracted first, so large logits do not
/// overflow).
pub fn softmax(logits: &[f32; K]) -> [f64; K] {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let mut p = [0f64; K];
    for (pi, x) in p.iter_mut().zip(logits) {
        *pi = (*x as f64 - m).exp();
    }
    let total: f64 = p.iter().sum();
    for pi in &mut p {
        *pi /= total;
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(state: &mut DriveState, probs: &[f64; K], steps: usize) -> Vec<u8> {
        (0..steps).map(|_| state.choose(probs).unwrap()).collect()
    }

    #[test]
    fn a_quarter_forward_bend_gives_the_hand_computed_rhythm() {
        // p = 0.25 forward bend (0), 0.75 none (4); dyadic values, so every sum is exact:
        // step 1: acc = [.25, .75] -> 4, acc4 = -.25
        // step 2: acc = [.5, .5]   -> tie -> 4 ("none" first), acc4 = -.5
        // step 3: acc = [.75, .25] -> 0, acc0 = -.25
        // step 4: acc = [0, 1]     -> 4, acc = [0, 0]: the cycle repeats.
        let p = [0.25, 0.0, 0.0, 0.0, 0.75];
        let mut s = DriveState::default();
        assert_eq!(run(&mut s, &p, 8), vec![4, 4, 0, 4, 4, 4, 0, 4]);
        assert_eq!(s.accumulator(), [0.0; K]);
    }

    #[test]
    fn argmax_would_never_translate_but_diffusion_does_as_often_as_sampling() {
        // Left bend most likely (0.5 > 0.375): the argmax policy would bend forever.
        let p = [0.0, 0.0, 0.5, 0.125, 0.375];
        let mut s = DriveState::default();
        let codes = run(&mut s, &p, 800);
        let count = |k: u8| codes.iter().filter(|c| **c == k).count();
        // 800 steps: 400 left, 100 right, 300 none exactly (the cycle of 8 is exact in binary).
        assert_eq!((count(2), count(3), count(4)), (400, 100, 300));
        assert_eq!(count(0) + count(1), 0);
    }

    #[test]
    fn ties_go_to_none_then_to_the_lowest_index() {
        let uniform = [0.2; K];
        let mut s = DriveState::default();
        // Step 1: all equal -> none. Step 2: 0..3 at .4, none at -.6 -> 0. Step 3: 1 (0 is at
        // -.4 now), and so on: each code once per 5 steps.
        assert_eq!(run(&mut s, &uniform, 5), vec![4, 0, 1, 2, 3]);
    }

    #[test]
    fn counts_equal_the_summed_probabilities_within_the_accumulator() {
        // Time-varying probabilities: n_k = sum_t p_k(t) - acc_k exactly, and acc stays in
        // (-1, K - 1), so |n_k - sum_t p_k(t)| < K - 1 however long the run.
        let mut s = DriveState::default();
        let mut owed = [0f64; K];
        let mut n = [0u32; K];
        for t in 0..5000u32 {
            let x = (t as f64 * 0.37).sin().abs();
            let raw = [x, 0.1, 1.0 - x, 0.3 * x, 0.5 + 0.5 * x];
            let total: f64 = raw.iter().sum();
            let p = raw.map(|r| r / total);
            for k in 0..K {
                owed[k] += p[k];
            }
            n[s.choose(&p).unwrap() as usize] += 1;
            for a in s.accumulator() {
                assert!(
                    a > -1.0 && a < (K - 1) as f64,
                    "acc {a} out of bounds at {t}"
                );
            }
        }
        for k in 0..K {
            let err = owed[k] - n[k] as f64 - s.accumulator()[k];
            assert!(err.abs() < 1e-9, "code {k}: identity off by {err}");
            assert!((owed[k] - n[k] as f64).abs() < (K - 1) as f64);
        }
        assert_eq!(n.iter().sum::<u32>(), 5000);
    }

    #[test]
    fn reset_restarts_the_sequence_and_bad_input_is_refused() {
        let p = [0.25, 0.0, 0.0, 0.0, 0.75];
        let mut s = DriveState::default();
        run(&mut s, &p, 3);
        s.reset();
        assert_eq!(run(&mut s, &p, 4), vec![4, 4, 0, 4]);
        let before = s;
        assert!(s.choose(&[f64::NAN, 0.0, 0.0, 0.0, 1.0]).is_err());
        assert!(s.choose(&[0.0; K]).is_err());
        assert!(s.choose(&[-0.5, 0.0, 0.0, 0.0, 1.5]).is_err());
        assert_eq!(s, before, "a refused input leaves the state untouched");
        // Unnormalised input is renormalised: [1, 0, 0, 0, 3] is the 0.25 / 0.75 case.
        assert_eq!(run(&mut s, &[1.0, 0.0, 0.0, 0.0, 3.0], 4), vec![4, 4, 0, 4]);
    }

    #[test]
    fn softmax_matches_hand_values() {
        // ln 1, ln 3 and three -inf-like logits: exp(-40) is below 1e-17 of the total.
        let p = softmax(&[0.0, (3f32).ln(), -40.0, -40.0, -40.0]);
        assert!((p[0] - 0.25).abs() < 1e-6 && (p[1] - 0.75).abs() < 1e-6);
        assert!(p[2] < 1e-17);
        // Large logits do not overflow: equal logits give a uniform distribution.
        assert_eq!(softmax(&[1000.0; K]), [0.2; K]);
    }
}
