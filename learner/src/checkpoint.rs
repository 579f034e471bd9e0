//! Checkpoints: everything needed to continue a run exactly.
//!
//! The file's framing is hippo-model's (`hippo_model::encode_checkpoint`: a safetensors file, the
//! one definition the actors' policy-weights reader `hippo_model::checkpoint_policy_weights`
//! reads too); this module owns its content:
//!
//! ```text
//! header { config: {algo, learner}, counters, adam_step, rng }: one `__metadata__` entry per
//! key, its value as JSON
//! tensors: every parameter, and `adam_m/<name>` and `adam_v/<name>` for each parameter
//! ```
//!
//! Written atomically (`hippo_proto::private_file::write_atomic`: an owner-only temporary, fsync,
//! rename over `<path>`, fsync of the folder), so a crash leaves either the old or the new
//! checkpoint, never a torn one. The last good checkpoint is kept beside the newest: before a
//! new one replaces `<path>`, the one there is read back, checked whole (checksum, container,
//! format) and written atomically to [`previous_path`], so at every instant `<path>` exists and
//! the previous file holds a checkpoint that could be read. A resume whose newest file cannot be
//! read (a flipped bit, a truncation, a lost file) falls back to the previous one and logs why
//! ([`load_newest_good`]). On load, the checksum catches
//! corruption, and the stored config is compared with the one in force: a different architecture
//! (`learner.model`) is always refused; other differing keys are refused unless explicitly
//! allowed, except the operational keys in [`OPERATIONAL_KEYS`] (paths, ports, limits), which may
//! change between a run and its resume.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::Device;
use thiserror::Error;

use crate::config::LearnerConfig;
use crate::learner::{Counters, Learner};
use crate::loss::LossConfig;
use hippo_model::{
    CheckpointReadError, DecodeError, NamedArray, PolicyNet, RngState, assign_tensors,
    decode_checkpoint, encode_checkpoint, json_diff, read_checkpoint_file, to_json_value, to_vec,
};
use hippo_proto::config::AlgoConfig;

/// Config keys that may differ between a checkpoint and the resumed run.
pub const OPERATIONAL_KEYS: &[&str] = &[
    "learner.max_updates",
    "learner.checkpoint_path",
    "learner.checkpoint_every",
    "learner.log_path",
    "learner.metrics_port",
    "learner.threads",
    "learner.device",
    "learner.sample_timeout_s",
    "learner.give_up_after_s",
    "learner.starved_after_s",
    "learner.broadcast_every",
    // Set by the launcher from the run's planned duration; a resumed run plans its own.
    "learner.beta_is_anneal_s",
];

#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("cannot write checkpoint {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file could not be read or decoded: the reading errors are hippo-model's, which
    /// actors and evaluators get from the same file.
    #[error(transparent)]
    Read(#[from] CheckpointReadError),
    #[error("checkpoint {path} was written for another architecture: {}", .diffs.join("; "))]
    Architecture { path: PathBuf, diffs: Vec<String> },
    #[error(
        "checkpoint {path} was written with another config (pass --allow-config-change to accept): {}",
        .diffs.join("; ")
    )]
    Config { path: PathBuf, diffs: Vec<String> },
    #[error("checkpoint {path}: {what}")]
    Content { path: PathBuf, what: String },
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// The config a checkpoint records (and a resume is compared against).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    pub algo: AlgoConfig,
    pub learner: LearnerConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    config: CheckpointConfig,
    counters: Counters,
    adam_step: u64,
    rng: RngState,
}

/// A decoded checkpoint.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    pub path: PathBuf,
    pub config: CheckpointConfig,
    /// The stored config as JSON (compared key by key).
    pub config_json: serde_json::Value,
    pub counters: Counters,
    pub adam_step: u64,
    pub rng: RngState,
    pub tensors: Vec<NamedArray>,
}

