//! Stall detection from a process's heartbeat (as Sample Factory's worker heartbeats): a crash
//! ends a process, but a stopped (SIGSTOP) or deadlocked one keeps its pid and its resources and
//! does nothing. Every process's transport counts the turns of its loops in
//! `hippo_transport_heartbeat_total`; the launcher reads it from `/metrics` and calls a process
//! stalled when the count has not changed, or the page has not answered, for the timeout.

use std::time::{Duration, Instant};

/// The heartbeat watch of one process incarnation.
#[derive(Debug, Clone)]
pub struct Heartbeat {
    timeout: Duration,
    last: Option<f64>,
    /// When the count last changed (or the process started).
    since: Instant,
}

impl Heartbeat {
    /// A watch for a process started at `now`: the timeout also bounds its start-up.
    pub fn new(timeout: Duration, now: Instant) -> Self {
        Heartbeat {
            timeout,
            last: None,
            since: now,
        }
    }

    /// Records one look at the process: its heartbeat count, or `None` when its page did not
    /// answer or lacked the count. Returns how long it has been still when that is at least the
    /// timeout (stalled), else `None`.
    pub fn observe(&mut self, count: Option<f64>, now: Instant) -> Option<Duration> {
        if let Some(c) = count
            && self.last != Some(c)
        {
            // Any change is a turn: a restarted process counts from 0 again.
            self.last = Some(c);
            self.since = now;
        }
        let still = now.saturating_duration_since(self.since);
        (still >= self.timeout).then_some(still)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_moving_count_is_alive_and_a_still_one_stalls_after_the_timeout() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        let mut h = Heartbeat::new(s(10), t0);
        // Start-up: no page yet, within the timeout.
        assert_eq!(h.observe(None, t0 + s(5)), None);
        assert_eq!(h.observe(Some(3.0), t0 + s(8)), None);
        assert_eq!(h.observe(Some(9.0), t0 + s(15)), None);
        // Still since 15 s: not yet at 24 s, stalled at 25 s.
        assert_eq!(h.observe(Some(9.0), t0 + s(24)), None);
        assert_eq!(h.observe(Some(9.0), t0 + s(25)), Some(s(10)));
        // A page that stops answering (SIGSTOP) is as still as a count that stops.
        assert_eq!(h.observe(None, t0 + s(30)), Some(s(15)));
    }

    #[test]
    fn a_process_that_never_answers_stalls_from_its_start() {
        let t0 = Instant::now();
        let mut h = Heartbeat::new(Duration::from_secs(3), t0);
        assert_eq!(h.observe(None, t0 + Duration::from_secs(2)), None);
        assert!(h.observe(None, t0 + Duration::from_secs(3)).is_some());
    }
}
