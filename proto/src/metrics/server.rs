//! The `/metrics` HTTP server on its own small tokio runtime thread, so synchronous code (every
//! hippo process's main loop) can start it and forget it.

use std::net::SocketAddr;
use std::thread::JoinHandle;

use thiserror::Error;
use tokio::sync::oneshot;

#[derive(Debug, Error)]
pub enum MetricsError {
    #[error("cannot bind the metrics server to {addr}: {source}")]
    Bind {
        addr: String,
        source: std::io::Error,
    },
    #[error("cannot start the metrics server's runtime thread: {0}")]
    Runtime(std::io::Error),
}

/// A running metrics server; dropping it stops the server and joins its thread.
pub struct MetricsServer {
    addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl MetricsServer {
    /// Binds `host:port` (port 0 picks a free one; see [`MetricsServer::local_addr`]) and serves
    /// `registry` at `/metrics` until dropped. The bound address is logged.
    pub fn start(
        registry: prometheus::Registry,
        host: &str,
        port: u16,
    ) -> Result<Self, MetricsError> {
        let want = format!("{host}:{port}");
        let bind_err = |source| MetricsError::Bind {
            addr: want.clone(),
            source,
        };
        // Bind synchronously so the caller learns the port (and any error) before we return.
        let std_listener = std::net::TcpListener::bind(&want).map_err(bind_err)?;
        std_listener.set_nonblocking(true).map_err(bind_err)?;
        let addr = std_listener.local_addr().map_err(bind_err)?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()
            .map_err(MetricsError::Runtime)?;
        let (stop_tx, stop_rx) = oneshot::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("metrics-http".into())
            .spawn(move || runtime.block_on(serve(std_listener, registry, stop_rx)))
            .map_err(MetricsError::Runtime)?;
        tracing::info!("metrics at http://{addr}/metrics");
        Ok(MetricsServer {
            addr,
            stop: Some(stop_tx),
            thread: Some(thread),
        })
    }

    /// The address actually bound (the port is the free one picked when 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for MetricsServer {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

async fn serve(
    std_listener: std::net::TcpListener,
    registry: prometheus::Registry,
    mut stop: oneshot::Receiver<()>,
) {
    let listener = match tokio::net::TcpListener::from_std(std_listener) {
        Ok(l) => l,
        Err(e) => {
            tracing::error!("metrics server cannot register its socket: {e}");
            return;
        }
    };
    loop {
        tokio::select! {
            _ = &mut stop => return,
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => {
                    tokio::spawn(super::http::serve_connection(stream, registry.clone()));
                }
                Err(e) => {
                    // Out of file descriptors and the like: back off instead of spinning.
                    tracing::warn!("metrics accept failed: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                }
            },
        }
    }
}
