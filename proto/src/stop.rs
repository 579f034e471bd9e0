//! The process's stop request: SIGTERM and SIGINT latched into one sticky flag.
//!
//! Every hippo process calls [`install`] first thing in `main`, so a stop that arrives during
//! start-up is caught, not fatal; the transport also calls it (for processes that embed it).
//! The flag only ever goes from "running" to "stop": no later signal (a SIGCONT after the
//! SIGTERM, a second SIGINT) can clear it. That is why iceoryx2's own handling is not used: it
//! keeps only the last signal of any kind in one cell and resets it when read, registers itself
//! lazily (on the first shared-memory segment it zeroes), and catches SIGTSTP, SIGQUIT, SIGCONT
//! and others that then lose their default action.
//!
//! [`install`] therefore lets iceoryx2 register its handlers first, puts every signal's
//! disposition back as it was, and only then installs ours for SIGTERM and SIGINT. Every node
//! and WaitSet is created with iceoryx2's signal handling disabled, so nothing reads its cell.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

use signal_hook::consts::{SIGINT, SIGTERM};

/// The signals that ask for a stop.
const STOP_SIGNALS: [i32; 2] = [SIGTERM, SIGINT];

/// The number of the first stop signal; 0 while none arrived.
fn cell() -> &'static Arc<AtomicUsize> {
    static CELL: OnceLock<Arc<AtomicUsize>> = OnceLock::new();
    CELL.get_or_init(|| Arc::new(AtomicUsize::new(0)))
}

/// Installs the stop handling once per process (later calls return the first call's result).
///
/// Also unblocks SIGTERM and SIGINT in the calling thread (threads started later inherit it):
/// a stop signal blocked by the parent and already pending is delivered now, to our handler.
/// Call it before any thread starts.
pub fn install() -> std::io::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| install_once().map_err(|e| e.to_string()))
        .clone()
        .map_err(std::io::Error::other)
}

fn install_once() -> std::io::Result<()> {
    let before = Dispositions::read()?;
    // iceoryx2's handler is a process-wide singleton created on first use: create it now, then
    // undo what it registered, so it can never replace our handlers later.
    let _ = iceoryx2_bb_posix::signal::SignalHandler::last_signal();
    before.restore()?;
    for sig in STOP_SIGNALS {
        let flag = cell().clone();
        // SAFETY: the action is one compare-and-swap on an atomic, async-signal-safe; it keeps
        // the first signal's number and never writes 0.
        unsafe {
            signal_hook::low_level::register(sig, move || {
                let _ = flag.compare_exchange(0, sig as usize, Ordering::SeqCst, Ordering::SeqCst);
            })?;
        }
    }
    unblock_stop_signals()
}

/// True once SIGTERM or SIGINT arrived (stays true).
pub fn requested() -> bool {
    cell().load(Ordering::SeqCst) != 0
}

/// The first stop signal that arrived, if any.
pub fn signal() -> Option<i32> {
    match cell().load(Ordering::SeqCst) {
        0 => None,
        s => i32::try_from(s).ok(),
    }
}

/// Asks for a stop as a signal would (tests, and code that decides to stop by itself).
pub fn request(sig: i32) {
    let _ = cell().compare_exchange(0, sig.max(1) as usize, Ordering::SeqCst, Ordering::SeqCst);
}

/// The dispositions of the classic signals (1..32, bar the two that cannot be caught).
struct Dispositions(Vec<(i32, libc::sigaction)>);

impl Dispositions {
    fn signals() -> impl Iterator<Item = i32> {
        (1..32).filter(|&s| s != libc::SIGKILL && s != libc::SIGSTOP)
    }

    fn read() -> std::io::Result<Self> {
        let mut all = Vec::new();
        for sig in Self::signals() {
            // SAFETY: a zeroed sigaction is a valid out-parameter; a null new action only reads.
            let mut old: libc::sigaction = unsafe { std::mem::zeroed() };
            if unsafe { libc::sigaction(sig, std::ptr::null(), &mut old) } != 0 {
                return Err(std::io::Error::last_os_error());
            }
            all.push((sig, old));
        }
        Ok(Dispositions(all))
    }

    fn restore(&self) -> std::io::Result<()> {
        for (sig, action) in &self.0 {
            // SAFETY: `action` was read from the kernel for this very signal.
            if unsafe { libc::sigaction(*sig, action, std::ptr::null_mut()) } != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
        Ok(())
    }
}

/// The handler `sig` has now (`SIG_DFL`, `SIG_IGN` or a function's address): how checks see
/// whether a library took a signal over.
pub fn handler_of(sig: i32) -> std::io::Result<libc::sighandler_t> {
    // SAFETY: a zeroed sigaction is a valid out-parameter; a null new action only reads.
    let mut old: libc::sigaction = unsafe { std::mem::zeroed() };
    if unsafe { libc::sigaction(sig, std::ptr::null(), &mut old) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(old.sa_sigaction)
}

fn unblock_stop_signals() -> std::io::Result<()> {
    // SAFETY: plain signal-set manipulation on a local set.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for sig in STOP_SIGNALS {
            libc::sigaddset(&mut set, sig);
        }
        match libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut()) {
            0 => Ok(()),
            e => Err(std::io::Error::from_raw_os_error(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disposition(sig: i32) -> libc::sighandler_t {
        handler_of(sig).unwrap()
    }

    // One test: the flag is process-wide.
    #[test]
    fn stop_is_sticky_and_other_signals_keep_their_default() {
        let tstp_before = disposition(libc::SIGTSTP);
        install().unwrap();
        // iceoryx2 registered its handler for SIGTSTP and SIGCONT; install() undid it.
        assert_eq!(disposition(libc::SIGTSTP), tstp_before);
        assert_eq!(disposition(libc::SIGCONT), libc::SIG_DFL);
        assert!(!requested());
        signal_hook::low_level::raise(SIGTERM).unwrap();
        assert!(requested());
        assert_eq!(signal(), Some(SIGTERM));
        signal_hook::low_level::raise(libc::SIGCONT).unwrap();
        signal_hook::low_level::raise(SIGINT).unwrap();
        assert!(requested());
        assert_eq!(signal(), Some(SIGTERM));
        // Creating iceoryx2's handler again changes nothing.
        let _ = iceoryx2_bb_posix::signal::SignalHandler::last_signal();
        assert_eq!(disposition(libc::SIGTSTP), tstp_before);
    }
}
