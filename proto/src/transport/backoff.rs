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
}
