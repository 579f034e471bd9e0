//! [`Transport`]: one iceoryx2 node per process, the run's config, counters and maintenance.

use std::collections::HashSet;
use std::sync::Arc;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::prelude::{NodeBuilder, NodeName, SignalHandlingMode};

use super::metrics::TransportMetrics;
use super::naming;
use super::options::TransportOptions;
use super::spec::ServiceSpec;
use super::{Ipc, TransportError};
use crate::config::RunConfig;
use crate::wire::PROTOCOL_VERSION;

/// The process's handle to the run's shared-memory world. Create one per process (it owns the
/// iceoryx2 node) and make every port from it; it is cheap to clone and `Send + Sync`.
///
/// Creating it removes the resources of dead nodes of the same run (crashed processes), as does
/// every port's periodic maintenance. It installs the process's stop handling
/// ([`crate::stop::install`], if `main` has not already): after SIGINT/SIGTERM blocking calls
/// return [`TransportError::TerminationRequested`], and loops that do not block on the
/// transport should poll [`Transport::termination_requested`].
#[derive(Clone)]
pub struct Transport {
    pub(crate) inner: Arc<Inner>,
}

pub(crate) struct Inner {
    pub(crate) node: Node<Ipc>,
    pub(crate) run_id: String,
    pub(crate) options: TransportOptions,
    pub(crate) metrics: TransportMetrics,
    /// Protocol version written into service names: [`PROTOCOL_VERSION`] except in tests that
    /// impersonate a peer of another version.
    pub(crate) name_protocol: u32,
}

impl Transport {
    /// Joins run `run.run_id` as node `node_name` (shown by iceoryx2's tools; need not be unique).
    pub fn new(
        run: &RunConfig,
        node_name: &str,
        options: TransportOptions,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        Self::with_name_protocol(run, node_name, options, metrics, PROTOCOL_VERSION)
    }

    /// Like [`Transport::new`] but opens services under protocol version `name_protocol`:
    /// only for tests that play a peer of another version.
    #[doc(hidden)]
    pub fn with_name_protocol(
        run: &RunConfig,
        node_name: &str,
        options: TransportOptions,
        metrics: TransportMetrics,
        name_protocol: u32,
    ) -> Result<Self, TransportError> {
        init_logging_bridge();
        crate::stop::install().map_err(|e| TransportError::Signals(e.to_string()))?;
        let config = naming::iceoryx_config(run)?;
        let name =
            NodeName::new(node_name).map_err(|e| TransportError::ice("node name", node_name, e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            // The stop flag is ours (`crate::stop`); iceoryx2's would lose a SIGTERM to a
            // later SIGCONT.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| TransportError::ice("node create", node_name, e))?;
        let inner = Inner {
            node,
            run_id: run.run_id.clone(),
            options,
            metrics,
            name_protocol,
        };
        // Node creation already cleaned what it could; this also counts it.
        inner.cleanup_dead_nodes();
        Ok(Transport {
            inner: Arc::new(inner),
        })
    }

    pub fn run_id(&self) -> &str {
        &self.inner.run_id
    }

    pub fn options(&self) -> &TransportOptions {
        &self.inner.options
    }

    pub fn metrics(&self) -> &TransportMetrics {
        &self.inner.metrics
    }

    /// True once SIGINT or SIGTERM arrived (stays true): [`crate::stop::requested`].
    pub fn termination_requested(&self) -> bool {
        self.inner.termination_requested()
    }

    /// Removes the resources of dead nodes of this run now; returns how many were cleaned.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.inner.cleanup_dead_nodes()
    }
}

impl Inner {
    pub(crate) fn termination_requested(&self) -> bool {
        // Every loop of every process polls this flag: each poll is a turn of a live loop.
        self.metrics.beat();
        crate::stop::requested()
    }

    pub(crate) fn cleanup_dead_nodes(&self) -> u64 {
        let state = self.node.try_cleanup_dead_nodes();
        if state.cleanups > 0 {
            self.metrics.dead_nodes_cleaned(state.cleanups);
            tracing::info!(run = %self.run_id, "removed resources of {} dead node(s)", state.cleanups);
        }
        if state.failed_cleanups > 0 {
            tracing::debug!(run = %self.run_id, "{} dead node(s) could not be cleaned yet", state.failed_cleanups);
        }
        state.cleanups
    }

    /// Fails with [`TransportError::ProtocolMismatch`] if a peer of this run opened a service of
    /// kind `spec` under another protocol version.
    pub(crate) fn refuse_foreign_versions(&self, spec: &ServiceSpec) -> Result<(), TransportError> {
        let foreign = naming::foreign_versions(self.node.config(), spec.base, self.name_protocol)?
            .into_iter()
            .next();
        match foreign {
            Some(theirs) => {
                self.metrics.protocol_mismatch(spec.base);
                Err(TransportError::ProtocolMismatch {
                    service: spec.base.to_string(),
                    ours: self.name_protocol,
                    theirs,
                })
            }
            None => Ok(()),
        }
    }
}

/// Periodic work of one port: dead-node cleanup and the scan for peers of other versions.
pub(crate) struct Maintenance {
    spec: &'static ServiceSpec,
    interval: Duration,
    next: Instant,
    reported: HashSet<u32>,
    calls: u32,
}

/// Hot paths look at the clock only every this many calls (a clock read is a noticeable part
/// of a sub-microsecond send or receive).
const TICKS_PER_CLOCK_READ: u32 = 32;

impl Maintenance {
    pub(crate) fn new(spec: &'static ServiceSpec, inner: &Inner) -> Self {
        let interval = inner.options.maintenance_interval();
        Maintenance {
            spec,
            interval,
            next: Instant::now() + interval,
            reported: HashSet::new(),
            calls: 0,
        }
    }

    /// Called on every send / receive: runs the maintenance when due, reading the clock only
    /// every few calls. Idle waits call [`Maintenance::run_if_due`] instead.
    pub(crate) fn tick(&mut self, inner: &Inner) {
        self.calls = self.calls.wrapping_add(1);
        if self.calls.is_multiple_of(TICKS_PER_CLOCK_READ) {
            self.run_if_due(inner);
        }
    }

    pub(crate) fn run_if_due(&mut self, inner: &Inner) {
        if Instant::now() >= self.next {
            self.run(inner);
        }
    }

    pub(crate) fn run(&mut self, inner: &Inner) {
        self.next = Instant::now() + self.interval;
        // Ports in use run this about once per interval, also while their caller waits.
        inner.metrics.beat();
        inner.cleanup_dead_nodes();
        match naming::foreign_versions(inner.node.config(), self.spec.base, inner.name_protocol) {
            Ok(versions) => {
                for v in versions {
                    if self.reported.insert(v) {
                        inner.metrics.protocol_mismatch(self.spec.base);
                        tracing::error!(
                            "{}",
                            TransportError::ProtocolMismatch {
                                service: self.spec.base.into(),
                                ours: inner.name_protocol,
                                theirs: v
                            }
                        );
                    }
                }
            }
            Err(e) => tracing::debug!("service scan failed: {e}"),
        }
    }
}

/// iceoryx2 prints its own log lines to stderr; keep only its warnings and errors (it warns
/// about a missing config file, which we never read: the config is built in code).
fn init_logging_bridge() {
    static ONCE: OnceLock<()> = OnceLock::new();
    ONCE.get_or_init(|| {
        iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error)
    });
}
