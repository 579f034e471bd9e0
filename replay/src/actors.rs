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
//! A restarted server (one that restored a checkpoint, or any later incarnation:
//! [`ActorTracker::after_restart`]) cannot have seen what its predecessor took after its last
//! checkpoint. The first chunk of each stream after the restart settles that exactly: one
//! publisher's chunks arrive in order and an actor never resends a delivered chunk, so every seq
//! between the checkpoint's `next_seq` (0 for a stream the checkpoint did not know) and that
//! first seq was taken by the dead server and is gone: `lost_in_restart`, not `missing`, which
//! keeps meaning gaps a live server saw.
//!
//! Missing seqs are remembered up to `MAX_MISSING` per stream (older ones then stay counted as
//! lost and a very late arrival of one of them counts as a duplicate).
//!
//! `seq` comes from another process and a stream's state may come from a snapshot: the
//! arithmetic on them is checked (`u64::MAX` has no successor: refused, nothing changes), and
//! streams read from a snapshot are checked for the invariants the counting relies on.

use std::collections::{BTreeSet, HashMap};

use hippo_proto::MAX_SEQ;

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
    /// A seq with no successor (`u64::MAX`): refused, nothing recorded.
    OutOfRange,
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
    /// Seqs an earlier incarnation of the server took after its last checkpoint (see the module
    /// docs): sent by the actor, delivered, and lost with that server.
    #[serde(default)]
    pub lost_in_restart: u64,
    /// Tick of the last chunk (for forgetting the least recently seen stream).
    pub last_seen: u64,
    /// The next chunk is the first since a restart: its seq settles `lost_in_restart`.
    #[serde(skip)]
    pub resuming: bool,
}

impl Stream {
    /// `after` is `seq + 1`, computed (checked) by the caller.
    fn observe(&mut self, seq: u64, after: u64) -> SeqVerdict {
        if std::mem::take(&mut self.resuming) && seq > self.next_seq {
            self.lost_in_restart = self.lost_in_restart.saturating_add(seq - self.next_seq);
            self.next_seq = seq;
        }
        if seq == self.next_seq {
            self.next_seq = after;
        } else if seq > self.next_seq {
            let skipped = seq - self.next_seq;
            self.missing = self.missing.saturating_add(skipped);
            // Remember only the newest MAX_MISSING holes.
            let from = seq.saturating_sub(MAX_MISSING as u64).max(self.next_seq);
            self.missing_set.extend(from..seq);
            while self.missing_set.len() > MAX_MISSING {
                self.missing_set.pop_first();
            }
            self.next_seq = after;
        } else if self.missing_set.remove(&seq) {
            self.missing = self.missing.saturating_sub(1);
        } else {
            self.duplicates = self.duplicates.saturating_add(1);
            return SeqVerdict::Duplicate;
        }
        self.accepted = self.accepted.saturating_add(1);
        SeqVerdict::Accept
    }

    /// Checks a stream read from a snapshot: a valid CRC says the bytes are the ones written,
    /// not that they hold a stream this tracker could have built.
    pub fn check(&self) -> Result<(), String> {
        let who = format!("stream (actor {}, {:#x})", self.actor_id, self.incarnation);
        if self.next_seq > MAX_SEQ + 1 {
            return Err(format!(
                "{who}: next seq {} beyond {MAX_SEQ}",
                self.next_seq
            ));
        }
        if self.missing_set.len() > MAX_MISSING {
            return Err(format!(
                "{who}: {} remembered holes, at most {MAX_MISSING}",
                self.missing_set.len()
            ));
        }
        // Every seq below the next expected one is accepted, missing or lost in a restart.
        let accounted = [self.accepted, self.missing, self.lost_in_restart]
            .iter()
            .try_fold(0u64, |a, b| a.checked_add(*b));
        if accounted != Some(self.next_seq) {
            return Err(format!(
                "{who}: {} accepted + {} missing + {} lost in a restart != next seq {}",
                self.accepted, self.missing, self.lost_in_restart, self.next_seq
            ));
        }
        // Every hole is a seq below the next expected one, and counted.
        if (self.missing_set.len() as u64) > self.missing {
            return Err(format!(
                "{who}: {} missing ({} remembered) of {} seqs",
                self.missing,
                self.missing_set.len(),
                self.next_seq
            ));
        }
        if let Some(last) = self.missing_set.last().filter(|m| **m >= self.next_seq) {
            return Err(format!(
                "{who}: hole {last} at or after the next seq {}",
                self.next_seq
            ));
        }
        Ok(())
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
    /// Sum of `lost_in_restart` over every stream, forgotten ones included.
    lost_in_restart_total: u64,
    /// This server is a restart: streams first seen now resume (see the module docs).
    after_restart: bool,
}

impl ActorTracker {
    pub fn new(max_streams: usize) -> Self {
        ActorTracker {
            streams: HashMap::new(),
            max_streams: max_streams.max(1),
            tick: 0,
            forgotten: 0,
            missing_total: 0,
            lost_in_restart_total: 0,
            after_restart: false,
        }
    }

    /// Rebuilds a tracker from a checkpoint's streams, for a restarted server: each stream's next
    /// chunk settles what the dead server took after the checkpoint.
    pub fn from_streams(max_streams: usize, streams: Vec<Stream>) -> Self {
        let mut t = ActorTracker::new(max_streams);
        t.after_restart = true;
        for mut s in streams {
            t.tick = t.tick.max(s.last_seen);
            t.missing_total = t.missing_total.saturating_add(s.missing);
            t.lost_in_restart_total = t.lost_in_restart_total.saturating_add(s.lost_in_restart);
            s.resuming = true;
            t.streams.insert((s.actor_id, s.incarnation), s);
        }
        t
    }

