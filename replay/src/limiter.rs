//! The samples-per-insert rate limiter (after Reverb's `SampleToInsertRatio`), as pure decisions.
//! The server waits on these under its lock with a condition variable and a deadline.
//!
//! With I transitions inserted, S sampled, ratio r and tolerance e, let diff = r I - S and
//! min_diff = r m - e, max_diff = r m + e for the minimum size m. Then
//! - a sample of B may proceed when the store is not empty, diff - B >= min_diff, and, for the
//!   first sample only, size >= m;
//! - an insert of n may proceed when size < m (filling up is never held back) or
//!   diff + r n <= max_diff.
//!
//! No deadlock: if a sample of B is blocked with size >= m, then diff < min_diff + B; an insert of
//! n <= CHUNK_LEN blocked at the same time needs diff > max_diff - r n = min_diff + 2e - r n. Both
//! hold only if 2e < B + r n <= MAX_BATCH + r CHUNK_LEN, which `ReplayConfig::validate` excludes.
//! If the sample is blocked by size < m, inserts are free. So one side can always move, and the
//! timeouts only matter when the other process is absent or dead.
//!
//! The minimum size gates the first sample only. Lag eviction removes a whole generation of data
//! at each weights broadcast, and under a high ratio the store settles near
//! B x (lag window) / r; gating every sample on m then stalled the learner once per broadcast
//! (measured: `broadcast_every = 4` with ratio 8 and m = B, the store stuck at m and every fourth
//! sample waited about 0.5 s for actors to refill it) while the data it held was fresh enough.
//!
//! Inserts that wait out their timeout are stored anyway (counted): the limiter shapes the rate,
//! it never drops data. A snapshot carries I and S, so after a restart the ratio continues.

/// Limiter parameters (from `ReplayConfig`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimiter {
    pub min_size: usize,
    /// Samples per insert; 0 disables the ratio.
    pub samples_per_insert: f64,
    pub tolerance: f64,
}

/// Counters the decisions depend on.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct LimiterState {
    /// Transitions inserted (I).
    pub inserted: u64,
    /// Transitions sampled (S).
    pub sampled: u64,
    /// Transitions stored now.
    pub size: usize,
}

impl RateLimiter {
    fn diff(&self, s: &LimiterState) -> f64 {
        self.samples_per_insert * s.inserted as f64 - s.sampled as f64
    }

    fn min_diff(&self) -> f64 {
        self.samples_per_insert * self.min_size as f64 - self.tolerance
    }

    fn max_diff(&self) -> f64 {
        self.samples_per_insert * self.min_size as f64 + self.tolerance
    }

    /// Forgets the samples owed to evicted data. A transition evicted (by lag or FIFO) before it
    /// was sampled its share never will be; without this, every such transition would keep
    /// I x spi - S growing, and inserts would wait forever on samples that cannot happen. Clamps
    /// the difference to the most the ratio allows, so inserts may go on at once.
    pub fn forgive_evicted(&self, s: &mut LimiterState) {
        if self.samples_per_insert <= 0.0 || self.diff(s) <= self.max_diff() {
            return;
        }
        s.inserted =
            ((s.sampled as f64 + self.max_diff()) / self.samples_per_insert).floor() as u64;
    }

    /// May a minibatch of `batch` be sampled now?
    pub fn can_sample(&self, s: &LimiterState, batch: usize) -> bool {
        if s.size == 0 || (s.sampled == 0 && s.size < self.min_size) {
            return false;
        }
        if self.samples_per_insert <= 0.0 {
            return true;
        }
        self.diff(s) - batch as f64 >= self.min_diff()
    }

