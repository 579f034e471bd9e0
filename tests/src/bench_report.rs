//! The benches' record (`benchmarks/results.jsonl`, one JSON object per bench run) and the
//! section of `BENCHMARKS.md` written from it.
//!
//! `deploy/bench.sh` appends one record per bench: the bench's name, the commit it measured,
//! the date, the machine, the command and the bench's last stdout line (`result`). The section
//! shows, for each bench, its latest [`SHOWN_RUNS`] runs side by side, one row per number of the
//! result (nested objects flattened with dots). A test keeps the section equal to the file.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// Runs of one bench shown side by side (the oldest of them is the "before").
pub const SHOWN_RUNS: usize = 3;

/// The lines around the generated section of `BENCHMARKS.md`.
pub const BEGIN: &str =
    "<!-- bench-report: generated from benchmarks/results.jsonl; do not edit -->";
pub const END: &str = "<!-- bench-report: end -->";

/// One bench run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Record {
    pub bench: String,
    pub commit: String,
    /// UTC, `YYYY-MM-DDTHH:MM:SSZ`.
    pub date: String,
    pub machine: String,
    pub command: String,
    /// The bench's last stdout line.
    pub result: serde_json::Map<String, Value>,
}

/// Why a record or the record file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("the bench's last line is not a JSON object: {0}")]
    NotAnObject(String),
    #[error("line {line} of the results file: {source}")]
    BadRecord {
        line: usize,
        source: serde_json::Error,
    },
    #[error("the document has {BEGIN:?} without {END:?} after it")]
    Unterminated,
}

/// A record of `result_line` (the bench's last stdout line, which must be one JSON object).
pub fn record(
    bench: &str,
    commit: &str,
    date: &str,
    machine: &str,
    command: &str,
    result_line: &str,
) -> Result<Record, ReportError> {
    let bad = || ReportError::NotAnObject(result_line.chars().take(200).collect());
    let Value::Object(result) = serde_json::from_str(result_line.trim()).map_err(|_| bad())? else {
        return Err(bad());
    };
    Ok(Record {
        bench: bench.into(),
        commit: commit.into(),
        date: date.into(),
        machine: machine.into(),
        command: command.into(),
        result,
    })
}

/// Every record of the file's text, in order; blank lines are allowed.
pub fn parse(text: &str) -> Result<Vec<Record>, ReportError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|source| ReportError::BadRecord {
                line: i + 1,
                source,
            })
        })
        .collect()
}

/// The result's leaves by dotted path: numbers and booleans and strings as text.
fn leaves(prefix: &str, v: &Value, out: &mut BTreeMap<String, String>) {
    match v {
        Value::Object(m) => {
            for (k, v) in m {
                let path = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaves(&path, v, out);
            }
        }
        Value::Number(n) => {
            out.insert(prefix.into(), number(n.as_f64().unwrap_or(f64::NAN)));
        }
        Value::Null => {
            out.insert(prefix.into(), "–".into());
        }
        Value::Array(a) => {
            out.insert(prefix.into(), format!("[{} values]", a.len()));
        }
        Value::Bool(b) => {
            out.insert(prefix.into(), b.to_string());
        }
        Value::String(s) => {
            out.insert(prefix.into(), s.replace('|', "\\|"));
        }
    }
}

/// Four significant figures, thousands unseparated (the figures are copied into notes).
fn number(x: f64) -> String {
    if !x.is_finite() {
        return x.to_string();
    }
    if x == x.trunc() && x.abs() < 1e15 {
        return format!("{x:.0}");
    }
    let magnitude = x.abs().log10().floor() as i32;
    let decimals = (3 - magnitude).clamp(0, 12) as usize;
    format!("{x:.decimals$}")
}

/// The generated section (from [`BEGIN`] to [`END`], both included, newline-terminated).
pub fn render(records: &[Record]) -> String {
    let mut benches: Vec<&str> = Vec::new();
    for r in records {
        if !benches.contains(&r.bench.as_str()) {
            benches.push(&r.bench);
        }
    }
    let mut out = format!("{BEGIN}\n");
    for bench in benches {
        let runs: Vec<&Record> = records.iter().filter(|r| r.bench == bench).collect();
        let shown = &runs[runs.len().saturating_sub(SHOWN_RUNS)..];
        let tables: Vec<BTreeMap<String, String>> = shown
            .iter()
            .map(|r| {
                let mut m = BTreeMap::new();
                leaves("", &Value::Object(r.result.clone()), &mut m);
                m
            })
            .collect();
        let mut rows: Vec<&String> = tables.iter().flat_map(|t| t.keys()).collect();
        rows.sort();
        rows.dedup();
        out.push_str(&format!("\n### `{bench}`\n\n"));
        let last = shown[shown.len() - 1];
        out.push_str(&format!(
            "`{}` on {}; {} run{} on record.\n\n",
            last.command,
            last.machine,
            runs.len(),
            if runs.len() == 1 { "" } else { "s" }
        ));
        out.push_str("| figure |");
        for r in shown {
            out.push_str(&format!(
                " `{}` {} |",
                r.commit,
                &r.date[..r.date.len().min(10)]
            ));
        }
        out.push_str("\n|---|");
        out.push_str(&"---:|".repeat(shown.len()));
        out.push('\n');
        for row in rows {
            out.push_str(&format!("| {row} |"));
            for t in &tables {
                out.push_str(&format!(" {} |", t.get(row).map_or("", String::as_str)));
            }
            out.push('\n');
        }
    }
    out.push_str(END);
    out.push('\n');
    out
}

