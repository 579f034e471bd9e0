//! Polling with a deadline.

use std::time::{Duration, Instant};

/// Polls `f` every 50 ms until it returns `Some`; panics naming `what` after `timeout`.
pub fn eventually<T>(timeout: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        if Instant::now() > end {
            panic!("timed out after {timeout:?} waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Polls `cond` until it holds; panics naming `what` after `timeout`.
pub fn wait_until(timeout: Duration, what: &str, mut cond: impl FnMut() -> bool) {
    eventually(timeout, what, || cond().then_some(()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn returns_the_first_value_and_panics_naming_what_it_waited_for() {
        let mut n = 0;
        let got = eventually(Duration::from_secs(5), "three calls", || {
            n += 1;
            (n == 3).then_some(n * 10)
        });
        assert_eq!(got, 30);
        let err = std::panic::catch_unwind(|| {
            wait_until(Duration::from_millis(60), "the impossible", || false)
        })
        .expect_err("must time out");
        let msg = err.downcast_ref::<String>().cloned().unwrap_or_default();
        assert!(msg.contains("the impossible"), "{msg}");
    }
}
