//! Fair service among the publishers of one subscriber.
//!
//! iceoryx2 0.10's `Subscriber::receive` scans its publisher connections in a fixed order and
//! returns the first that has data. A consumer slower than its producers (the replay server
//! behind its rate limiter) therefore always takes the first actor's chunks and starves the
//! others: measured, one actor of two stepped 836 env steps in 60 s while the other stepped
//! 12,100, and the starved actor's chunks arrived too old to train on.
//!
//! The subscriber instead stages what every connection holds (iceoryx2 bounds that by
//! `subscriber_max_borrowed` per connection, so staging is bounded and zero-copy) and hands the
//! staged messages out by publisher, least recently served first; one publisher's messages keep
//! their order.

use std::collections::{HashMap, VecDeque};

/// Publishers remembered for fairness; past this, the one served longest ago is forgotten
/// (a dead publisher, usually).
const MAX_ORIGINS: usize = 256;

/// Staged items with the id of the publisher each came from.
#[derive(Debug)]
pub(crate) struct FairQueue<I> {
    staged: VecDeque<(u128, I)>,
    /// Publisher id -> the tick it was last served at.
    served: HashMap<u128, u64>,
    tick: u64,
}

impl<I> Default for FairQueue<I> {
    fn default() -> Self {
        FairQueue {
            staged: VecDeque::new(),
            served: HashMap::new(),
            tick: 0,
        }
    }
}

impl<I> FairQueue<I> {
    /// Stages `item` from publisher `origin`.
    pub(crate) fn push(&mut self, origin: u128, item: I) {
        self.staged.push_back((origin, item));
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.staged.is_empty()
    }

    /// The oldest staged item of the publisher served least recently (never served counts as
    /// longest ago; ties go to the item staged first).
    pub(crate) fn pop(&mut self) -> Option<I> {
        let served = &self.served;
        let (idx, _) = self
            .staged
            .iter()
            .enumerate()
            .min_by_key(|(i, (origin, _))| (served.get(origin).copied().unwrap_or(0), *i))?;
        let (origin, item) = self.staged.remove(idx)?;
        self.tick += 1;
        if !self.served.contains_key(&origin) && self.served.len() >= MAX_ORIGINS {
            let oldest = self.served.iter().min_by_key(|(_, t)| **t).map(|(o, _)| *o);
            if let Some(o) = oldest {
                self.served.remove(&o);
            }
        }
        self.served.insert(origin, self.tick);
        Some(item)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn publishers_take_turns_and_keep_their_order() {
        let mut q = FairQueue::default();
        for i in 0..3 {
            q.push(7, ('a', i));
        }
        for i in 0..3 {
            q.push(9, ('b', i));
        }
        let order: Vec<_> = std::iter::from_fn(|| q.pop()).collect();
        assert_eq!(
            order,
            [('a', 0), ('b', 0), ('a', 1), ('b', 1), ('a', 2), ('b', 2)]
        );
    }

    #[test]
    fn a_newcomer_goes_before_a_publisher_just_served() {
        let mut q = FairQueue::default();
        q.push(1, 10);
        assert_eq!(q.pop(), Some(10));
        q.push(1, 11);
        q.push(2, 20);
        assert_eq!(q.pop(), Some(20));
        assert_eq!(q.pop(), Some(11));
        assert_eq!(q.pop(), None);
        assert!(q.is_empty());
    }

    #[test]
    fn the_origin_map_is_bounded() {
        let mut q = FairQueue::default();
        for o in 0..(MAX_ORIGINS as u128 + 10) {
            q.push(o, o);
            assert_eq!(q.pop(), Some(o));
        }
        assert!(q.served.len() <= MAX_ORIGINS);
    }
}