    /// May `n` transitions be inserted now?
    pub fn can_insert(&self, s: &LimiterState, n: usize) -> bool {
        if self.samples_per_insert <= 0.0 || s.size < self.min_size {
            return true;
        }
        self.diff(s) + self.samples_per_insert * n as f64 <= self.max_diff()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const L: RateLimiter = RateLimiter {
        min_size: 10,
        samples_per_insert: 2.0,
        tolerance: 6.0,
    };

    #[test]
    fn eviction_forgives_the_samples_owed_to_evicted_data() {
        // 100 inserted, none sampled: inserts are far ahead (diff 200 > max_diff 26).
        let mut s = LimiterState {
            inserted: 100,
            sampled: 0,
            size: 10,
        };
        assert!(!L.can_insert(&s, 1));
        L.forgive_evicted(&mut s);
        // inserted = floor((0 + 26) / 2) = 13: diff 26 = max_diff, sampling still allowed.
        assert_eq!(s.inserted, 13);
        assert!(L.can_sample(&s, 1));
        assert!(!L.can_insert(&s, 1), "at the limit, not beyond it");
        s.sampled += 2;
        assert!(L.can_insert(&s, 1));
        // Nothing to forgive when the ratio holds.
        let mut t = LimiterState {
            inserted: 10,
            sampled: 20,
            size: 10,
        };
        L.forgive_evicted(&mut t);
        assert_eq!(t.inserted, 10);
    }

    #[test]
    fn min_size_gates_sampling() {
        let s = LimiterState {
            inserted: 9,
            sampled: 0,
            size: 9,
        };
        assert!(!L.can_sample(&s, 1));
        let s = LimiterState {
            inserted: 10,
            sampled: 0,
            size: 10,
        };
        // diff = 20, min_diff = 14: up to 6 samples.
        assert!(L.can_sample(&s, 6));
        assert!(!L.can_sample(&s, 7));
    }

    #[test]
    fn min_size_gates_the_first_sample_only() {
        // After a first batch, lag eviction left 3 < 10 transitions: the ratio alone decides.
        let s = LimiterState {
            inserted: 20,
            sampled: 10,
            size: 3,
        };
        // diff = 30, min_diff = 14: up to 16 samples.
        assert!(L.can_sample(&s, 16));
        assert!(!L.can_sample(&s, 17));
        assert!(!L.can_sample(&LimiterState { size: 0, ..s }, 1));
        // Inserts are free below the minimum size, as before the first sample.
        assert!(L.can_insert(&s, 16));
    }

    #[test]
    fn ratio_and_tolerance_by_hand() {
        // I = 20, S = 20: diff = 20; min_diff = 14, max_diff = 26.
        let s = LimiterState {
            inserted: 20,
            sampled: 20,
            size: 20,
        };
        assert!(L.can_sample(&s, 6));
        assert!(!L.can_sample(&s, 7));
        // Insert of 3: 20 + 6 = 26 <= 26 ok; insert of 4: 28 > 26 blocked.
        assert!(L.can_insert(&s, 3));
        assert!(!L.can_insert(&s, 4));
        // Below the minimum size inserts are free whatever the ratio says.
        let s = LimiterState {
            inserted: 1000,
            sampled: 0,
            size: 9,
        };
        assert!(L.can_insert(&s, 16));
    }

    #[test]
    fn disabled_ratio_only_gates_on_size() {
        let l = RateLimiter {
            samples_per_insert: 0.0,
            ..L
        };
        let s = LimiterState {
            inserted: 10,
            sampled: 1_000_000,
            size: 10,
        };
        assert!(l.can_sample(&s, 256));
        assert!(l.can_insert(&s, 16));
        assert!(!l.can_sample(&LimiterState { size: 0, ..s }, 1));
    }

    #[test]
    fn one_side_can_always_move_at_the_minimum_tolerance() {
        // Exhaustive over a grid of states: with tolerance = min_tolerance, whenever a full batch
        // is blocked at size >= min, a full chunk may be inserted.
        let spi = 4.0;
        let l = RateLimiter {
            min_size: 300,
            samples_per_insert: spi,
            tolerance: crate::config::ReplayConfig::min_tolerance(spi),
        };
        for inserted in 300..700u64 {
            for sampled in (0..3000u64).step_by(7) {
                let s = LimiterState {
                    inserted,
                    sampled,
                    size: 300,
                };
                if !l.can_sample(&s, hippo_proto::MAX_BATCH) {
                    assert!(
                        l.can_insert(&s, hippo_proto::CHUNK_LEN),
                        "deadlock at {s:?}"
                    );
                }
            }
        }
    }
}
