//! Reads a process's `/metrics` (Prometheus text format) over plain HTTP/1.1.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum ScrapeError {
    #[error("cannot reach {addr}: {source}")]
    Connect {
        addr: String,
        source: std::io::Error,
    },
    #[error("bad HTTP answer from {addr}: {why}")]
    Http { addr: String, why: String },
    #[error("line {line} of the metrics text is malformed: {text:?}")]
    Format { line: usize, text: String },
}

/// One sample: metric name, its labels as written, and the value.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub name: String,
    pub labels: String,
    pub value: f64,
}

/// Fetches `http://host:port/metrics` with a short timeout.
pub fn fetch(host: &str, port: u16, timeout: Duration) -> Result<String, ScrapeError> {
    let addr = format!("{host}:{port}");
    let sock = addr
        .parse()
        .map_err(|e: std::net::AddrParseError| ScrapeError::Http {
            addr: addr.clone(),
            why: e.to_string(),
        })?;
    let mut s =
        TcpStream::connect_timeout(&sock, timeout).map_err(|source| ScrapeError::Connect {
            addr: addr.clone(),
            source,
        })?;
    let io = |source| ScrapeError::Connect {
        addr: addr.clone(),
        source,
    };
    s.set_read_timeout(Some(timeout)).map_err(io)?;
    s.set_write_timeout(Some(timeout)).map_err(io)?;
    write!(
        s,
        "GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .map_err(io)?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).map_err(io)?;
    let text = String::from_utf8_lossy(&buf);
    let (head, body) = text
        .split_once("\r\n\r\n")
        .ok_or_else(|| ScrapeError::Http {
            addr: addr.clone(),
            why: "no header end".into(),
        })?;
    if !head.starts_with("HTTP/1.1 200") && !head.starts_with("HTTP/1.0 200") {
        let first = head.lines().next().unwrap_or("").to_string();
        return Err(ScrapeError::Http { addr, why: first });
    }
    Ok(body.to_string())
}

/// Parses Prometheus text exposition format (comments skipped, timestamps ignored).
pub fn parse(text: &str) -> Result<Vec<Sample>, ScrapeError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = || ScrapeError::Format {
            line: i + 1,
            text: line.to_string(),
        };
        let (name, labels, rest) = match line.find('{') {
            Some(open) => {
                let close = line.rfind('}').ok_or_else(bad)?;
                (
                    &line[..open],
                    &line[open + 1..close],
                    line[close + 1..].trim(),
                )
            }
            None => {
                let (n, r) = line.split_once(' ').ok_or_else(bad)?;
                (n, "", r.trim())
            }
        };
        let value_text = rest.split_whitespace().next().ok_or_else(bad)?;
        let value = match value_text {
            "+Inf" => f64::INFINITY,
            "-Inf" => f64::NEG_INFINITY,
            "NaN" => f64::NAN,
            v => v.parse::<f64>().map_err(|_| bad())?,
        };
        let name_ok = !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':')
            && !name.starts_with(|c: char| c.is_ascii_digit());
        if !name_ok {
            return Err(bad());
        }
        out.push(Sample {
            name: name.to_string(),
            labels: labels.to_string(),
            value,
        });
    }
    Ok(out)
}

/// The value of label `key` in a sample's label text (`a="1",b="x y"`), unescaped; `None`
/// when absent or malformed.
pub fn label(labels: &str, key: &str) -> Option<String> {
    let mut rest = labels.trim();
    while !rest.is_empty() {
        let (name, after) = rest.split_once('=')?;
        let mut chars = after.strip_prefix('"')?.char_indices();
        let mut value = String::new();
        let end = loop {
            match chars.next()? {
                (_, '\\') => match chars.next()?.1 {
                    'n' => value.push('\n'),
                    c => value.push(c),
                },
                (i, '"') => break i,
                (_, c) => value.push(c),
            }
        };
        if name.trim() == key {
            return Some(value);
        }
        let after_value = &after[end + 2..];
        rest = after_value
            .trim_start()
            .trim_start_matches(',')
            .trim_start();
    }
    None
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
                    b{cause=\"nan\",x=\"1\"} 2.5\nb{cause=\"len\"} 1\nc +Inf\n";
        let s = parse(text).unwrap();
        assert_eq!(s.len(), 4);
        let t = totals(&s);
        assert_eq!(t["a_total"], 3.0);
        assert_eq!(t["b"], 3.5);
        assert!(t["c"].is_infinite());
    }

    #[test]
    fn reads_labels_by_name() {
        let l = r#"colon="3",mode="deterministic", note="a,b \"q\"""#;
        assert_eq!(label(l, "colon").as_deref(), Some("3"));
        assert_eq!(label(l, "mode").as_deref(), Some("deterministic"));
        assert_eq!(label(l, "note").as_deref(), Some(r#"a,b "q""#));
        assert_eq!(label(l, "missing"), None);
        assert_eq!(label("", "colon"), None);
        assert_eq!(
            label("colon=3", "colon"),
            None,
            "unquoted values are malformed"
        );
    }

    #[test]
    fn refuses_garbage() {
        assert!(parse("not a metric line at all").is_err());
        assert!(parse("9bad 1").is_err());
        assert!(parse("x{a=\"1\" 2").is_err());
    }
}
