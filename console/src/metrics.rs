//! The console's Prometheus series (`hippo_console_*`).

use hippo_proto::metrics::register;
use prometheus::{IntCounter, IntCounterVec, IntGauge, Opts, Registry};

use crate::input::Refusal;

pub struct ConsoleMetrics {
    /// Browser messages and connections refused, by cause.
    pub refused: IntCounterVec,
    pub clients: IntGauge,
    /// (actor, env) pairs someone watches now.
    pub watched_envs: IntGauge,
    pub frames_received: IntCounter,
    pub frames_to_browsers: IntCounter,
    /// Commands sent to the actors, by kind.
    pub commands: IntCounterVec,
    /// Commands no actor took within the deadline (none running yet, or gone).
    pub commands_undelivered: IntCounter,
    /// A person took control of an env.
    pub takeovers: IntCounter,
}

impl ConsoleMetrics {
    pub fn register(r: &Registry) -> Result<ConsoleMetrics, prometheus::Error> {
        let refused = register(
            r,
            IntCounterVec::new(
                Opts::new(
                    "hippo_console_refused_total",
                    "Browser messages and connections refused, by cause",
                ),
                &["cause"],
            )?,
        )?;
        // Every cause is exported from the start (0), so a scrape can tell "none" from "absent".
        for c in Refusal::ALL {
            refused.with_label_values(&[c.cause()]);
        }
        for c in ["unauthorized", "too_many_clients"] {
            refused.with_label_values(&[c]);
        }
        let commands = register(
            r,
            IntCounterVec::new(
                Opts::new(
                    "hippo_console_commands_total",
                    "Commands sent to the actors, by kind",
                ),
                &["kind"],
            )?,
        )?;
        Ok(ConsoleMetrics {
            refused,
            commands,
            clients: register(
                r,
                IntGauge::new("hippo_console_clients", "Browsers connected")?,
            )?,
            watched_envs: register(
                r,
                IntGauge::new("hippo_console_watched_envs", "Envs someone watches")?,
            )?,
            frames_received: register(
                r,
                IntCounter::new(
                    "hippo_console_frames_received_total",
                    "Frames received from the actors",
                )?,
            )?,
            frames_to_browsers: register(
                r,
                IntCounter::new(
                    "hippo_console_frames_to_browsers_total",
                    "Frames sent to browsers",
                )?,
            )?,
            commands_undelivered: register(
                r,
                IntCounter::new(
                    "hippo_console_commands_undelivered_total",
                    "Commands no actor took within the deadline",
                )?,
            )?,
            takeovers: register(
                r,
                IntCounter::new(
                    "hippo_console_takeovers_total",
                    "Times a person took control of an env",
                )?,
            )?,
        })
    }

    pub fn refuse(&self, cause: &str) {
        self.refused.with_label_values(&[cause]).inc();
    }
}