    /// Marks this server as a restart of an earlier one: streams it has not seen resume at their
    /// first chunk (every seq before it was taken by an earlier server).
    pub fn set_after_restart(&mut self) {
        self.after_restart = true;
        for s in self.streams.values_mut() {
            s.resuming = true;
        }
    }

    /// Records `seq` of stream (actor_id, incarnation) and says whether to store the chunk.
    pub fn observe(&mut self, actor_id: u32, incarnation: u64, seq: u64) -> SeqVerdict {
        // Refused before anything is touched (no stream is created or forgotten for it).
        let Some(after) = seq.checked_add(1) else {
            return SeqVerdict::OutOfRange;
        };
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
                self.missing_total = self.missing_total.saturating_sub(old.missing);
                self.forgotten += 1;
            }
        }
        let s = self
            .streams
            .entry((actor_id, incarnation))
            .or_insert_with(|| Stream {
                actor_id,
                incarnation,
                resuming: self.after_restart,
                ..Default::default()
            });
        s.last_seen = tick;
        let (before, lost_before) = (s.missing, s.lost_in_restart);
        let verdict = s.observe(seq, after);
        self.missing_total = self
            .missing_total
            .saturating_sub(before)
            .saturating_add(s.missing);
        self.lost_in_restart_total = self
            .lost_in_restart_total
            .saturating_add(s.lost_in_restart - lost_before);
        verdict
    }

    /// Chunks earlier incarnations took and lost (see the module docs), over every stream.
    pub fn lost_in_restart_total(&self) -> u64 {
        self.lost_in_restart_total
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
    fn a_seq_without_successor_is_refused_and_changes_nothing() {
        let mut t = ActorTracker::new(1);
        t.observe(1, 1, 0);
        let before = t.clone();
        // Neither a new stream (which would forget (1, 1)) nor the existing one is touched.
        assert_eq!(t.observe(2, 1, u64::MAX), SeqVerdict::OutOfRange);
        assert_eq!(t.observe(1, 1, u64::MAX), SeqVerdict::OutOfRange);
        assert_eq!(t, before);
        // The largest seq `validate` lets through still has a successor.
        assert_eq!(t.observe(1, 1, MAX_SEQ), SeqVerdict::Accept);
        let s = t.streams()[0];
        assert_eq!((s.next_seq, s.missing), (MAX_SEQ + 1, MAX_SEQ - 1));
        s.check().unwrap();
    }

    #[test]
    fn streams_that_no_tracker_could_build_are_refused() {
        let good = Stream {
            actor_id: 1,
            incarnation: 2,
            next_seq: 10,
            accepted: 6,
            missing: 3,
            missing_set: [4, 5].into_iter().collect(),
            lost_in_restart: 1,
            ..Default::default()
        };
        good.check().unwrap();
        let bad = [
            Stream {
                next_seq: u64::MAX,
                ..good.clone()
            },
            Stream {
                missing: 1,
                ..good.clone()
            },
            Stream {
                missing: 11,
                ..good.clone()
            },
            Stream {
                missing_set: [4, 10].into_iter().collect(),
                ..good.clone()
            },
            Stream {
                next_seq: 1 << 20,
                missing: 1 << 20,
                missing_set: (0..MAX_MISSING as u64 + 1).collect(),
                ..good.clone()
            },
        ];
        for s in bad {
            assert!(s.check().is_err(), "{s:?}");
        }
    }

    #[test]
    fn after_a_restart_the_first_chunk_settles_what_the_dead_server_lost() {
        // The checkpoint knew stream (1, 7) up to seq 4; the dead server took 5..=8 after it.
        let saved = Stream {
            actor_id: 1,
            incarnation: 7,
            next_seq: 5,
            accepted: 5,
            ..Default::default()
        };
        let mut t = ActorTracker::from_streams(8, vec![saved]);
        assert_eq!(t.observe(1, 7, 9), SeqVerdict::Accept);
        // A gap the live server sees is missing, not lost in the restart.
        assert_eq!(t.observe(1, 7, 11), SeqVerdict::Accept);
        // A stream the checkpoint did not know lost everything before its first chunk.
        assert_eq!(t.observe(2, 3, 4), SeqVerdict::Accept);
        let s = t.streams();
        assert_eq!(
            (
                s[0].accepted,
                s[0].lost_in_restart,
                s[0].missing,
                s[0].next_seq
            ),
            (7, 4, 1, 12)
        );
        assert_eq!(
            (s[1].accepted, s[1].lost_in_restart, s[1].missing),
            (1, 4, 0)
        );
        assert_eq!((t.lost_in_restart_total(), t.missing_total()), (8, 1));
        s.iter().try_for_each(|s| s.check()).unwrap();
    }

    #[test]
    fn a_first_server_counts_gaps_as_missing_and_a_resumed_duplicate_is_refused() {
        let mut t = ActorTracker::new(8);
        assert_eq!(t.observe(1, 1, 3), SeqVerdict::Accept);
        assert_eq!((t.missing_total(), t.lost_in_restart_total()), (3, 0));
        let saved: Vec<Stream> = t.streams().into_iter().cloned().collect();
        let mut t = ActorTracker::from_streams(8, saved);
        assert_eq!(t.observe(1, 1, 3), SeqVerdict::Duplicate);
        assert_eq!(t.observe(1, 1, 6), SeqVerdict::Accept);
        // Resumed once: the later gap (4, 5) is missing.
        assert_eq!((t.missing_total(), t.lost_in_restart_total()), (5, 0));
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
