//! The merged run file: layers, overrides, the known sections, typed sections.

use std::path::Path;

use serde::de::DeserializeOwned;

use crate::error::ConfigError;

/// Every section a run file may have, in the order `deploy/configs/default.toml` lists them. A
/// section is defined by the crate of the process that owns it; the file is the same for all.
pub const SECTIONS: &[&str] = &[
    "run",
    "algo",
    "transport",
    "launch",
    "actor",
    "supervisor",
    "sim",
    "replay",
    "learner",
    "console",
];

/// A run's config: the files layered in order, then the `--set` overrides. Every binary reads
/// its sections from it; a section that is absent reads as its defaults.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunFile {
    table: toml::Table,
}

impl RunFile {
    /// An empty file: every section at its defaults.
    pub fn new() -> RunFile {
        RunFile::default()
    }

    /// The files in order (a later file's keys replace an earlier one's, tables merge key by
    /// key), then `sets` (`section.key=value`), checked for unknown sections and non-finite
    /// numbers.
    pub fn load<P: AsRef<Path>>(files: &[P], sets: &[String]) -> Result<RunFile, ConfigError> {
        let mut file = RunFile::new();
        for path in files {
            file.layer(read_table(path.as_ref())?);
        }
        for s in sets {
            file.set_spec(s)?;
        }
        file.check()?;
        Ok(file)
    }

    /// A file from TOML text (tests, configs written by the launcher), checked as [`load`].
    ///
    /// [`load`]: RunFile::load
    pub fn from_text(text: &str) -> Result<RunFile, ConfigError> {
        let file = RunFile {
            table: parse_table(text)?,
        };
        file.check()?;
        Ok(file)
    }

    /// Merges `upper` over the current table: tables merge recursively, anything else is replaced.
    pub fn layer(&mut self, upper: toml::Table) {
        merge(&mut self.table, upper);
    }

    /// Applies one `section.key=value` override. The value is read as a TOML value when it parses
    /// as one, else as a string, so `actors=3`, `kl=false` and `run_id=abc` all work.
    pub fn set_spec(&mut self, spec: &str) -> Result<(), ConfigError> {
        let bad = |why: &str| ConfigError::invalid("--set", spec, why);
        let (path, raw) = spec
            .split_once('=')
            .ok_or_else(|| bad("expected section.key=value"))?;
        self.set_path(path.trim(), parse_value(raw.trim()))
            .map_err(|e| match e {
                ConfigError::Invalid { why, .. } => bad(&why),
                other => other,
            })
    }

    /// Sets the value at a dotted `path` (`section.key`, `sim.colon.kind`, ...), creating tables on
    /// the way. A binary's own flags (`--metrics-port`, `--colon`, ...) are applied this way, so a
    /// flag and the matching `--set` mean the same thing.
    pub fn set_path(&mut self, path: &str, value: toml::Value) -> Result<(), ConfigError> {
        let keys: Vec<&str> = path.split('.').collect();
        if keys.len() < 2 || keys.iter().any(|k| k.is_empty()) {
            return Err(ConfigError::invalid(
                path,
                "",
                "expected section.key (at least one dot)",
            ));
        }
        let mut cur = &mut self.table;
        for k in &keys[..keys.len() - 1] {
            let entry = cur
                .entry(k.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            cur = entry.as_table_mut().ok_or_else(|| {
                ConfigError::invalid(path, "", format!("{k} is a value, not a table"))
            })?;
        }
        cur.insert(keys[keys.len() - 1].to_string(), value);
        Ok(())
    }

    /// The value at a dotted `path`, if set.
    pub fn get(&self, path: &str) -> Option<&toml::Value> {
        let mut keys = path.split('.');
        let mut cur = self.table.get(keys.next()?)?;
        for k in keys {
            cur = cur.as_table()?.get(k)?;
        }
        Some(cur)
    }

    /// Section `name` as `T`, or `T::default()` when the file has none. `T` should deny unknown
    /// fields: a typo must not fall back to a default silently.
    pub fn section<T: DeserializeOwned + Default>(&self, name: &str) -> Result<T, ConfigError> {
        section(&self.table, name)
    }

    /// The whole table (to write the run's resolved config for its processes).
    pub fn table(&self) -> &toml::Table {
        &self.table
    }

    /// The whole file as TOML text.
    pub fn to_text(&self) -> String {
        // A table of plain TOML values always serializes.
        toml::to_string(&self.table).unwrap_or_default()
    }

    /// Unknown sections, values outside a section, and non-finite numbers anywhere.
    pub fn check(&self) -> Result<(), ConfigError> {
        for (name, v) in &self.table {
            if !SECTIONS.contains(&name.as_str()) {
                return Err(ConfigError::UnknownSection {
                    section: name.clone(),
                });
            }
            if !v.is_table() {
                return Err(ConfigError::invalid(
                    name.clone(),
                    v,
                    "a section must be a table ([name] ...)",
                ));
            }
        }
        for (name, v) in &self.table {
            finite(&mut name.clone(), v)?;
        }
        Ok(())
    }
}

/// Section `name` of a plain table as `T` (absent: `T::default()`).
fn section<T: DeserializeOwned + Default>(
    table: &toml::Table,
    name: &str,
) -> Result<T, ConfigError> {
    match table.get(name) {
        None => Ok(T::default()),
        Some(v) => v
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Section {
                section: name.into(),
                message: e.message().to_string(),
            }),
    }
}

