//! The one logging set-up of every binary.

use std::io::IsTerminal;

use tracing_subscriber::EnvFilter;

/// Logs go to stderr, because stdout carries each binary's results (its last line is one JSON
/// object); ANSI colours only when stderr is a terminal, so the launcher's `runs/*/*.log` files
/// hold plain text. `RUST_LOG` overrides `default_filter` (e.g. "info"). A second call is a no-op.
pub fn init_logging(default_filter: &str) {
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_filter));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}
