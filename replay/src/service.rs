//! The server's process loops over proto's transport: one thread takes chunks from the
//! `transitions` service, one serves the learner (`sample_requests` -> `batches`, and
//! `priorities`), and one writes the periodic checkpoints (`replay.checkpoint_every_s`). All end on SIGTERM / SIGINT (proto's stop flag), on
//! [`ReplayServer::shutdown`], or on a fatal transport error. Running out of file descriptors
//! (a connection flood on `/metrics`) is not fatal: the learner loop's one WaitSet is made
//! before, and a wait that cannot use it degrades to a counted pause (see proto's `Waiter`).

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use hippo_proto::transport::{Transport, TransportError, Waiter};
use hippo_proto::{Chunk, PriorityUpdate, SampleRequest, SampledBatch};
use thiserror::Error;

use crate::pod::boxed_zeroed;
use crate::server::ReplayServer;

/// How often idle loops look at the stop conditions.
const POLL: Duration = Duration::from_millis(100);

#[derive(Debug, Error)]
pub enum ServiceError {
    #[error("transport: {0}")]
    Transport(#[from] TransportError),
    #[error("cannot start thread {0}: {1}")]
    Thread(&'static str, std::io::Error),
    #[error("thread {0} panicked")]
    Panicked(&'static str),
}

/// The running loops.
pub struct Service {
    server: Arc<ReplayServer>,
    transport: Transport,
    threads: Vec<(&'static str, JoinHandle<Result<(), ServiceError>>)>,
}

impl Service {
    /// Opens the ports (so a peer of another protocol version is refused before anything runs)
    /// and starts both loops.
    pub fn start(server: Arc<ReplayServer>, transport: Transport) -> Result<Service, ServiceError> {
        let chunks = transport.subscriber::<Chunk>()?;
        let requests = transport.subscriber::<SampleRequest>()?;
        let priorities = transport.subscriber::<PriorityUpdate>()?;
        let batches = transport.publisher::<SampledBatch>()?;
        let mut threads = Vec::new();
        let (s, t) = (server.clone(), transport.clone());
        let intake = std::thread::Builder::new()
            .name("replay-intake".into())
            .spawn(move || intake_loop(&s, &t, chunks))
            .map_err(|e| ServiceError::Thread("intake", e))?;
        threads.push(("intake", intake));
        let (s, t) = (server.clone(), transport.clone());
        let learner = std::thread::Builder::new()
            .name("replay-learner".into())
            .spawn(move || learner_loop(&s, &t, requests, priorities, batches))
            .map_err(|e| ServiceError::Thread("learner", e))?;
        threads.push(("learner", learner));
        if let Some((path, every)) = server.config().checkpoints() {
            let (s, t, path) = (server.clone(), transport.clone(), path.to_path_buf());
            let checkpoints = std::thread::Builder::new()
                .name("replay-checkpoint".into())
                .spawn(move || {
                    checkpoint_loop(&s, &t, &path, every);
                    Ok(())
                })
                .map_err(|e| ServiceError::Thread("checkpoint", e))?;
            threads.push(("checkpoint", checkpoints));
        }
        Ok(Service {
            server,
            transport,
            threads,
        })
    }

    /// True once a signal arrived, the server was shut down, or a loop ended (by error).
    pub fn should_stop(&self) -> bool {
        self.transport.termination_requested()
            || self.server.is_shut_down()
            || self.threads.iter().any(|(_, h)| h.is_finished())
    }

    /// Blocks until [`should_stop`](Self::should_stop), then stops and joins both loops; returns
    /// the first loop error.
    pub fn run_until_stopped(self) -> Result<(), ServiceError> {
        while !self.should_stop() {
            std::thread::sleep(POLL);
        }
        self.stop()
    }

    /// Stops and joins both loops.
    pub fn stop(self) -> Result<(), ServiceError> {
        self.server.shutdown();
        let mut first = Ok(());
        for (name, h) in self.threads {
            let r = h.join().unwrap_or(Err(ServiceError::Panicked(name)));
            if let Err(e) = r {
                tracing::error!("{name} loop: {e}");
                if first.is_ok() {
                    first = Err(e);
                }
            }
        }
        first
    }
}

fn stopping(server: &ReplayServer, t: &Transport) -> bool {
    server.is_shut_down() || t.termination_requested()
}

/// Fatal errors end the loop; per-message ones (rejected input, send timeouts) are counted.
fn intake_loop(
    server: &ReplayServer,
    t: &Transport,
    mut chunks: hippo_proto::transport::Subscriber<Chunk>,
) -> Result<(), ServiceError> {
    while !stopping(server, t) {
        match chunks.receive(POLL) {
            Ok(Some(chunk)) => {
                if let Err(e) = server.insert(&chunk) {
                    tracing::debug!("refused: {e}");
                }
            }
            Ok(None) => {}
            Err(TransportError::Rejected { cause, .. }) => {
                server.count_transport_rejection(cause.cause())
            }
            Err(TransportError::TerminationRequested) => break,
            Err(e) if !e.is_fatal() => tracing::debug!("intake: {e}"),
            Err(e) => return Err(e.into()),
        }
    }
    // Chunks already delivered into our queue are stored before we go (the limiter no longer
    // waits after shutdown): an actor's successful send must never be lost.
    loop {
        match chunks.try_receive() {
            Ok(Some(chunk)) => {
                if let Err(e) = server.insert(&chunk) {
                    tracing::debug!("refused: {e}");
                }
            }
            Ok(None) => break,
            Err(TransportError::Rejected { cause, .. }) => {
                server.count_transport_rejection(cause.cause())
            }
            Err(e) => {
                tracing::warn!("draining the transitions queue: {e}");
                break;
            }
        }
    }
    Ok(())
}

fn learner_loop(
    server: &ReplayServer,
    t: &Transport,
    mut requests: hippo_proto::transport::Subscriber<SampleRequest>,
    mut priorities: hippo_proto::transport::Subscriber<PriorityUpdate>,
    mut batches: hippo_proto::transport::Publisher<SampledBatch>,
) -> Result<(), ServiceError> {
    let mut batch = boxed_zeroed::<SampledBatch>();
    // One WaitSet for the loop's life: making one per wait needs a fresh file descriptor each
    // time, and a flood that takes them all would end the loop.
    let mut waiter = Waiter::new(t);
    while !stopping(server, t) {
        waiter.wait(&[&requests, &priorities], POLL);
        drain_priorities(server, &mut priorities)?;
        let req = match requests.try_receive() {
            Ok(Some(r)) => *r,
            Ok(None) => continue,
            Err(TransportError::Rejected { cause, .. }) => {
                server.count_transport_rejection(cause.cause());
                continue;
            }
            Err(e) if !e.is_fatal() => continue,
            Err(e) => return Err(e.into()),
        };
        // Updates sent with the previous batch's results may have arrived with the request.
        drain_priorities(server, &mut priorities)?;
        server.sample(&req, &mut batch);
        // Copied, not sampled in place: the transport may call its fill closure twice.
        match batches.send_copy(&batch) {
            Ok(_) => {}
            Err(TransportError::SendTimeout { .. }) => {
                // The learner is gone or stuck; it re-requests after its own timeout.
                server.count_batch_send_timeout();
            }
            Err(TransportError::TerminationRequested) => break,
            Err(e) if !e.is_fatal() => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// Writes a checkpoint every `every` until the server stops. A failed write is logged and
/// counted, and the next one tries again: the previous checkpoint stays in place meanwhile.
fn checkpoint_loop(server: &ReplayServer, t: &Transport, path: &std::path::Path, every: Duration) {
    let mut last = std::time::Instant::now();
    while !stopping(server, t) {
        std::thread::sleep(POLL.min(every));
        if last.elapsed() < every {
            continue;
        }
        last = std::time::Instant::now();
        if let Err(e) = server.checkpoint(path) {
            tracing::error!("checkpoint: {e}");
        }
    }
}

fn drain_priorities(
    server: &ReplayServer,
    priorities: &mut hippo_proto::transport::Subscriber<PriorityUpdate>,
) -> Result<(), ServiceError> {
    loop {
        match priorities.try_receive() {
            Ok(Some(u)) => {
                // Invalid updates were refused by the transport already; this only counts.
                let _ = server.update_priorities(&u);
            }
            Ok(None) => return Ok(()),
            Err(TransportError::Rejected { cause, .. }) => {
                server.count_transport_rejection(cause.cause())
            }
            Err(e) if !e.is_fatal() => return Ok(()),
            Err(e) => return Err(e.into()),
        }
    }
}
