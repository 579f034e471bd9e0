//! The small pieces the actor and the evaluator share: the run clock and append-only logs.

use std::fs::File;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use crate::error::ActorError;

/// Unix time now, s (0 if the clock is before 1970).
pub fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Opens `path` for appending (JSON-lines logs), creating it.
pub fn open_append(path: &Path) -> Result<File, ActorError> {
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|source| ActorError::Io {
            path: path.display().to_string(),
            source,
        })
}
