//! The weights broadcast: learner -> every actor, a byte slice behind a [`WeightsHeader`].
//!
//! Safe overflow is on and the history is 1: an actor only ever wants the newest weights, the
//! learner must never wait for a slow actor, and a late or restarted actor gets the newest
//! weights as soon as the publisher updates its connections (a background thread of the
//! publisher does that every 50 ms). The slice grows by powers of two past its initial size.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::port::ReceiveError;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::AllocationStrategy;
use iceoryx2::sample::Sample;

use super::endpoint::{Endpoint, Side};
use super::service::open_weights;
use super::spec::{self, ServiceSpec};
use super::subscriber::WAIT_SLICE;
use super::wait::Waitable;
use super::{Ipc, Transport, TransportError};
use crate::error::WireError;
use crate::wire::WeightsHeader;

/// How often the publisher's background thread connects late subscribers (and so hands them
/// the history sample).
const REFRESH_EVERY: Duration = Duration::from_millis(50);
/// Largest weights payload accepted, bytes (a sanity bound on a header from another process).
pub const MAX_WEIGHTS_BYTES: usize = 1 << 30;

type WeightsPort = iceoryx2::port::publisher::Publisher<Ipc, [u8], WeightsHeader>;

/// Publishes serialized weights (the learner).
pub struct WeightsPublisher {
    refresher: Option<(Arc<AtomicBool>, JoinHandle<()>)>,
    port: Arc<WeightsPort>,
    notifier: Notifier<Ipc>,
    end: Endpoint<[u8], WeightsHeader>,
}

/// Receives weights (an actor).
pub struct WeightsSubscriber {
    port: iceoryx2::port::subscriber::Subscriber<Ipc, [u8], WeightsHeader>,
    listener: Listener<Ipc>,
    end: Endpoint<[u8], WeightsHeader>,
    last_version: Option<u64>,
}

/// Validated weights, still in shared memory.
pub struct Weights {
    sample: Sample<Ipc, [u8], WeightsHeader>,
}

impl Weights {
    pub fn header(&self) -> &WeightsHeader {
        self.sample.user_header()
    }
    pub fn version(&self) -> u64 {
        self.header().version
    }
    /// The serialized parameters (checksum verified).
    pub fn bytes(&self) -> &[u8] {
        self.sample.payload()
    }
}

impl Transport {
    /// The weights publisher; `initial_max_len` bytes fit without growing (size it to the model).
    pub fn weights_publisher(
        &self,
        initial_max_len: usize,
    ) -> Result<WeightsPublisher, TransportError> {
        WeightsPublisher::create(self, &spec::WEIGHTS, initial_max_len)
    }

    /// A weights subscriber.
    pub fn weights_subscriber(&self) -> Result<WeightsSubscriber, TransportError> {
        WeightsSubscriber::create(self, &spec::WEIGHTS)
    }
}

impl WeightsPublisher {
    fn create(
        t: &Transport,
        spec: &'static ServiceSpec,
        initial_max_len: usize,
    ) -> Result<Self, TransportError> {
        let end = Endpoint::open(t, spec, Side::Send, open_weights)?;
        let port = end
            .opened
            .data
            .publisher_builder()
            .initial_max_slice_len(initial_max_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(spec.publisher_max_loaned)
            .set_degradation_handler(end.reconnect.handler())
            .create()
            .map_err(|e| TransportError::ice("publisher create", end.name(), e))?;
        let port = Arc::new(port);
        let notifier = end.opened.notifier()?;
        let stop = Arc::new(AtomicBool::new(false));
        let refresher = {
            let (stop, port) = (stop.clone(), port.clone());
            std::thread::Builder::new()
                .name("weights-connect".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        if let Err(e) = port.update_connections() {
                            tracing::debug!("weights update_connections: {e:?}");
                        }
                        std::thread::sleep(REFRESH_EVERY);
                    }
                })
                .map_err(|e| TransportError::ice("thread spawn", end.name(), e))?
        };
        Ok(WeightsPublisher {
            refresher: Some((stop, refresher)),
            port,
            notifier,
            end,
        })
    }

    /// Publishes `payload` as `version`; returns how many actors it reached now (0 is fine:
    /// the history hands it to actors that join later).
    pub fn publish(&mut self, version: u64, payload: &[u8]) -> Result<usize, TransportError> {
        self.publish_with(version, payload.len(), |dst| dst.copy_from_slice(payload))
    }

    /// Publishes `len` bytes that `fill` serializes in place; the header (CRC-32) is computed
    /// from what was written.
    pub fn publish_with(
        &mut self,
        version: u64,
        len: usize,
        fill: impl FnOnce(&mut [u8]),
    ) -> Result<usize, TransportError> {
        self.publish_impl(len, fill, |bytes| {
            WeightsHeader::for_payload(version, bytes)
        })
    }

    /// Publishes `payload` behind an arbitrary header: only for tests that play a broken peer.
    #[doc(hidden)]
    pub fn publish_raw(
        &mut self,
        header: WeightsHeader,
        payload: &[u8],
    ) -> Result<usize, TransportError> {
        self.publish_impl(
            payload.len(),
            |dst| dst.copy_from_slice(payload),
            |_| header,
        )
    }

    fn publish_impl(
        &mut self,
        len: usize,
        fill: impl FnOnce(&mut [u8]),
        header: impl FnOnce(&[u8]) -> WeightsHeader,
    ) -> Result<usize, TransportError> {
        if len > MAX_WEIGHTS_BYTES {
            return Err(TransportError::TooLarge {
                service: self.end.name().to_string(),
                len,
                max: MAX_WEIGHTS_BYTES,
            });
        }
        self.end.run_if_due();
        // An actor this port failed to connect to (see `reconnect`): retry it now.
        let opened = &self.end.opened;
        self.end.reconnect.recover(|| opened.announce_subscriber());
        let mut sample = self
            .port
            .loan_slice_uninit(len)
            .map_err(|e| TransportError::ice("loan", self.end.name(), e))?;
        let bytes: &mut [u8] = {
            let raw = sample.payload_mut();
            // SAFETY: u8 has no invalid bit patterns and the shared memory is initialized (zero
            // filled by the OS, or earlier payloads): see `Pod`.
            unsafe { std::slice::from_raw_parts_mut(raw.as_mut_ptr().cast::<u8>(), raw.len()) }
        };
        fill(bytes);
        *sample.user_header_mut() = header(bytes);
        // SAFETY: every element was initialized above.
        let sample = unsafe { sample.assume_init() };
        let n = sample
            .send()
            .map_err(|e| TransportError::ice("send", self.end.name(), e))?;
        if let Err(e) = self.notifier.notify() {
            tracing::debug!("weights notify: {e:?}");
        }
        self.end.counted.inc();
        Ok(n)
    }
}

