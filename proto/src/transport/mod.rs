//! The shared-memory transport: typed iceoryx2 publishers and subscribers for the system's
//! services, with the traps of iceoryx2 0.10 handled in one place.
//!
//! * **One node per process**: [`Transport::new`] joins a run; every resource name carries the
//!   run id (iceoryx2 `global.prefix` = `hippo.<run_id>.`), so runs and tests never meet.
//! * **Versioned names**: services are `hippo/v<PROTOCOL_VERSION>/<base>` and payload type names
//!   carry the version too. A port refuses to open with [`TransportError::ProtocolMismatch`]
//!   when a peer of the run uses another version's name, and a running port reports (log +
//!   `hippo_transport_protocol_mismatch_total`) a peer that shows up later.
//! * **No silent loss**: services that must not lose data (transitions, sample requests,
//!   batches, priorities) have safe overflow off and back-pressure; `Ok(0)` from iceoryx2
//!   (no subscriber connected yet) is retried. Both end at a deadline with
//!   [`TransportError::SendTimeout`], counted, so a dead consumer cannot hang a producer.
//! * **Blocking receive** sleeps on the event service's listener ([`Subscriber::receive`]);
//!   a [`Waiter`] waits on several receivers through one iceoryx2 WaitSet per loop. No
//!   polling loops, except while file descriptors are exhausted (counted, retried).
//! * **In-place writes**: [`Publisher::send_with`] hands out the loaned shared-memory slot;
//!   nothing large is ever built on the stack.
//! * **Untrusted input**: every received message is `validate()`d; refusals are typed
//!   ([`TransportError::Rejected`]) and counted in `hippo_rejected_total{service, cause}`.
//! * **Failed connections are retried**: iceoryx2 0.10 retries a connection only when the
//!   service's peers change, so a port whose connection failed announces a change itself
//!   (see `reconnect`), counted in `hippo_transport_reconnects_total`.
//! * **Dead nodes** (crashed processes) are cleaned up at node creation, periodically by every
//!   port, and whenever a send times out. Runs with no live process at all are swept machine-wide
//!   by [`sweep`] (the launcher does it at start and with `--cleanup`).
//! * **Private root**: iceoryx2's node and service files live in this user's own folder
//!   (`/tmp/hippo-<uid>/`, mode 0700, refused when someone else's or open to others), not in the
//!   shared, predictable `/tmp/iceoryx2`.
//! * **Request/reply between learner and replay** uses plain pub-sub on `sample_requests` and
//!   `batches` matched by `request_id`, not iceoryx2 request-response: one learner talks to
//!   one replay server, and pub-sub keeps one set of code paths (back-pressure, deadlines,
//!   validation, wake-ups) for every service.

mod backoff;
pub mod console;
mod context;
mod endpoint;
mod error;
mod fair;
mod leftovers;
mod message;
mod metrics;
mod naming;
mod options;
mod publisher;
mod reconnect;
mod root;
mod service;
pub mod spec;
mod subscriber;
mod sweep;
mod wait;
mod weights;

pub use context::Transport;
pub use endpoint::Port;
pub use error::TransportError;
pub use leftovers::{ALWAYS_KEPT_SUFFIX, all_files, cleanup_dead, leftovers, live_nodes};
pub use message::{Message, Pod, boxed_zeroed};
pub use metrics::{HEARTBEAT, TransportMetrics};
pub use naming::{event_name, parse_service_name, prefix, service_name};
pub use options::TransportOptions;
pub use publisher::{PortOptions, Publisher};
pub use root::{LEGACY_ROOT, ensure_private as ensure_private_dir, root_dir};
pub use spec::ServiceSpec;
pub use subscriber::{Received, Subscriber};
pub use sweep::{SweepReport, sweep};
pub use wait::{Waitable, Waiter};
pub use weights::{MAX_WEIGHTS_BYTES, Weights, WeightsPublisher, WeightsSubscriber};

/// The iceoryx2 service flavour: inter-process, ports are `Send + Sync`.
pub(crate) type Ipc = iceoryx2::service::ipc_threadsafe::Service;
