//! Decoded tensors and what goes wrong decoding them: the types both formats (`weights`,
//! `checkpoint_file`, framed by `container`) hand out, and the copy into a live network.

use tch::Tensor;
use thiserror::Error;

use crate::config::ModelConfig;

/// Why encoded bytes could not be decoded or applied.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum DecodeError {
    #[error(
        "a hippo {0} of format 1 (pre-safetensors), which is no longer read; retrain or convert it"
    )]
    Format1(&'static str),
    #[error("truncated: the length prefix needs {needed} bytes, {available} present")]
    Truncated { needed: u64, available: usize },
    #[error("no single `crc32` in the header's `__metadata__`: not written by hippo, or damaged")]
    NoChecksum,
    #[error("checksum mismatch: stored {stored:#010x}, computed {computed:#010x}")]
    Checksum { stored: u32, computed: u32 },
    #[error("not a valid safetensors file: {0}")]
    Container(String),
    #[error("format {found:?}, this binary reads {expected:?}")]
    Format { expected: String, found: String },
    #[error("tensor `{name}` is {found}, hippo writes F32")]
    Dtype { name: String, found: String },
    #[error("header is not valid JSON: {0}")]
    Json(String),
    #[error("architecture mismatch: {}", .0.join("; "))]
    Architecture(Vec<String>),
}

/// One decoded tensor: name, shape and values.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedArray {
    pub name: String,
    pub dims: Vec<i64>,
    pub data: Vec<f32>,
}

/// Compares decoded arrays against the live tensors by name and shape; lists every difference.
pub fn architecture_diff(have: &[(String, Tensor)], got: &[NamedArray]) -> Vec<String> {
    let mut diffs = Vec::new();
    for (name, t) in have {
        match got.iter().find(|a| &a.name == name) {
            None => diffs.push(format!("`{name}` missing from the file")),
            Some(a) if a.dims != t.size() => diffs.push(format!(
                "`{name}` shape {:?} here, {:?} in the file",
                t.size(),
                a.dims
            )),
            Some(_) => {}
        }
    }
    for a in got {
        if !have.iter().any(|(n, _)| n == &a.name) {
            diffs.push(format!("`{}` in the file is not a parameter here", a.name));
        }
    }
    diffs
}

/// Refuses an architecture (named by a file) whose parameter count is not the number of values
/// the file holds in `got`, before anything is built for it: a header of a few bytes naming
/// terabyte-sized layers made the network's construction abort the process.
pub fn check_holds(cfg: &ModelConfig, got: &[NamedArray]) -> Result<(), DecodeError> {
    let held: u64 = got.iter().map(|a| a.data.len() as u64).sum();
    match cfg.parameter_count() {
        Some(n) if n == held => Ok(()),
        need => Err(DecodeError::Architecture(vec![format!(
            "the architecture needs {} parameters, the file holds {held}",
            need.map_or_else(
                || "an invalid or overflowing number of".into(),
                |n| n.to_string()
            )
        )])),
    }
}

/// Copies decoded arrays into the live tensors (same names and shapes, checked first).
pub fn assign_tensors(have: &[(String, Tensor)], got: &[NamedArray]) -> Result<(), DecodeError> {
    let diffs = architecture_diff(have, got);
    if !diffs.is_empty() {
        return Err(DecodeError::Architecture(diffs));
    }
    let _guard = tch::no_grad_guard();
    for (name, t) in have {
        if let Some(a) = got.iter().find(|a| &a.name == name) {
            let src = Tensor::from_slice(&a.data)
                .view(a.dims.as_slice())
                .to_device(t.device());
            let mut dst = t.shallow_clone();
            dst.copy_(&src);
        }
    }
    Ok(())
}
