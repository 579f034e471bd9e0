//! Ctrl-C and SIGTERM as a flag the supervision loop polls (signal-hook's async-signal-safe
//! registration: the handler only stores the signal's number).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

use signal_hook::consts::{SIGINT, SIGTERM};

/// The number of the signal that asked for the stop; 0 while none has.
static SIGNAL: OnceLock<Arc<AtomicUsize>> = OnceLock::new();

fn cell() -> &'static Arc<AtomicUsize> {
    SIGNAL.get_or_init(|| Arc::new(AtomicUsize::new(0)))
}

/// Installs the handler for SIGINT and SIGTERM.
pub fn install() -> std::io::Result<()> {
    for sig in [SIGINT, SIGTERM] {
        signal_hook::flag::register_usize(sig, cell().clone(), sig as usize)?;
    }
    Ok(())
}

/// True once Ctrl-C or SIGTERM arrived.
pub fn stop_requested() -> bool {
    stop_signal().is_some()
}

/// The signal that asked for the stop, if any.
pub fn stop_signal() -> Option<i32> {
    match cell().load(Ordering::SeqCst) {
        0 => None,
        s => i32::try_from(s).ok(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sigterm_is_seen_as_a_stop_with_its_number() {
        install().unwrap();
        assert_eq!(stop_signal(), None);
        signal_hook::low_level::raise(SIGTERM).unwrap();
        assert!(stop_requested());
        assert_eq!(stop_signal(), Some(SIGTERM));
    }
}
