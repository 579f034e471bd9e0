//! A small, deterministic binary encoding of named f32 tensors, shared by the weights broadcast
//! and checkpoints. Layout (all integers little-endian):
//!
//! ```text
//! count: u32
//! count x { name_len: u16, name: utf-8, ndim: u8, dims: ndim x u64, data: numel x f32 }
//! ```
//!
//! Tensors are written in the order given (callers sort by name), so equal parameters give equal
//! bytes. Reading never trusts a length: every read is bounds-checked.

use serde_json::Value;
use tch::{Device, Kind, Tensor};
use thiserror::Error;

/// Why encoded bytes could not be decoded or applied.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum DecodeError {
    #[error("truncated: needed {needed} bytes at offset {offset}, {available} left")]
    Truncated {
        offset: usize,
        needed: usize,
        available: usize,
    },
    #[error("bad magic: expected {expected:?}, found {found:?}")]
    Magic { expected: String, found: String },
    #[error("format version {found}, this binary reads {expected}")]
    Version { expected: u32, found: u32 },
    #[error("checksum mismatch: stored {stored:#010x}, computed {computed:#010x}")]
    Checksum { stored: u32, computed: u32 },
    #[error("tensor name is not utf-8 at offset {0}")]
    Name(usize),
    #[error("tensor `{name}` has {ndim} dims or too many elements")]
    Dims { name: String, ndim: usize },
    #[error("{0} trailing bytes after the last section")]
    Trailing(usize),
    #[error("header is not valid JSON: {0}")]
    Json(String),
    #[error("architecture mismatch: {}", .0.join("; "))]
    Architecture(Vec<String>),
    #[error("config mismatch, differing keys: {}", .0.join("; "))]
    Config(Vec<String>),
}

/// One decoded tensor: name, shape and values.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedArray {
    pub name: String,
    pub dims: Vec<i64>,
    pub data: Vec<f32>,
}

/// Appends a u32 LE.
pub fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// Appends the tensor section for `tensors` (name, tensor); tensors are copied to the CPU as f32.
pub fn encode_tensors(
    out: &mut Vec<u8>,
    tensors: &[(String, Tensor)],
) -> Result<(), tch::TchError> {
    put_u32(out, tensors.len() as u32);
    for (name, t) in tensors {
        let dims = t.size();
        out.extend_from_slice(&(name.len() as u16).to_le_bytes());
        out.extend_from_slice(name.as_bytes());
        out.push(dims.len() as u8);
        for d in &dims {
            out.extend_from_slice(&(*d as u64).to_le_bytes());
        }
        let n = t.numel();
        let mut buf = vec![0f32; n];
        t.f_to_kind(Kind::Float)?
            .f_to_device(Device::Cpu)?
            .f_contiguous()?
            .f_copy_data(&mut buf, n)?;
        out.reserve(n * 4);
        for x in buf {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    Ok(())
}

/// A bounds-checked cursor over untrusted bytes.
pub struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Reader { bytes, pos: 0 }
    }

    pub fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let available = self.bytes.len() - self.pos;
        if n > available {
            return Err(DecodeError::Truncated {
                offset: self.pos,
                needed: n,
                available,
            });
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    pub fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.take(1)?[0])
    }

    pub fn u16(&mut self) -> Result<u16, DecodeError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    pub fn u32(&mut self) -> Result<u32, DecodeError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    pub fn u64(&mut self) -> Result<u64, DecodeError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    pub fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    /// Checks the magic and the format version.
    pub fn header(&mut self, magic: &[u8; 8], version: u32) -> Result<(), DecodeError> {
        let found = self.take(8).map_err(|_| DecodeError::Magic {
            expected: String::from_utf8_lossy(magic).into(),
            found: "<too short>".into(),
        })?;
        if found != magic {
            return Err(DecodeError::Magic {
                expected: String::from_utf8_lossy(magic).into(),
                found: String::from_utf8_lossy(found).into(),
            });
        }
        let v = self.u32()?;
        if v != version {
            return Err(DecodeError::Version {
                expected: version,
                found: v,
            });
        }
        Ok(())
    }

    /// A u32-length-prefixed JSON value.
    pub fn json(&mut self) -> Result<Value, DecodeError> {
        let n = self.u32()? as usize;
        let b = self.take(n)?;
        serde_json::from_slice(b).map_err(|e| DecodeError::Json(e.to_string()))
    }

    /// The tensor section written by [`encode_tensors`], keeping only the tensors whose name passes `keep`: the others are
    /// bounds-checked and stepped over without converting their data (a checkpoint's optimiser
    /// state is twice the policy's size, and the policy-weights reader has no use for it).
    pub fn tensors_where(
        &mut self,
        keep: impl Fn(&str) -> bool,
    ) -> Result<Vec<NamedArray>, DecodeError> {
        let count = self.u32()? as usize;
        // Each entry takes at least 3 bytes: a count larger than that is corrupt, not a reason
        // to allocate.
        if count > self.remaining() / 3 {
            return Err(DecodeError::Truncated {
                offset: self.pos,
                needed: count * 3,
                available: self.remaining(),
            });
        }
        let mut out = Vec::with_capacity(count);
        for _ in 0..count {
            let at = self.pos;
            let len = self.u16()? as usize;
            let name = std::str::from_utf8(self.take(len)?).map_err(|_| DecodeError::Name(at))?;
            let ndim = self.u8()? as usize;
            if ndim > 8 {
                return Err(DecodeError::Dims {
                    name: name.into(),
                    ndim,
                });
            }
            let mut dims = Vec::with_capacity(ndim);
            let mut numel: u64 = 1;
            for _ in 0..ndim {
                let d = self.u64()?;
                numel = numel.checked_mul(d).ok_or(DecodeError::Dims {
                    name: name.into(),
                    ndim,
                })?;
                dims.push(d as i64);
            }
            if numel > (self.remaining() / 4) as u64 {
                return Err(DecodeError::Truncated {
                    offset: self.pos,
                    needed: (numel as usize).saturating_mul(4),
                    available: self.remaining(),
                });
            }
            let raw = self.take(numel as usize * 4)?;
            if !keep(name) {
                continue;
            }
            let data = raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            out.push(NamedArray {
                name: name.into(),
                dims,
                data,
            });
        }
        Ok(out)
    }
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
