//! Per-process Prometheus metrics: one [`prometheus::Registry`] per process, served as text
//! format at `http://<host>:<port>/metrics` by [`MetricsServer`].

mod server;

pub use server::{CONNECTION_DEADLINE, MAX_CONNECTIONS, MetricsError, MetricsServer};

/// Registers `metric` in `registry` and hands it back: the one registration helper of every
/// process's metrics. Fails only on an invalid or duplicate name (a programming error, which
/// each crate's metrics test catches).
pub fn register<T: prometheus::core::Collector + Clone + 'static>(
    registry: &prometheus::Registry,
    metric: T,
) -> prometheus::Result<T> {
    registry.register(Box::new(metric.clone()))?;
    Ok(metric)
}

/// The registry's metrics in Prometheus text format 0.0.4.
pub fn encode(registry: &prometheus::Registry) -> String {
    let mut out = String::new();
    // Encoding only fails on metric families that cannot be produced by the prometheus
    // crate's own collectors; an empty page is the honest answer then.
    if let Err(e) = prometheus::TextEncoder::new().encode_utf8(&registry.gather(), &mut out) {
        tracing::warn!("metrics encoding failed: {e}");
    }
    out
}
