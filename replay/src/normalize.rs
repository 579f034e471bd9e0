//! Return normalisation: rewards are divided by a running estimate of the standard deviation of
//! the discounted return, so that the values the network learns stay of order one whatever the
//! reward's scale (the "reward scaling" of Engstrom et al. 2020 and of Stable-Baselines'
//! `VecNormalize`; facts credited, code our own).
//!
//! *Why here.* The replay server computes every learning target at insert (ARCHITECTURE.md, data
//! flow step 3), so it is the one place that sees every reward of every actor in order. Without
//! it, V reaches about 100 (about 1 per step at gamma = 0.99) and the value loss, whose
//! gradient flows through the trunk the policy shares, dominates a global gradient-norm clip of
//! 0.5.
//!
//! *What.* For each stream (actor, incarnation, env) a discounted return R <- gamma R + r' runs over
//! its steps in order and is reset to 0 after an episode's last step. Every R updates one running
//! mean and variance (Welford's algorithm, shared by all streams, started at variance 1 with a tiny
//! weight as `VecNormalize` does). The scale of a chunk is 1 / sqrt(var + eps), read after the
//! chunk's own returns are counted; it multiplies r' before every target, so the values the actors
//! report (the network's output) are in the same normalised unit. The mean is not subtracted: a
//! shift would change which states are good relative to termination.
//!
//! Chunks of one stream arrive in order (per-actor sequence numbers; the replay counts gaps), so
//! R follows the episode. Streams are few (actors x envs) but a restarted actor is a new
//! incarnation: the map is bounded and forgets the least recently seen stream beyond its cap.

use std::collections::HashMap;

use hippo_proto::Chunk;

/// Variance floor added before the square root, reward units squared.
const VAR_EPS: f64 = 1e-8;
/// Weight of the prior variance 1 (Stable-Baselines' `epsilon` count).
const PRIOR_COUNT: f64 = 1e-4;
/// Streams remembered at once (16 actors x 64 envs, with room for restarts).
const MAX_STREAMS: usize = 4096;

/// Running statistics of the discounted return and the per-stream accumulators.
#[derive(Debug, Clone)]
pub struct ReturnScaler {
    gamma: f64,
    count: f64,
    mean: f64,
    m2: f64,
    /// (actor, incarnation, env) -> (running discounted return, last use tick).
    streams: HashMap<(u32, u64, u32), (f64, u64)>,
    tick: u64,
}

impl ReturnScaler {
    /// A scaler for discount `gamma`, before any data (scale 1).
    pub fn new(gamma: f64) -> Self {
        ReturnScaler {
            gamma,
            count: PRIOR_COUNT,
            mean: 0.0,
            m2: PRIOR_COUNT, // variance 1 at the prior count
            streams: HashMap::new(),
            tick: 0,
        }
    }

    /// The current scale 1 / sqrt(var + eps).
    pub fn scale(&self) -> f64 {
        1.0 / (self.variance() + VAR_EPS).sqrt()
    }

    /// The running variance of the discounted return (population).
    pub fn variance(&self) -> f64 {
        self.m2 / self.count
    }

    /// Returns counted so far (without the prior weight).
    pub fn samples(&self) -> f64 {
        self.count - PRIOR_COUNT
    }

    /// Counts the returns of `rewards` (r' of consecutive steps of one stream, in order;
    /// `episode_ends[i]` after step i the episode ended) and returns the scale to use for them.
    pub fn observe(
        &mut self,
        stream: (u32, u64, u32),
        rewards: &[f64],
        episode_ends: &[bool],
    ) -> f64 {
        self.tick += 1;
        let known = self.streams.get(&stream).map(|(r, _)| *r);
        if known.is_none() && self.streams.len() >= MAX_STREAMS {
            // Forget the stream seen least recently (a dead incarnation, usually).
            if let Some(oldest) = self
                .streams
                .iter()
                .min_by_key(|(_, (_, t))| *t)
                .map(|(k, _)| *k)
            {
                self.streams.remove(&oldest);
            }
        }
        let mut ret = known.unwrap_or(0.0);
        for (i, r) in rewards.iter().enumerate() {
            ret = self.gamma * ret + r;
            // Welford update with weight 1.
            self.count += 1.0;
            let d = ret - self.mean;
            self.mean += d / self.count;
            self.m2 += d * (ret - self.mean);
            if episode_ends.get(i).copied().unwrap_or(false) {
                ret = 0.0;
            }
        }
        self.streams.insert(stream, (ret, self.tick));
        self.scale()
    }

