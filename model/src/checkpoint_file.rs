//! The learner checkpoint file: its framing, a bounded file read, and a reader of the policy's
//! parameters alone (what an actor or an evaluator needs from a checkpoint). The container is
//! `container`'s safetensors file:
//!
//! ```text
//! __metadata__: { crc32, format: "hippo-checkpoint/2",
//!                 one entry per top-level key of the learner's header, its value as JSON:
//!                 config: {algo, learner}, counters, adam_step, rng }
//! tensors (F32): every policy parameter, then the optimiser's state, named
//! `<state>/<parameter>` (`adam_m/<name>`, `adam_v/<name>`)
//! ```
//!
//! From Python: `safe_open(path, "np").metadata()["config"]` is the run's config as JSON, and
//! the tensors load as they are. The header's content is the learner's (hippo-learner's
//! `checkpoint` module writes and restores it); this module relies on two facts of it only: the
//! architecture is the header's `config.learner.model`, and a tensor whose name holds a `/` is
//! optimiser state, not a policy parameter (parameter names are VarStore paths, joined by `.`).

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use serde_json::Value;
use tch::{Device, Tensor};
use thiserror::Error;

use crate::config::ModelConfig;
use crate::container;
use crate::error::ModelError;
use crate::net::PolicyNet;
use crate::tensor_io::{DecodeError, NamedArray, assign_tensors, check_holds};
use crate::weights::encode_weights;

/// The `format` entry of a checkpoint's `__metadata__`.
pub const CHECKPOINT_FORMAT: &str = "hippo-checkpoint/2";

/// The largest checkpoint file read. A checkpoint of the default network is ~5 MB (parameters
/// and two Adam moments); the limit keeps a wrong path (a disk image, a log) from being read into
/// memory whole before the checks refuse it.
pub const MAX_CHECKPOINT_BYTES: u64 = 4 << 30;

/// Where the header keeps the architecture the parameters were written for.
const ARCHITECTURE_POINTER: &str = "/config/learner/model";

/// The policy weights of a checkpoint file could not be read.
#[derive(Debug, Error)]
pub enum CheckpointReadError {
    #[error("checkpoint {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("checkpoint {path} is corrupt or not a checkpoint: {source}")]
    Decode { path: PathBuf, source: DecodeError },
    #[error("checkpoint {path} names an architecture that cannot be built: {source}")]
    Model { path: PathBuf, source: ModelError },
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// A decoded checkpoint: the learner's header (an object, rebuilt from the `__metadata__`
/// entries) and the tensors, by name.
#[derive(Debug, Clone)]
pub struct CheckpointContents {
    pub header: Value,
    pub tensors: Vec<NamedArray>,
}

/// Frames a checkpoint: `header` (the learner's, serializing to a JSON object; each top-level key
/// becomes one `__metadata__` entry) and `tensors` (policy parameters and optimiser state, see the
/// module docs).
pub fn encode_checkpoint(
    header: &impl serde::Serialize,
    tensors: &[(String, Tensor)],
) -> Result<Vec<u8>, tch::TchError> {
    let convert = |e: serde_json::Error| tch::TchError::Convert(e.to_string());
    // Through text, not `to_value`: an f32 field becomes the f64 nearest its shortest decimal
    // (0.95, not 0.949999988079071), as the decoded header will hold it.
    let text = serde_json::to_vec(header).map_err(convert)?;
    let Value::Object(header) = serde_json::from_slice(&text).map_err(convert)? else {
        return Err(tch::TchError::Convert(
            "a checkpoint header is a JSON object".into(),
        ));
    };
    let json = header
        .iter()
        .map(|(k, v)| Ok((k.as_str(), serde_json::to_string(v).map_err(convert)?)))
        .collect::<Result<Vec<_>, tch::TchError>>()?;
    let fields: BTreeMap<&str, &str> = json.iter().map(|(k, v)| (*k, v.as_str())).collect();
    container::encode(CHECKPOINT_FORMAT, &fields, tensors)
}

/// Checks checksum, container and format of a whole checkpoint and decodes every tensor.
pub fn decode_checkpoint(bytes: &[u8]) -> Result<CheckpointContents, DecodeError> {
    decode_where(bytes, |_| true)
}

fn decode_where(
    bytes: &[u8],
    keep: impl Fn(&str) -> bool,
) -> Result<CheckpointContents, DecodeError> {
    let d = container::decode(CHECKPOINT_FORMAT, bytes, keep)?;
    let header = d
        .fields
        .into_iter()
        .map(|(k, v)| match serde_json::from_str(&v) {
            Ok(v) => Ok((k, v)),
            Err(e) => Err(DecodeError::Json(format!("`{k}`: {e}"))),
        })
        .collect::<Result<serde_json::Map<_, _>, _>>()?;
    Ok(CheckpointContents {
        header: Value::Object(header),
        tensors: d.tensors,
    })
}

/// Reads a checkpoint file, refusing one over [`MAX_CHECKPOINT_BYTES`] (`FileTooLarge`) before
/// and while reading (a file that grows under the read is caught too).
pub fn read_checkpoint_file(path: &Path) -> std::io::Result<Vec<u8>> {
    let too_large = || {
        std::io::Error::new(
            std::io::ErrorKind::FileTooLarge,
            format!("over {MAX_CHECKPOINT_BYTES} bytes, larger than any checkpoint"),
        )
    };
    let f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    if len > MAX_CHECKPOINT_BYTES {
        return Err(too_large());
    }
    let mut bytes = Vec::with_capacity(len as usize);
    f.take(MAX_CHECKPOINT_BYTES + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > MAX_CHECKPOINT_BYTES {
        return Err(too_large());
    }
    Ok(bytes)
}

/// The policy weights inside the checkpoint file at `path`, as a broadcast payload (what
/// `Policy::from_weights` loads): the same bytes the learner would have broadcast for the
/// checkpointed network. The optimiser state is checked by the checksum but not converted.
pub fn checkpoint_policy_weights(path: &Path) -> Result<Vec<u8>, CheckpointReadError> {
    let bytes = read_checkpoint_file(path).map_err(|source| CheckpointReadError::Io {
        path: path.into(),
        source,
    })?;
    policy_weights_from_checkpoint(path, &bytes)
}

/// [`checkpoint_policy_weights`] from the file's bytes; `path` only names the source in errors.
pub fn policy_weights_from_checkpoint(
    path: &Path,
    bytes: &[u8],
) -> Result<Vec<u8>, CheckpointReadError> {
    let decode = |source| CheckpointReadError::Decode {
        path: path.into(),
        source,
    };
    let f = decode_where(bytes, is_policy_parameter).map_err(decode)?;
    let arch = f.header.pointer(ARCHITECTURE_POINTER).ok_or_else(|| {
        decode(DecodeError::Json(
            "the header has no config.learner.model".into(),
        ))
    })?;
    let cfg: ModelConfig = serde_json::from_value(arch.clone())
        .map_err(|e| decode(DecodeError::Json(format!("config.learner.model: {e}"))))?;
    check_holds(&cfg, &f.tensors).map_err(decode)?;
    // Built on the CPU from the checkpoint's own architecture; every parameter is overwritten
    // below, so the init seed does not matter.
    let net =
        PolicyNet::new(&cfg, Device::Cpu, 0).map_err(|source| CheckpointReadError::Model {
            path: path.into(),
            source,
        })?;
    assign_tensors(&net.sorted_variables(), &f.tensors).map_err(decode)?;
    Ok(encode_weights(&net)?)
}

fn is_policy_parameter(name: &str) -> bool {
    !name.contains('/')
}
