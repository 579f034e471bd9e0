//! The `/metrics` server: binds a free port, serves the registry, refuses other paths and
//! methods, bounds its connections and drops a peer that sends nothing.

use std::io::Read;
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use hippo_proto::metrics::{CONNECTION_DEADLINE, MAX_CONNECTIONS, MetricsServer};
use hippo_proto::transport::TransportMetrics;

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(60)))
        .build()
        .into()
}

/// Status, content type and body of `method path`.
fn ask(addr: SocketAddr, method: &str, path: &str) -> (u16, String, String) {
    let url = format!("http://{addr}{path}");
    let agent = agent();
    let mut resp = match method {
        "GET" => agent.get(&url).call(),
        "HEAD" => agent.head(&url).call(),
        "POST" => agent.post(&url).send_empty(),
        other => panic!("no {other} here"),
    }
    .unwrap();
    let content_type = resp
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or_default()
        .to_string();
    let body = resp.body_mut().read_to_string().unwrap();
    (resp.status().as_u16(), content_type, body)
}

fn counter_server() -> (prometheus::Registry, MetricsServer) {
    let registry = prometheus::Registry::new();
    let c = prometheus::IntCounter::new("hippo_test_things_total", "Things.").unwrap();
    registry.register(Box::new(c.clone())).unwrap();
    c.inc_by(3);
    let server = MetricsServer::start(registry.clone(), "127.0.0.1", 0).unwrap();
    (registry, server)
}

#[test]
fn serves_the_registry_on_a_free_port_and_stops_on_drop() {
    let (registry, server) = counter_server();
    let _m = TransportMetrics::register(&registry).unwrap();
    let addr = server.local_addr();
    assert!(addr.ip().is_loopback());
    assert_ne!(addr.port(), 0);
    let (status, content_type, page) = ask(addr, "GET", "/metrics");
    assert_eq!(status, 200);
    assert_eq!(content_type, "text/plain; version=0.0.4; charset=utf-8");
    assert!(
        page.contains("# TYPE hippo_test_things_total counter\nhippo_test_things_total 3\n"),
        "{page}"
    );
    assert!(page.contains("hippo_transport_"), "{page}");
    // A query string does not change the answer.
    assert_eq!(ask(addr, "GET", "/metrics?x=1").2, page);
    // HEAD: the same status, no body.
    assert_eq!(ask(addr, "HEAD", "/metrics").0, 200);
    assert_eq!(ask(addr, "HEAD", "/metrics").2, "");
    assert_eq!(ask(addr, "GET", "/other").0, 404);
    assert_eq!(ask(addr, "POST", "/metrics").0, 405);
    // Registering the transport counters twice in one registry is refused, not silently merged.
    assert!(TransportMetrics::register(&registry).is_err());
    drop(server);
    assert!(
        TcpStream::connect(addr).is_err(),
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

#[test]
fn garbage_gets_an_error_answer_not_a_crash() {
    use std::io::Write;
    let (_registry, server) = counter_server();
    let addr = server.local_addr();
    let mut s = TcpStream::connect(addr).unwrap();
    s.write_all(b"\x00\x01 not http at all\r\n\r\n").unwrap();
    let mut answer = String::new();
    let _ = s.read_to_string(&mut answer);
    assert!(
        answer.is_empty() || answer.starts_with("HTTP/1.1 400"),
        "{answer}"
    );
    // The server still answers the next peer.
    assert_eq!(ask(addr, "GET", "/metrics").0, 200);
}

/// A flood of idle connections holds at most `MAX_CONNECTIONS` of the server's descriptors; a
/// scrape waits in the accept queue and is answered once the flood lets go.
#[test]
fn a_connection_flood_is_capped_and_the_next_scrape_is_answered() {
    let (_registry, server) = counter_server();
    let addr = server.local_addr();
    let flood: Vec<TcpStream> = (0..3 * MAX_CONNECTIONS)
        .map(|_| TcpStream::connect(addr).unwrap())
        .collect();
    let end = Instant::now() + Duration::from_secs(30);
    while server.open_connections() < MAX_CONNECTIONS {
        assert!(Instant::now() < end, "the server never took the flood");
        std::thread::sleep(Duration::from_millis(10));
    }
    let scrape = std::thread::spawn(move || ask(addr, "GET", "/metrics"));
    for _ in 0..20 {
        assert!(server.open_connections() <= MAX_CONNECTIONS);
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(flood);
    let (status, _, page) = scrape.join().unwrap();
    assert_eq!(status, 200);
    assert!(page.contains("hippo_test_things_total 3"), "{page}");
}

/// A peer that connects and sends nothing is closed by the server (read gives end of file),
/// not kept forever.
#[test]
fn a_silent_peer_is_closed_at_the_deadline() {
    let (_registry, server) = counter_server();
    let mut s = TcpStream::connect(server.local_addr()).unwrap();
    s.set_read_timeout(Some(CONNECTION_DEADLINE * 6)).unwrap();
    let mut buf = [0u8; 64];
    let n = s
        .read(&mut buf)
        .expect("the server closes, the read does not time out");
    let answer = String::from_utf8_lossy(&buf[..n]).to_string();
    assert!(n == 0 || answer.starts_with("HTTP/1.1 408"), "{answer}");
}
