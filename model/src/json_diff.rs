//! Key-by-key comparison of JSON configs: how a weights payload or a checkpoint names what differs
//! between the architecture (or config) it was written for and the one in force.

use serde_json::Value;

use crate::tensor_io::DecodeError;

/// `v` as the JSON value its serialized text parses to: f32 fields then compare equal to what a
/// file holds (`serde_json::to_value` widens an f32 0.95 to 0.949999988..., the text is "0.95").
pub fn to_json_value<T: serde::Serialize>(v: &T) -> Result<Value, DecodeError> {
    let text = serde_json::to_vec(v).map_err(|e| DecodeError::Json(e.to_string()))?;
    serde_json::from_slice(&text).map_err(|e| DecodeError::Json(e.to_string()))
}

/// Keys whose values differ between two JSON objects, flattened with dots (`model.hidden_dim:
/// here 128, file 64`). Keys present on one side only are listed too.
pub fn json_diff(here: &Value, file: &Value) -> Vec<String> {
    let mut out = Vec::new();
    diff_into("", here, file, &mut out);
    out
}

fn diff_into(prefix: &str, a: &Value, b: &Value, out: &mut Vec<String>) {
    match (a, b) {
        (Value::Object(ma), Value::Object(mb)) => {
            let mut keys: Vec<&String> = ma.keys().chain(mb.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match (ma.get(k), mb.get(k)) {
                    (Some(x), Some(y)) => diff_into(&p, x, y, out),
                    (Some(x), None) => out.push(format!("{p}: here {x}, absent in the file")),
                    (None, Some(y)) => out.push(format!("{p}: absent here, file {y}")),
                    (None, None) => {}
                }
            }
        }
        _ if a != b => out.push(format!("{prefix}: here {a}, file {b}")),
        _ => {}
    }
}