/// Parses TOML text into a table.
pub fn parse_table(text: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>()
        .map_err(|source| ConfigError::Parse {
            path: "<text>".into(),
            source: Box::new(source),
        })
}

fn read_table(path: &Path) -> Result<toml::Table, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.display().to_string(),
        source,
    })?;
    parse_table(&text).map_err(|e| match e {
        ConfigError::Parse { source, .. } => ConfigError::Parse {
            path: path.display().to_string(),
            source,
        },
        other => other,
    })
}

fn merge(lower: &mut toml::Table, upper: toml::Table) {
    for (k, v) in upper {
        match (lower.get_mut(&k), v) {
            (Some(toml::Value::Table(l)), toml::Value::Table(u)) => merge(l, u),
            (_, v) => {
                lower.insert(k, v);
            }
        }
    }
}

fn parse_value(raw: &str) -> toml::Value {
    match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

/// NaN and infinities are refused wherever they appear: no setting means "infinitely long" (an
/// unbounded option is written `"off"` or 0, as its doc says), and NaN compares false with
/// every range check.
fn finite(path: &mut String, v: &toml::Value) -> Result<(), ConfigError> {
    match v {
        toml::Value::Float(f) if !f.is_finite() => Err(ConfigError::invalid(
            path.clone(),
            f,
            "must be a finite number",
        )),
        toml::Value::Table(t) => {
            for (k, v) in t {
                let len = path.len();
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
                finite(path, v)?;
                path.truncate(len);
            }
            Ok(())
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                let len = path.len();
                path.push_str(&format!("[{i}]"));
                finite(path, v)?;
                path.truncate(len);
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Default, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields, default)]
    struct Launch {
        actors: u32,
        duration_s: f64,
    }

    #[test]
    fn later_layers_and_sets_win_key_by_key() {
        let mut f = RunFile::from_text("[launch]\nactors = 2\nduration_s = 60.0\n").unwrap();
        f.layer(parse_table("[launch]\nactors = 4\n").unwrap());
        let l: Launch = f.section("launch").unwrap();
        assert_eq!(
            l,
            Launch {
                actors: 4,
                duration_s: 60.0
            }
        );
        f.set_spec("launch.duration_s=5.5").unwrap();
        f.set_spec("run.run_id=abc-1").unwrap();
        f.set_spec("algo.kl=false").unwrap();
        assert_eq!(
            f.get("launch.duration_s").and_then(|v| v.as_float()),
            Some(5.5)
        );
        assert_eq!(f.get("run.run_id").and_then(|v| v.as_str()), Some("abc-1"));
        assert_eq!(f.get("algo.kl").and_then(|v| v.as_bool()), Some(false));
        let absent: Launch = RunFile::new().section("launch").unwrap();
        assert_eq!(absent, Launch::default());
    }

    #[test]
    fn unknown_sections_and_non_finite_numbers_are_refused() {
        let e = RunFile::from_text("[learnr]\nthreads = 2\n").unwrap_err();
        assert!(
            e.to_string().contains("unknown config section [learnr]"),
            "{e}"
        );
        let e = RunFile::from_text("actors = 2\n").unwrap_err();
        assert!(
            e.to_string().contains("unknown config section [actors]"),
            "{e}"
        );
        let e = RunFile::from_text("[sim.reward]\ngoal_reward = nan\n").unwrap_err();
        assert!(e.to_string().contains("sim.reward.goal_reward"), "{e}");
        let e = RunFile::load::<&str>(&[], &["launch.duration_s=inf".into()]).unwrap_err();
        assert!(e.to_string().contains("launch.duration_s"), "{e}");
        let e =
            RunFile::load::<&str>(&[], &["sim.reward.center_px=[64.0, -inf]".into()]).unwrap_err();
        assert!(e.to_string().contains("sim.reward.center_px[1]"), "{e}");
    }

    #[test]
    fn malformed_overrides_and_unknown_keys_name_what_is_wrong() {
        let mut f = RunFile::new();
        for bad in ["noequals", "nosection=1", "a..b=1"] {
            let e = f.set_spec(bad).unwrap_err();
            assert!(e.to_string().contains(bad), "{e}");
        }
        f.set_spec("launch.actors=3").unwrap();
        assert!(
            f.set_spec("launch.actors.x=1").is_err(),
            "a path through a value"
        );
        f.set_spec("launch.actorz=3").unwrap();
        let e = f.section::<Launch>("launch").unwrap_err();
        assert!(
            e.to_string().contains("[launch]") && e.to_string().contains("actorz"),
            "{e}"
        );
        let e = RunFile::load(&["/nonexistent/x.toml"], &[]).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.toml"), "{e}");
    }
}
