//! Typed errors of the wire layer.

use thiserror::Error;

/// Why a message was refused. Receivers count refusals by [`WireError::cause`].
#[derive(Debug, Error, Clone, PartialEq)]
pub enum WireError {
    #[error("protocol version mismatch: this binary speaks v{expected}, the peer sent v{found}")]
    ProtocolMismatch { expected: u32, found: u32 },
    #[error("field `{field}` is NaN or infinite")]
    NotFinite { field: &'static str },
    #[error("field `{field}` out of range: {value}")]
    OutOfRange { field: &'static str, value: f64 },
    #[error("field `{field}`: length {len} is not within 1..={max}")]
    BadLength {
        field: &'static str,
        len: usize,
        max: usize,
    },
    #[error("invalid flag bits {0:#010b}")]
    BadFlags(u8),
    #[error("step {index} ends the episode but is not the chunk's last step")]
    EpisodeEndInsideChunk { index: usize },
    #[error("step {index}: {source}")]
    Step {
        index: usize,
        source: Box<WireError>,
    },
    #[error("weights checksum mismatch: header {expected:#010x}, payload {actual:#010x}")]
    Checksum { expected: u32, actual: u32 },
}

impl WireError {
    /// A short stable label for metrics (`rejected_total{cause=...}`).
    pub fn cause(&self) -> &'static str {
        match self {
            WireError::ProtocolMismatch { .. } => "protocol",
            WireError::NotFinite { .. } => "not_finite",
            WireError::OutOfRange { .. } => "out_of_range",
            WireError::BadLength { .. } => "bad_length",
            WireError::BadFlags(_) => "bad_flags",
            WireError::EpisodeEndInsideChunk { .. } => "episode_end_inside",
            WireError::Step { source, .. } => source.cause(),
            WireError::Checksum { .. } => "checksum",
        }
    }
}
