//! Typed errors for colon construction and file loading.

use std::path::PathBuf;

/// Everything that can go wrong building a colon. File problems never panic.
#[derive(Debug, thiserror::Error)]
pub enum ColonError {
    #[error("unknown colon preset {0} (presets are 1 simple, 2 complex, 3 complex test)")]
    UnknownPreset(u8),
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: parse error: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {bytes} bytes, more than the {max} an anatomy file may have")]
    TooLarge { path: PathBuf, bytes: u64, max: u64 },
    #[error("{path}: unsupported mesh format (expected .vtk, .obj or .stl)")]
    UnsupportedFormat { path: PathBuf },
    #[error("{path}: {what} index {index} out of range (count {count})")]
    IndexOutOfRange {
        path: PathBuf,
        what: &'static str,
        index: i64,
        count: usize,
    },
    #[error("{path}: non-finite value in {what}")]
    NonFinite { path: PathBuf, what: &'static str },
    #[error("{path}: mesh is empty ({vertices} vertices, {triangles} triangles)")]
    EmptyMesh {
        path: PathBuf,
        vertices: usize,
        triangles: usize,
    },
    #[error(
        "{path}: the mid-line lies outside the surface at {outside} of {checked} points checked \
         (more than a quarter: wrong path, wrong units or wrong surface)"
    )]
    PathOutsideSurface {
        path: PathBuf,
        outside: usize,
        checked: usize,
    },
    #[error(
        "unknown colon {0:?}: the names are 1, 2, 3 (presets) and the bundled real colons \
         (`hippo-sim colons` lists them)"
    )]
    UnknownColon(String),
    #[error("{path}: bad JSON: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{path}: {message}")]
    BadPath { path: PathBuf, message: String },
    #[error("landmarks {path}: {message}")]
    BadLandmarks { path: PathBuf, message: String },
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("procedural generation failed for seed {seed}: {message}")]
    Generation { seed: u64, message: String },
}