/// Serializes the learner's complete state.
pub fn encode(learner: &Learner, config: &CheckpointConfig) -> Result<Vec<u8>, CheckpointError> {
    let header = Header {
        config: config.clone(),
        counters: learner.counters,
        adam_step: learner.adam().step,
        rng: RngState::capture(&learner.rng),
    };
    let mut tensors = learner.net().sorted_variables();
    tensors.extend(learner.adam().state_tensors());
    Ok(encode_checkpoint(&header, &tensors)?)
}

/// Writes `bytes` to `path` atomically (`hippo_proto::private_file::write_atomic`: owner-only
/// temporary, fsync, rename, fsync of the folder; the temporary is removed on failure).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Write {
        path: path.to_path_buf(),
        source,
    };
    hippo_proto::private_file::write_atomic(path, io, |f| f.write_all(bytes).map_err(io))
}

/// The file that keeps the checkpoint before the newest `path`: `<stem>.previous.<ext>` in the
/// same folder (`latest.ckpt` -> `latest.previous.ckpt`).
pub fn previous_path(path: &Path) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match path.extension() {
        Some(ext) => format!("{stem}.previous.{}", ext.to_string_lossy()),
        None => format!("{stem}.previous"),
    };
    path.with_file_name(name)
}

/// Writes a checkpoint of `learner` to `path`, keeping the one it replaces (if it reads back
/// whole) at [`previous_path`]; returns the new file's size in bytes.
pub fn save(
    path: &Path,
    learner: &Learner,
    config: &CheckpointConfig,
) -> Result<usize, CheckpointError> {
    let bytes = encode(learner, config)?;
    keep_as_previous(path)?;
    write_atomic(path, &bytes)?;
    Ok(bytes.len())
}

/// Copies the checkpoint at `path` to [`previous_path`] when it reads back whole. One that does
/// not is left where it is (the new checkpoint replaces it) and the previous file keeps the
/// last good one: copying a damaged file over it would lose the only checkpoint left to resume.
fn keep_as_previous(path: &Path) -> Result<(), CheckpointError> {
    let old = match read_checkpoint_file(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => {
            tracing::warn!(path = %path.display(), "the newest checkpoint cannot be read ({e}); the previous one is kept");
            return Ok(());
        }
    };
    if let Err(e) = decode(path, &old) {
        tracing::warn!(path = %path.display(), "the newest checkpoint is damaged ({e}); the previous one is kept");
        return Ok(());
    }
    write_atomic(&previous_path(path), &old)
}

/// Reads and checks a checkpoint file (checksum, container, format, header).
pub fn load(path: &Path) -> Result<Checkpoint, CheckpointError> {
    // Bounded: a wrong path is refused before it is read whole (hippo-model's limit).
    let bytes = read_checkpoint_file(path).map_err(|source| CheckpointReadError::Io {
        path: path.into(),
        source,
    })?;
    decode(path, &bytes)
}

/// [`load`] of `path`, or, when that file cannot be read (missing, checksum, container,
/// format, truncation), of the previous checkpoint beside it ([`previous_path`]), with a
/// warning naming why. Any other refusal (a config or architecture difference) is not a reason
/// to go back: the previous file was written with the same settings. When neither reads, the
/// newest file's error is returned (the previous one's is logged).
pub fn load_newest_good(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let newest = match load(path) {
        Err(CheckpointError::Read(e)) => e,
        other => return other,
    };
    let prev = previous_path(path);
    match load(&prev) {
        Ok(ck) => {
            tracing::warn!(
                newest = %path.display(),
                previous = %prev.display(),
                version = ck.counters.updates,
                "the newest checkpoint cannot be read ({newest}); resuming from the previous one"
            );
            Ok(ck)
        }
        Err(e) => {
            if prev.exists() {
                tracing::error!(previous = %prev.display(), "the previous checkpoint cannot be read either: {e}");
            }
            Err(CheckpointError::Read(newest))
        }
    }
}

