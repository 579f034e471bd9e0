//! hippo-console: the live console. A person watches any actor's env in a browser (RGB, depth,
//! target, the trajectory on the centre line, the episode's figures) and takes over with the
//! paper's keys.
//!
//! Architecture invariant: this crate never names iceoryx2; it talks to the actors only through
//! `hippo-proto`'s console services (`transport::console`). [`run`] is the whole console: the
//! transport thread (`bridge`) and the web server (`web`, axum with one WebSocket per browser)
//! over the state they share (`shared`). What a browser may send is parsed strictly (`input`);
//! the keys become actions in `keys`.

mod bridge;
mod input;
mod keys;
mod metrics;
mod shared;
mod web;

use std::net::SocketAddr;
use std::sync::Arc;

use hippo_proto::config::ConsoleConfig;
use hippo_proto::transport::{Transport, TransportError};

pub use input::{Input, Refusal, parse as parse_input};
pub use keys::{Arrow, Keys, Ramp};
pub use metrics::ConsoleMetrics;

#[derive(Debug, thiserror::Error)]
pub enum ConsoleError {
    #[error("binding {addr}: {source}")]
    Bind {
        addr: String,
        source: std::io::Error,
    },
    #[error("transport: {0}")]
    Transport(#[from] TransportError),
    #[error("runtime: {0}")]
    Runtime(std::io::Error),
}

/// Serves the page on `cfg.bind:cfg.port` until the stop flag is set; `on_bound` gets the
/// address actually bound (port 0 picks one) before the first browser can connect.
pub fn run(
    cfg: ConsoleConfig,
    transport: &Transport,
    metrics: ConsoleMetrics,
    on_bound: impl FnOnce(SocketAddr),
) -> Result<(), ConsoleError> {
    let (tx, rx) = std::sync::mpsc::channel();
    let addr = format!("{}:{}", cfg.bind, cfg.port);
    let shared = Arc::new(shared::Shared::new(cfg, metrics, tx));
    // Two threads: the browsers' tasks are small; the transport has its own thread.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(ConsoleError::Runtime)?;
    let listener = rt
        .block_on(tokio::net::TcpListener::bind(&addr))
        .map_err(|source| ConsoleError::Bind {
            addr: addr.clone(),
            source,
        })?;
    let bound = listener.local_addr().map_err(|source| ConsoleError::Bind {
        addr: addr.clone(),
        source,
    })?;
    on_bound(bound);
    let app = web::router(shared.clone());
    let server = rt.spawn(async move { axum::serve(listener, app).await });
    let bridged = bridge::run(transport, shared, rx);
    server.abort();
    rt.shutdown_timeout(std::time::Duration::from_secs(1));
    bridged?;
    Ok(())
}
