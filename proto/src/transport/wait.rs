//! Waiting on several receivers at once (the replay server listens to transitions, sample
//! requests and priorities): an iceoryx2 WaitSet over their event listeners.

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};

use super::subscriber::WAIT_SLICE;
use super::{Ipc, TransportError};

/// A receiver that can be waited on with [`wait_any`].
pub trait Waitable {
    #[doc(hidden)]
    fn listener(&self) -> &Listener<Ipc>;
    /// True when a message is queued (a receive would not come back empty-handed).
    fn has_pending(&self) -> bool;
}

/// Blocks until one of `ports` has a message queued, or until `timeout` (capped at 250 ms so
/// callers notice SIGTERM: loop and check [`Transport::termination_requested`](super::Transport::termination_requested)).
/// Returns true when something may be pending; then `try_receive` each port.
pub fn wait_any(ports: &[&dyn Waitable], timeout: Duration) -> Result<bool, TransportError> {
    if ports.iter().any(|p| p.has_pending()) {
        return Ok(true);
    }
    if ports.is_empty() || timeout.is_zero() {
        return Ok(false);
    }
    // The WaitSet must not consume iceoryx2's termination flag: the Transport latches it.
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| TransportError::ice("waitset create", "wait_any", e))?;
    let mut guards = Vec::with_capacity(ports.len());
    for p in ports {
        guards.push(
            waitset
                .attach_notification(p.listener())
                .map_err(|e| TransportError::ice("waitset attach", "wait_any", e))?,
        );
    }
    let mut woke = false;
    waitset
        .wait_and_process_once_with_timeout(
            |_| {
                woke = true;
                CallbackProgression::Continue
            },
            timeout.min(WAIT_SLICE),
        )
        .map_err(|e| TransportError::ice("waitset wait", "wait_any", e))?;
    drop(guards);
    // Reset the listeners so the next wait blocks until something new arrives.
    for p in ports {
        let _ = p.listener().try_wait(|_| {});
    }
    Ok(woke || ports.iter().any(|p| p.has_pending()))
}
