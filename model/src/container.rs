//! The one container of the weights payload and the checkpoint file: a plain safetensors file
//! (Python's `safetensors.safe_open` reads either), hippo's header in its `__metadata__`.
//!
//! ```text
//! n: u64 LE | header: n bytes of JSON, padded with spaces to a multiple of 8:
//!   { "__metadata__": { "crc32": "<8 hex digits>", "format": "hippo-<kind>/2", <fields> },
//!     "<name>": { "dtype": "F32", "shape": [..], "data_offsets": [begin, end] }, ... }
//! | data: every tensor's f32 LE values (C order), in name order, back to back
//! ```
//!
//! `<fields>` are the caller's (string values; JSON where they hold structure). The format marker
//! keeps one kind from being read as the other.
//!
//! **The CRC-32** (IEEE, `crc32fast`) covers every byte of the file, length prefix, header and
//! data, except its own eight digits, which count as ASCII `0` (`00000000`) when it is computed:
//! a checksum stored inside the header cannot cover itself, and a trailer after the data would
//! make the file invalid safetensors. Decoding checks it before it parses anything: the digits
//! follow the bytes `"crc32":"`, which must occur exactly once in the header (a string value
//! cannot contain them, its quotes are escaped; only a key ending in `crc32` could, and hippo
//! writes no other), and the parsed `__metadata__` must then hold those same digits under
//! `crc32`. The writer puts the key first, so a file hippo wrote has its digits at byte 34; the
//! reader does not rely on it.
//!
//! Then the reference reader (`safetensors::SafeTensors::read_metadata`) checks the JSON, that the
//! offsets are contiguous and cover the data exactly, and that every size matches its shape; then
//! the format marker and that every tensor is F32. Nothing is allocated beyond the input's size.

use std::collections::{BTreeMap, HashMap};

use safetensors::tensor::TensorInfo;
use safetensors::{Dtype, SafeTensors};
use serde::ser::{Serialize, SerializeMap, Serializer};
use tch::{Device, Kind, Tensor};

use crate::tensor_io::{DecodeError, NamedArray};

const CRC_KEY: &str = "crc32";
const FORMAT_KEY: &str = "format";
const CRC_FIELD: &[u8] = b"\"crc32\":\"";
const CRC_PLACEHOLDER: &[u8; 8] = b"00000000";
const LEN_BYTES: usize = 8;

/// The magics of format 1 (the hand-written container), to name them in the error.
const FORMAT_1_MAGICS: [(&[u8; 8], &str); 2] = [
    (b"HIPPOCKP", "checkpoint"),
    (b"HIPPOWTS", "weights payload"),
];

/// A decoded file: the caller's fields (without `format` and `crc32`) and the kept tensors, by
/// name.
#[derive(Debug)]
pub struct Decoded {
    pub fields: HashMap<String, String>,
    pub tensors: Vec<NamedArray>,
}

/// The header as safetensors lays it out; written here rather than by `safetensors::serialize`,
/// whose `__metadata__` is a `HashMap` and comes out in a different order on every call (the
/// payload's bytes must be a function of the parameters).
struct Header<'a> {
    metadata: &'a BTreeMap<&'a str, &'a str>,
    tensors: &'a [(&'a str, TensorInfo)],
}

impl Serialize for Header<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(1 + self.tensors.len()))?;
        map.serialize_entry("__metadata__", self.metadata)?;
        for (name, info) in self.tensors {
            map.serialize_entry(name, info)?;
        }
        map.end()
    }
}

