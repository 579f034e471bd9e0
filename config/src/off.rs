//! `"off"`: the explicit value of an optional setting.
//!
//! TOML has no null, so an `Option<T>` field whose `None` means "disabled" or "unlimited" could
//! not be written in a file, only left out, and leaving it out gives the default. With
//! `#[serde(with = "hippo_config::off")]` the field reads a `T` or the string `"off"` (`None`), and
//! writes `None` back as `"off"`, so `default.toml` can show it and `--set key=off` can turn it off.

use serde::de::{self, Deserialize, Deserializer};
use serde::ser::{Serialize, Serializer};

/// The word for `None`.
pub const OFF: &str = "off";

pub fn serialize<T: Serialize, S: Serializer>(v: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(v) => v.serialize(s),
        None => s.serialize_str(OFF),
    }
}

pub fn deserialize<'de, T, D>(d: D) -> Result<Option<T>, D::Error>
where
    T: Deserialize<'de>,
    D: Deserializer<'de>,
{
    // The word first: a string-valued `T` (a path) must not swallow "off".
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum OrOff<T> {
        Word(String),
        Value(T),
    }
    match OrOff::<T>::deserialize(d)? {
        OrOff::Value(v) => Ok(Some(v)),
        OrOff::Word(w) if w == OFF => Ok(None),
        OrOff::Word(w) => {
            let as_t = T::deserialize(de::value::StringDeserializer::<de::value::Error>::new(
                w.clone(),
            ));
            as_t.map(Some).map_err(|_| {
                de::Error::custom(format!("expected a value or \"{OFF}\", got \"{w}\""))
            })
        }
    }
}

#[cfg(test)]
mod tests {
    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct S {
        #[serde(with = "super")]
        steps: Option<u32>,
        #[serde(with = "super")]
        distance_m: Option<f64>,
        #[serde(with = "super", default)]
        snapshot: Option<std::path::PathBuf>,
    }

    #[test]
    fn off_reads_and_writes_as_none_and_values_pass_through() {
        let s: S = toml::from_str("steps = \"off\"\ndistance_m = 0.005").unwrap();
        assert_eq!(
            s,
            S {
                steps: None,
                distance_m: Some(0.005),
                snapshot: None
            }
        );
        let text = toml::to_string(&s).unwrap();
        assert_eq!(
            text,
            "steps = \"off\"\ndistance_m = 0.005\nsnapshot = \"off\"\n"
        );
        assert_eq!(toml::from_str::<S>(&text).unwrap(), s);
        let e = toml::from_str::<S>("steps = \"of\"\ndistance_m = 1.0").unwrap_err();
        assert!(e.to_string().contains("\"of\""), "{e}");
        assert!(toml::from_str::<S>("steps = -3\ndistance_m = 1.0").is_err());
        // A string-valued setting reads any other string as its value.
        let s: S = toml::from_str("steps = 1\ndistance_m = 1.0\nsnapshot = \"runs/x\"").unwrap();
        assert_eq!(s.snapshot.as_deref(), Some(std::path::Path::new("runs/x")));
    }
}
