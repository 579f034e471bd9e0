//! The whole run config with every default, and `deploy/configs/default.toml` generated from it:
//! the values are the code's `Default`s, the comments each field's doc comment (through
//! `schemars`), so the file cannot drift from the code (`tests/configs.rs` compares them byte for
//! byte).

use hippo_proto::config::{ConfigError, RunFile};
use serde::Serialize;
use serde_json::Value;

/// Every section of a run config, each at its default.
#[derive(Debug, Default, Serialize, schemars::JsonSchema)]
pub struct FullConfig {
    pub run: hippo_proto::config::RunConfig,
    pub algo: hippo_proto::config::AlgoConfig,
    pub transport: hippo_proto::transport::TransportOptions,
    pub launch: hippo_launch::LaunchConfig,
    pub actor: hippo_actor::ActorConfig,
    pub supervisor: hippo_sim::supervisor::SupervisorConfig,
    pub sim: hippo_sim::env::EnvConfig,
    pub replay: hippo_replay::ReplayConfig,
    pub learner: hippo_learner::LearnerConfig,
}

impl FullConfig {
    /// Every section of `file` read by its strict type and checked as the process owning it
    /// checks it (what the launcher's `--check` of every binary amounts to).
    pub fn read(file: &RunFile) -> Result<FullConfig, ConfigError> {
        let c = FullConfig {
            run: file.section("run")?,
            algo: file.section("algo")?,
            transport: file.section("transport")?,
            launch: file.section("launch")?,
            actor: file.section("actor")?,
            supervisor: file.section("supervisor")?,
            sim: file.section("sim")?,
            replay: file.section("replay")?,
            learner: file.section("learner")?,
        };
        c.run.validate()?;
        c.algo.validate()?;
        c.transport.validate()?;
        c.launch.validate()?;
        c.actor.validate()?;
        c.supervisor.validate()?;
        c.sim.validate()?;
        c.replay
            .validate()
            .map_err(|e| ConfigError::invalid(format!("replay.{}", e.key), e.value, e.why))?;
        c.learner
            .validate()
            .map_err(|e| ConfigError::invalid(format!("learner.{}", e.key), e.value, e.why))?;
        Ok(c)
    }
}

/// The defaults as plain TOML.
pub fn default_toml() -> Result<String, toml::ser::Error> {
    toml::to_string(&FullConfig::default())
}

const HEADER: &str = "\
# hippo: the default run, with every default of every section documented in one place.
#
# ./deploy/run.sh trains HI-PPO (all components on) on colon No.1 with the scripted supervisor
# standing in for the human, for 15 minutes (launch.duration_s), then evaluates the last
# checkpoint on colon No.3. Override any key with --set section.key=value; \"off\" turns an
# optional setting off. Units are SI (m, s, N, rad) unless a key says otherwise.
# Generated from the code's defaults and doc comments:
#   cargo run --release -p hippo-tests --bin default-config > deploy/configs/default.toml";

/// `deploy/configs/default.toml`: every key at its default, under its field's doc comment.
pub fn documented_default_toml() -> Result<String, toml::ser::Error> {
    let values = default_toml()?;
    let schema = schemars::schema_for!(FullConfig);
    let root = schema.as_value();
    let mut out = vec![HEADER.to_string()];
    let mut section: Vec<String> = Vec::new();
    for line in values.lines().filter(|l| !l.trim().is_empty()) {
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name.split('.').map(String::from).collect();
            out.push(String::new());
            out.push(line.to_string());
            continue;
        }
        if let Some((key, _)) = line.split_once(" = ") {
            let mut path = section.clone();
            path.push(key.to_string());
            if let Some(doc) = description(root, &path) {
                out.extend(wrap(&plain(&doc), 98));
            }
        }
        out.push(line.to_string());
    }
    Ok(out.join("\n") + "\n")
}

/// The doc comment of the field at `path` (section, sub-table..., key).
fn description(root: &Value, path: &[String]) -> Option<String> {
    let mut node = root;
    for (i, key) in path.iter().enumerate() {
        let field = property(root, node, key)?;
        if i + 1 == path.len() {
            // An enum's tag (`kind`) has no field of its own: the enum's doc says what it picks.
            let doc = |v: &Value| {
                v.get("description")
                    .and_then(Value::as_str)
                    .map(String::from)
            };
            return doc(field).or_else(|| doc(resolve(root, node)));
        }
        node = field;
    }
    None
}

/// The schema of property `key` of `node`, looking through references and the variants of an
/// enum (an internally tagged enum keeps its fields in its variants).
fn property<'a>(root: &'a Value, node: &'a Value, key: &str) -> Option<&'a Value> {
    let node = resolve(root, node);
    if let Some(p) = node.get("properties").and_then(|p| p.get(key)) {
        return Some(p);
    }
    ["oneOf", "anyOf", "allOf"]
        .iter()
        .filter_map(|k| node.get(*k).and_then(Value::as_array))
        .flatten()
        .find_map(|v| property(root, v, key))
}

