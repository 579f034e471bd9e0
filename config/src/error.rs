use thiserror::Error;

/// Errors reading or checking a run config. Each names the file, the section or the key.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("config {path} is not valid TOML: {source}")]
    Parse {
        path: String,
        source: Box<toml::de::Error>,
    },
    #[error("config section [{section}]: {message}")]
    Section { section: String, message: String },
    #[error(
        "unknown config section [{section}] (the sections are {})",
        crate::file::SECTIONS.join(", ")
    )]
    UnknownSection { section: String },
    #[error("config value {key} = {value}: {why}")]
    Invalid {
        key: String,
        value: String,
        why: String,
    },
}

impl ConfigError {
    /// An out-of-range or malformed value of `key`.
    pub fn invalid(key: impl Into<String>, value: impl ToString, why: impl Into<String>) -> Self {
        ConfigError::Invalid {
            key: key.into(),
            value: value.to_string(),
            why: why.into(),
        }
    }
}
