//! The learner's side of the replay protocol over proto's transport: request a minibatch, get
//! the matching answer, send priorities back.
//!
//! Requests and answers are matched by `request_id` (plain pub-sub, see proto's transport docs);
//! an answer to an older request (one that timed out on this side) is skipped.

use std::time::{Duration, Instant};

use hippo_proto::transport::{Publisher, Received, Subscriber, Transport, TransportError};
use hippo_proto::{
    BatchStatus, LimitCause, MAX_BATCH, PROTOCOL_VERSION, PriorityItem, PriorityUpdate,
    SampleRequest, SampledBatch, TransitionKey,
};
use thiserror::Error;

use hippo_proto::transport::boxed_zeroed;

#[derive(Debug, Error)]
pub enum ClientError {
    #[error("transport: {0}")]
    Transport(#[from] TransportError),
    #[error("the replay server refused request {request_id} as malformed")]
    BadRequest { request_id: u64 },
    #[error("the replay server answered with unknown status {0}")]
    UnknownStatus(u32),
}

/// The outcome of one [`ReplayClient::sample`].
pub enum Draw {
    /// The minibatch, still in shared memory: copy out what you need, then drop it.
    Batch(Received<SampledBatch>),
    /// The server's rate limiter did not serve within its timeout: ask again. `cause` is the
    /// server's reason, `replay_size` the transitions it held.
    RateLimited { cause: LimitCause, replay_size: u64 },
    /// No answer within the client's timeout (server absent, restarting or stuck): ask again.
    NoAnswer,
}

pub struct ReplayClient {
    requests: Publisher<SampleRequest>,
    batches: Subscriber<SampledBatch>,
    priorities: Publisher<PriorityUpdate>,
    next_id: u64,
    update: Box<PriorityUpdate>,
    late_samples: u64,
    /// The last request sent whose answer has not been read yet.
    outstanding: Option<u64>,
}

impl ReplayClient {
    pub fn new(t: &Transport) -> Result<ReplayClient, ClientError> {
        Ok(ReplayClient {
            requests: t.publisher::<SampleRequest>()?,
            batches: t.subscriber::<SampledBatch>()?,
            priorities: t.publisher::<PriorityUpdate>()?,
            next_id: 1,
            update: boxed_zeroed::<PriorityUpdate>(),
            late_samples: 0,
            outstanding: None,
        })
    }

    /// Asks for `batch` (1..=MAX_BATCH) transitions drawn with importance exponent `beta_is`,
    /// stating the learner's policy version (which drives lag eviction), and waits at most
    /// `timeout` for the answer.
    pub fn sample(
        &mut self,
        batch: u32,
        learner_version: u64,
        beta_is: f32,
        timeout: Duration,
    ) -> Result<Draw, ClientError> {
        let request_id = self.next_id;
        self.next_id += 1;
        let req = SampleRequest {
            protocol: PROTOCOL_VERSION,
            batch: batch.clamp(1, MAX_BATCH as u32),
            request_id,
            learner_version,
            beta_is,
            _reserved: 0,
        };
        match self.requests.send_copy(&req) {
            Ok(_) => self.outstanding = Some(request_id),
            Err(TransportError::SendTimeout { .. }) => return Ok(Draw::NoAnswer),
            Err(e) => return Err(e.into()),
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(Draw::NoAnswer);
            }
            let b = match self.batches.receive(left) {
                Ok(Some(b)) if b.header.request_id == request_id => {
                    self.outstanding = None;
                    b
                }
                Ok(Some(late)) => {
                    // The answer to a request that timed out here: served by the server, not
                    // trained on; counted so both sides' totals still add up.
                    if late.header.status == BatchStatus::Ok as u32 {
                        self.late_samples += late.header.len as u64;
                    }
                    continue;
                }
                Ok(None) => continue,
                Err(e) if !e.is_fatal() => continue,
                Err(e) => return Err(e.into()),
            };
            return match BatchStatus::from_u32(b.header.status) {
                Some(BatchStatus::Ok) => Ok(Draw::Batch(b)),
                Some(BatchStatus::RateLimited) => Ok(Draw::RateLimited {
                    cause: LimitCause::from_u32(b.header.limited_by),
                    replay_size: b.header.replay_size,
                }),
                Some(BatchStatus::BadRequest) => Err(ClientError::BadRequest { request_id }),
                None => Err(ClientError::UnknownStatus(b.header.status)),
            };
        }
    }

    /// At the end of a run: reads the answer to the last request if it is still on its way
    /// (waiting at most `timeout`), and every other late answer already queued, so that what the
    /// server served and what this side used still add up ([`late_samples`](Self::late_samples)).
    pub fn drain(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        loop {
            match self.batches.try_receive() {
                Ok(Some(b)) => {
                    if b.header.status == BatchStatus::Ok as u32 {
                        self.late_samples += b.header.len as u64;
                    }
                    if Some(b.header.request_id) == self.outstanding {
                        self.outstanding = None;
                    }
                }
                Ok(None) if self.outstanding.is_none() || Instant::now() >= deadline => return,
                Ok(None) => std::thread::sleep(Duration::from_millis(5)),
                Err(e) if !e.is_fatal() => {}
                Err(_) => return,
            }
        }
    }

    /// Transitions in answers that arrived after their request timed out (skipped).
    pub fn late_samples(&self) -> u64 {
        self.late_samples
    }

    /// Sends new priorities rho (> 0, see [`crate::priority`]) for sampled keys, in
    /// messages of up to MAX_BATCH; a send that times out is retried until `timeout`. Returns
    /// the messages sent.
    pub fn send_priorities(
        &mut self,
        items: impl IntoIterator<Item = (TransitionKey, f32)>,
        timeout: Duration,
    ) -> Result<usize, ClientError> {
        let deadline = Instant::now() + timeout;
        let mut sent = 0;
        let mut items = items.into_iter().peekable();
        while items.peek().is_some() {
            let u = &mut *self.update;
            u.protocol = PROTOCOL_VERSION;
            u.len = 0;
            for (key, priority) in items.by_ref().take(MAX_BATCH) {
                u.items[u.len as usize] = PriorityItem {
                    key,
                    priority,
                    _reserved: 0,
                };
                u.len += 1;
            }
            loop {
                match self.priorities.send_copy(&self.update) {
                    Ok(_) => break,
                    Err(e @ TransportError::SendTimeout { .. }) => {
                        if Instant::now() >= deadline {
                            return Err(e.into());
                        }
                    }
                    Err(e) => return Err(e.into()),
                }
            }
            sent += 1;
        }
        Ok(sent)
    }
}
