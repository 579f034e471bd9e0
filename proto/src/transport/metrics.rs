//! The transport's counters, registered in the process's Prometheus registry.

use prometheus::{IntCounter, IntCounterVec, Opts, Registry};

/// The liveness counter's name (`hippo-launch`'s supervision watches it).
pub const HEARTBEAT: &str = "hippo_transport_heartbeat_total";

/// Counters of every port of a process. Cheap to clone (handles to the same counters).
#[derive(Clone)]
pub struct TransportMetrics {
    sent: IntCounterVec,
    delivered: IntCounterVec,
    send_timeouts: IntCounterVec,
    send_retries: IntCounterVec,
    rejected: IntCounterVec,
    dead_nodes_cleaned: IntCounter,
    protocol_mismatch: IntCounterVec,
    receive_deferred: IntCounterVec,
    heartbeat: IntCounter,
    exhausted: IntCounterVec,
    reconnects: IntCounterVec,
}

impl TransportMetrics {
    /// Creates the counters and registers them in `registry` (once per registry).
    pub fn register(registry: &Registry) -> Result<Self, prometheus::Error> {
        let m = Self::unregistered()?;
        registry.register(Box::new(m.sent.clone()))?;
        registry.register(Box::new(m.delivered.clone()))?;
        registry.register(Box::new(m.send_timeouts.clone()))?;
        registry.register(Box::new(m.send_retries.clone()))?;
        registry.register(Box::new(m.rejected.clone()))?;
        registry.register(Box::new(m.dead_nodes_cleaned.clone()))?;
        registry.register(Box::new(m.protocol_mismatch.clone()))?;
        registry.register(Box::new(m.receive_deferred.clone()))?;
        registry.register(Box::new(m.heartbeat.clone()))?;
        registry.register(Box::new(m.exhausted.clone()))?;
        registry.register(Box::new(m.reconnects.clone()))?;
        Ok(m)
    }

    /// Counters that live in no registry (tools and tests that serve no metrics).
    pub fn unregistered() -> Result<Self, prometheus::Error> {
        let vec = |name: &str, help: &str, labels: &[&str]| {
            IntCounterVec::new(Opts::new(name, help), labels)
        };
        Ok(TransportMetrics {
            sent: vec(
                "hippo_transport_sent_total",
                "Messages a publisher of this process delivered to at least one subscriber.",
                &["service"],
            )?,
            delivered: vec(
                "hippo_transport_delivered_total",
                "Messages a subscriber of this process received and accepted (validated).",
                &["service"],
            )?,
            send_timeouts: vec(
                "hippo_transport_send_timeouts_total",
                "Sends that gave up at the deadline (why: no_subscriber or backpressure).",
                &["service", "why"],
            )?,
            send_retries: vec(
                "hippo_transport_send_retries_total",
                "Sends retried because iceoryx2 reported no recipient (Ok(0)).",
                &["service"],
            )?,
            rejected: vec(
                "hippo_rejected_total",
                "Received messages dropped because validate() refused them, by cause.",
                &["service", "cause"],
            )?,
            dead_nodes_cleaned: IntCounter::new(
                "hippo_transport_dead_nodes_cleaned_total",
                "Resources of dead iceoryx2 nodes (crashed processes) this process removed.",
            )?,
            protocol_mismatch: vec(
                "hippo_transport_protocol_mismatch_total",
                "Peers of this run found speaking another protocol version.",
                &["service"],
            )?,
            receive_deferred: vec(
                "hippo_transport_receive_deferred_total",
                "Receives put off because this process held its borrow limit of samples \
                 (iceoryx2's ExceedsMaxBorrows); the next call takes them.",
                &["service"],
            )?,
            heartbeat: IntCounter::new(
                HEARTBEAT,
                "Turns of this process's loops seen by the transport (stop-flag checks and port \
                 maintenance rounds); a process whose count stands still is stalled.",
            )?,
            exhausted: vec(
                "hippo_transport_resource_exhausted_total",
                "Operations that failed for lack of a resource (file descriptors, WaitSet \
                 capacity) and were retried after a pause instead of ending the loop, by op.",
                &["op"],
            )?,
            reconnects: vec(
                "hippo_transport_reconnects_total",
                "Times a port of this process announced a new peer on its service after a \
                 connection failed, so that iceoryx2 retries the connection.",
                &["service"],
            )?,
        })
    }

    pub(crate) fn sent(&self, service: &str) -> IntCounter {
        self.sent.with_label_values(&[service])
    }
    pub(crate) fn delivered(&self, service: &str) -> IntCounter {
        self.delivered.with_label_values(&[service])
    }
    pub(crate) fn retries(&self, service: &str) -> IntCounter {
        self.send_retries.with_label_values(&[service])
    }
    pub(crate) fn timeout(&self, service: &str, why: &str) {
        self.send_timeouts.with_label_values(&[service, why]).inc();
    }
    pub(crate) fn reject(&self, service: &str, cause: &str) {
        self.rejected.with_label_values(&[service, cause]).inc();
    }
    pub(crate) fn dead_nodes_cleaned(&self, n: u64) {
        self.dead_nodes_cleaned.inc_by(n);
    }
    pub(crate) fn receive_deferred(&self, service: &str) {
        self.receive_deferred.with_label_values(&[service]).inc();
    }
    pub(crate) fn beat(&self) {
        self.heartbeat.inc();
    }
    pub(crate) fn exhausted(&self, op: &str) {
        self.exhausted.with_label_values(&[op]).inc();
    }
    pub(crate) fn reconnect(&self, service: &str) {
        self.reconnects.with_label_values(&[service]).inc();
    }
    pub(crate) fn protocol_mismatch(&self, service: &str) {
        self.protocol_mismatch.with_label_values(&[service]).inc();
    }

    /// Current value of `hippo_rejected_total{service, cause}` (for tests and reports).
    pub fn rejected_count(&self, service: &str, cause: &str) -> u64 {
        self.rejected.with_label_values(&[service, cause]).get()
    }
    /// Current value of `hippo_transport_send_timeouts_total{service}` summed over causes.
    pub fn timeout_count(&self, service: &str) -> u64 {
        ["no_subscriber", "backpressure"]
            .iter()
            .map(|why| self.send_timeouts.with_label_values(&[service, why]).get())
            .sum()
    }
    /// Current value of `hippo_transport_resource_exhausted_total{op}`.
    pub fn exhausted_count(&self, op: &str) -> u64 {
        self.exhausted.with_label_values(&[op]).get()
    }
    /// Current value of `hippo_transport_reconnects_total{service}`.
    pub fn reconnect_count(&self, service: &str) -> u64 {
        self.reconnects.with_label_values(&[service]).get()
    }
    /// Current value of `hippo_transport_receive_deferred_total{service}`.
    pub fn deferred_count(&self, service: &str) -> u64 {
        self.receive_deferred.with_label_values(&[service]).get()
    }
    /// Current value of `hippo_transport_sent_total{service}`.
    pub fn sent_count(&self, service: &str) -> u64 {
        self.sent(service).get()
    }
    /// Current value of `hippo_transport_heartbeat_total`.
    pub fn heartbeat_count(&self) -> u64 {
        self.heartbeat.get()
    }
    /// Current value of `hippo_transport_delivered_total{service}`.
    pub fn delivered_count(&self, service: &str) -> u64 {
        self.delivered(service).get()
    }
}
