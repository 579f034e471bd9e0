//! Demonstration memory: the human steps the learner has trained on, kept after the replay
//! server has evicted them, so that imitation goes on once the human has stopped intervening.
//!
//! *Why.* The paper's human intervenes only early in training, and its human samples stay in the
//! prioritized replay, where their human-RL gap keeps them likely to be drawn, so BCS and KL go
//! on teaching. Our replay evicts every transition more than `max_policy_lag` versions old (a
//! few seconds), demonstrations included: from the moment the schedule stops the supervisor, the
//! imitation terms had no data, and the policy alone lost what it had learnt from them (the
//! evaluator's S on colon 3 fell from 0.82 at version 335, while the supervisor still acted, to
//! 0.68 at version 1,349; ARCHITECTURE.md, "Demonstration memory").
//!
//! *What.* Every human step (M_t = 1) of every batch is copied here once (keyed by its replay
//! key), up to `capacity`; beyond it the oldest goes first. Each update draws `rows` of them
//! uniformly, with replacement, from a seeded stream, and appends them to the batch as demo rows
//! ([`crate::batch::TrainBatch::demo`]): they count in BCS, KL and the auxiliary term only.
//! The memory lives in the learner process and is not checkpointed: a resumed learner starts
//! with an empty one.

use std::collections::{HashSet, VecDeque};

use hippo_proto::{SampledTransition, TransitionKey};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The learner's bounded store of human steps.
pub struct DemoMemory {
    capacity: usize,
    rows: VecDeque<Box<SampledTransition>>,
    keys: HashSet<TransitionKey>,
    rng: ChaCha8Rng,
    /// Human steps seen for the first time, over the memory's life.
    pub admitted: u64,
}

impl DemoMemory {
    /// An empty memory of `capacity` steps (0: it keeps nothing) drawing from `seed`.
    pub fn new(capacity: usize, seed: u64) -> DemoMemory {
        DemoMemory {
            capacity,
            rows: VecDeque::new(),
            keys: HashSet::new(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xde30_de30),
            admitted: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    #[cfg(test)]
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Keeps the sound human steps of `items` not seen before (a bad row, `batch` module docs,
    /// would be drawn into every later batch).
    pub fn observe(&mut self, items: &[SampledTransition]) {
        if self.capacity == 0 {
            return;
        }
        for it in items {
            if !it.step.intervened() || self.keys.contains(&it.key) || !crate::batch::is_sound(it) {
                continue;
            }
            if self.rows.len() == self.capacity
                && let Some(old) = self.rows.pop_front()
            {
                self.keys.remove(&old.key);
            }
            self.keys.insert(it.key);
            self.rows.push_back(Box::new(*it));
            self.admitted += 1;
        }
    }

    /// `n` steps drawn uniformly with replacement (none while the memory is empty), with
    /// importance weight 1: the replay's weight of their old draw says nothing now.
    pub fn draw(&mut self, n: usize) -> Vec<SampledTransition> {
        if self.rows.is_empty() {
            return Vec::new();
        }
        (0..n)
            .map(|_| {
                let i = self.rng.random_range(0..self.rows.len());
                let mut t = *self.rows[i];
                t.is_weight = 1.0;
                t
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hippo_proto::flags;

    fn item(slot: u64, human: bool) -> SampledTransition {
        let mut t: SampledTransition = *hippo_proto::boxed_zeroed::<SampledTransition>();
        t.key = TransitionKey {
            slot,
            generation: slot,
        };
        t.is_weight = 0.25;
        if human {
            t.step.flags = flags::INTERVENTION;
        }
        t
    }

    #[test]
    fn keeps_each_human_step_once_and_forgets_the_oldest() {
        let mut m = DemoMemory::new(3, 0);
        m.observe(&[item(1, true), item(2, false), item(3, true)]);
        assert_eq!(m.len(), 2, "agent steps are not kept");
        m.observe(&[item(1, true), item(3, true)]);
        assert_eq!(
            (m.len(), m.admitted),
            (2, 2),
            "a step drawn again is not kept twice"
        );
        m.observe(&[item(4, true), item(5, true)]);
        assert_eq!(m.len(), 3);
        let slots: Vec<u64> = m.rows.iter().map(|r| r.key.slot).collect();
        assert_eq!(slots, [3, 4, 5], "the oldest (slot 1) went first");
        // Slot 1 was forgotten, so it is new again.
        m.observe(&[item(1, true)]);
        assert_eq!(m.rows.back().map(|r| r.key.slot), Some(1));
        assert_eq!(m.admitted, 5);
    }

    #[test]
    fn draws_are_seeded_uniform_and_reweighted() {
        let mut m = DemoMemory::new(16, 7);
        assert!(m.draw(4).is_empty(), "nothing to draw yet");
        m.observe(&(0..4).map(|s| item(s, true)).collect::<Vec<_>>());
        let a: Vec<u64> = m.draw(4000).iter().map(|t| t.key.slot).collect();
        let mut again = DemoMemory::new(16, 7);
        again.observe(&(0..4).map(|s| item(s, true)).collect::<Vec<_>>());
        let b: Vec<u64> = again.draw(4000).iter().map(|t| t.key.slot).collect();
        assert_eq!(a, b, "same seed, same draws");
        // Uniform: each of 4 slots ~1000 times (binomial sd ~27; 5 sd).
        for s in 0..4 {
            let n = a.iter().filter(|&&x| x == s).count();
            assert!((865..=1135).contains(&n), "slot {s}: {n}");
        }
        assert!(m.draw(3).iter().all(|t| t.is_weight == 1.0));
        let mut off = DemoMemory::new(0, 0);
        off.observe(&[item(1, true)]);
        assert!(off.is_empty() && off.draw(2).is_empty());
    }
}
