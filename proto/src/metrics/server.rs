//! The `/metrics` HTTP server (hyper, HTTP/1.1) on its own small tokio runtime thread, so
//! synchronous code (every hippo process's main loop) can start it and forget it.
//!
//! A scraper is a peer we do not control, so the server bounds what one can hold: at most
//! [`MAX_CONNECTIONS`] connections are open at once (the rest wait in the kernel's accept
//! queue, costing this process no file descriptor), and each connection lives at most
//! [`CONNECTION_DEADLINE`], headers included.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use bytes::Bytes;
use http_body_util::Full;
use hyper::body::Incoming;
use hyper::header::{CONTENT_TYPE, HeaderValue};
use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use thiserror::Error;
use tokio::sync::{Semaphore, oneshot};

/// Connections served at once. A Prometheus server holds one per target; the launcher and a
/// person with `curl` add a few.
pub const MAX_CONNECTIONS: usize = 32;

/// The longest one connection may live, from accept to close. A scrape takes milliseconds; a
/// peer that sends nothing or reads nothing is dropped when this passes.
pub const CONNECTION_DEADLINE: Duration = Duration::from_secs(10);

/// The content type of Prometheus text format 0.0.4.
const PROMETHEUS_TEXT: &str = "text/plain; version=0.0.4; charset=utf-8";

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
    slots: Arc<Semaphore>,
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
        let slots = Arc::new(Semaphore::new(MAX_CONNECTIONS));
        let (stop_tx, stop_rx) = oneshot::channel::<()>();
        let serving = slots.clone();
        let accept_failures = prometheus::IntCounter::new(
            "hippo_metrics_accept_failures_total",
            "Connections to /metrics that could not be accepted (out of file descriptors, \
             typically); each is retried after a pause.",
        )
        .map_err(|e| MetricsError::Runtime(std::io::Error::other(e)))?;
        // A second server on the same registry shares the first one's counter.
        if let Err(e) = registry.register(Box::new(accept_failures.clone())) {
            tracing::debug!("accept failure counter: {e}");
        }
        let thread = std::thread::Builder::new()
            .name("metrics-http".into())
            .spawn(move || {
                runtime.block_on(serve(
                    std_listener,
                    registry,
                    serving,
                    accept_failures,
                    stop_rx,
                ))
            })
            .map_err(MetricsError::Runtime)?;
        tracing::info!("metrics at http://{addr}/metrics");
        Ok(MetricsServer {
            addr,
            slots,
            stop: Some(stop_tx),
            thread: Some(thread),
        })
    }

    /// The address actually bound (the port is the free one picked when 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Connections open now (at most [`MAX_CONNECTIONS`]).
    pub fn open_connections(&self) -> usize {
        MAX_CONNECTIONS - self.slots.available_permits()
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
    slots: Arc<Semaphore>,
    accept_failures: prometheus::IntCounter,
    mut stop: oneshot::Receiver<()>,
) {
    // Failed accepts in a row: only the first of a series and then ever more rarely are logged.
    let mut failures_in_a_row = 0u64;
    let listener = match tokio::net::TcpListener::from_std(std_listener) {
        Ok(l) => l,
        Err(e) => {
            tracing::error!("metrics server cannot register its socket: {e}");
            return;
        }
    };
    loop {
        // Take a slot before accepting: while all are held, new peers wait in the kernel's
        // queue instead of costing us a descriptor each.
        let slot = tokio::select! {
            _ = &mut stop => return,
            slot = slots.clone().acquire_owned() => match slot {
                Ok(s) => s,
                Err(_) => return, // closed: never, we own the semaphore
            },
        };
        let accepted = tokio::select! {
            _ = &mut stop => return,
            accepted = listener.accept() => accepted,
        };
        match accepted {
            Ok((stream, _)) => {
                failures_in_a_row = 0;
                let registry = registry.clone();
                tokio::spawn(async move {
                    let service = service_fn(move |req| answer(req, registry.clone()));
                    let conn = http1::Builder::new()
                        .timer(TokioTimer::new())
                        .header_read_timeout(CONNECTION_DEADLINE)
                        .keep_alive(false)
                        .serve_connection(TokioIo::new(stream), service);
                    match tokio::time::timeout(CONNECTION_DEADLINE, conn).await {
                        Ok(Ok(())) => {}
                        Ok(Err(e)) => tracing::debug!("metrics connection: {e}"),
                        Err(_) => tracing::debug!("metrics connection dropped at its deadline"),
                    }
                    drop(slot);
                });
            }
            Err(e) => {
                // Out of file descriptors and the like: back off instead of spinning.
                accept_failures.inc();
                failures_in_a_row += 1;
                if failures_in_a_row.is_power_of_two() {
                    tracing::warn!("metrics accept failed: {e} ({failures_in_a_row} in a row)");
                }
                drop(slot);
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// `GET`/`HEAD /metrics` gets the registry; other paths 404, other methods 405. hyper leaves
/// the body out of a `HEAD` answer and keeps its length.
async fn answer(
    req: Request<Incoming>,
    registry: prometheus::Registry,
) -> Result<Response<Full<Bytes>>, Infallible> {
    let readable = matches!(*req.method(), Method::GET | Method::HEAD);
    let (status, content_type, body) = match (readable, req.uri().path()) {
        (true, "/metrics") => (StatusCode::OK, PROMETHEUS_TEXT, super::encode(&registry)),
        (true, _) => (
            StatusCode::NOT_FOUND,
            "text/plain; charset=utf-8",
            "try /metrics\n".into(),
        ),
        (false, _) => (
            StatusCode::METHOD_NOT_ALLOWED,
            "text/plain; charset=utf-8",
            "only GET and HEAD\n".into(),
        ),
    };
    let mut response = Response::new(Full::new(Bytes::from(body)));
    *response.status_mut() = status;
    response
        .headers_mut()
        .insert(CONTENT_TYPE, HeaderValue::from_static(content_type));
    Ok(response)
}
