//! The weights broadcast payload: the architecture plus every parameter, deterministic bytes.
//!
//! ```text
//! magic "HIPPOWTS" | format: u32 = 1 | model config: u32 length + JSON | tensor section
//! (see `tensor_io`) | CRC-32 (IEEE) of everything before it: u32
//! ```
//!
//! (the framing of `frame`). proto's `WeightsHeader` carries its own CRC of the whole payload
//! for the transport; the trailer here makes a payload self-checking when it is stored or handed
//! over some other way.

use crate::config::ModelConfig;
use crate::frame;
use crate::json_diff::{json_diff, to_json_value};
use crate::net::PolicyNet;
use crate::tensor_io::{self, DecodeError};

pub const WEIGHTS_MAGIC: &[u8; 8] = b"HIPPOWTS";
pub const WEIGHTS_FORMAT: u32 = 1;

/// Serializes the architecture and every parameter of `net` (sorted by name).
pub fn encode_weights(net: &PolicyNet) -> Result<Vec<u8>, tch::TchError> {
    let json =
        serde_json::to_vec(net.config()).map_err(|e| tch::TchError::Convert(e.to_string()))?;
    frame::encode(
        WEIGHTS_MAGIC,
        WEIGHTS_FORMAT,
        &json,
        &net.sorted_variables(),
    )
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
pub fn decode_weights(bytes: &[u8]) -> Result<DecodedWeights, DecodeError> {
    let f = frame::decode(WEIGHTS_MAGIC, WEIGHTS_FORMAT, bytes, |_| true)?;
    Ok(DecodedWeights {
        config_json: f.header,
        tensors: f.tensors,
    })
}

/// Decodes `bytes` and copies them into `net`; refuses another architecture, naming the
/// differing config keys or tensors.
pub fn load_into(net: &PolicyNet, bytes: &[u8]) -> Result<(), DecodeError> {
    let d = decode_weights(bytes)?;
    let here = to_json_value(net.config())?;
    let diffs = json_diff(&here, &d.config_json);
    if !diffs.is_empty() {
        return Err(DecodeError::Architecture(diffs));
    }
    tensor_io::assign_tensors(&net.sorted_variables(), &d.tensors)
}