impl Drop for WeightsPublisher {
    fn drop(&mut self) {
        if let Some((stop, thread)) = self.refresher.take() {
            stop.store(true, Ordering::Relaxed);
            let _ = thread.join();
        }
    }
}

impl WeightsSubscriber {
    fn create(t: &Transport, spec: &'static ServiceSpec) -> Result<Self, TransportError> {
        let end = Endpoint::open(t, spec, Side::Receive, open_weights)?;
        // The slice service's builder is another type than the typed one (`Opened::subscriber`).
        let port = end
            .opened
            .data
            .subscriber_builder()
            .buffer_size(spec.subscriber_buffer)
            .set_degradation_handler(end.reconnect.handler())
            .create()
            .map_err(|e| TransportError::ice("subscriber create", end.name(), e))?;
        let listener = end.opened.listener()?;
        Ok(WeightsSubscriber {
            port,
            listener,
            end,
            last_version: None,
        })
    }

    /// The version of the last weights handed out.
    pub fn last_version(&self) -> Option<u64> {
        self.last_version
    }

    /// Never blocks: drains what arrived and returns the newest valid weights whose version
    /// differs from the last handed out (a restarted learner may count from 0 again). Invalid
    /// ones are counted and skipped; if nothing valid came but something was refused, the
    /// refusal is returned as [`TransportError::Rejected`].
    pub fn try_latest(&mut self) -> Result<Option<Weights>, TransportError> {
        self.end.run_if_due();
        let opened = &self.end.opened;
        self.end.reconnect.recover(|| opened.announce_publisher());
        let mut newest: Option<Weights> = None;
        let mut refused: Option<WireError> = None;
        loop {
            let sample = match self.port.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                // The borrow limit (one sample) is taken: by the newest found in this call, or
                // by weights the caller still holds. A sample that arrived after the one held
                // waits in the queue for the next call: never an error (an actor died of it
                // twice in four 15-minute runs).
                Err(ReceiveError::ExceedsMaxBorrows) => {
                    self.end.inner.metrics.receive_deferred(spec::WEIGHTS.base);
                    break;
                }
                Err(e) => return Err(TransportError::ice("receive", self.end.name(), e)),
            };
            let header = *sample.user_header();
            let check = if header.len as usize > MAX_WEIGHTS_BYTES {
                Err(WireError::BadLength {
                    field: "weights.len",
                    len: header.len as usize,
                    max: MAX_WEIGHTS_BYTES,
                })
            } else {
                header.validate(sample.payload())
            };
            match check {
                Ok(()) if Some(header.version) != self.last_version => {
                    newest = Some(Weights { sample })
                }
                Ok(()) => {}
                Err(cause) => {
                    self.end
                        .inner
                        .metrics
                        .reject(spec::WEIGHTS.base, cause.cause());
                    tracing::warn!("refused weights on {}: {cause}", self.end.name());
                    refused = Some(cause);
                }
            }
        }
        match (newest, refused) {
            (Some(w), _) => {
                self.end.counted.inc();
                self.last_version = Some(w.version());
                Ok(Some(w))
            }
            (None, Some(cause)) => Err(TransportError::Rejected {
                service: self.end.name().to_string(),
                cause,
            }),
            (None, None) => Ok(None),
        }
    }

    /// Waits up to `timeout` for new weights (an actor's start-up).
    pub fn wait_latest(&mut self, timeout: Duration) -> Result<Option<Weights>, TransportError> {
        let deadline = Instant::now().checked_add(timeout);
        loop {
            if let Some(w) = self.try_latest()? {
                return Ok(Some(w));
            }
            if self.end.termination_requested() {
                return Err(TransportError::TerminationRequested);
            }
            let now = Instant::now();
            let left = match deadline {
                Some(d) if d <= now => return Ok(None),
                Some(d) => d - now,
                None => Duration::MAX,
            };
            let _ = self.listener.timed_wait(|_| {}, left.min(WAIT_SLICE));
        }
    }
}

impl Waitable for WeightsSubscriber {
    fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
    fn has_pending(&self) -> bool {
        self.port.has_samples().unwrap_or(true)
    }
}
