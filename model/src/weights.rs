//! The weights broadcast payload: the architecture plus every parameter, deterministic bytes, in
//! the safetensors container of `container`:
//!
//! ```text
//! __metadata__: { crc32, format: "hippo-weights/2", model: <ModelConfig as JSON> }
//! tensors: every parameter, F32, under its VarStore name (`conv1.weight`, ...)
//! ```
//!
//! proto's `WeightsHeader` carries its own CRC of the whole payload for the transport; the
//! container's makes a payload self-checking when it is stored or handed over some other way.

use std::collections::BTreeMap;

use crate::config::ModelConfig;
use crate::container;
use crate::json_diff::{json_diff, to_json_value};
use crate::net::PolicyNet;
use crate::tensor_io::{self, DecodeError};

/// The `format` entry of a payload's `__metadata__`.
pub const WEIGHTS_FORMAT: &str = "hippo-weights/2";
/// The `__metadata__` entry holding the architecture.
const MODEL_KEY: &str = "model";

/// Serializes the architecture and every parameter of `net`.
pub fn encode_weights(net: &PolicyNet) -> Result<Vec<u8>, tch::TchError> {
    let json =
        serde_json::to_string(net.config()).map_err(|e| tch::TchError::Convert(e.to_string()))?;
    let fields = BTreeMap::from([(MODEL_KEY, json.as_str())]);
    container::encode(WEIGHTS_FORMAT, &fields, &net.sorted_variables())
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

/// Checks checksum, container and format, and decodes.
pub fn decode_weights(bytes: &[u8]) -> Result<DecodedWeights, DecodeError> {
    let d = container::decode(WEIGHTS_FORMAT, bytes, |_| true)?;
    let model = d
        .fields
        .get(MODEL_KEY)
        .ok_or_else(|| DecodeError::Json(format!("no `{MODEL_KEY}` in `__metadata__`")))?;
    let config_json = serde_json::from_str(model)
        .map_err(|e| DecodeError::Json(format!("`{MODEL_KEY}`: {e}")))?;
    Ok(DecodedWeights {
        config_json,
        tensors: d.tensors,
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
