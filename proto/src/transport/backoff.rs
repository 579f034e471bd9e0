//! How a blocked sender waits: yield a few times (the consumer may be about to run on this
//! core), then sleep in short, growing steps. Never a hot spin: iceoryx2's own wait yields
//! 10,000 times before it sleeps, which on 2 cores burns the CPU the consumer needs.

use std::time::Duration;

/// Yields before the first sleep.
const YIELDS: u64 = 4;
/// First sleep; doubles per retry up to [`MAX_SLEEP`].
const FIRST_SLEEP: Duration = Duration::from_micros(20);
/// Longest single sleep: well under the time a consumer needs to drain a queue of chunks, so a
/// sender resumes soon after space frees up.
const MAX_SLEEP: Duration = Duration::from_micros(500);

/// The pause before retry number `retry` (0-based).
pub(crate) fn pause_for(retry: u64) -> Option<Duration> {
    if retry < YIELDS {
        None
    } else {
        let shift = (retry - YIELDS).min(10) as u32;
        Some((FIRST_SLEEP * (1u32 << shift)).min(MAX_SLEEP))
    }
}

/// First pause after a resource ran out (file descriptors); doubles per failure in a row up
/// to [`MAX_RESOURCE_PAUSE`]. Descriptors come back when peers close connections, which takes
/// milliseconds to seconds: retrying faster would only burn the CPU.
const FIRST_RESOURCE_PAUSE: Duration = Duration::from_millis(1);
/// Longest pause after a resource ran out: a loop so paused still serves ten rounds a second.
const MAX_RESOURCE_PAUSE: Duration = Duration::from_millis(100);

/// The pause after failure number `failures` (0-based, in a row) for lack of a resource.
pub(crate) fn resource_pause(failures: u64) -> Duration {
    let shift = failures.min(10) as u32;
    (FIRST_RESOURCE_PAUSE * (1u32 << shift)).min(MAX_RESOURCE_PAUSE)
}

/// Waits before retry number `retry`.
pub(crate) fn pause(retry: u64) {
    match pause_for(retry) {
        None => std::thread::yield_now(),
        Some(d) => std::thread::sleep(d),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_yields_then_grows_to_a_cap() {
        assert_eq!(pause_for(0), None);
        assert_eq!(pause_for(YIELDS - 1), None);
        assert_eq!(pause_for(YIELDS), Some(Duration::from_micros(20)));
        assert_eq!(pause_for(YIELDS + 1), Some(Duration::from_micros(40)));
        assert_eq!(pause_for(YIELDS + 4), Some(Duration::from_micros(320)));
        assert_eq!(pause_for(YIELDS + 5), Some(MAX_SLEEP));
        assert_eq!(pause_for(u64::MAX), Some(MAX_SLEEP));
    }

    #[test]
    fn resource_pauses_grow_to_a_cap() {
        assert_eq!(resource_pause(0), Duration::from_millis(1));
        assert_eq!(resource_pause(1), Duration::from_millis(2));
        assert_eq!(resource_pause(6), Duration::from_millis(64));
        assert_eq!(resource_pause(7), MAX_RESOURCE_PAUSE);
        assert_eq!(resource_pause(u64::MAX), MAX_RESOURCE_PAUSE);
    }
}