/// Writes `tensors` (copied to the CPU as f32) and `fields` as a hippo safetensors file of
/// `format`.
pub fn encode(
    format: &str,
    fields: &BTreeMap<&str, &str>,
    tensors: &[(String, Tensor)],
) -> Result<Vec<u8>, tch::TchError> {
    let convert = |what: String| tch::TchError::Convert(what);
    if fields.contains_key(CRC_KEY) || fields.contains_key(FORMAT_KEY) {
        return Err(convert(format!(
            "`{CRC_KEY}` and `{FORMAT_KEY}` are the container's keys"
        )));
    }
    let mut metadata = fields.clone();
    metadata.insert(FORMAT_KEY, format);
    // Parsed below as ASCII, so the placeholder is valid UTF-8 by construction.
    metadata.insert(CRC_KEY, "00000000");

    let mut sorted: Vec<&(String, Tensor)> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    if let Some(w) = sorted.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(convert(format!("tensor `{}` given twice", w[0].0)));
    }
    let mut infos = Vec::with_capacity(sorted.len());
    let mut offset = 0;
    for (name, t) in &sorted {
        let shape = t
            .size()
            .iter()
            .map(|&d| usize::try_from(d))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| convert(format!("tensor `{name}` has a negative dimension")))?;
        let end = offset + t.numel() * 4;
        infos.push((
            name.as_str(),
            TensorInfo {
                dtype: Dtype::F32,
                shape,
                data_offsets: (offset, end),
            },
        ));
        offset = end;
    }
    let mut header = serde_json::to_vec(&Header {
        metadata: &metadata,
        tensors: &infos,
    })
    .map_err(|e| convert(e.to_string()))?;
    // safetensors aligns the data to 8 bytes, with spaces (valid JSON whitespace).
    header.resize(header.len().next_multiple_of(LEN_BYTES), b' ');
    let crc_at = LEN_BYTES
        + crc_digits_at(&header).map_err(|_| convert("a field's key ends in `crc32`".into()))?;

    let mut out = Vec::with_capacity(LEN_BYTES + header.len() + offset);
    out.extend_from_slice(&(header.len() as u64).to_le_bytes());
    out.extend_from_slice(&header);
    for (_, t) in &sorted {
        let start = out.len();
        let n = t.numel();
        out.resize(start + n * 4, 0);
        t.f_to_kind(Kind::Float)?
            .f_to_device(Device::Cpu)?
            .f_contiguous()?
            .f_copy_data_u8(&mut out[start..], n)?;
        // libtorch copies native-endian values; safetensors is little-endian.
        if cfg!(target_endian = "big") {
            out[start..].chunks_exact_mut(4).for_each(<[u8]>::reverse);
        }
    }
    let crc = crc32fast::hash(&out);
    out[crc_at..crc_at + 8].copy_from_slice(format!("{crc:08x}").as_bytes());
    Ok(out)
}

/// Checks the checksum, the container and `format`, then decodes the fields and the tensors whose
/// name passes `keep` (the others are validated by the container but not converted: a
/// checkpoint's optimiser state is twice the policy's size, and the policy-weights reader has no
/// use for it).
pub fn decode(
    format: &str,
    bytes: &[u8],
    keep: impl Fn(&str) -> bool,
) -> Result<Decoded, DecodeError> {
    if let Some((_, what)) = FORMAT_1_MAGICS.iter().find(|(m, _)| bytes.starts_with(*m)) {
        return Err(DecodeError::Format1(what));
    }
    let crc_at = LEN_BYTES + crc_digits_at(header_of(bytes)?)?;
    let digits = &bytes[crc_at..crc_at + 8];
    let stored = std::str::from_utf8(digits)
        .ok()
        .filter(|s| s.bytes().all(|b| b.is_ascii_hexdigit()))
        .and_then(|s| u32::from_str_radix(s, 16).ok())
        .ok_or(DecodeError::NoChecksum)?;
    let mut h = crc32fast::Hasher::new();
    h.update(&bytes[..crc_at]);
    h.update(CRC_PLACEHOLDER);
    h.update(&bytes[crc_at + 8..]);
    let computed = h.finalize();
    if stored != computed {
        return Err(DecodeError::Checksum { stored, computed });
    }

    let (n, meta) =
        SafeTensors::read_metadata(bytes).map_err(|e| DecodeError::Container(e.to_string()))?;
    let mut fields = meta.metadata().clone().unwrap_or_default();
    // The digits checked must be the header's own `crc32`, not bytes that only look like it.
    if fields.remove(CRC_KEY).as_deref().map(str::as_bytes) != Some(digits) {
        return Err(DecodeError::NoChecksum);
    }
    let found = fields.remove(FORMAT_KEY).unwrap_or_default();
    if found != format {
        return Err(DecodeError::Format {
            expected: format.into(),
            found,
        });
    }
    let data = &bytes[LEN_BYTES + n..];
    let mut infos: Vec<(String, &TensorInfo)> = meta.tensors().into_iter().collect();
    infos.sort_by(|a, b| a.0.cmp(&b.0));
    let mut tensors = Vec::new();
    for (name, info) in infos {
        if info.dtype != Dtype::F32 {
            return Err(DecodeError::Dtype {
                name,
                found: info.dtype.to_string(),
            });
        }
        if !keep(&name) {
            continue;
        }
        let (begin, end) = info.data_offsets;
        let raw = data
            .get(begin..end)
            .ok_or_else(|| DecodeError::Container(format!("`{name}` lies outside the data")))?;
        let dims = info
            .shape
            .iter()
            .map(|&d| i64::try_from(d))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| DecodeError::Container(format!("`{name}` has a dimension over i64")))?;
        // A plain copy: `raw` need not be aligned for f32, the destination is.
        let mut data = vec![0f32; raw.len() / 4];
        bytemuck::cast_slice_mut::<f32, u8>(&mut data).copy_from_slice(raw);
        if cfg!(target_endian = "big") {
            data.iter_mut()
                .for_each(|x| *x = f32::from_bits(u32::from_le(x.to_bits())));
        }
        tensors.push(NamedArray { name, dims, data });
    }
    Ok(Decoded { fields, tensors })
}

