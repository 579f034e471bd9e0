//! Chunks waiting for the replay server, bounded.
//!
//! While the replay server is slow or restarting, chunks wait here in order. The queue is bounded:
//! when it is full the actor stops stepping and keeps retrying (back-pressure reaches the envs),
//! so no chunk is ever dropped while the actor lives.

use std::collections::VecDeque;

use hippo_proto::Chunk;

/// Where chunks go (the transitions publisher in production, a fake in tests).
pub trait ChunkSink {
    /// Sends one chunk; `Ok(false)` when it could not be delivered before the sink's deadline.
    fn send(&mut self, chunk: &Chunk) -> Result<bool, hippo_proto::transport::TransportError>;
}

/// The bounded FIFO of unsent chunks.
pub struct Outbox {
    queue: VecDeque<Box<Chunk>>,
    capacity: usize,
}

/// What one flush did.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Flush {
    pub sent: u64,
    pub timed_out: bool,
}

impl Outbox {
    pub fn new(capacity: usize) -> Self {
        Outbox {
            queue: VecDeque::with_capacity(capacity),
            capacity: capacity.max(1),
        }
    }

    pub fn len(&self) -> usize {
        self.queue.len()
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    pub fn is_full(&self) -> bool {
        self.queue.len() >= self.capacity
    }

    /// Queues a chunk (the caller keeps the queue from overfilling by checking [`is_full`]).
    pub fn push(&mut self, chunk: Box<Chunk>) {
        self.queue.push_back(chunk);
    }

    /// Sends queued chunks in order until the queue is empty or a send times out.
    pub fn flush(
        &mut self,
        sink: &mut dyn ChunkSink,
    ) -> Result<Flush, hippo_proto::transport::TransportError> {
        let mut f = Flush::default();
        while let Some(front) = self.queue.front() {
            if sink.send(front)? {
                self.queue.pop_front();
                f.sent += 1;
            } else {
                f.timed_out = true;
                break;
            }
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chunker::boxed_chunk;

    /// Accepts `budget` chunks, then times out until refilled.
    struct Fake {
        budget: usize,
        got: Vec<u64>,
    }

    impl ChunkSink for Fake {
        fn send(&mut self, c: &Chunk) -> Result<bool, hippo_proto::transport::TransportError> {
            if self.budget == 0 {
                return Ok(false);
            }
            self.budget -= 1;
            self.got.push(c.header.seq);
            Ok(true)
        }
    }

    #[test]
    fn keeps_order_across_outages_and_loses_nothing() {
        let mut o = Outbox::new(3);
        let mut sink = Fake {
            budget: 1,
            got: vec![],
        };
        for seq in 0..3 {
            let mut c = boxed_chunk();
            c.header.seq = seq;
            o.push(c);
        }
        assert!(o.is_full());
        let f = o.flush(&mut sink).unwrap();
        assert_eq!(
            f,
            Flush {
                sent: 1,
                timed_out: true
            }
        );
        assert_eq!(o.len(), 2);
        sink.budget = 10;
        let f = o.flush(&mut sink).unwrap();
        assert_eq!(
            f,
            Flush {
                sent: 2,
                timed_out: false
            }
        );
        assert_eq!(sink.got, vec![0, 1, 2]);
        assert!(o.is_empty());
    }
}
