//! Typed errors of the transport.

use std::time::Duration;

use thiserror::Error;

use crate::error::WireError;

/// What can go wrong creating, sending on or receiving from a transport port.
///
/// [`TransportError::Rejected`] and [`TransportError::SendTimeout`] are not fatal: the port keeps
/// working and the caller decides (drop / retry). See [`TransportError::is_fatal`].
#[derive(Debug, Error)]
pub enum TransportError {
    /// The run config (run id) cannot be used as a resource prefix.
    #[error("invalid run id {run_id:?}: {why}")]
    BadRunId { run_id: String, why: &'static str },
    /// iceoryx2's root folder is not private to this user (see the transport's `root`).
    #[error("refusing iceoryx2 root folder {path}: {why}")]
    UnsafeRoot { path: String, why: String },
    /// An iceoryx2 call failed; `op` says which, `detail` carries iceoryx2's own error.
    #[error("iceoryx2 {op} failed for service `{service}`: {detail}")]
    Iceoryx {
        op: &'static str,
        service: String,
        detail: String,
    },
    /// A peer of this run speaks another protocol version (a service of the same kind exists
    /// under another version's name, or the payload type names differ).
    #[error(
        "protocol version mismatch on service `{service}`: this binary speaks v{ours}, a peer of \
         this run speaks v{theirs}; rebuild all binaries from one tree"
    )]
    ProtocolMismatch {
        service: String,
        ours: u32,
        theirs: u32,
    },
    /// The service exists with limits or payload layout this binary cannot use.
    #[error("service `{service}` exists but is incompatible with this binary: {detail}")]
    Incompatible { service: String, detail: String },
    /// The message could not be delivered before the send deadline: no subscriber connected
    /// (`Ok(0)` from iceoryx2, retried until the deadline) or the subscriber's buffer stayed full
    /// (back-pressure; a dead or stuck consumer). The payload may have reached some of several
    /// subscribers; receivers de-duplicate by sequence number.
    #[error("send on `{service}` timed out after {waited:?} ({why})")]
    SendTimeout {
        service: String,
        waited: Duration,
        why: &'static str,
    },
    /// A received message failed `validate()`; it was dropped and counted by cause. The
    /// subscriber keeps working: call receive again.
    #[error("rejected a message on `{service}`: {cause}")]
    Rejected { service: String, cause: WireError },
    /// SIGINT or SIGTERM arrived ([`crate::stop`] latched it); blocking calls return early so
    /// the process can shut down cleanly.
    #[error("termination requested (SIGINT/SIGTERM)")]
    TerminationRequested,
    /// The process's stop handling could not be installed.
    #[error("cannot install the SIGTERM/SIGINT handling: {0}")]
    Signals(String),
    /// An operation failed for lack of a resource (file descriptors: a flood of connections
    /// elsewhere in the process); counted in `hippo_transport_resource_exhausted_total{op}`.
    /// Not fatal: the caller pauses and tries again.
    #[error("iceoryx2 {op} failed for lack of resources on `{service}`: {detail}")]
    Exhausted {
        op: &'static str,
        service: String,
        detail: String,
    },
    /// A payload is larger than the port can carry.
    #[error("payload of {len} bytes exceeds the maximum of {max} bytes on `{service}`")]
    TooLarge {
        service: String,
        len: usize,
        max: usize,
    },
}

impl TransportError {
    /// False for the per-message outcomes the port survives (rejected input, a send that timed
    /// out); true for everything that means the port or the process should stop.
    pub fn is_fatal(&self) -> bool {
        !matches!(
            self,
            TransportError::Rejected { .. }
                | TransportError::SendTimeout { .. }
                | TransportError::Exhausted { .. }
        )
    }

    pub(crate) fn ice(op: &'static str, service: &str, detail: impl std::fmt::Debug) -> Self {
        TransportError::Iceoryx {
            op,
            service: service.to_string(),
            detail: format!("{detail:?}"),
        }
    }
}