/// [`load`] from bytes; `path` only names the source in errors.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<Checkpoint, CheckpointError> {
    let dec = |source| {
        CheckpointError::Read(CheckpointReadError::Decode {
            path: path.into(),
            source,
        })
    };
    let contents = decode_checkpoint(bytes).map_err(dec)?;
    let header: Header = serde_json::from_value(contents.header.clone())
        .map_err(|e| dec(DecodeError::Json(e.to_string())))?;
    let config_json = contents
        .header
        .get("config")
        .cloned()
        .unwrap_or(serde_json::Value::Null);
    Ok(Checkpoint {
        path: path.into(),
        config: header.config,
        config_json,
        counters: header.counters,
        adam_step: header.adam_step,
        rng: header.rng,
        tensors: contents.tensors,
    })
}

impl Checkpoint {
    /// Compares the stored config with `current`. Returns the differing non-operational keys
    /// when `allow_change` (for a warning); errors on an architecture difference, and on any
    /// other difference unless `allow_change`.
    pub fn check_config(
        &self,
        current: &CheckpointConfig,
        allow_change: bool,
    ) -> Result<Vec<String>, CheckpointError> {
        let here = to_json_value(current).map_err(|e| CheckpointError::Content {
            path: self.path.clone(),
            what: e.to_string(),
        })?;
        let diffs: Vec<String> = json_diff(&here, &self.config_json)
            .into_iter()
            .filter(|d| {
                !OPERATIONAL_KEYS
                    .iter()
                    .any(|k| d.starts_with(&format!("{k}:")))
            })
            .collect();
        let (arch, other): (Vec<String>, Vec<String>) = diffs
            .into_iter()
            .partition(|d| d.starts_with("learner.model."));
        if !arch.is_empty() {
            return Err(CheckpointError::Architecture {
                path: self.path.clone(),
                diffs: arch,
            });
        }
        if !other.is_empty() && !allow_change {
            return Err(CheckpointError::Config {
                path: self.path.clone(),
                diffs: other,
            });
        }
        Ok(other)
    }

    /// Rebuilds the learner: parameters, Adam moments and step, counters, RNG. The network is
    /// built with the checkpoint's own architecture (checked against the config in force by
    /// [`check_config`](Self::check_config) beforehand).
    pub fn restore(
        &self,
        device: Device,
        adam: crate::adam::AdamConfig,
        loss_cfg: LossConfig,
        max_grad_norm: f64,
    ) -> Result<Learner, CheckpointError> {
        let content = |what: String| CheckpointError::Content {
            path: self.path.clone(),
            what,
        };
        let model = &self.config.learner.model;
        let mut learner = Learner::new(model, device, 0, adam, loss_cfg, max_grad_norm)
            .map_err(|e| content(e.to_string()))?;
        let mut want: Vec<(String, tch::Tensor)> = learner.net().sorted_variables();
        want.extend(learner.adam().state_tensors());
        assign_tensors(&want, &self.tensors).map_err(|e| match e {
            DecodeError::Architecture(diffs) => CheckpointError::Architecture {
                path: self.path.clone(),
                diffs,
            },
            other => CheckpointError::Read(CheckpointReadError::Decode {
                path: self.path.clone(),
                source: other,
            }),
        })?;
        learner.adam_mut().step = self.adam_step;
        learner.counters = self.counters;
        learner.rng = self.rng.restore().map_err(content)?;
        learner.seed_libtorch();
        Ok(learner)
    }
}

/// Bit-level equality of two networks' parameters (tests and resume checks).
pub fn same_parameters(a: &PolicyNet, b: &PolicyNet) -> bool {
    let (va, vb) = (a.sorted_variables(), b.sorted_variables());
    va.len() == vb.len()
        && va
            .iter()
            .zip(&vb)
            .all(|((na, ta), (nb, tb))| na == nb && bit_equal(ta, tb))
}

/// Bit-level equality of two f32 tensors (NaN payloads included).
pub fn bit_equal(a: &tch::Tensor, b: &tch::Tensor) -> bool {
    if a.size() != b.size() {
        return false;
    }
    match (to_vec(a), to_vec(b)) {
        (Ok(x), Ok(y)) => x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()),
        _ => false,
    }
}
