//! The weights broadcast payload: the architecture plus every parameter, deterministic bytes.
//!
//! ```text
//! magic "HIPPOWTS" | format: u32 = 1 | model config: u32 length + JSON | tensor section
//! (see `tensor_io`) | CRC-32 (IEEE) of everything before it: u32
//! ```
//!
//! proto's `WeightsHeader` carries its own CRC of the whole payload for the transport; the trailer
//! here makes a payload self-checking when it is stored or handed over some other way.

use tch::Tensor;

use super::config::ModelConfig;
use super::net::PolicyNet;
use crate::tensor_io::{self, DecodeError, Reader};

pub const WEIGHTS_MAGIC: &[u8; 8] = b"HIPPOWTS";
pub const WEIGHTS_FORMAT: u32 = 1;

/// Serializes the architecture and every parameter of `net` (sorted by name).
pub fn encode(net: &PolicyNet) -> Result<Vec<u8>, tch::TchError> {
    encode_parts(net.config(), &net.sorted_variables())
}

fn encode_parts(cfg: &ModelConfig, vars: &[(String, Tensor)]) -> Result<Vec<u8>, tch::TchError> {
    let numel: usize = vars.iter().map(|(_, t)| t.numel()).sum();
    let mut out = Vec::with_capacity(numel * 4 + 4096);
    out.extend_from_slice(WEIGHTS_MAGIC);
    tensor_io::put_u32(&mut out, WEIGHTS_FORMAT);
    let json = serde_json::to_vec(cfg).map_err(|e| tch::TchError::Convert(e.to_string()))?;
    tensor_io::put_u32(&mut out, json.len() as u32);
    out.extend_from_slice(&json);
    tensor_io::encode_tensors(&mut out, vars)?;
    let crc = crc32fast::hash(&out);
    tensor_io::put_u32(&mut out, crc);
    Ok(out)
}

/// A decoded payload, not yet applied to a network.
pub struct DecodedWeights {
    pub config_json: serde_json::Value,
    pub tensors: Vec<tensor_io::NamedArray>,
}

impl DecodedWeights {
    /// The architecture the payload was written for.
    pub fn model_config(&self) -> Result<ModelConfig, DecodeError> {
        serde_json::from_value(self.config_json.clone())
            .map_err(|e| DecodeError::Json(e.to_string()))
    }
}

/// Checks magic, format and checksum, and decodes.
pub fn decode(bytes: &[u8]) -> Result<DecodedWeights, DecodeError> {
    if bytes.len() < 4 {
        return Err(DecodeError::Truncated {
            offset: 0,
            needed: 4,
            available: bytes.len(),
        });
    }
    let (body, tail) = bytes.split_at(bytes.len() - 4);
    let mut r = Reader::new(body);
    r.header(WEIGHTS_MAGIC, WEIGHTS_FORMAT)?;
    let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    let computed = crc32fast::hash(body);
    if stored != computed {
        return Err(DecodeError::Checksum { stored, computed });
    }
    let config_json = r.json()?;
    let tensors = r.tensors()?;
    if r.remaining() != 0 {
        return Err(DecodeError::Trailing(r.remaining()));
    }
    Ok(DecodedWeights {
        config_json,
        tensors,
    })
}

/// Decodes `bytes` and copies them into `net`; refuses another architecture, naming the
/// differing config keys or tensors.
pub fn load_into(net: &PolicyNet, bytes: &[u8]) -> Result<(), DecodeError> {
    let d = decode(bytes)?;
    let here = tensor_io::to_json_value(net.config())?;
    let diffs = tensor_io::json_diff(&here, &d.config_json);
    if !diffs.is_empty() {
        return Err(DecodeError::Architecture(diffs));
    }
    tensor_io::assign(&net.sorted_variables(), &d.tensors)
}
