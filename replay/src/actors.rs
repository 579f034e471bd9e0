//! Per-actor sequence tracking: exact counts of accepted, duplicate and missing chunks.
//!
//! Actors join, die and restart at any time. A process is identified by (actor_id, incarnation):
//! the incarnation is random per process start, so a restarted actor whose `seq` starts again at 0
//! is a new stream, not a flood of duplicates. Within a stream `seq` increases by one per chunk.
//! The transport delivers one publisher's samples in order, but a resend after a timeout can
//! repeat a chunk, and a lost one leaves a hole; both are counted exactly:
//! - seq == next: accepted;
//! - seq > next: accepted, and every seq in between is recorded as missing (a gap);
//! - seq < next and recorded missing: accepted late, the gap shrinks;
//! - otherwise: a duplicate, refused.
//!
//! Missing seqs are remembered up to `MAX_MISSING` per stream (older ones then stay counted as
//! lost and a very late arrival of one of them counts as a duplicate).

use std::collections::{BTreeSet, HashMap};

use serde::{Deserialize, Serialize};

/// Missing seqs remembered per stream.
pub const MAX_MISSING: usize = 4096;

/// The verdict on one chunk's sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqVerdict {
    /// New: store it.
    Accept,
    /// Already seen: refuse it.
    Duplicate,
}

/// One actor incarnation's stream.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Stream {
    pub actor_id: u32,
    pub incarnation: u64,
    /// The next seq expected.
    pub next_seq: u64,
    /// Chunks not refused as duplicates (stored, or counted `lag_at_insert` when too old).
    pub accepted: u64,
    /// Chunks refused as duplicates.
    pub duplicates: u64,
    /// Seqs skipped and not (yet) arrived.
    pub missing: u64,
    /// The most recent of them (bounded by `MAX_MISSING`).
    pub missing_set: BTreeSet<u64>,
    /// Tick of the last chunk (for forgetting the least recently seen stream).
    pub last_seen: u64,
}

impl Stream {
    fn observe(&mut self, seq: u64) -> SeqVerdict {
        if seq == self.next_seq {
            self.next_seq += 1;
        } else if seq > self.next_seq {
            let skipped = seq - self.next_seq;
            self.missing += skipped;
            // Remember only the newest MAX_MISSING holes.
            let from = seq.saturating_sub(MAX_MISSING as u64).max(self.next_seq);
            self.missing_set.extend(from..seq);
            while self.missing_set.len() > MAX_MISSING {
                self.missing_set.pop_first();
            }
            self.next_seq = seq + 1;
        } else if self.missing_set.remove(&seq) {
            self.missing -= 1;
        } else {
            self.duplicates += 1;
            return SeqVerdict::Duplicate;
        }
        self.accepted += 1;
        SeqVerdict::Accept
    }
}

/// All streams seen, bounded to `max_streams` (least recently seen forgotten first).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ActorTracker {
    streams: HashMap<(u32, u64), Stream>,
    max_streams: usize,
    tick: u64,
    /// Streams forgotten to respect the bound.
    pub forgotten: u64,
    /// Sum of `missing` over the streams held.
    missing_total: u64,
}

impl ActorTracker {
    pub fn new(max_streams: usize) -> Self {
        ActorTracker {
            streams: HashMap::new(),
            max_streams: max_streams.max(1),
            tick: 0,
            forgotten: 0,
            missing_total: 0,
        }
    }

    /// Rebuilds a tracker from saved streams (snapshot loading).
    pub fn from_streams(max_streams: usize, streams: Vec<Stream>) -> Self {
        let mut t = ActorTracker::new(max_streams);
        for s in streams {
            t.tick = t.tick.max(s.last_seen);
            t.missing_total += s.missing;
            t.streams.insert((s.actor_id, s.incarnation), s);
        }
        t
    }

