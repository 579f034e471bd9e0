//! What a browser may send, parsed strictly: anything else is refused with a cause, counted in
//! `hippo_console_refused_total{cause}`, and the connection goes on.

use serde::Deserialize;

use hippo_proto::MAX_ENVS;
use hippo_proto::transport::spec::MAX_ACTORS;

/// One message from the browser.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// Show this actor's env.
    Watch { actor: u32, env: u32 },
    /// A key went down or up (`KeyboardEvent.key`).
    Key { key: String, down: bool },
    /// Every key is up (the page lost focus).
    ReleaseAll,
}

/// Why a message was refused (the metric's `cause` label).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    TooLarge,
    BadJson,
    BadField,
    OutOfRange,
    SecondController,
    NotWatching,
    Binary,
}

impl Refusal {
    pub fn cause(self) -> &'static str {
        match self {
            Refusal::TooLarge => "too_large",
            Refusal::BadJson => "bad_json",
            Refusal::BadField => "bad_field",
            Refusal::OutOfRange => "out_of_range",
            Refusal::SecondController => "second_controller",
            Refusal::NotWatching => "not_watching",
            Refusal::Binary => "binary",
        }
    }

    pub const ALL: [Refusal; 7] = [
        Refusal::TooLarge,
        Refusal::BadJson,
        Refusal::BadField,
        Refusal::OutOfRange,
        Refusal::SecondController,
        Refusal::NotWatching,
        Refusal::Binary,
    ];
}

#[derive(Deserialize)]
#[serde(tag = "t", rename_all = "snake_case", deny_unknown_fields)]
enum Raw {
    Watch { actor: i64, env: i64 },
    Key { key: String, down: bool },
    ReleaseAll {},
}

/// Parses one text message of at most `max_bytes`.
pub fn parse(text: &str, max_bytes: usize) -> Result<Input, Refusal> {
    if text.len() > max_bytes {
        return Err(Refusal::TooLarge);
    }
    let value: serde_json::Value = serde_json::from_str(text).map_err(|_| Refusal::BadJson)?;
    let raw: Raw = serde_json::from_value(value).map_err(|_| Refusal::BadField)?;
    match raw {
        Raw::Watch { actor, env } => {
            let actor = u32::try_from(actor)
                .ok()
                .filter(|a| (*a as usize) < MAX_ACTORS)
                .ok_or(Refusal::OutOfRange)?;
            let env = u32::try_from(env)
                .ok()
                .filter(|e| *e < MAX_ENVS)
                .ok_or(Refusal::OutOfRange)?;
            Ok(Input::Watch { actor, env })
        }
        Raw::Key { key, down } => {
            let known = key == "b" || key == "B" || crate::keys::Arrow::from_key(&key).is_some();
            if !known {
                return Err(Refusal::OutOfRange);
            }
            Ok(Input::Key { key, down })
        }
        Raw::ReleaseAll {} => Ok(Input::ReleaseAll),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_well_formed_messages_within_range_are_taken() {
        assert_eq!(
            parse(r#"{"t":"watch","actor":1,"env":0}"#, 1024),
            Ok(Input::Watch { actor: 1, env: 0 })
        );
        assert_eq!(
            parse(r#"{"t":"key","key":"ArrowUp","down":true}"#, 1024),
            Ok(Input::Key {
                key: "ArrowUp".into(),
                down: true
            })
        );
        assert_eq!(parse(r#"{"t":"release_all"}"#, 1024), Ok(Input::ReleaseAll));
        for (text, why) in [
            ("{not json", Refusal::BadJson),
            (r#"{"t":"fly"}"#, Refusal::BadField),
            (r#"{"t":"watch","actor":"0","env":0}"#, Refusal::BadField),
            (
                r#"{"t":"watch","actor":0,"env":0,"x":1}"#,
                Refusal::BadField,
            ),
            (r#"{"t":"watch","actor":16,"env":0}"#, Refusal::OutOfRange),
            (r#"{"t":"watch","actor":-1,"env":0}"#, Refusal::OutOfRange),
            (r#"{"t":"watch","actor":0,"env":64}"#, Refusal::OutOfRange),
            (
                r#"{"t":"key","key":"Escape","down":true}"#,
                Refusal::OutOfRange,
            ),
            (r#"{"t":"watch","actor":1e30,"env":0}"#, Refusal::BadField),
        ] {
            assert_eq!(parse(text, 1024), Err(why), "{text}");
        }
        assert_eq!(
            parse(
                &format!(r#"{{"t":"key","key":"{}","down":true}}"#, "a".repeat(2000)),
                1024
            ),
            Err(Refusal::TooLarge)
        );
    }
}