/// Stamps the checksum `encode` would write into the `crc32` digits of `bytes` (fuzzing:
/// `crate::fuzz::restamp`); false, `bytes` unchanged, when the header has no single field.
pub fn restamp(bytes: &mut [u8]) -> bool {
    let Ok(at) = header_of(bytes).and_then(crc_digits_at) else {
        return false;
    };
    let at = LEN_BYTES + at;
    bytes[at..at + 8].copy_from_slice(CRC_PLACEHOLDER);
    let crc = crc32fast::hash(bytes);
    bytes[at..at + 8].copy_from_slice(format!("{crc:08x}").as_bytes());
    true
}

/// The JSON header of `bytes`, bounds-checked against the length prefix.
fn header_of(bytes: &[u8]) -> Result<&[u8], DecodeError> {
    let truncated = |needed: u64| DecodeError::Truncated {
        needed,
        available: bytes.len(),
    };
    let len: [u8; LEN_BYTES] = bytes
        .get(..LEN_BYTES)
        .and_then(|b| b.try_into().ok())
        .ok_or(truncated(LEN_BYTES as u64))?;
    let n = u64::from_le_bytes(len);
    let end = n.saturating_add(LEN_BYTES as u64);
    usize::try_from(end)
        .ok()
        .and_then(|end| bytes.get(LEN_BYTES..end))
        .ok_or(truncated(end))
}

