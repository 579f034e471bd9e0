//! Typed publisher: writes messages in place into shared memory, with back-pressure that gives
//! up at a deadline and the start-up trap handled (`Ok(0)` means "not delivered": retry).

use std::marker::PhantomData;
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::BackpressureStrategy;
use prometheus::IntCounter;

use super::context::{Inner, Maintenance};
use super::message::Message;
use super::service::{Opened, open_typed};
use super::spec::ServiceSpec;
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
    opened: Opened<T, ()>,
    inner: Arc<Inner>,
    deadline: Duration,
    maintenance: Maintenance,
    sent: IntCounter,
    retries: IntCounter,
    spec: &'static ServiceSpec,
    _t: PhantomData<T>,
}

impl Transport {
    /// A publisher of `T` on its home service ([`Message::SERVICE`]).
    pub fn publisher<T: Message>(&self) -> Result<Publisher<T>, TransportError> {
        Publisher::create(self, T::SERVICE, &PortOptions::default())
    }

    /// A publisher of `T` on `spec` with per-port options.
    pub fn publisher_with<T: Message>(
        &self,
        spec: &'static ServiceSpec,
        options: &PortOptions,
    ) -> Result<Publisher<T>, TransportError> {
        Publisher::create(self, spec, options)
    }
}

impl<T: Message> Publisher<T> {
    fn create(
        t: &Transport,
        spec: &'static ServiceSpec,
        options: &PortOptions,
    ) -> Result<Self, TransportError> {
        let inner = t.inner.clone();
        let opened = open_typed::<T>(&inner, spec)?;
        let deadline = options
            .send_deadline
            .unwrap_or(inner.options.send_deadline());
        let handler_inner = inner.clone();
        let port = opened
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
            .create()
            .map_err(|e| TransportError::ice("publisher create", &opened.name, e))?;
        let notifier = opened.notifier()?;
        let maintenance = Maintenance::new(spec, &inner);
        let sent = inner.metrics.sent(spec.base);
        let retries = inner.metrics.retries(spec.base);
        Ok(Publisher {
            port,
            notifier,
            opened,
            inner,
            deadline,
            maintenance,
            sent,
            retries,
            spec,
            _t: PhantomData,
        })
    }

    /// The full service name (`hippo/v1/transitions`).
    pub fn service_name(&self) -> &str {
        &self.opened.name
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
        self.maintenance.tick(&self.inner);
        // The clock is read only once a send has to wait: the fast path stays clock-free.
        let mut waiting_since: Option<Instant> = None;
        let mut retry = 0u64;
        loop {
            let mut sample = self
                .port
                .loan_uninit()
                .map_err(|e| TransportError::ice("loan", &self.opened.name, e))?;
            // SAFETY: `T: Pod`, so every bit pattern is a valid `T`, and the slot holds bytes
            // that were zero-filled by the OS or written as a `T` before (see `Pod`).
            let payload: &mut T = unsafe { &mut *sample.payload_mut().as_mut_ptr() };
            fill(payload);
            // SAFETY: as above, the payload is a valid `T`.
            let sample = unsafe { sample.assume_init() };
            match sample.send() {
                Ok(n) if n > 0 => {
                    self.notify();
                    self.sent.inc();
                    return Ok(n);
                }
                Ok(_) => {
                    // The start-up trap: a subscriber that has not connected yet (or none at
                    // all). Wake it up so it connects, then retry with the same content.
                    self.notify();
                    self.retries.inc();
                    if self.inner.termination_requested() {
                        return Err(TransportError::TerminationRequested);
                    }
                    let since = *waiting_since.get_or_insert_with(Instant::now);
                    if since.elapsed() >= self.deadline {
                        return Err(self.timed_out(since.elapsed(), "no_subscriber"));
                    }
                    if retry % 256 == 255 {
                        // A consumer that died leaves a connection behind; clean it up.
                        self.maintenance.run(&self.inner);
                    }
                    backoff::pause(retry);
                    retry += 1;
                }
                Err(SendError::UnableToDeliver) => {
                    if self.inner.termination_requested() {
                        return Err(TransportError::TerminationRequested);
                    }
                    let waited = waiting_since.map_or(self.deadline, |s| s.elapsed());
                    return Err(self.timed_out(waited.max(self.deadline), "backpressure"));
                }
                Err(e) => return Err(TransportError::ice("send", &self.opened.name, e)),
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

    fn notify(&self) {
        // A failed wake-up only delays the subscriber until its next timed wake-up.
        if let Err(e) = self.notifier.notify() {
            tracing::debug!("notify on {} failed: {e:?}", self.opened.name);
        }
    }

    fn timed_out(&mut self, waited: Duration, why: &'static str) -> TransportError {
        self.inner.metrics.timeout(self.spec.base, why);
        // The usual cause is a dead consumer: remove it now so the next send sees the truth.
        self.maintenance.run(&self.inner);
        tracing::debug!(
            "send on {} timed out after {waited:?} ({why})",
            self.opened.name
        );
        TransportError::SendTimeout {
            service: self.opened.name.clone(),
            waited,
            why: if why == "no_subscriber" {
                "no subscriber took it"
            } else {
                "the subscriber's buffer stayed full"
            },
        }
    }
}
