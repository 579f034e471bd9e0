//! Opening (or creating) a service pair: the pub-sub service that carries the data and its
//! companion event service that wakes the subscriber up.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{DegradationAction, DegradationCause, DegradationInfo};
use iceoryx2::prelude::ServiceName;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use super::context::Inner;
use super::naming;
use super::spec::ServiceSpec;
use super::{Ipc, TransportError};
use crate::wire::WeightsHeader;

/// The two iceoryx2 services of one [`ServiceSpec`].
pub(crate) struct Opened<
    P: std::fmt::Debug + ?Sized + iceoryx2::prelude::IceoryxSend,
    H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend,
> {
    pub(crate) data: publish_subscribe::PortFactory<Ipc, P, H>,
    pub(crate) event: event::PortFactory<Ipc>,
    /// Full service name, for errors and logs.
    pub(crate) name: String,
}

impl<P, H> Opened<P, H>
where
    P: std::fmt::Debug + ?Sized + iceoryx2::prelude::IceoryxSend + 'static,
    H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static,
{
    /// The event notifier a publisher wakes the subscribers with.
    pub(crate) fn notifier(&self) -> Result<Notifier<Ipc>, TransportError> {
        self.event
            .notifier_builder()
            .create()
            .map_err(|e| TransportError::ice("notifier create", &self.name, e))
    }

    /// The event listener a subscriber sleeps on.
    pub(crate) fn listener(&self) -> Result<Listener<Ipc>, TransportError> {
        self.event
            .listener_builder()
            .create()
            .map_err(|e| TransportError::ice("listener create", &self.name, e))
    }

    /// Creates a subscriber and drops it: the service's publishers retry the connections they
    /// are missing (see [`super::reconnect`]).
    pub(crate) fn announce_subscriber(&self) -> Result<(), String> {
        self.data
            .subscriber_builder()
            .create()
            .map(drop)
            .map_err(|e| format!("{e:?}"))
    }
}

impl<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static> Opened<T, ()> {
    /// A subscriber port of a typed service with the spec's buffer; `on_degradation` is its
    /// degradation handler ([`super::reconnect::Reconnect::handler`]).
    pub(crate) fn subscriber(
        &self,
        spec: &ServiceSpec,
        on_degradation: impl Fn(DegradationCause, &DegradationInfo) -> DegradationAction
        + Send
        + 'static,
    ) -> Result<Subscriber<Ipc, T, ()>, TransportError> {
        self.data
            .subscriber_builder()
            .buffer_size(spec.subscriber_buffer)
            .set_degradation_handler(on_degradation)
            .create()
            .map_err(|e| TransportError::ice("subscriber create", &self.name, e))
    }

    /// Creates a publisher and drops it: the service's subscribers retry the connections they
    /// are missing (see [`super::reconnect`]).
    pub(crate) fn announce_publisher(&self) -> Result<(), String> {
        self.data
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map(drop)
            .map_err(|e| format!("{e:?}"))
    }
}

impl Opened<[u8], WeightsHeader> {
    /// As [`Opened::announce_publisher`] of a typed service.
    pub(crate) fn announce_publisher(&self) -> Result<(), String> {
        self.data
            .publisher_builder()
            .initial_max_slice_len(1)
            .max_loaned_samples(1)
            .create()
            .map(drop)
            .map_err(|e| format!("{e:?}"))
    }
}

/// Applies a spec's limits to a pub-sub builder (typed and slice builders are distinct types).
macro_rules! with_limits {
    ($builder:expr, $spec:expr) => {
        $builder
            .max_publishers($spec.max_publishers)
            .max_subscribers($spec.max_subscribers)
            .max_nodes($spec.max_publishers + $spec.max_subscribers)
            .subscriber_max_buffer_size($spec.subscriber_buffer)
            .subscriber_max_borrowed_samples($spec.subscriber_max_borrowed)
            .history_size($spec.history)
            .enable_safe_overflow($spec.safe_overflow)
    };
}

fn service_name(text: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(text).map_err(|e| TransportError::ice("service name", text, e))
}

fn map_open_error(
    inner: &Inner,
    spec: &ServiceSpec,
    name: &str,
    e: PublishSubscribeOpenOrCreateError,
) -> TransportError {
    use PublishSubscribeOpenError as O;
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::IncompatibleTypes) => {
            inner.metrics.protocol_mismatch(spec.base);
            TransportError::Incompatible {
                service: name.to_string(),
                detail: "its payload type (name, size or alignment) differs from this binary's: \
                         a peer was built from another tree (was PROTOCOL_VERSION not bumped?)"
                    .into(),
            }
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(other) => {
            TransportError::Incompatible {
                service: name.to_string(),
                detail: format!("{other:?} (its limits differ from this binary's ServiceSpec)"),
            }
        }
        other => TransportError::ice("open_or_create", name, other),
    }
}

fn open_event(
    inner: &Inner,
    spec: &ServiceSpec,
) -> Result<event::PortFactory<Ipc>, TransportError> {
    let text = naming::event_name(spec.base, inner.name_protocol);
    inner
        .node
        .service_builder(&service_name(&text)?)
        .event()
        .max_notifiers(spec.max_publishers)
        .max_listeners(spec.max_subscribers)
        .max_nodes(spec.max_publishers + spec.max_subscribers)
        .open_or_create()
        .map_err(|e| TransportError::ice("event open_or_create", &text, e))
}

/// Opens the typed service of `spec` carrying `T`.
pub(crate) fn open_typed<T>(
    inner: &Inner,
    spec: &ServiceSpec,
) -> Result<Opened<T, ()>, TransportError>
where
    T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend,
{
    inner.refuse_foreign_versions(spec)?;
    let name = naming::service_name(spec.base, inner.name_protocol);
    let builder = inner
        .node
        .service_builder(&service_name(&name)?)
        .publish_subscribe::<T>();
    let data = with_limits!(builder, spec)
        .open_or_create()
        .map_err(|e| map_open_error(inner, spec, &name, e))?;
    let event = open_event(inner, spec)?;
    Ok(Opened { data, event, name })
}

/// Opens the weights service: a byte slice with a [`WeightsHeader`] user header.
pub(crate) fn open_weights(
    inner: &Inner,
    spec: &ServiceSpec,
) -> Result<Opened<[u8], WeightsHeader>, TransportError> {
    inner.refuse_foreign_versions(spec)?;
    let name = naming::service_name(spec.base, inner.name_protocol);
    let builder = inner
        .node
        .service_builder(&service_name(&name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<WeightsHeader>();
    let data = with_limits!(builder, spec)
        .open_or_create()
        .map_err(|e| map_open_error(inner, spec, &name, e))?;
    let event = open_event(inner, spec)?;
    Ok(Opened { data, event, name })
}
