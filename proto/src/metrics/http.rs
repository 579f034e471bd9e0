//! A minimal HTTP/1.1 responder: enough for a Prometheus scraper and `curl`, nothing more.
//! One request per connection (`Connection: close`); anything unexpected gets a 4xx.

use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Largest request head we read; scrapers send a few hundred bytes.
const MAX_HEAD_BYTES: usize = 8 * 1024;
/// A client that sends nothing for this long is dropped (a stuck peer must not pin a task).
const READ_TIMEOUT: Duration = Duration::from_secs(5);

/// The parts of a request line we route on.
#[derive(Debug, PartialEq, Eq)]
pub(crate) struct RequestLine<'a> {
    pub method: &'a str,
    pub path: &'a str,
}

/// Parses `METHOD SP target SP HTTP/1.x`; the query string is dropped from the path.
pub(crate) fn parse_request_line(head: &str) -> Option<RequestLine<'_>> {
    let line = head.split("\r\n").next()?;
    let mut parts = line.split(' ');
    let method = parts.next()?;
    let target = parts.next()?;
    let version = parts.next()?;
    if parts.next().is_some() || !version.starts_with("HTTP/1.") || method.is_empty() {
        return None;
    }
    let path = target.split('?').next().unwrap_or(target);
    Some(RequestLine { method, path })
}

/// Status line, content type and body for a request head.
pub(crate) fn route(head: &str, metrics: impl FnOnce() -> String) -> (&'static str, String, bool) {
    match parse_request_line(head) {
        None => ("400 Bad Request", "bad request\n".into(), true),
        Some(RequestLine { method, path }) => {
            let head_only = method == "HEAD";
            if method != "GET" && !head_only {
                ("405 Method Not Allowed", "only GET\n".into(), true)
            } else if path == "/metrics" {
                ("200 OK", metrics(), !head_only)
            } else {
                ("404 Not Found", "try /metrics\n".into(), !head_only)
            }
        }
    }
}

/// Serves one connection.
pub(crate) async fn serve_connection(mut stream: TcpStream, registry: prometheus::Registry) {
    let mut buf = Vec::with_capacity(1024);
    let read = tokio::time::timeout(READ_TIMEOUT, async {
        let mut chunk = [0u8; 1024];
        loop {
            let n = stream.read(&mut chunk).await?;
            if n == 0 {
                return Ok::<bool, std::io::Error>(false);
            }
            buf.extend_from_slice(&chunk[..n]);
            if buf.windows(4).any(|w| w == b"\r\n\r\n") {
                return Ok(true);
            }
            if buf.len() > MAX_HEAD_BYTES {
                return Ok(true);
            }
        }
    })
    .await;
    if !matches!(read, Ok(Ok(true))) {
        return;
    }
    let head = String::from_utf8_lossy(&buf);
    let (status, body, send_body) = route(&head, || super::encode(&registry));
    let content_type = if status.starts_with("200") {
        "text/plain; version=0.0.4; charset=utf-8"
    } else {
        "text/plain; charset=utf-8"
    };
    let header = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    let write = async {
        stream.write_all(header.as_bytes()).await?;
        if send_body {
            stream.write_all(body.as_bytes()).await?;
        }
        stream.shutdown().await
    };
    if let Err(e) = tokio::time::timeout(READ_TIMEOUT, write)
        .await
        .unwrap_or(Ok(()))
    {
        tracing::debug!("metrics client went away: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_lines() {
        assert_eq!(
            parse_request_line("GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n"),
            Some(RequestLine {
                method: "GET",
                path: "/metrics"
            })
        );
        assert_eq!(
            parse_request_line("GET /metrics?x=1 HTTP/1.0\r\n\r\n").map(|r| r.path),
            Some("/metrics")
        );
        assert_eq!(parse_request_line("GET /metrics\r\n\r\n"), None);
        assert_eq!(parse_request_line("garbage"), None);
    }

    #[test]
    fn routing() {
        let m = || "m 1\n".to_string();
        assert_eq!(
            route("GET /metrics HTTP/1.1\r\n\r\n", m),
            ("200 OK", "m 1\n".into(), true)
        );
        assert_eq!(route("GET / HTTP/1.1\r\n\r\n", m).0, "404 Not Found");
        assert_eq!(
            route("POST /metrics HTTP/1.1\r\n\r\n", m).0,
            "405 Method Not Allowed"
        );
        assert!(!route("HEAD /metrics HTTP/1.1\r\n\r\n", m).2);
        assert_eq!(route("\r\n\r\n", m).0, "400 Bad Request");
    }
}