    /// Records `seq` of stream (actor_id, incarnation) and says whether to store the chunk.
    pub fn observe(&mut self, actor_id: u32, incarnation: u64, seq: u64) -> SeqVerdict {
        self.tick += 1;
        let tick = self.tick;
        if !self.streams.contains_key(&(actor_id, incarnation))
            && self.streams.len() >= self.max_streams
        {
            let oldest = self
                .streams
                .iter()
                .min_by_key(|(_, s)| s.last_seen)
                .map(|(k, _)| *k);
            if let Some(old) = oldest.and_then(|k| self.streams.remove(&k)) {
                self.missing_total -= old.missing;
                self.forgotten += 1;
            }
        }
        let s = self
            .streams
            .entry((actor_id, incarnation))
            .or_insert_with(|| Stream {
                actor_id,
                incarnation,
                ..Default::default()
            });
        s.last_seen = tick;
        let before = s.missing;
        let verdict = s.observe(seq);
        self.missing_total = self.missing_total - before + s.missing;
        verdict
    }

    /// Seqs skipped and not arrived, over every stream held.
    pub fn missing_total(&self) -> u64 {
        self.missing_total
    }

    /// The streams, sorted by (actor_id, incarnation).
    pub fn streams(&self) -> Vec<&Stream> {
        let mut v: Vec<_> = self.streams.values().collect();
        v.sort_by_key(|s| (s.actor_id, s.incarnation));
        v
    }

    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.streams.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_order_duplicates_and_gaps_are_counted_exactly() {
        let mut t = ActorTracker::new(8);
        for seq in 0..5 {
            assert_eq!(t.observe(1, 7, seq), SeqVerdict::Accept);
        }
        assert_eq!(t.observe(1, 7, 4), SeqVerdict::Duplicate);
        assert_eq!(t.observe(1, 7, 2), SeqVerdict::Duplicate);
        // Skip 5, 6, 7.
        assert_eq!(t.observe(1, 7, 8), SeqVerdict::Accept);
        // 6 arrives late: accepted once, then a duplicate.
        assert_eq!(t.observe(1, 7, 6), SeqVerdict::Accept);
        assert_eq!(t.observe(1, 7, 6), SeqVerdict::Duplicate);
        let s = t.streams()[0];
        assert_eq!(
            (s.accepted, s.duplicates, s.missing, s.next_seq),
            (7, 3, 2, 9)
        );
        assert_eq!(
            s.missing_set.iter().copied().collect::<Vec<_>>(),
            vec![5, 7]
        );
    }

    #[test]
    fn a_restart_is_a_new_stream() {
        let mut t = ActorTracker::new(8);
        for seq in 0..3 {
            t.observe(1, 100, seq);
        }
        // Same actor id, new incarnation, seq from 0 again: all accepted.
        for seq in 0..3 {
            assert_eq!(t.observe(1, 200, seq), SeqVerdict::Accept);
        }
        let s = t.streams();
        assert_eq!(s.len(), 2);
        assert!(
            s.iter()
                .all(|s| s.accepted == 3 && s.duplicates == 0 && s.missing == 0)
        );
    }

    #[test]
    fn the_bound_forgets_the_least_recently_seen() {
        let mut t = ActorTracker::new(2);
        t.observe(1, 1, 0);
        t.observe(2, 1, 0);
        t.observe(1, 1, 1);
        t.observe(3, 1, 0); // forgets (2, 1)
        assert_eq!(t.len(), 2);
        assert_eq!(t.forgotten, 1);
        let ids: Vec<_> = t.streams().iter().map(|s| s.actor_id).collect();
        assert_eq!(ids, vec![1, 3]);
        t.observe(3, 1, 5);
        assert_eq!(t.missing_total(), 4);
        t.observe(4, 1, 2); // forgets (1, 1), which had no gaps
        assert_eq!(t.missing_total(), 6);
        t.observe(5, 1, 0); // forgets (3, 1) and its 4 missing
        assert_eq!(t.missing_total(), 2);
    }

    #[test]
    fn huge_jump_keeps_the_missing_set_bounded() {
        let mut t = ActorTracker::new(2);
        t.observe(1, 1, 0);
        t.observe(1, 1, 1_000_000);
        let s = t.streams()[0];
        assert_eq!(s.missing, 999_999);
        assert_eq!(s.missing_set.len(), MAX_MISSING);
        assert_eq!(t.observe(1, 1, 999_999), SeqVerdict::Accept);
        assert_eq!(t.observe(1, 1, 5), SeqVerdict::Duplicate);
    }
}
