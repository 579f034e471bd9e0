//! Typed publisher: writes messages in place into shared memory, with back-pressure that gives
//! up at a deadline and the start-up trap handled (`Ok(0)` means "not delivered": retry).

use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};

use iceoryx2::prelude::BackpressureStrategy;
use prometheus::IntCounter;

use super::endpoint::{Endpoint, Port, Side, Spec};
use super::message::Message;
use super::service::open_typed;
use super::{Ipc, Transport, TransportError, backoff};

/// Per-port settings that differ from the transport's defaults.
#[derive(Debug, Clone, Default)]
pub struct PortOptions {
    /// Overrides [`TransportOptions::send_deadline_ms`](super::TransportOptions::send_deadline_ms).
    pub send_deadline: Option<Duration>,
    /// Overrides [`TransportOptions::receive_spin_us`](super::TransportOptions::receive_spin_us).
    pub receive_spin: Option<Duration>,
}

/// Sends `T` on its service. One per sending thread (methods take `&mut self`).
pub struct Publisher<T: Message> {
    // Ports first: they must be dropped before the services they came from.
    port: iceoryx2::port::publisher::Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    end: Endpoint<T, ()>,
    deadline: Duration,
    retries: IntCounter,
    spec: Spec,
}

impl<T: Message> Port for Publisher<T> {
    fn open(t: &Transport, spec: Spec, options: &PortOptions) -> Result<Self, TransportError> {
        let end = Endpoint::open(t, spec, Side::Send, open_typed::<T>)?;
        let deadline = options
            .send_deadline
            .unwrap_or(end.inner.options.send_deadline());
        let handler_inner = end.inner.clone();
        let port = end
            .opened
            .data
            .publisher_builder()
            .max_loaned_samples(spec.publisher_max_loaned)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                // Called in a loop while a subscriber's queue is full: wait politely, and give
                // up at the deadline (a dead subscriber must not hang us) or on SIGTERM.
                if info.elapsed_time >= deadline || handler_inner.termination_requested() {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    backoff::pause(info.retries);
                    BackpressureAction::Retry
                }
            })
            .set_degradation_handler(end.reconnect.handler())
            .create()
            .map_err(|e| TransportError::ice("publisher create", end.name(), e))?;
        let notifier = end.opened.notifier()?;
        let retries = end.inner.metrics.retries(spec.base);
        Ok(Publisher {
            port,
            notifier,
            end,
            deadline,
            retries,
            spec,
        })
    }
}

impl<T: Message> Publisher<T> {
    /// The full service name (`hippo/v1/transitions`).
    pub fn service_name(&self) -> &str {
        self.end.name()
    }

    /// Loans a message slot, lets `fill` write it in place, and sends it; returns the number
    /// of subscribers it reached (>= 1).
    ///
    /// `fill` gets the slot as it is: it holds the bytes of an earlier message (or zeros), so
    /// it must write every field the receiver reads. It may be called more than once: when no
    /// subscriber took the message (iceoryx2's `Ok(0)`, e.g. the consumer is not connected
    /// yet) the slot is gone and the send is retried with a fresh one until the deadline, so
    /// `fill` must write the same message each time (copy from your own buffer, or build it
    /// deterministically).
    ///
    /// Errors: [`TransportError::SendTimeout`] (not fatal: nobody took it before the deadline,
    /// counted), [`TransportError::TerminationRequested`], or an iceoryx2 failure. The deadline
    /// applies to waiting for a connection and, separately, to each full subscriber queue.
    pub fn send_with(&mut self, mut fill: impl FnMut(&mut T)) -> Result<usize, TransportError> {
        self.end.tick();
        self.recover_connections();
        // The clock is read only once a send has to wait: the fast path stays clock-free.
        let mut waiting_since: Option<Instant> = None;
        let mut retry = 0u64;
        loop {
            let mut sample = self
                .port
                .loan_uninit()
                .map_err(|e| TransportError::ice("loan", self.end.name(), e))?;
            // SAFETY: `T: Pod`, so every bit pattern is a valid `T`, and the slot holds bytes
            // that were zero-filled by the OS or written as a `T` before (see `Pod`).
            let payload: &mut T = unsafe { &mut *sample.payload_mut().as_mut_ptr() };
            fill(payload);
            // SAFETY: as above, the payload is a valid `T`.
            let sample = unsafe { sample.assume_init() };
            match sample.send() {
                Ok(n) if n > 0 => {
                    self.notify();
                    self.end.counted.inc();
                    return Ok(n);
                }
                Ok(_) => {
                    // The start-up trap: a subscriber that has not connected yet (or none at
                    // all). Wake it up so it connects, then retry with the same content.
                    self.notify();
                    self.retries.inc();
                    if self.end.termination_requested() {
                        return Err(TransportError::TerminationRequested);
                    }
                    let since = *waiting_since.get_or_insert_with(Instant::now);
                    if since.elapsed() >= self.deadline {
                        return Err(self.timed_out(since.elapsed(), "no_subscriber"));
                    }
                    if retry % 256 == 255 {
                        // A consumer that died leaves a connection behind; clean it up.
                        self.end.run_maintenance();
                    }
                    // The subscriber may be there, its connection failed (see `reconnect`).
                    self.recover_connections();
                    backoff::pause(retry);
                    retry += 1;
                }
                Err(SendError::UnableToDeliver) => {
                    if self.end.termination_requested() {
                        return Err(TransportError::TerminationRequested);
                    }
                    let waited = waiting_since.map_or(self.deadline, |s| s.elapsed());
                    return Err(self.timed_out(waited.max(self.deadline), "backpressure"));
                }
                Err(e) => return Err(TransportError::ice("send", self.end.name(), e)),
            }
        }
    }

    /// Sends a copy of `msg` (one memcpy from the caller's memory into the slot).
    pub fn send_copy(&mut self, msg: &T) -> Result<usize, TransportError> {
        self.send_with(|slot| {
            // SAFETY: both are valid, properly aligned `T`s; the slot is our own loan in shared
            // memory and cannot overlap the caller's value. A plain `*slot = *msg` might go
            // through a stack temporary for large `T`.
            unsafe { std::ptr::copy_nonoverlapping(msg as *const T, slot as *mut T, 1) }
        })
    }

    fn recover_connections(&mut self) {
        let opened = &self.end.opened;
        self.end.reconnect.recover(|| opened.announce_subscriber());
    }

    fn notify(&self) {
        // A failed wake-up only delays the subscriber until its next timed wake-up.
        if let Err(e) = self.notifier.notify() {
            tracing::debug!("notify on {} failed: {e:?}", self.end.name());
        }
    }

    fn timed_out(&mut self, waited: Duration, why: &'static str) -> TransportError {
        self.end.inner.metrics.timeout(self.spec.base, why);
        // The usual cause is a dead consumer: remove it now so the next send sees the truth.
        self.end.run_maintenance();
        tracing::debug!(
            "send on {} timed out after {waited:?} ({why})",
            self.end.name()
        );
        TransportError::SendTimeout {
            service: self.end.name().to_string(),
            waited,
            why: if why == "no_subscriber" {
                "no subscriber took it"
            } else {
                "the subscriber's buffer stayed full"
            },
        }
    }
}
