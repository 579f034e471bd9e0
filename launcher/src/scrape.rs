//! Reads a process's `/metrics` (Prometheus text format): fetched with ureq, parsed with
//! `prometheus-parse`.

use std::collections::BTreeMap;
use std::time::Duration;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum ScrapeError {
    #[error("cannot scrape {url}: {source}")]
    Http { url: String, source: ureq::Error },
}

/// One sample: metric name, its labels and the value. A histogram's buckets are left out (the
/// launcher reads counters and gauges); its `_sum` and `_count` are samples like any other.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub name: String,
    pub labels: BTreeMap<String, String>,
    pub value: f64,
}

impl Sample {
    /// The value of label `key`, if the sample has it.
    pub fn label(&self, key: &str) -> Option<&str> {
        self.labels.get(key).map(String::as_str)
    }
}

/// Fetches `http://host:port/metrics`; the whole exchange is bounded by `timeout`.
pub fn fetch(host: &str, port: u16, timeout: Duration) -> Result<String, ScrapeError> {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(timeout))
        .build()
        .into();
    let url = format!("http://{host}:{port}/metrics");
    let http = |source| ScrapeError::Http {
        url: url.clone(),
        source,
    };
    agent
        .get(&url)
        .call()
        .map_err(http)?
        .body_mut()
        .read_to_string()
        .map_err(http)
}

/// The counters, gauges and untyped samples of `text`. Lines `prometheus-parse` cannot read
/// are passed over: the text comes from our own processes, whose format the tests check with
/// `promtool`.
pub fn parse(text: &str) -> Vec<Sample> {
    let lines = text.lines().map(|l| Ok(l.to_string()));
    let Ok(scrape) = prometheus_parse::Scrape::parse(lines) else {
        return Vec::new(); // only an I/O error of the line source, and ours has none
    };
    scrape
        .samples
        .into_iter()
        .filter_map(|s| {
            use prometheus_parse::Value as V;
            let value = match s.value {
                V::Counter(v) | V::Gauge(v) | V::Untyped(v) => v,
                V::Histogram(_) | V::Summary(_) => return None,
            };
            Some(Sample {
                labels: s
                    .labels
                    .iter()
                    .map(|(k, v)| (k.clone(), v.clone()))
                    .collect(),
                name: s.metric,
                value,
            })
        })
        .collect()
}

/// Sums samples by metric name (over all label sets).
pub fn totals(samples: &[Sample]) -> BTreeMap<String, f64> {
    let mut m = BTreeMap::new();
    for s in samples {
        *m.entry(s.name.clone()).or_insert(0.0) += s.value;
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_counters_gauges_and_labels() {
        let text = "# HELP a_total things\n# TYPE a_total counter\na_total 3\n\
                    # TYPE b gauge\nb{cause=\"nan\",x=\"1\"} 2.5\nb{cause=\"len\"} 1\nc +Inf\n\
                    # TYPE h histogram\nh_bucket{le=\"1\"} 4\nh_bucket{le=\"+Inf\"} 4\nh_sum 2\nh_count 4\n";
        let s = parse(text);
        let t = totals(&s);
        assert_eq!(t["a_total"], 3.0);
        assert_eq!(t["b"], 3.5);
        assert!(t["c"].is_infinite());
        assert_eq!(t["h_count"], 4.0);
        assert!(!t.contains_key("h_bucket") && !t.contains_key("h"), "{t:?}");
        let b = s.iter().find(|s| s.label("cause") == Some("nan")).unwrap();
        assert_eq!((b.label("x"), b.value), (Some("1"), 2.5));
        assert_eq!(b.label("missing"), None);
    }

    #[test]
    fn passes_over_garbage() {
        assert!(parse("not a metric line at all\n").is_empty());
        assert_eq!(parse("x 1\n{{{\n").len(), 1);
    }

    #[test]
    fn a_dead_port_is_an_error_naming_the_url() {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .unwrap()
            .port();
        let e = fetch("127.0.0.1", port, Duration::from_secs(5)).unwrap_err();
        assert!(
            e.to_string().contains(&format!("127.0.0.1:{port}/metrics")),
            "{e}"
        );
    }
}
