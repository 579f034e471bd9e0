//! Typed subscriber: blocking receive with a timeout through the event listener (no polling
//! loop), validation of every message, rejects counted by cause, and fair service among the
//! publishers (see [`super::fair`]).

use std::ops::Deref;
use std::time::{Duration, Instant};

use iceoryx2::port::ReceiveError;
use iceoryx2::port::listener::Listener;
use iceoryx2::sample::Sample;

use super::endpoint::{Endpoint, Port, Side, Spec};
use super::fair::FairQueue;
use super::message::Message;
use super::publisher::PortOptions;
use super::service::open_typed;
use super::wait::Waitable;
use super::{Ipc, Transport, TransportError};

/// Longest single sleep of a blocking receive: bounds how late a SIGTERM or a due maintenance
/// is noticed.
pub(crate) const WAIT_SLICE: Duration = Duration::from_millis(250);
/// The first part of a receive spin polls without yielding (a reply that comes within a few
/// microseconds is caught without a system call).
const HARD_SPIN: Duration = Duration::from_micros(5);

/// Receives `T` from its service.
pub struct Subscriber<T: Message> {
    port: iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    end: Endpoint<T, ()>,
    spin: Duration,
    spec: Spec,
    /// Validated messages taken from the connections, handed out by publisher in turn.
    staged: FairQueue<Received<T>>,
}

/// A received, validated message, still in shared memory (zero-copy). Dropping it returns the
/// slot; hold at most [`ServiceSpec::subscriber_max_borrowed`](super::ServiceSpec::subscriber_max_borrowed) at once.
pub struct Received<T: Message> {
    sample: Sample<Ipc, T, ()>,
}

impl<T: Message> Received<T> {
    /// The system-wide id of the publisher port that sent it.
    pub fn origin(&self) -> u128 {
        self.sample.origin().value()
    }
}

impl<T: Message> Deref for Received<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.sample.payload()
    }
}

impl<T: Message> Port for Subscriber<T> {
    fn open(t: &Transport, spec: Spec, options: &PortOptions) -> Result<Self, TransportError> {
        let end = Endpoint::open(t, spec, Side::Receive, open_typed::<T>)?;
        let port = end.opened.subscriber(spec, end.reconnect.handler())?;
        let listener = end.opened.listener()?;
        let spin = options
            .receive_spin
            .unwrap_or(end.inner.options.receive_spin());
        Ok(Subscriber {
            port,
            listener,
            end,
            spin,
            spec,
            staged: FairQueue::default(),
        })
    }
}

impl<T: Message> Subscriber<T> {
    /// The full service name (`hippo/v1/transitions`).
    pub fn service_name(&self) -> &str {
        self.end.name()
    }

    /// The next message if one is queued, publishers served in turn (the one served least
    /// recently first, see [`super::fair`]). A message failing `validate()` is dropped, counted
    /// in `hippo_rejected_total{service, cause}` and reported as [`TransportError::Rejected`]
    /// (not fatal: call again; messages already staged stay staged).
    pub fn try_receive(&mut self) -> Result<Option<Received<T>>, TransportError> {
        self.end.tick();
        // A publisher this port failed to connect to (see `reconnect`): retry it now.
        let opened = &self.end.opened;
        self.end.reconnect.recover(|| opened.announce_publisher());
        // Stage what the connections hold now. iceoryx2 lends at most `subscriber_max_borrowed`
        // messages per connection (staged ones count), then skips that connection, and answers
        // `ExceedsMaxBorrows` once every connection with data is at its limit.
        loop {
            match self.port.receive() {
                Ok(Some(sample)) => match sample.payload().check() {
                    Ok(()) => {
                        let r = Received { sample };
                        self.staged.push(r.origin(), r);
                    }
                    Err(cause) => {
                        self.end.inner.metrics.reject(self.spec.base, cause.cause());
                        return Err(TransportError::Rejected {
                            service: self.end.name().to_string(),
                            cause,
                        });
                    }
                },
                Ok(None) | Err(ReceiveError::ExceedsMaxBorrows) => break,
                Err(e) => {
                    if !self.staged.is_empty() {
                        break;
                    }
                    return Err(TransportError::ice("receive", self.end.name(), e));
                }
            }
        }
        let next = self.staged.pop();
        if next.is_some() {
            self.end.counted.inc();
        }
        Ok(next)
    }

    /// Waits up to `timeout` for the next message; `Ok(None)` when none came. Sleeps on the
    /// event listener (after an optional short spin, see `receive_spin_us`), waking up at least
    /// every 250 ms for maintenance and SIGTERM.
    pub fn receive(&mut self, timeout: Duration) -> Result<Option<Received<T>>, TransportError> {
        if let Some(msg) = self.try_receive()? {
            return Ok(Some(msg));
        }
        let start = Instant::now();
        let deadline = start.checked_add(timeout);
        if !self.spin.is_zero()
            && let Some(msg) = self.spin_receive(start, self.spin.min(timeout))?
        {
            return Ok(Some(msg));
        }
        loop {
            if self.end.termination_requested() {
                return Err(TransportError::TerminationRequested);
            }
            self.end.run_if_due();
            let now = Instant::now();
            let left = match deadline {
                Some(d) if d <= now => return Ok(None),
                Some(d) => d - now,
                None => Duration::MAX,
            };
            self.wait_event(left.min(WAIT_SLICE))?;
            if let Some(msg) = self.try_receive()? {
                return Ok(Some(msg));
            }
        }
    }

    /// Polls for up to `budget`: without pause for the first few microseconds, then yielding
    /// the core between polls (on a loaded 2-core machine the sender may need exactly this
    /// core). The clock is read only every few polls.
    fn spin_receive(
        &mut self,
        start: Instant,
        budget: Duration,
    ) -> Result<Option<Received<T>>, TransportError> {
        let (end, hard_end) = (start + budget, start + HARD_SPIN.min(budget));
        let mut hard = true;
        let mut polls = 0u32;
        loop {
            if let Some(msg) = self.try_receive()? {
                return Ok(Some(msg));
            }
            polls = polls.wrapping_add(1);
            if polls.is_multiple_of(8) {
                let now = Instant::now();
                if now >= end {
                    return Ok(None);
                }
                hard = now < hard_end;
            }
            if hard {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }

    fn wait_event(&self, timeout: Duration) -> Result<(), TransportError> {
        // Events only say "look again"; their ids carry nothing.
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(_) => Ok(()),
            Err(e) => {
                // An interrupted wait (a signal) is a wake-up like any other.
                tracing::trace!("listener wait on {}: {e:?}", self.end.name());
                Ok(())
            }
        }
    }
}

impl<T: Message> Waitable for Subscriber<T> {
    fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
    fn has_pending(&self) -> bool {
        !self.staged.is_empty() || self.port.has_samples().unwrap_or(true)
    }
}