fn resolve<'a>(root: &'a Value, node: &'a Value) -> &'a Value {
    match node.get("$ref").and_then(Value::as_str) {
        Some(r) => r
            .strip_prefix("#/")
            .map(|p| p.split('/').fold(root, |n, k| &n[k]))
            .map(|target| resolve(root, target))
            .unwrap_or(node),
        None => node,
    }
}

/// Rustdoc to plain text: an intra-doc link "[`x`]" or "[`x`](target)" becomes "`x`"; other
/// brackets (intervals, lists, section names) stay.
fn plain(doc: &str) -> String {
    let mut out = String::with_capacity(doc.len());
    let mut rest = doc;
    while let Some(start) = rest.find("[`") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 1..];
        let Some(end) = after.find("`]") else {
            out.push('[');
            rest = after;
            continue;
        };
        out.push_str(&after[..end + 1]);
        rest = &after[end + 2..];
        if let Some(t) = rest.strip_prefix('(')
            && let Some(close) = t.find(')')
        {
            rest = &t[close + 1..];
        }
    }
    out.push_str(rest);
    out
}

/// `text` as `#` comment lines of at most `width` characters.
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut line = String::from("#");
    for word in text.split_whitespace() {
        if line.len() > 1 && line.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::replace(&mut line, String::from("#")));
        }
        line.push(' ');
        line.push_str(word);
    }
    if line.len() > 1 {
        lines.push(line);
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doc_links_become_plain_text_and_lines_wrap() {
        assert_eq!(
            plain("see [`ScriptedSupervisor::with_salt`] and [`x`](crate::y), in [0, 1]"),
            "see `ScriptedSupervisor::with_salt` and `x`, in [0, 1]"
        );
        assert_eq!(plain("`[replay]` and [`open"), "`[replay]` and [`open");
        assert_eq!(
            wrap("aaa bbb ccc", 9),
            vec!["# aaa bbb".to_string(), "# ccc".to_string()]
        );
    }

    #[test]
    fn every_key_of_the_defaults_has_its_doc_comment() {
        let text = documented_default_toml().unwrap();
        let mut undocumented = Vec::new();
        let mut prev = "";
        for line in text.lines() {
            let is_key = !line.starts_with('#') && !line.starts_with('[') && line.contains(" = ");
            if is_key && !prev.starts_with('#') {
                undocumented.push(line.to_string());
            }
            prev = line;
        }
        assert!(undocumented.is_empty(), "no doc comment: {undocumented:?}");
        assert!(!text.contains("[`"), "a rustdoc link leaked");
    }

    /// The number a doc comment states as its default ("Default 0.5", "Default 50,000",
    /// "Default 4°" or "Default 110 degrees" in radians), if it states one.
    fn stated_default(doc: &str) -> Option<f64> {
        let rest = doc.split("Default ").nth(1)?;
        let rest = rest.strip_prefix(':').unwrap_or(rest).trim_start();
        let end = rest
            .find(|c: char| !(c.is_ascii_digit() || matches!(c, '.' | ',' | '_' | '-' | 'e')))
            .unwrap_or(rest.len());
        let number = rest[..end]
            .trim_end_matches(['.', ','])
            .replace([',', '_'], "");
        let value: f64 = number.parse().ok()?;
        let unit = rest[end..].trim_start();
        let degrees = unit.starts_with('°') || unit.starts_with("degrees");
        Some(if degrees { value.to_radians() } else { value })
    }

    #[test]
    fn every_default_a_doc_comment_states_is_the_value() {
        // The doc comments still say each default in words (default.toml shows them): this
        // keeps the two from drifting apart.
        let text = documented_default_toml().unwrap();
        let (mut doc, mut checked, mut wrong) = (String::new(), 0, Vec::new());
        for line in text.lines() {
            if let Some(c) = line.strip_prefix('#') {
                doc.push_str(c);
                doc.push(' ');
                continue;
            }
            if let Some((key, value)) = line.split_once(" = ")
                && let (Some(stated), Ok(actual)) = (stated_default(&doc), value.parse::<f64>())
            {
                checked += 1;
                if (stated - actual).abs() > 1e-9 * actual.abs().max(1.0) {
                    wrong.push(format!("{key}: the doc says {stated}, the code {actual}"));
                }
            }
            doc.clear();
        }
        assert!(checked >= 100, "only {checked} stated defaults found");
        assert!(wrong.is_empty(), "{wrong:#?}");
        assert_eq!(stated_default("Default 50,000. (A caller"), Some(50_000.0));
        assert_eq!(
            stated_default("rad. Default 110 degrees."),
            Some(110f64.to_radians())
        );
        assert_eq!(stated_default("no default here"), None);
    }
}
