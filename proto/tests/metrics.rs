//! The `/metrics` server: binds a free port, serves the registry, refuses other paths.

use std::io::{Read, Write};

use hippo_proto::metrics::MetricsServer;
use hippo_proto::transport::TransportMetrics;

fn get(addr: std::net::SocketAddr, path: &str) -> String {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}

#[test]
fn serves_the_registry_on_a_free_port_and_stops_on_drop() {
    let registry = prometheus::Registry::new();
    let _m = TransportMetrics::register(&registry).unwrap();
    let c = prometheus::IntCounter::new("hippo_test_things_total", "Things.").unwrap();
    registry.register(Box::new(c.clone())).unwrap();
    c.inc_by(3);
    let server = MetricsServer::start(registry.clone(), "127.0.0.1", 0).unwrap();
    let addr = server.local_addr();
    assert!(addr.ip().is_loopback());
    assert_ne!(addr.port(), 0);
    let page = get(addr, "/metrics");
    assert!(page.starts_with("HTTP/1.1 200 OK\r\n"), "{page}");
    assert!(
        page.contains("Content-Type: text/plain; version=0.0.4"),
        "{page}"
    );
    assert!(
        page.contains("# TYPE hippo_test_things_total counter\nhippo_test_things_total 3\n"),
        "{page}"
    );
    assert!(get(addr, "/other").starts_with("HTTP/1.1 404"));
    // Registering the transport counters twice in one registry is refused, not silently merged.
    assert!(TransportMetrics::register(&registry).is_err());
    drop(server);
    assert!(
        std::net::TcpStream::connect(addr).is_err(),
        "server still listening after drop"
    );
}

#[test]
fn a_taken_port_is_a_clear_error() {
    let holder = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = holder.local_addr().unwrap().port();
    let err = MetricsServer::start(prometheus::Registry::new(), "127.0.0.1", port)
        .err()
        .expect("must fail");
    assert!(err.to_string().contains(&port.to_string()), "{err}");
}