/// Where the eight checksum digits start in `header`; the key must occur exactly once.
fn crc_digits_at(header: &[u8]) -> Result<usize, DecodeError> {
    let mut hits = header
        .windows(CRC_FIELD.len())
        .enumerate()
        .filter(|(_, w)| *w == CRC_FIELD)
        .map(|(i, _)| i + CRC_FIELD.len());
    match (hits.next(), hits.next()) {
        (Some(at), None) if at + 9 <= header.len() && header[at + 8] == b'"' => Ok(at),
        _ => Err(DecodeError::NoChecksum),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields() -> BTreeMap<&'static str, &'static str> {
        BTreeMap::from([("note", "{\"crc32\":\"ffffffff\"}")])
    }

    fn tensors() -> Vec<(String, Tensor)> {
        vec![
            ("b".into(), Tensor::from_slice(&[1f32, -2.5, 3.0])),
            ("a".into(), Tensor::from_slice(&[0.5f32; 6]).view([2, 3])),
        ]
    }

    #[test]
    fn crc_digits_sit_right_after_the_length_and_the_key() {
        let bytes = encode("test/1", &fields(), &tensors()).unwrap();
        assert_eq!(&bytes[8..34], b"{\"__metadata__\":{\"crc32\":\"");
        // The JSON-escaped look-alike in a field does not count as a second key.
        let d = decode("test/1", &bytes, |_| true).unwrap();
        assert_eq!(
            d.fields.get("note").map(String::as_str),
            Some(fields()["note"])
        );
        assert_eq!(d.tensors.len(), 2);
        assert_eq!(d.tensors[0].name, "a");
        assert_eq!(d.tensors[0].dims, [2, 3]);
    }

    #[test]
    fn the_containers_keys_are_not_fields() {
        let bad = BTreeMap::from([("format", "x")]);
        assert!(encode("test/1", &bad, &tensors()).is_err());
        let twice = vec![tensors().remove(0), tensors().remove(0)];
        assert!(encode("test/1", &fields(), &twice).is_err());
    }

    /// Rewrites the header of a valid file to `edit(header)` and re-stamps the checksum, as a
    /// file that is well-formed but wrong would arrive.
    fn restamped(edit: impl Fn(&str) -> String) -> Vec<u8> {
        let bytes = encode("test/1", &fields(), &tensors()).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
        let mut new = edit(header).into_bytes();
        new.resize(new.len().next_multiple_of(8), b' ');
        let mut out = (new.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&new);
        out.extend_from_slice(&bytes[8 + n..]);
        let at = 8
            + CRC_FIELD.len()
            + new
                .windows(CRC_FIELD.len())
                .position(|w| w == CRC_FIELD)
                .unwrap();
        out[at..at + 8].copy_from_slice(CRC_PLACEHOLDER);
        let crc = crc32fast::hash(&out);
        out[at..at + 8].copy_from_slice(format!("{crc:08x}").as_bytes());
        out
    }

    #[test]
    fn a_well_formed_but_wrong_header_is_refused() {
        assert!(decode("test/1", &restamped(str::to_owned), |_| true).is_ok());
        let e = decode("test/1", &restamped(|h| h.replace("F32", "F16")), |_| true);
        assert!(matches!(e, Err(DecodeError::Container(_))), "{e:?}");
        // The same size in another dtype passes the container and is refused here.
        let e = decode(
            "test/1",
            &restamped(|h| h.replace("\"F32\",\"shape\":[2,3]", "\"I32\",\"shape\":[2,3]")),
            |_| true,
        );
        assert!(matches!(e, Err(DecodeError::Dtype { .. })), "{e:?}");
        let e = decode(
            "test/1",
            &restamped(|h| h.replace("[2,3]", "[3,2]")),
            |_| true,
        )
        .unwrap();
        assert_eq!(
            e.tensors[0].dims,
            [3, 2],
            "the container's shapes, checked by the caller"
        );
        let e = decode(
            "test/1",
            &restamped(|h| h.replace("[0,24]", "[0,20]")),
            |_| true,
        );
        assert!(matches!(e, Err(DecodeError::Container(_))), "{e:?}");
        let e = decode("other/1", &restamped(str::to_owned), |_| true);
        assert!(matches!(e, Err(DecodeError::Format { .. })), "{e:?}");
        // A second `crc32` key (JSON maps keep the last one) is refused before parsing.
        let e = decode(
            "test/1",
            &restamped(|h| h.replacen("\"format\"", "\"crc32\":\"00000000\",\"format\"", 1)),
            |_| true,
        );
        assert!(matches!(e, Err(DecodeError::NoChecksum)), "{e:?}");
        // The key moved out of `__metadata__`, into a tensor's entry (unknown keys pass there).
        let moved = restamped(|h| {
            h.replacen("\"crc32\":", "\"was\":", 1).replacen(
                "\"dtype\"",
                "\"crc32\":\"00000000\",\"dtype\"",
                1,
            )
        });
        let e = decode("test/1", &moved, |_| true);
        assert!(matches!(e, Err(DecodeError::NoChecksum)), "{e:?}");
    }

    #[test]
    fn a_length_beyond_the_file_is_truncation_not_an_allocation() {
        let mut bytes = encode("test/1", &fields(), &tensors()).unwrap();
        bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(matches!(
            decode("test/1", &bytes, |_| true),
            Err(DecodeError::Truncated { .. })
        ));
    }
}
