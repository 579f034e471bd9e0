//! The learner's two connections: to the replay server (sample requests, batches, priorities) and
//! to the actors (weights broadcast). The training loop is written against the traits, so it runs
//! over proto's shared-memory transport in the binary and over an in-process replay server or a
//! fake in tests (those live in the tests: the library does not link the server).

use std::time::Duration;

use hippo_proto::transport::{Received, Transport, TransportError, WeightsPublisher};
use hippo_proto::{LimitCause, PriorityItem, SampleRequest, SampledBatch, SampledTransition};
use hippo_replay_client::{ClientError, Draw, ReplayClient};
use thiserror::Error;

/// A link failure. `fatal` ones end the training loop; the others are counted and retried.
#[derive(Debug, Error)]
pub enum LinkError {
    #[error("termination requested")]
    Terminated,
    #[error("transport: {0}")]
    Transport(#[from] TransportError),
    #[error("{0}")]
    Other(String),
}

impl LinkError {
    pub fn is_fatal(&self) -> bool {
        match self {
            LinkError::Terminated => true,
            LinkError::Transport(e) => e.is_fatal(),
            LinkError::Other(_) => false,
        }
    }

    /// Short label for metrics.
    pub fn cause(&self) -> &'static str {
        match self {
            LinkError::Terminated => "terminated",
            LinkError::Transport(TransportError::SendTimeout { .. }) => "send_timeout",
            LinkError::Transport(TransportError::Rejected { .. }) => "rejected",
            LinkError::Transport(_) => "transport",
            LinkError::Other(_) => "other",
        }
    }
}

fn from_transport(e: TransportError) -> LinkError {
    match e {
        TransportError::TerminationRequested => LinkError::Terminated,
        other => LinkError::Transport(other),
    }
}

/// The replay server's answer to one request.
pub enum Answer<'a> {
    /// A validated minibatch, and how many transitions the replay held when it drew it.
    Batch {
        items: &'a [SampledTransition],
        replay_size: u64,
    },
    /// The replay's rate limiter did not serve within its timeout, for `cause` (the replay's
    /// reason; `Unknown` from a server that does not say), holding `replay_size` transitions.
    RateLimited { cause: LimitCause, replay_size: u64 },
    /// The replay refused the request (a learner bug: the request failed validation there).
    BadRequest,
    /// No answer within the learner's timeout (replay absent, dead or overloaded).
    NoAnswer,
}

/// Learner -> replay.
pub trait ReplayLink {
    /// Sends `req` and waits up to `timeout` for the answer with the same `request_id`.
    fn sample(&mut self, req: &SampleRequest, timeout: Duration) -> Result<Answer<'_>, LinkError>;
    /// Sends new priorities (at most `MAX_BATCH` items per message; more are split).
    fn send_priorities(&mut self, items: &[PriorityItem]) -> Result<(), LinkError>;
    /// Transitions the replay server served in answers that came too late to be used.
    fn late_samples(&self) -> u64 {
        0
    }
    /// At the end of a run: collect an answer still on its way (counted in `late_samples`).
    fn drain(&mut self, _timeout: Duration) {}
}

/// Learner -> actors.
pub trait WeightsSink {
    fn publish(&mut self, version: u64, payload: &[u8]) -> Result<(), LinkError>;
}

/// The replay server over proto's shared-memory transport, through replay's own client
/// (`hippo_replay_client::ReplayClient`: request / answer matched by its own request ids, late
/// answers to abandoned requests skipped). The request id in the trainer's `SampleRequest` is
/// not used; batch size, learner version and beta_IS are.
///
/// Without a replay server, one `sample` call takes up to the transport's `send_deadline_ms`
/// (the request is retried while nobody subscribes) and then answers `NoAnswer`.
pub struct TransportReplay {
    client: ReplayClient,
    held: Option<Received<SampledBatch>>,
    priority_timeout: Duration,
}

impl TransportReplay {
    /// `priority_timeout` bounds the retries of one priority send.
    pub fn new(t: &Transport, priority_timeout: Duration) -> Result<Self, LinkError> {
        let client = ReplayClient::new(t).map_err(from_client)?;
        Ok(TransportReplay {
            client,
            held: None,
            priority_timeout,
        })
    }
}

fn from_client(e: ClientError) -> LinkError {
    match e {
        ClientError::Transport(t) => from_transport(t),
        other => LinkError::Other(other.to_string()),
    }
}

impl ReplayLink for TransportReplay {
    fn sample(&mut self, req: &SampleRequest, timeout: Duration) -> Result<Answer<'_>, LinkError> {
        // Release the previous batch's shared-memory slot before waiting for the next.
        self.held = None;
        match self
            .client
            .sample(req.batch, req.learner_version, req.beta_is, timeout)
        {
            Ok(Draw::Batch(b)) => {
                let held = self.held.insert(b);
                Ok(Answer::Batch {
                    items: held.valid_items(),
                    replay_size: held.header.replay_size,
                })
            }
            Ok(Draw::RateLimited { cause, replay_size }) => {
                Ok(Answer::RateLimited { cause, replay_size })
            }
            Ok(Draw::NoAnswer) => Ok(Answer::NoAnswer),
            Err(ClientError::BadRequest { .. } | ClientError::UnknownStatus(_)) => {
                Ok(Answer::BadRequest)
            }
            Err(e) => Err(from_client(e)),
        }
    }

    fn late_samples(&self) -> u64 {
        self.client.late_samples()
    }

    fn drain(&mut self, timeout: Duration) {
        self.held = None;
        self.client.drain(timeout);
    }

    fn send_priorities(&mut self, items: &[PriorityItem]) -> Result<(), LinkError> {
        self.client
            .send_priorities(
                items.iter().map(|i| (i.key, i.priority)),
                self.priority_timeout,
            )
            .map_err(from_client)?;
        Ok(())
    }
}

/// Weights over proto's broadcast service.
pub struct TransportWeights {
    port: WeightsPublisher,
}

impl TransportWeights {
    pub fn new(t: &Transport, initial_max_len: usize) -> Result<Self, LinkError> {
        Ok(TransportWeights {
            port: t
                .weights_publisher(initial_max_len)
                .map_err(from_transport)?,
        })
    }
}

impl WeightsSink for TransportWeights {
    fn publish(&mut self, version: u64, payload: &[u8]) -> Result<(), LinkError> {
        self.port
            .publish(version, payload)
            .map_err(from_transport)?;
        Ok(())
    }
}

/// Keeps what was published (tests).
#[derive(Debug, Default)]
pub struct RecordingWeights {
    pub published: Vec<(u64, Vec<u8>)>,
}

impl WeightsSink for RecordingWeights {
    fn publish(&mut self, version: u64, payload: &[u8]) -> Result<(), LinkError> {
        self.published.push((version, payload.to_vec()));
        Ok(())
    }
}
