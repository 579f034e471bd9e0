//! The live console's services (`hippo-console`): frames actor -> console only while someone
//! watches, watch heartbeats and a person's commands console -> actors.
//!
//! All three drop their oldest message when a queue is full (safe overflow): a frame or a
//! heartbeat is worth only its newest value, and each command carries the person's whole state.
//! Nothing here may slow an actor: its frame sends use a deadline of a millisecond, and a console
//! that is gone costs it at most that per watched step, until the watch lapses.
//!
//! | service | message | publishers | subscribers | slots/publisher | size/publisher |
//! |---|---|---|---|---|---|
//! | console_frames | `Frame`, 66 KB | 18 | 2 | 2 x (2+1) + 1 = 7 | 465 KB |
//! | console_watch | `WatchRequest`, 24 B | 2 | 18 | 18 x (8+1) + 1 = 163 | 4 KB |
//! | console_commands | `HumanCommand`, 40 B | 2 | 18 | 18 x (16+1) + 1 = 307 | 12 KB |

use super::message::Message;
use super::spec::{MAX_ACTORS, ServiceSpec};
use crate::error::WireError;
use crate::wire_console::{Frame, HumanCommand, WatchRequest};

/// Actors -> console: the watched envs' views.
pub const FRAMES: ServiceSpec = ServiceSpec {
    base: "console_frames",
    max_publishers: MAX_ACTORS + 2,
    max_subscribers: 2,
    subscriber_buffer: 2,
    subscriber_max_borrowed: 1,
    publisher_max_loaned: 1,
    history: 0,
    safe_overflow: true,
};

/// Console -> actors: which envs are watched (repeated; lapses when it stops).
pub const WATCH: ServiceSpec = ServiceSpec {
    base: "console_watch",
    max_publishers: 2,
    max_subscribers: MAX_ACTORS + 2,
    subscriber_buffer: 8,
    subscriber_max_borrowed: 1,
    publisher_max_loaned: 1,
    history: 0,
    safe_overflow: true,
};

/// Console -> actors: a person's commands.
pub const COMMANDS: ServiceSpec = ServiceSpec {
    base: "console_commands",
    max_publishers: 2,
    max_subscribers: MAX_ACTORS + 2,
    subscriber_buffer: 16,
    subscriber_max_borrowed: 1,
    publisher_max_loaned: 1,
    history: 0,
    safe_overflow: true,
};

impl Message for Frame {
    const SERVICE: &'static ServiceSpec = &FRAMES;
    fn check(&self) -> Result<(), WireError> {
        self.validate()
    }
}

impl Message for WatchRequest {
    const SERVICE: &'static ServiceSpec = &WATCH;
    fn check(&self) -> Result<(), WireError> {
        self.validate()
    }
}

impl Message for HumanCommand {
    const SERVICE: &'static ServiceSpec = &COMMANDS;
    fn check(&self) -> Result<(), WireError> {
        self.validate()
    }
}
