//! The whole run config with every default, and `deploy/configs/default.toml` generated from it:
//! the values are the code's `Default`s, the comments each field's doc comment (through
//! `schemars`), so the file cannot drift from the code (`tests/configs.rs` compares them byte for
//! byte). Each default is written once, in its `Default`: a doc comment says what a key means and
//! why it has its value, never the value itself (`no_doc_comment_states_a_default` checks).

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
    pub console: hippo_proto::config::ConsoleConfig,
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
            console: file.section("console")?,
        };
        c.run.validate()?;
        c.algo.validate()?;
        c.transport.validate()?;
        c.launch.validate()?;
        c.actor.validate()?;
        c.supervisor.validate()?;
        c.sim.validate()?;
        hippo_actor::check_reward_bound(&c.sim.reward)?;
        c.replay
            .validate()
            .map_err(|e| ConfigError::invalid(format!("replay.{}", e.key), e.value, e.why))?;
        c.learner
            .validate()
            .map_err(|e| ConfigError::invalid(format!("learner.{}", e.key), e.value, e.why))?;
        c.learner.validate_with(&c.algo)?;
        c.console.validate()?;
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

    /// The words of `doc` that state a default value, if any: "Default 0.5", "Default: 4",
    /// "Default `\"off\"`", "Default onset.", "defaults to 3", "(default 110 degrees)",
    /// "0 (default)", "the default (0.2)", "off by default", "is the default." Naming another
    /// setting's default ("with the default stiffness", "the default ratio") does not count.
    fn stated_default(doc: &str) -> Option<String> {
        // ASCII lowercase keeps every byte offset of `doc`.
        let lower = doc.to_ascii_lowercase();
        let literal = |s: &str| {
            let mut c = s.chars();
            match c.next() {
                Some(d) if d.is_ascii_digit() => true,
                Some('+' | '-' | '.') => c.next().is_some_and(|d| d.is_ascii_digit()),
                Some('"' | '\'') => true,
                _ => false,
            }
        };
        let value = |s: &str| {
            let s = s.trim_start();
            literal(s)
                || s.starts_with(['`', '[', '('])
                || ["true", "false", "off", "on", "none"].iter().any(|w| {
                    s.strip_prefix(w)
                        .is_some_and(|r| !r.starts_with(|c: char| c.is_alphanumeric()))
                })
        };
        for (i, _) in lower.match_indices("default") {
            let (before, rest) = (&lower[..i], &lower[i + "default".len()..]);
            let word_before = before
                .chars()
                .next_back()
                .is_some_and(|c| c.is_alphanumeric() || matches!(c, '_' | ':' | '`'));
            if word_before {
                continue; // `Default`, `T::default()`, "nondefault"
            }
            let states = if rest.starts_with("s to ") || rest.starts_with("s:") {
                true
            } else if rest.starts_with(|c: char| c.is_alphanumeric() || c == '_' || c == '`') {
                false // "defaults", "default_filter"
            } else {
                before.trim_end().ends_with('(')
                    || rest.trim_start().starts_with(')')
                    || before.ends_with("by ")
                    || (before.ends_with("the ")
                        && (rest.is_empty() || rest.starts_with(['.', ',', ';'])))
                    || rest.starts_with(':')
                    || rest.strip_prefix(" is ").is_some_and(value)
                    || rest.strip_prefix(" =").is_some_and(value)
                    || (doc[i..].starts_with('D')
                        && (rest.is_empty() || rest.starts_with(['.', ' '])))
                    || rest
                        .strip_prefix(" (")
                        .or_else(|| rest.strip_prefix(' '))
                        .is_some_and(literal)
            };
            if states {
                // From two words before to two after (spaces are ASCII: char boundaries).
                let start = doc[..i]
                    .trim_end()
                    .rfind(' ')
                    .map_or(0, |s| doc[..s].trim_end().rfind(' ').map_or(0, |s| s + 1));
                let words_after = doc[i..].split(' ').take(3).map(str::len).sum::<usize>();
                let end = (i + words_after + 2).min(doc.len());
                return Some(doc[start..end].trim().to_string());
            }
        }
        None
    }

    /// The keys of `text` (a run file) whose comment states a default, with the words that do.
    fn keys_stating_a_default(text: &str) -> Vec<String> {
        let (mut doc, mut section, mut found) = (String::new(), "", Vec::new());
        // The header before the first section is about the file, not a key.
        for line in text.lines().skip_while(|l| !l.starts_with('[')) {
            if let Some(c) = line.strip_prefix('#') {
                doc.push_str(c);
                doc.push(' ');
                continue;
            }
            if line.starts_with('[') {
                section = line.trim_matches(['[', ']']);
            } else if let Some((key, _)) = line.split_once(" = ")
                && let Some(words) = stated_default(&doc)
            {
                found.push(format!("{section}.{key}: {words}"));
            }
            doc.clear();
        }
        found
    }

    /// Every doc comment of the schema (fields not in `default.toml` too: enum variants, the
    /// fields of variants not taken by default), with where it sits, that states a default.
    fn schema_docs_stating_a_default(node: &Value, at: &str, found: &mut Vec<String>) {
        match node {
            Value::Object(map) => {
                for (k, v) in map {
                    let here = format!("{at}/{k}");
                    if k == "description"
                        && let Some(words) = v.as_str().and_then(stated_default)
                    {
                        found.push(format!("{at}: {words}"));
                    }
                    schema_docs_stating_a_default(v, &here, found);
                }
            }
            Value::Array(items) => {
                for (i, v) in items.iter().enumerate() {
                    schema_docs_stating_a_default(v, &format!("{at}/{i}"), found);
                }
            }
            _ => {}
        }
    }

    #[test]
    fn no_doc_comment_states_a_default() {
        // Each default is written once, in its `Default` impl; default.toml shows it under the
        // comment, so a comment that says it too would only drift from it.
        let text = documented_default_toml().unwrap();
        let keys = keys_stating_a_default(&text);
        assert!(
            keys.is_empty(),
            "state their default in words:\n{}",
            keys.join("\n")
        );
        let mut docs = Vec::new();
        let schema = schemars::schema_for!(FullConfig);
        schema_docs_stating_a_default(schema.as_value(), "#", &mut docs);
        assert!(
            docs.is_empty(),
            "state their default in words:\n{}",
            docs.join("\n")
        );

        // What the check catches: the forms the comments used to have...
        for doc in [
            "Adam learning rate. Default 3e-4.",
            "Default: 4",
            "`\"off\"`: always. Default `\"off\"`.",
            "bind to. Default \"127.0.0.1\".",
            "Normalise A^RL. Default true.",
            "Where the RPA penalty is charged. Default onset.",
            "Total steps. Default 50,000. (A caller",
            "rad. Default 110 degrees.",
            "Field of view (default 110 degrees).",
            "Microseconds. 0 (default) never spins",
            "replay's `sample_timeout_s` (1 s by default)",
            "Off by default.",
            "The threads; defaults to 2.",
            "Defaults: `InsufflationConfig`.",
            "The tiny default (0.2) is the uniform start.",
            "`deterministic` (the default): tanh(mean)",
            "only on the onset (eq. 3). Default.",
        ] {
            assert!(stated_default(doc).is_some(), "missed: {doc}");
        }
        // ... and what it lets through: meanings of values and other settings' defaults.
        for doc in [
            "TCP port; 0 disables it.",
            "`\"off\"` turns it off.",
            "the force stays <= 1 N with the default stiffness",
            "= 160 at the default ratio",
            "about one run of the default `launch.duration_s`",
            "the default is the paper's test colon",
            "gives `T::default()`; see `Default`",
            "`RUST_LOG` overrides `default_filter`",
            "every section at its defaults",
            "Every field has a default that suits a 2-core machine.",
            "One setting away from the default on purpose.",
        ] {
            assert_eq!(stated_default(doc), None, "{doc}");
        }
        // The old default.toml fails it, key by key.
        let old = "# header: every default\n\n[algo]\n# Discount gamma. Default 0.99.\n\
                   gamma = 0.99\n# GAE lambda.\ngae_lambda = 0.95\n\n[transport]\n\
                   # Microseconds. 0 (default) never\n# spins.\nreceive_spin_us = 0\n";
        let keys: Vec<_> = keys_stating_a_default(old)
            .iter()
            .map(|k| k.split(':').next().unwrap().to_string())
            .collect();
        assert_eq!(keys, ["algo.gamma", "transport.receive_spin_us"]);
    }
}
