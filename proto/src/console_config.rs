//! `[console]`: the live console (`hippo-console`), read by the console and by the launcher
//! (which starts it and prints its address).

use serde::{Deserialize, Serialize};

use hippo_config::ConfigError;

/// The `[console]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ConsoleConfig {
    /// Address the page is served on. Anything but a loopback address needs `access_token`: the
    /// page lets whoever opens it drive the endoscopes.
    pub bind: String,
    /// Port of the page; 0 picks a free one (the launcher passes one it picked).
    pub port: u16,
    /// Secret the page's address must carry (`?token=...`) before it or its WebSocket answers.
    /// "off": none, allowed only on a loopback address.
    #[schemars(with = "Option<String>")]
    #[serde(with = "hippo_config::off")]
    pub access_token: Option<String>,
    /// Translation command of a key just pressed, in (0, 1]; holding the key raises it linearly
    /// to 1 over `full_command_after_s` (the paper: the longer a key is held, the larger the
    /// command).
    pub min_command: f64,
    /// Seconds a translation key must be held for the full command.
    pub full_command_after_s: f64,
    /// How often a held key's command is sent again, s (the actor hands the env back when they
    /// stop for `actor.person_lapse_s`).
    pub command_interval_s: f64,
    /// How often the watch heartbeat of each watched env is sent, s (well inside
    /// `actor.watch_lapse_s`).
    pub watch_interval_s: f64,
    /// Browsers connected at once; more are refused (counted).
    pub max_clients: u32,
    /// Largest message a browser may send, bytes; larger ones are refused (counted).
    pub max_message_bytes: u32,
}

impl Default for ConsoleConfig {
    fn default() -> Self {
        ConsoleConfig {
            bind: "127.0.0.1".into(),
            port: 0,
            access_token: None,
            min_command: 0.2,
            full_command_after_s: 2.0,
            command_interval_s: 0.05,
            watch_interval_s: 0.5,
            max_clients: 16,
            max_message_bytes: 1024,
        }
    }
}

impl ConsoleConfig {
    /// Range checks, and the rule that only loopback may go without a token.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let ip: std::net::IpAddr = self.bind.parse().map_err(|_| {
            ConfigError::invalid("console.bind", &self.bind, "must be an IP address")
        })?;
        if !ip.is_loopback() && self.access_token.as_deref().is_none_or(str::is_empty) {
            return Err(ConfigError::invalid(
                "console.bind",
                &self.bind,
                "binding beyond loopback needs console.access_token",
            ));
        }
        if let Some(t) = &self.access_token
            && (t.len() < 16
                || !t
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'))
        {
            return Err(ConfigError::invalid(
                "console.access_token",
                "(hidden)",
                "use at least 16 of [A-Za-z0-9_-]",
            ));
        }
        if !(self.min_command > 0.0 && self.min_command <= 1.0) {
            return Err(ConfigError::invalid(
                "console.min_command",
                self.min_command,
                "must be in (0, 1]",
            ));
        }
        for (key, v) in [
            ("console.full_command_after_s", self.full_command_after_s),
            ("console.command_interval_s", self.command_interval_s),
            ("console.watch_interval_s", self.watch_interval_s),
        ] {
            if !(v.is_finite() && (0.001..=60.0).contains(&v)) {
                return Err(ConfigError::invalid(key, v, "must be within 0.001..=60 s"));
            }
        }
        if self.max_clients == 0 || self.max_message_bytes < 64 {
            return Err(ConfigError::invalid(
                "console.max_clients",
                self.max_clients,
                "max_clients must be >= 1 and max_message_bytes >= 64",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beyond_loopback_needs_a_token() {
        assert!(ConsoleConfig::default().validate().is_ok());
        let open = ConsoleConfig {
            bind: "0.0.0.0".into(),
            ..ConsoleConfig::default()
        };
        let e = open.validate().unwrap_err().to_string();
        assert!(e.contains("access_token"), "{e}");
        let with_token = ConsoleConfig {
            access_token: Some("0123456789abcdef".into()),
            ..open
        };
        assert!(with_token.validate().is_ok());
        let short = ConsoleConfig {
            access_token: Some("short".into()),
            ..with_token
        };
        assert!(short.validate().is_err());
    }
}
