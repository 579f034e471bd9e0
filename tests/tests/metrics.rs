//! `/metrics` of this test process (transport counters and every metric kind) is Prometheus
//! text that `promtool check metrics` passes.

use hippo_proto::metrics::MetricsServer;
use hippo_proto::transport::TransportMetrics;
use hippo_testkit::metrics as prom;

#[test]
fn metrics_of_a_test_process_are_valid_prometheus_text() {
    let registry = prometheus::Registry::new();
    let _transport = TransportMetrics::register(&registry).unwrap();
    let h = prometheus::Histogram::with_opts(
        prometheus::HistogramOpts::new("hippo_test_lag_versions", "Lag.")
            .buckets(vec![0.0, 1.0, 4.0]),
    )
    .unwrap();
    registry.register(Box::new(h.clone())).unwrap();
    h.observe(2.0);
    let g = prometheus::GaugeVec::new(
        prometheus::Opts::new("hippo_test_temp", "A \"quoted\" help."),
        &["where"],
    )
    .unwrap();
    registry.register(Box::new(g.clone())).unwrap();
    g.with_label_values(&["a\"b\\c"]).set(-1.5);
    let server = MetricsServer::start(registry, "127.0.0.1", 0).unwrap();
    let text = prom::scrape(&server.local_addr().to_string()).unwrap();
    prom::check(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    let samples = prom::parse(&text);
    assert_eq!(
        prom::value(&samples, "hippo_test_lag_versions_bucket", &[("le", "4")]),
        Some(1.0)
    );
    assert_eq!(
        prom::value(&samples, "hippo_test_lag_versions_count", &[]),
        Some(1.0)
    );
    assert_eq!(
        prom::value(&samples, "hippo_test_temp", &[("where", "a\"b\\c")]),
        Some(-1.5)
    );
}
