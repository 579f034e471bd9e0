//! The replay server in the test process: the trainer tests run the real server without a
//! transport. Kept with the tests so the learner library does not link the server.

use std::sync::Arc;
use std::time::Duration;

use hippo_learner::{Answer, LinkError, ReplayLink};
use hippo_proto::transport::boxed_zeroed;
use hippo_proto::{
    BatchStatus, LimitCause, MAX_BATCH, PriorityItem, PriorityUpdate, SampleRequest, SampledBatch,
};

/// Fills `msg` with `items` (<= MAX_BATCH).
fn fill_update(msg: &mut PriorityUpdate, items: &[PriorityItem]) {
    msg.protocol = hippo_proto::PROTOCOL_VERSION;
    msg.len = items.len() as u32;
    msg.items[..items.len()].copy_from_slice(items);
}

/// The replay server in the same process, behind the learner's `ReplayLink`.
pub struct InProcessReplay {
    server: Arc<hippo_replay::ReplayServer>,
    batch: Box<SampledBatch>,
    update: Box<PriorityUpdate>,
}

impl InProcessReplay {
    pub fn new(server: Arc<hippo_replay::ReplayServer>) -> Self {
        InProcessReplay {
            server,
            batch: boxed_zeroed(),
            update: boxed_zeroed(),
        }
    }
}

impl ReplayLink for InProcessReplay {
    fn sample(&mut self, req: &SampleRequest, _timeout: Duration) -> Result<Answer<'_>, LinkError> {
        // The server's own wait (its `sample_timeout_s`) bounds this call.
        match self.server.sample(req, &mut self.batch) {
            BatchStatus::Ok => Ok(Answer::Batch {
                items: self.batch.valid_items(),
                replay_size: self.batch.header.replay_size,
            }),
            BatchStatus::RateLimited => Ok(Answer::RateLimited {
                cause: LimitCause::from_u32(self.batch.header.limited_by),
                replay_size: self.batch.header.replay_size,
            }),
            BatchStatus::BadRequest => Ok(Answer::BadRequest),
        }
    }

    fn send_priorities(&mut self, items: &[PriorityItem]) -> Result<(), LinkError> {
        for chunk in items.chunks(MAX_BATCH) {
            fill_update(&mut self.update, chunk);
            self.server
                .update_priorities(&self.update)
                .map_err(|e| LinkError::Other(format!("priority update refused: {e}")))?;
        }
        Ok(())
    }
}
