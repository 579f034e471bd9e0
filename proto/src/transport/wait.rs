//! Waiting on several receivers at once (the replay server listens to sample requests and
//! priorities): one iceoryx2 WaitSet per loop over their event listeners.
//!
//! The WaitSet (an epoll file descriptor) is made once, with the waiter, not per call: a
//! process whose descriptors ran out (a connection flood on its `/metrics` port) could not
//! make a new one and its loop died. A WaitSet that cannot be made, or a port that cannot be
//! attached, is counted in `hippo_transport_resource_exhausted_total{op}` and retried after a
//! growing pause; meanwhile the wait degrades to that pause followed by a poll, so the loop
//! keeps serving, only with later wake-ups.
//!
//! The ports are attached for the duration of one wait and detached after it (an attachment
//! borrows the port's listener, which the caller needs back to receive). Attaching costs a
//! system call per port and no file descriptor.

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use iceoryx2::waitset::WaitSet;

use super::backoff;
use super::subscriber::WAIT_SLICE;
use super::{Ipc, Transport, TransportError};

/// A receiver that can be waited on with a [`Waiter`].
pub trait Waitable {
    #[doc(hidden)]
    fn listener(&self) -> &Listener<Ipc>;
    /// True when a message is queued (a receive would not come back empty-handed).
    fn has_pending(&self) -> bool;
}

/// One loop's WaitSet. Not `Send`: make it in the thread that waits.
pub struct Waiter {
    transport: Transport,
    set: Option<WaitSet<Ipc>>,
    /// Failed attempts in a row (creation, attachment or wait); sets the pause.
    failures: u64,
}

impl Waiter {
    /// A waiter for the calling thread, with its WaitSet made now. Never fails: a WaitSet that
    /// cannot be made now is counted and made by a later wait.
    pub fn new(transport: &Transport) -> Self {
        let mut w = Waiter {
            transport: transport.clone(),
            set: None,
            failures: 0,
        };
        match new_set() {
            Ok(set) => w.set = Some(set),
            Err(e) => w.retry_later(e, Duration::ZERO),
        }
        w
    }

    /// Blocks until one of `ports` has a message queued, or until `timeout` (capped at 250 ms
    /// so callers notice SIGTERM: loop and check
    /// [`Transport::termination_requested`](super::Transport::termination_requested)).
    /// Returns true when something may be pending; then `try_receive` each port.
    pub fn wait(&mut self, ports: &[&dyn Waitable], timeout: Duration) -> bool {
        if ports.iter().any(|p| p.has_pending()) {
            return true;
        }
        if ports.is_empty() || timeout.is_zero() {
            return false;
        }
        let timeout = timeout.min(WAIT_SLICE);
        match self.wait_on_set(ports, timeout) {
            Ok(woke) => {
                self.failures = 0;
                // Reset the listeners so the next wait blocks until something new arrives.
                for p in ports {
                    let _ = p.listener().try_wait(|_| {});
                }
                woke || ports.iter().any(|p| p.has_pending())
            }
            Err(e) => {
                self.retry_later(e, timeout);
                ports.iter().any(|p| p.has_pending())
            }
        }
    }

    /// How many failures in a row the waiter is recovering from (0 when the last wait worked).
    pub fn failures(&self) -> u64 {
        self.failures
    }

    fn wait_on_set(
        &mut self,
        ports: &[&dyn Waitable],
        timeout: Duration,
    ) -> Result<bool, TransportError> {
        if self.set.is_none() {
            self.set = Some(new_set()?);
        }
        let Some(set) = self.set.as_ref() else {
            return Ok(false);
        };
        let mut guards = Vec::with_capacity(ports.len());
        for p in ports {
            guards.push(
                set.attach_notification(p.listener())
                    .map_err(|e| exhausted("waitset_attach", e))?,
            );
        }
        let mut woke = false;
        let waited = set.wait_and_process_once_with_timeout(
            |_| {
                woke = true;
                CallbackProgression::Continue
            },
            timeout,
        );
        drop(guards);
        match waited {
            Ok(_) => Ok(woke),
            // A signal interrupts the wait; the caller looks at the stop flag next.
            Err(_) if crate::stop::requested() => Ok(false),
            Err(e) => {
                // A WaitSet whose wait fails is suspect: make a new one next time.
                self.set = None;
                Err(exhausted("waitset_wait", e))
            }
        }
    }

    /// Counts the failure and pauses (bounded by the caller's timeout) before the caller polls.
    fn retry_later(&mut self, e: TransportError, timeout: Duration) {
        if let TransportError::Exhausted { op, .. } = &e {
            self.transport.metrics().exhausted(op);
        }
        // Log the first failure of a series and then ever more rarely (1, 2, 4, 8...).
        if self.failures.is_power_of_two() || self.failures == 0 {
            tracing::warn!(
                "{e} ({} in a row); polling until it can be made again",
                self.failures + 1
            );
        }
        let pause = backoff::resource_pause(self.failures).min(timeout);
        self.failures = self.failures.saturating_add(1);
        std::thread::sleep(pause);
    }
}

fn new_set() -> Result<WaitSet<Ipc>, TransportError> {
    // The stop flag is ours (`crate::stop`): iceoryx2's must not be consulted.
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| exhausted("waitset_create", e))
}

fn exhausted(op: &'static str, detail: impl std::fmt::Debug) -> TransportError {
    TransportError::Exhausted {
        op,
        service: "waitset".into(),
        detail: format!("{detail:?}"),
    }
}
