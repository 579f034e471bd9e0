//! Recovering a connection iceoryx2 gave up on.
//!
//! iceoryx2 0.10 connects a port to its peers inside `update_connections`, which every send
//! and receive calls, but it runs the connection cycle only when the service's list of peers
//! has changed since the last cycle. A connection that failed (out of file descriptors, or the
//! start-up race in which both sides create the same connection at once) is therefore never
//! tried again while the set of peers stays the same: a publisher whose only subscriber it could
//! not reach times out for ever, and a subscriber never sees that publisher's messages.
//!
//! The failure is reported to the port's degradation handler. [`Reconnect`] latches it there,
//! and the port's next send or receive *announces a change*: it creates a port of the opposite
//! kind on the same service and drops it at once. That moves the service's peer list on, so
//! every port of the service, this one included, runs its connection cycle again at its next
//! call and retries what is missing. Recreating the failed port itself would do the same, but
//! would drop the messages queued on its healthy connections (or reorder one publisher's
//! stream across two port ids); the short-lived announcer holds nothing.
//!
//! Cost and caveat: a publisher announces with a subscriber, which other publishers of the
//! service may deliver to during its lifetime (microseconds, inside this port's call). A
//! message of another publisher that had no other live connection would then count as
//! delivered: the receiver sees it as a gap in that stream (`missing`), never as silence.
//! Retries back off from 10 ms to 1 s while the connection keeps failing (descriptors come back
//! when peers close theirs), so a port that cannot connect does not churn the service.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::{DegradationAction, DegradationCause, DegradationInfo};

use super::metrics::TransportMetrics;

/// First pause between announcements while a connection keeps failing.
const FIRST_RETRY: Duration = Duration::from_millis(10);
/// Longest pause between announcements.
const MAX_RETRY: Duration = Duration::from_secs(1);

/// The failed-connection latch of one port and its retry schedule.
pub(crate) struct Reconnect {
    failed: Arc<AtomicBool>,
    /// Announcements since the last call that found no new failure.
    attempts: u32,
    not_before: Option<Instant>,
    metrics: TransportMetrics,
    /// The service's base name (the metrics label).
    label: &'static str,
    /// The full service name (logs).
    service: String,
}

impl Reconnect {
    pub(crate) fn new(metrics: &TransportMetrics, label: &'static str, service: &str) -> Self {
        Reconnect {
            failed: Arc::new(AtomicBool::new(false)),
            attempts: 0,
            not_before: None,
            metrics: metrics.clone(),
            label,
            service: service.to_string(),
        }
    }

    /// The port's degradation handler: counts a failed connection
    /// (`hippo_transport_resource_exhausted_total{op="connect"}`), logs it and latches it for
    /// [`Reconnect::recover`].
    pub(crate) fn handler(
        &self,
    ) -> impl Fn(DegradationCause, &DegradationInfo) -> DegradationAction + Send + 'static {
        let (failed, metrics, service) = (
            self.failed.clone(),
            self.metrics.clone(),
            self.service.clone(),
        );
        move |cause, _info| {
            if let DegradationCause::FailedToEstablishConnection = cause {
                metrics.exhausted("connect");
                failed.store(true, Ordering::Release);
                tracing::warn!(
                    "{service}: cannot connect to a peer port (out of file descriptors, or both \
                     sides creating the connection at once); retrying"
                );
            }
            DegradationAction::Warn
        }
    }

    /// Called before every send and receive. If a connection failed since the last call and
    /// the back-off allows, runs `announce` (create a port of the opposite kind on the service
    /// and drop it), so the next iceoryx2 call retries the connection; counted in
    /// `hippo_transport_reconnects_total{service}`.
    pub(crate) fn recover(&mut self, announce: impl FnOnce() -> Result<(), String>) {
        if !self.failed.load(Ordering::Acquire) {
            // The last announcement (if any) was followed by a clean connection cycle.
            self.attempts = 0;
            return;
        }
        let now = Instant::now();
        if self.not_before.is_some_and(|t| now < t) {
            return;
        }
        self.failed.store(false, Ordering::Release);
        let shift = self.attempts.min(7);
        self.not_before = Some(now + (FIRST_RETRY * (1u32 << shift)).min(MAX_RETRY));
        self.attempts = self.attempts.saturating_add(1);
        match announce() {
            Ok(()) => self.metrics.reconnect(self.label),
            Err(e) => {
                // Still out of resources (or the service is at its port limit): try again
                // after the pause.
                self.failed.store(true, Ordering::Release);
                tracing::debug!("{}: announcing a new peer failed: {e}", self.service);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn latch(r: &Reconnect) {
        r.failed.store(true, Ordering::Release);
    }

    #[test]
    fn announces_once_per_failure_and_backs_off_while_it_keeps_failing() {
        let m = TransportMetrics::unregistered().unwrap();
        let mut r = Reconnect::new(&m, "svc", "hippo/v1/svc");
        let mut calls = 0;
        r.recover(|| {
            calls += 1;
            Ok(())
        });
        assert_eq!(calls, 0, "nothing failed: no announcement");
        latch(&r);
        r.recover(|| {
            calls += 1;
            Ok(())
        });
        assert_eq!(calls, 1);
        assert_eq!(m.reconnect_count("svc"), 1);
        // It failed again at once: the next announcement waits for the back-off.
        latch(&r);
        r.recover(|| {
            calls += 1;
            Ok(())
        });
        assert_eq!(calls, 1, "within the back-off");
        std::thread::sleep(FIRST_RETRY * 2 + Duration::from_millis(5));
        r.recover(|| {
            calls += 1;
            Ok(())
        });
        assert_eq!(calls, 2);
        // A failed announcement keeps the latch set.
        latch(&r);
        std::thread::sleep(FIRST_RETRY * 4 + Duration::from_millis(5));
        r.recover(|| Err("no descriptors".into()));
        assert!(r.failed.load(Ordering::Acquire));
        assert_eq!(m.reconnect_count("svc"), 2);
    }
}
