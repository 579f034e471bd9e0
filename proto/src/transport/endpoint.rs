//! What every port of this tree holds beside its iceoryx2 port: the opened services, the
//! transport it belongs to, its maintenance schedule and its traffic counter. Publishers and
//! subscribers of every service are set up through [`Endpoint::open`], so that part is written
//! once.

use std::sync::Arc;

use iceoryx2::prelude::{IceoryxSend, ZeroCopySend};
use prometheus::IntCounter;

use super::context::{Inner, Maintenance};
use super::message::Message;
use super::publisher::{PortOptions, Publisher};
use super::reconnect::Reconnect;
use super::service::Opened;
use super::spec::ServiceSpec;
use super::subscriber::Subscriber;
use super::{Transport, TransportError};

/// Which way a port's messages go: it picks the port's counter.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Side {
    /// Counted in `hippo_sent_total`.
    Send,
    /// Counted in `hippo_delivered_total`.
    Receive,
}

pub(crate) struct Endpoint<
    P: std::fmt::Debug + ?Sized + IceoryxSend,
    H: std::fmt::Debug + ZeroCopySend,
> {
    pub(crate) opened: Opened<P, H>,
    pub(crate) inner: Arc<Inner>,
    maintenance: Maintenance,
    /// Messages sent or delivered, as [`Side`] says.
    pub(crate) counted: IntCounter,
    /// Connections iceoryx2 failed to make, and their retry (see [`super::reconnect`]).
    pub(crate) reconnect: Reconnect,
}

impl<P, H> Endpoint<P, H>
where
    P: std::fmt::Debug + ?Sized + IceoryxSend,
    H: std::fmt::Debug + ZeroCopySend,
{
    /// Opens `spec`'s services with `open` (typed or slice services differ) on `t`'s node.
    pub(crate) fn open(
        t: &Transport,
        spec: &'static ServiceSpec,
        side: Side,
        open: impl FnOnce(&Inner, &ServiceSpec) -> Result<Opened<P, H>, TransportError>,
    ) -> Result<Self, TransportError> {
        let inner = t.inner.clone();
        let opened = open(&inner, spec)?;
        let maintenance = Maintenance::new(spec, &inner);
        let counted = match side {
            Side::Send => inner.metrics.sent(spec.base),
            Side::Receive => inner.metrics.delivered(spec.base),
        };
        let reconnect = Reconnect::new(&inner.metrics, spec.base, &opened.name);
        Ok(Endpoint {
            opened,
            inner,
            maintenance,
            counted,
            reconnect,
        })
    }

    /// The full service name (`hippo/v1/transitions`), for errors and logs.
    pub(crate) fn name(&self) -> &str {
        &self.opened.name
    }

    /// See [`Maintenance::tick`]: on every send or receive.
    pub(crate) fn tick(&mut self) {
        self.maintenance.tick(&self.inner);
    }

    /// See [`Maintenance::run_if_due`]: in idle waits.
    pub(crate) fn run_if_due(&mut self) {
        self.maintenance.run_if_due(&self.inner);
    }

    /// Runs the maintenance now (a send timed out: a consumer may have died).
    pub(crate) fn run_maintenance(&mut self) {
        self.maintenance.run(&self.inner);
    }

    pub(crate) fn termination_requested(&self) -> bool {
        self.inner.termination_requested()
    }
}

/// A port that opens on any service: a [`Publisher`] or a [`Subscriber`] of a [`Message`]
/// (see [`Transport::port`]).
pub trait Port: Sized {
    /// Opens the port on `spec`'s services.
    fn open(t: &Transport, spec: Spec, options: &PortOptions) -> Result<Self, TransportError>;
}

/// Service specs are static tables ([`super::spec`]).
pub(crate) type Spec = &'static ServiceSpec;

impl Transport {
    /// A publisher of `T` on its home service ([`Message::SERVICE`]).
    pub fn publisher<T: Message>(&self) -> Result<Publisher<T>, TransportError> {
        self.port(T::SERVICE, &PortOptions::default())
    }

    /// A subscriber of `T` on its home service ([`Message::SERVICE`]).
    pub fn subscriber<T: Message>(&self) -> Result<Subscriber<T>, TransportError> {
        self.port(T::SERVICE, &PortOptions::default())
    }

    /// A [`Publisher`] or a [`Subscriber`] on `spec`, with per-port options:
    /// `transport.port::<Publisher<Chunk>>(&spec::TRANSITIONS, &options)`.
    pub fn port<P: Port>(&self, spec: Spec, options: &PortOptions) -> Result<P, TransportError> {
        P::open(self, spec, options)
    }
}
