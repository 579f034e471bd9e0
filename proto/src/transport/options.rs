//! `[transport]`: the tunables of the shared-memory transport, one section for every process.

use std::time::Duration;

use serde::{Deserialize, Serialize};

/// Transport settings. Every field has a default that suits the system on a 2-core machine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TransportOptions {
    /// How long a blocking `send` keeps trying before it gives up with
    /// [`TransportError::SendTimeout`](super::TransportError::SendTimeout): it covers both "no
    /// subscriber connected yet" (`Ok(0)`, retried) and back-pressure from a full subscriber
    /// buffer. Milliseconds.
    pub send_deadline_ms: u64,
    /// How often a port runs its maintenance (dead-node cleanup, scan for peers of another protocol
    /// version) while it is being used. Milliseconds.
    pub maintenance_interval_ms: u64,
    /// How long a blocking receive polls (yielding the core between polls) before it sleeps on the
    /// event listener. Microseconds. 0 never spins: receivers sleep until notified, which costs a
    /// wake-up (tens of microseconds) but no CPU. A few tens of microseconds buy sub-microsecond
    /// latency for request/reply traffic at the price of that much CPU per idle wait.
    pub receive_spin_us: u64,
}

impl Default for TransportOptions {
    fn default() -> Self {
        TransportOptions {
            send_deadline_ms: 5000,
            maintenance_interval_ms: 1000,
            receive_spin_us: 0,
        }
    }
}

impl TransportOptions {
    /// Range checks: no zero deadline or interval (a send that never waits fails at once, a
    /// maintenance interval of 0 runs it on every call), and spinning bounded by 10 ms.
    pub fn validate(&self) -> Result<(), hippo_config::ConfigError> {
        use hippo_config::check::at_least;
        at_least("transport.send_deadline_ms", self.send_deadline_ms, 1)?;
        at_least(
            "transport.maintenance_interval_ms",
            self.maintenance_interval_ms,
            1,
        )?;
        if self.receive_spin_us > 10_000 {
            return Err(hippo_config::ConfigError::invalid(
                "transport.receive_spin_us",
                self.receive_spin_us,
                "must be <= 10000 (10 ms of spinning per idle wait)",
            ));
        }
        Ok(())
    }

    pub fn send_deadline(&self) -> Duration {
        Duration::from_millis(self.send_deadline_ms)
    }
    pub fn maintenance_interval(&self) -> Duration {
        Duration::from_millis(self.maintenance_interval_ms.max(1))
    }
    pub fn receive_spin(&self) -> Duration {
        Duration::from_micros(self.receive_spin_us)
    }
}
