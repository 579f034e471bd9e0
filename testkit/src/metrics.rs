//! A process's `/metrics`: fetched with ureq, parsed with `prometheus-parse`, checked with
//! `promtool check metrics` (Prometheus's own linter, installed by `deploy/setup.sh` with the
//! Debian `prometheus` package).

use std::collections::BTreeMap;
use std::io::Write;
use std::process::{Command, Stdio};
use std::time::Duration;

/// One sample: a histogram's buckets are one sample each, named `<family>_bucket` with its
/// `le` label, as written on the wire.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub name: String,
    pub labels: BTreeMap<String, String>,
    pub value: f64,
}

/// `GET http://addr/metrics`; the body of a 200 answer in Prometheus text format 0.0.4, or why
/// not.
pub fn scrape(addr: &str) -> Result<String, String> {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(20)))
        .build()
        .into();
    let url = format!("http://{addr}/metrics");
    let mut resp = agent.get(&url).call().map_err(|e| format!("{url}: {e}"))?;
    let content_type = resp
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or_default()
        .to_string();
    if !content_type.starts_with("text/plain; version=0.0.4") {
        return Err(format!("{url}: content type {content_type:?}"));
    }
    resp.body_mut()
        .read_to_string()
        .map_err(|e| format!("{url}: {e}"))
}

/// The samples of an exposition. `prometheus-parse` passes over lines it cannot read, so a
/// test that needs the text well-formed also calls [`check`].
pub fn parse(text: &str) -> Vec<Sample> {
    let lines = text.lines().map(|l| Ok(l.to_string()));
    let Ok(scrape) = prometheus_parse::Scrape::parse(lines) else {
        return Vec::new(); // only an I/O error of the line source, and ours has none
    };
    let mut out = Vec::new();
    for s in scrape.samples {
        let labels: BTreeMap<String, String> = s
            .labels
            .iter()
            .map(|(k, v)| (k.clone(), unescape(v)))
            .collect();
        let mut push = |name: String, labels: BTreeMap<String, String>, value: f64| {
            out.push(Sample {
                name,
                labels,
                value,
            })
        };
        use prometheus_parse::Value as V;
        match s.value {
            V::Counter(v) | V::Gauge(v) | V::Untyped(v) => push(s.metric, labels, v),
            V::Histogram(buckets) => {
                for b in buckets {
                    let mut l = labels.clone();
                    l.insert("le".into(), bound(b.less_than));
                    push(format!("{}_bucket", s.metric), l, b.count);
                }
            }
            V::Summary(quantiles) => {
                for q in quantiles {
                    let mut l = labels.clone();
                    l.insert("quantile".into(), bound(q.quantile));
                    push(s.metric.clone(), l, q.count);
                }
            }
        }
    }
    out
}

/// A label value as written (`prometheus-parse` keeps the escapes `\\`, `\"` and `\n`).
fn unescape(raw: &str) -> String {
    let mut out = String::with_capacity(raw.len());
    let mut chars = raw.chars();
    while let Some(c) = chars.next() {
        if c != '\\' {
            out.push(c);
            continue;
        }
        match chars.next() {
            Some('n') => out.push('\n'),
            Some(other) => out.push(other),
            None => out.push('\\'),
        }
    }
    out
}

/// A bucket bound as the Prometheus client libraries write it (`4`, `0.5`, `+Inf`).
fn bound(x: f64) -> String {
    if x == f64::INFINITY {
        "+Inf".into()
    } else {
        format!("{x}")
    }
}

/// The value of the sample `name` whose labels include all of `labels`.
pub fn value(samples: &[Sample], name: &str, labels: &[(&str, &str)]) -> Option<f64> {
    samples
        .iter()
        .find(|s| {
            s.name == name
                && labels
                    .iter()
                    .all(|(k, v)| s.labels.get(*k).map(String::as_str) == Some(*v))
        })
        .map(|s| s.value)
}

/// Sums samples by name, over all label sets.
pub fn totals(samples: &[Sample]) -> BTreeMap<String, f64> {
    let mut m = BTreeMap::new();
    for s in samples {
        *m.entry(s.name.clone()).or_insert(0.0) += s.value;
    }
    m
}

/// Scrapes `127.0.0.1:port` and sums its samples by name; `None` while it does not answer.
pub fn scrape_totals(port: u16) -> Option<BTreeMap<String, f64>> {
    let text = scrape(&format!("127.0.0.1:{port}")).ok()?;
    Some(totals(&parse(&text)))
}

/// Runs `promtool check metrics` on `text`: `Ok` when Prometheus's parser and linter find
/// nothing to say, else their report.
pub fn check(text: &str) -> Result<(), String> {
    let mut child = Command::new("promtool")
        .args(["check", "metrics"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot run promtool (deploy/setup.sh installs it): {e}"))?;
    child
        .stdin
        .take()
        .ok_or("promtool has no stdin")?
        .write_all(text.as_bytes())
        .map_err(|e| format!("writing to promtool: {e}"))?;
    let out = child
        .wait_with_output()
        .map_err(|e| format!("promtool: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "promtool check metrics ({}): {}{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "# HELP a_total Things.\n# TYPE a_total counter\na_total{x=\"1\",y=\"q\"} 3\n\
        # HELP g A gauge.\n# TYPE g gauge\ng -1.5e3\n\
        # HELP h_seconds A histogram.\n# TYPE h_seconds histogram\n\
        h_seconds_bucket{le=\"0.5\"} 1\nh_seconds_bucket{le=\"4\"} 2\nh_seconds_bucket{le=\"+Inf\"} 2\n\
        h_seconds_sum 0.5\nh_seconds_count 2\n";

    #[test]
    fn parses_counters_gauges_and_histogram_buckets() {
        let s = parse(GOOD);
        assert_eq!(value(&s, "a_total", &[("y", "q")]), Some(3.0));
        assert_eq!(value(&s, "g", &[]), Some(-1500.0));
        assert_eq!(value(&s, "h_seconds_bucket", &[("le", "4")]), Some(2.0));
        assert_eq!(value(&s, "h_seconds_bucket", &[("le", "+Inf")]), Some(2.0));
        assert_eq!(value(&s, "h_seconds_count", &[]), Some(2.0));
        assert_eq!(totals(&s)["h_seconds_bucket"], 5.0);
        assert_eq!(value(&s, "a_total", &[("y", "other")]), None);
        let escaped = parse("# TYPE t gauge\nt{where=\"a\\\"b\\\\c\\nd\"} 1\n");
        assert_eq!(value(&escaped, "t", &[("where", "a\"b\\c\nd")]), Some(1.0));
    }

    #[test]
    fn promtool_passes_good_text_and_names_what_is_wrong() {
        check(GOOD).unwrap();
        let e = check("# TYPE a counter\na{x=1} 1\n").unwrap_err();
        assert!(e.contains("label value"), "{e}");
        let e = check("a_total 1\n").unwrap_err();
        assert!(e.contains("no help text"), "{e}");
    }
}
