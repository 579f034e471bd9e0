//! The framing shared by the weights payload and the checkpoint file: one definition of the
//! layout, so the two formats cannot drift apart.
//!
//! ```text
//! magic: 8 bytes | format: u32 | header: u32 length + JSON | tensor section (see `tensor_io`)
//! | CRC-32 (IEEE) of everything before it: u32
//! ```
//!
//! All integers little-endian. Decoding checks the magic, the format and the checksum before it
//! looks at the header, and never trusts a length (see `tensor_io::Reader`).

use serde_json::Value;
use tch::Tensor;

use crate::tensor_io::{self, DecodeError, NamedArray, Reader};

/// A decoded frame: its JSON header and the tensors that were kept.
pub struct Frame {
    pub header: Value,
    pub tensors: Vec<NamedArray>,
}

/// Frames `header_json` (already serialized) and `tensors` (in the order given) under `magic`.
pub fn encode(
    magic: &[u8; 8],
    format: u32,
    header_json: &[u8],
    tensors: &[(String, Tensor)],
) -> Result<Vec<u8>, tch::TchError> {
    let numel: usize = tensors.iter().map(|(_, t)| t.numel()).sum();
    let header_len = u32::try_from(header_json.len())
        .map_err(|_| tch::TchError::Convert("frame header over 4 GiB".into()))?;
    let mut out = Vec::with_capacity(numel * 4 + header_json.len() + 4096);
    out.extend_from_slice(magic);
    tensor_io::put_u32(&mut out, format);
    tensor_io::put_u32(&mut out, header_len);
    out.extend_from_slice(header_json);
    tensor_io::encode_tensors(&mut out, tensors)?;
    let crc = crc32fast::hash(&out);
    tensor_io::put_u32(&mut out, crc);
    Ok(out)
}

/// Checks magic, format and checksum of `bytes`, then decodes the header and the tensors whose
/// name passes `keep` (the others are checked for bounds and skipped).
pub fn decode(
    magic: &[u8; 8],
    format: u32,
    bytes: &[u8],
    keep: impl Fn(&str) -> bool,
) -> Result<Frame, DecodeError> {
    if bytes.len() < 4 {
        return Err(DecodeError::Truncated {
            offset: 0,
            needed: 4,
            available: bytes.len(),
        });
    }
    let (body, tail) = bytes.split_at(bytes.len() - 4);
    let mut r = Reader::new(body);
    r.header(magic, format)?;
    let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    let computed = crc32fast::hash(body);
    if stored != computed {
        return Err(DecodeError::Checksum { stored, computed });
    }
    let header = r.json()?;
    let tensors = r.tensors_where(keep)?;
    if r.remaining() != 0 {
        return Err(DecodeError::Trailing(r.remaining()));
    }
    Ok(Frame { header, tensors })
}
