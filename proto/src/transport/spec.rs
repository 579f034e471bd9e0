//! The system's services and their limits.
//!
//! The first process that creates a service fixes its limits; every process of this tree asks
//! for the same ones, so any of them may be first. Limits include a little slack for a
//! restarted process whose dead predecessor is not cleaned up yet, and for test tools.
//!
//! Shared memory: each publisher owns a data segment of
//! `max_subscribers x (subscriber_buffer + subscriber_max_borrowed) + history + max_loaned`
//! slots of one message each (iceoryx2's worst case, so a publisher can always loan). Pages
//! are touched only when a slot is first written, so the resident size is usually smaller.
//!
//! | service | message | publishers | subscribers | slots/publisher | size/publisher |
//! |---|---|---|---|---|---|
//! | transitions | `Chunk`, 788 KB | 18 (16 actors + 2) | 2 | 2 x (2+2) + 2 = 10 | 7.9 MB |
//! | weights | `[u8]` + `WeightsHeader` | 2 | 18 | 18 x (1+1) + 1 + 1 = 38 | 38 x max len (4 MiB: 152 MB) |
//! | sample_requests | `SampleRequest`, 40 B | 2 | 2 | 2 x (16+2) + 2 = 38 | 2 KB |
//! | batches | `SampledBatch`, 12.6 MB | 2 | 2 | 2 x (2+2) + 2 = 10 | 126 MB |
//! | priorities | `PriorityUpdate`, 6 KB | 2 | 2 | 2 x (16+2) + 2 = 38 | 234 KB |
//!
//! A full run with 16 actors maps at most about 16 x 7.9 + 152 + 126 = 404 MB of `/dev/shm`
//! (tmpfs, 24 GB here); resident is what was written.

/// Limits and quality of service of one service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSpec {
    /// Name without the protocol part: the full name is `hippo/v<PROTOCOL_VERSION>/<base>`.
    pub base: &'static str,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Messages a subscriber's queue holds per publisher.
    pub subscriber_buffer: usize,
    /// Messages a subscriber may hold (received, not yet dropped) at once.
    pub subscriber_max_borrowed: usize,
    /// Messages a publisher may have loaned at once.
    pub publisher_max_loaned: usize,
    /// Messages replayed to a late subscriber (0 or 1 here).
    pub history: usize,
    /// true: a full subscriber queue drops its oldest message (weights: only the newest
    /// matters). false: the publisher waits (back-pressure, with the send deadline).
    pub safe_overflow: bool,
}

/// Most actor processes one run supports.
pub const MAX_ACTORS: usize = 16;

/// Actors -> replay: chunks of consecutive steps, back-pressured, never silently dropped.
///
/// The buffer is short on purpose: every chunk queued between an actor and the store ages while
/// it waits, and one update consumes only `batch / samples_per_insert` (64) inserted transitions.
/// With 8 per connection, two actors' queues held about 9 updates' worth of data, beyond the
/// learner's lag limit (8): the chunks arrived too old and were evicted, the store stayed below
/// its sampling minimum and the learner stalled. With 2 (plus the 2 the replay server stages,
/// see `transport::fair`) a chunk waits at most a few updates.
pub const TRANSITIONS: ServiceSpec = ServiceSpec {
    base: "transitions",
    max_publishers: MAX_ACTORS + 2,
    max_subscribers: 2,
    subscriber_buffer: 2,
    subscriber_max_borrowed: 2,
    publisher_max_loaned: 2,
    history: 0,
    safe_overflow: false,
};

/// Learner -> all actors: serialized parameters; late joiners get the newest at once.
pub const WEIGHTS: ServiceSpec = ServiceSpec {
    base: "weights",
    max_publishers: 2,
    max_subscribers: MAX_ACTORS + 2,
    subscriber_buffer: 1,
    subscriber_max_borrowed: 1,
    publisher_max_loaned: 1,
    history: 1,
    safe_overflow: true,
};

/// Learner -> replay: "give me a prioritized minibatch".
pub const SAMPLE_REQUESTS: ServiceSpec = ServiceSpec {
    base: "sample_requests",
    max_publishers: 2,
    max_subscribers: 2,
    subscriber_buffer: 16,
    subscriber_max_borrowed: 2,
    publisher_max_loaned: 2,
    history: 0,
    safe_overflow: false,
};

/// Replay -> learner: the minibatch (matched to its request by `request_id`).
pub const BATCHES: ServiceSpec = ServiceSpec {
    base: "batches",
    max_publishers: 2,
    max_subscribers: 2,
    subscriber_buffer: 2,
    subscriber_max_borrowed: 2,
    publisher_max_loaned: 2,
    history: 0,
    safe_overflow: false,
};

/// Learner -> replay: new priorities keyed by (slot, generation).
pub const PRIORITIES: ServiceSpec = ServiceSpec {
    base: "priorities",
    max_publishers: 2,
    max_subscribers: 2,
    subscriber_buffer: 16,
    subscriber_max_borrowed: 2,
    publisher_max_loaned: 2,
    history: 0,
    safe_overflow: false,
};

/// Every service of the system (for scans and documentation).
pub const ALL: [&ServiceSpec; 5] = [
    &TRANSITIONS,
    &WEIGHTS,
    &SAMPLE_REQUESTS,
    &BATCHES,
    &PRIORITIES,
];