    /// [`observe`](Self::observe) for a validated chunk, with r' from `rpa` (the RPA-adjusted
    /// reward of each step).
    pub fn observe_chunk(
        &mut self,
        chunk: &Chunk,
        rpa: impl Fn(&hippo_proto::StepRecord) -> f64,
    ) -> f64 {
        let steps = chunk.valid_steps();
        let mut rewards = [0.0f64; hippo_proto::CHUNK_LEN];
        let mut ends = [false; hippo_proto::CHUNK_LEN];
        for (i, s) in steps.iter().enumerate() {
            rewards[i] = rpa(s);
            ends[i] = s.episode_end();
        }
        let h = &chunk.header;
        let n = steps.len();
        self.observe(
            (h.actor_id, h.incarnation, h.env_id),
            &rewards[..n],
            &ends[..n],
        )
    }

    /// Streams currently remembered.
    pub fn streams(&self) -> usize {
        self.streams.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_at_scale_one() {
        let s = ReturnScaler::new(0.99);
        assert!((s.scale() - 1.0).abs() < 1e-7);
        assert_eq!(s.samples(), 0.0);
    }

    #[test]
    fn returns_and_variance_by_hand() {
        // gamma 0.5, one stream, rewards [2, 2, 2] then the episode ends, then [4].
        // R = 2, 3, 3.5 (end: reset), 4. Values counted: 2, 3, 3.5, 4.
        // With the prior (count 1e-4, mean 0, M2 1e-4) the statistics are, up to O(1e-4):
        // mean = 12.5 / 4 = 3.125; population variance = sum (x - 3.125)^2 / 4
        //      = (1.265625 + 0.015625 + 0.140625 + 0.765625) / 4 = 0.546875.
        let mut s = ReturnScaler::new(0.5);
        s.observe((0, 1, 0), &[2.0, 2.0, 2.0], &[false, false, true]);
        let scale = s.observe((0, 1, 0), &[4.0], &[false]);
        assert!((s.samples() - 4.0).abs() < 1e-9);
        assert!((s.variance() - 0.546875).abs() < 1e-3, "{}", s.variance());
        assert!((scale - 1.0 / 0.546875f64.sqrt()).abs() < 2e-3, "{scale}");
    }

    #[test]
    fn streams_keep_their_own_returns() {
        // Two interleaved streams with constant reward 1, gamma 0.5: each R goes 1, 1.5, 1.75.
        // Interleaving must not mix them: six values {1, 1, 1.5, 1.5, 1.75, 1.75}.
        let mut a = ReturnScaler::new(0.5);
        for _ in 0..3 {
            a.observe((0, 1, 0), &[1.0], &[false]);
            a.observe((0, 1, 1), &[1.0], &[false]);
        }
        let mut b = ReturnScaler::new(0.5);
        b.observe((0, 1, 0), &[1.0, 1.0, 1.0], &[false; 3]);
        b.observe((0, 1, 1), &[1.0, 1.0, 1.0], &[false; 3]);
        assert!((a.variance() - b.variance()).abs() < 1e-12);
        // mean = 4.25 / 3; var = mean of squares - mean^2
        let m = 4.25 / 3.0;
        let var = (1.0 + 2.25 + 3.0625) / 3.0 - m * m;
        assert!((a.variance() - var).abs() < 1e-3);
        assert_eq!(a.streams(), 2);
    }

    #[test]
    fn large_rewards_give_a_small_scale() {
        // Rewards of 100 per step at gamma 0.99 make returns in the thousands: the scale falls
        // far below 1, which is the point (V stays of order 1).
        let mut s = ReturnScaler::new(0.99);
        let r = [100.0; 16];
        let ends = [false; 16];
        for _ in 0..50 {
            s.observe((1, 1, 0), &r, &ends);
        }
        assert!(s.scale() < 0.01, "{}", s.scale());
        assert!(s.scale() > 0.0);
    }

    #[test]
    fn stream_map_is_bounded() {
        let mut s = ReturnScaler::new(0.9);
        for i in 0..(MAX_STREAMS as u64 + 10) {
            s.observe((0, i, 0), &[1.0], &[false]);
        }
        assert_eq!(s.streams(), MAX_STREAMS);
    }
}