/// `doc` with its generated section replaced by `section` (appended when it has none).
pub fn splice(doc: &str, section: &str) -> Result<String, ReportError> {
    let Some(begin) = doc.find(BEGIN) else {
        let mut out = doc.trim_end().to_string();
        out.push_str("\n\n## The benches' latest runs\n\n");
        out.push_str(section);
        return Ok(out);
    };
    let end = doc[begin..]
        .find(END)
        .map(|i| begin + i + END.len())
        .ok_or(ReportError::Unterminated)?;
    let rest = doc[end..].strip_prefix('\n').unwrap_or(&doc[end..]);
    Ok(format!("{}{section}{rest}", &doc[..begin]))
}

/// The generated section as it stands in `doc`, if it has one.
pub fn section_of(doc: &str) -> Option<&str> {
    let begin = doc.find(BEGIN)?;
    let end = begin + doc[begin..].find(END)? + END.len();
    Some(&doc[begin..end])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(bench: &str, commit: &str, line: &str) -> Record {
        record(
            bench,
            commit,
            "2026-12-18T01:00:00Z",
            "2-core test",
            "cmd",
            line,
        )
        .unwrap()
    }

    #[test]
    fn only_a_json_object_is_a_result() {
        assert!(record("b", "c", "d", "m", "x", "not json").is_err());
        assert!(record("b", "c", "d", "m", "x", "[1, 2]").is_err());
        assert_eq!(rec("b", "c", r#"{"a": 1}"#).result["a"], 1);
        let line = serde_json::to_string(&rec("b", "c", r#"{"a": 1}"#)).unwrap();
        assert_eq!(parse(&format!("{line}\n\n{line}\n")).unwrap().len(), 2);
        let e = parse(&format!("{line}\n{{\"bench\": 1}}\n")).unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
    }

    #[test]
    fn numbers_keep_four_significant_figures() {
        assert_eq!(number(2718.3), "2718");
        assert_eq!(number(1751.0), "1751");
        assert_eq!(number(0.027_31), "0.02731");
        assert_eq!(number(1.5), "1.500");
        assert_eq!(number(-12.345_6), "-12.35");
        assert_eq!(number(123_456.78), "123457");
    }

    #[test]
    fn the_section_shows_the_latest_runs_of_each_bench_side_by_side() {
        let records = vec![
            rec(
                "sim",
                "old",
                r#"{"steps_per_s": 2000.0, "phases": {"render_ms": 1.25}}"#,
            ),
            rec("learner", "old", r#"{"samples_per_s": 1751}"#),
            rec("sim", "mid", r#"{"steps_per_s": 2500.5}"#),
            rec("sim", "new1", r#"{"steps_per_s": 2600}"#),
            rec("sim", "new2", r#"{"steps_per_s": 2700, "ok": true}"#),
        ];
        let s = render(&records);
        let want = format!(
            "{BEGIN}\n\n### `sim`\n\n`cmd` on 2-core test; 4 runs on record.\n\n\
             | figure | `mid` 2026-12-18 | `new1` 2026-12-18 | `new2` 2026-12-18 |\n\
             |---|---:|---:|---:|\n\
             | ok |  |  | true |\n\
             | steps_per_s | 2500 | 2600 | 2700 |\n\
             \n### `learner`\n\n`cmd` on 2-core test; 1 run on record.\n\n\
             | figure | `old` 2026-12-18 |\n|---|---:|\n| samples_per_s | 1751 |\n{END}\n"
        );
        assert_eq!(s, want);
    }

    #[test]
    fn splicing_replaces_the_section_and_keeps_the_rest() {
        let s1 = render(&[rec("a", "c1", r#"{"x": 1}"#)]);
        let s2 = render(&[rec("a", "c2", r#"{"x": 2}"#)]);
        let doc = splice("# Title\n\nprose\n", &s1).unwrap();
        assert!(doc.starts_with("# Title\n\nprose\n\n## The benches' latest runs\n\n"));
        assert_eq!(section_of(&doc), Some(s1.trim_end()));
        let doc2 = splice(&format!("{doc}\nafter\n"), &s2).unwrap();
        assert_eq!(section_of(&doc2), Some(s2.trim_end()));
        assert!(
            doc2.ends_with("\nafter\n") && doc2.starts_with("# Title\n"),
            "{doc2}"
        );
        assert!(splice(&format!("{BEGIN}\nno end"), &s1).is_err());
    }
}
