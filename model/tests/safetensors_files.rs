//! Both file formats are plain safetensors files: the reference reader (the code Python's
//! `safetensors` package runs) parses them, they round-trip, and the checksum in `__metadata__`
//! catches a flipped byte anywhere, data or header.

use hippo_model::{
    CHECKPOINT_FORMAT, DecodeError, ModelConfig, PolicyNet, WEIGHTS_FORMAT, decode_checkpoint,
    decode_weights, encode_checkpoint, encode_weights, to_vec,
};
use safetensors::{Dtype, SafeTensors};
use tch::{Device, Tensor};

fn net() -> PolicyNet {
    PolicyNet::new(&ModelConfig::tiny(), Device::Cpu, 7).unwrap()
}

fn checkpoint_header(net: &PolicyNet) -> serde_json::Value {
    serde_json::json!({
        "config": { "algo": { "gamma": 0.99 }, "learner": { "model": net.config() } },
        "counters": { "updates": 3 },
        "adam_step": 3,
        "rng": { "seed_hex": "00ff", "stream": 0, "word_pos": "12" },
    })
}

fn checkpoint_tensors(net: &PolicyNet) -> Vec<(String, Tensor)> {
    let mut tensors = net.sorted_variables();
    let state: Vec<(String, Tensor)> = tensors
        .iter()
        .map(|(n, t)| (format!("adam_m/{n}"), t.ones_like() * 0.5))
        .collect();
    tensors.extend(state);
    tensors
}

/// The `__metadata__` map as the reference reader sees it.
fn metadata(bytes: &[u8]) -> std::collections::HashMap<String, String> {
    let (_, meta) = SafeTensors::read_metadata(bytes).unwrap();
    meta.metadata().clone().unwrap()
}

#[test]
fn the_reference_reader_lists_the_weights_tensors() {
    let net = net();
    let bytes = encode_weights(&net).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut names = st.names();
    names.sort();
    let want: Vec<String> = net.sorted_variables().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, want);
    for (name, t) in net.sorted_variables() {
        let view = st.tensor(&name).unwrap();
        assert_eq!(view.dtype(), Dtype::F32);
        let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
        assert_eq!(shape, t.size(), "{name}");
        let values: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        assert_eq!(values, to_vec(&t).unwrap(), "{name}");
    }
    let meta = metadata(&bytes);
    assert_eq!(meta["format"], WEIGHTS_FORMAT);
    let model: ModelConfig = serde_json::from_str(&meta["model"]).unwrap();
    assert_eq!(&model, net.config());
    assert_eq!(meta["crc32"].len(), 8);
}

#[test]
fn the_reference_reader_lists_the_checkpoint_tensors_and_header() {
    let net = net();
    let tensors = checkpoint_tensors(&net);
    let bytes = encode_checkpoint(&checkpoint_header(&net), &tensors).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut names = st.names();
    names.sort();
    let mut want: Vec<&str> = tensors.iter().map(|(n, _)| n.as_str()).collect();
    want.sort();
    assert_eq!(names, want);
    assert!(names.iter().any(|n| n.starts_with("adam_m/")));
    let meta = metadata(&bytes);
    assert_eq!(meta["format"], CHECKPOINT_FORMAT);
    // One entry per header key, each its value as JSON (what Python's `json.loads` reads).
    for (key, value) in checkpoint_header(&net).as_object().unwrap() {
        let parsed: serde_json::Value = serde_json::from_str(&meta[key]).unwrap();
        assert_eq!(&parsed, value, "{key}");
    }
}

#[test]
fn weights_round_trip_tensors_and_architecture() {
    let net = net();
    let bytes = encode_weights(&net).unwrap();
    let d = decode_weights(&bytes).unwrap();
    assert_eq!(&d.model_config().unwrap(), net.config());
    let vars = net.sorted_variables();
    assert_eq!(d.tensors.len(), vars.len());
    for (a, (name, t)) in d.tensors.iter().zip(&vars) {
        assert_eq!(&a.name, name);
        assert_eq!(a.dims, t.size());
        assert_eq!(a.data, to_vec(t).unwrap());
    }
}

#[test]
fn checkpoint_round_trips_tensors_and_header() {
    let net = net();
    let tensors = checkpoint_tensors(&net);
    let header = checkpoint_header(&net);
    let bytes = encode_checkpoint(&header, &tensors).unwrap();
    let d = decode_checkpoint(&bytes).unwrap();
    assert_eq!(d.header, header);
    let mut want: Vec<&(String, Tensor)> = tensors.iter().collect();
    want.sort_by(|a, b| a.0.cmp(&b.0));
    assert_eq!(d.tensors.len(), want.len());
    for (a, (name, t)) in d.tensors.iter().zip(want) {
        assert_eq!(&a.name, name);
        assert_eq!(a.dims, t.size());
        assert_eq!(a.data, to_vec(t).unwrap());
    }
    // Deterministic bytes: equal inputs, equal files (the payload is compared byte for byte).
    assert_eq!(encode_checkpoint(&header, &tensors).unwrap(), bytes);
    assert!(
        encode_checkpoint(&serde_json::json!([1, 2]), &tensors).is_err(),
        "a header is an object"
    );
}

#[test]
fn one_flipped_byte_anywhere_is_a_checksum_mismatch() {
    let net = net();
    let bytes = encode_weights(&net).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let crc = metadata(&bytes)["crc32"].clone();
    // The last data byte, the first one, a byte of a tensor's shape in the header, and the
    // length prefix's high byte (still within the file: 0x01 in the second byte adds 256).
    let shape_at = 8
        + std::str::from_utf8(&bytes[8..8 + n])
            .unwrap()
            .find("\"shape\":[")
            .unwrap()
        + 9;
    for (at, bit) in [
        (bytes.len() - 1, 0x01),
        (8 + n, 0x80),
        (shape_at, 0x01),
        (1, 0x01),
    ] {
        let mut bad = bytes.clone();
        bad[at] ^= bit;
        match decode_weights(&bad) {
            Err(DecodeError::Checksum { stored, .. }) => {
                assert_eq!(format!("{stored:08x}"), crc, "byte {at}")
            }
            Err(DecodeError::Truncated { .. }) if at == 1 => {}
            other => panic!("byte {at}: {:?}", other.err()),
        }
    }
}

#[test]
fn a_tampered_header_is_refused() {
    let net = net();
    let bytes = encode_weights(&net).unwrap();
    // The same length, the format marker changed: caught by the checksum before it is believed.
    let marker = bytes
        .windows(WEIGHTS_FORMAT.len())
        .position(|w| w == WEIGHTS_FORMAT.as_bytes())
        .unwrap();
    let mut swapped = bytes.clone();
    swapped[marker + WEIGHTS_FORMAT.len() - 1] = b'3';
    assert!(matches!(
        decode_weights(&swapped),
        Err(DecodeError::Checksum { .. })
    ));
    // The checksum's digits edited, then removed: no checksum, no trust.
    let mut digits = bytes.clone();
    digits[34..42].copy_from_slice(b"zzzzzzzz");
    assert!(matches!(
        decode_weights(&digits),
        Err(DecodeError::NoChecksum)
    ));
    let mut renamed = bytes.clone();
    renamed[26..31].copy_from_slice(b"crc33");
    assert!(matches!(
        decode_weights(&renamed),
        Err(DecodeError::NoChecksum)
    ));
    // Not JSON at all after the prefix.
    let mut garbage = bytes.clone();
    garbage[8..40].fill(b'!');
    assert!(decode_weights(&garbage).is_err());
}

#[test]
fn one_kind_is_not_read_as_the_other() {
    let net = net();
    let weights = encode_weights(&net).unwrap();
    let checkpoint = encode_checkpoint(&checkpoint_header(&net), &net.sorted_variables()).unwrap();
    let e = decode_checkpoint(&weights).unwrap_err();
    assert!(matches!(e, DecodeError::Format { .. }), "{e}");
    assert!(e.to_string().contains("hippo-weights/2"), "{e}");
    let e = decode_weights(&checkpoint).err().unwrap();
    assert!(matches!(e, DecodeError::Format { .. }), "{e}");
}

#[test]
fn format_1_files_are_refused_by_name() {
    // The first bytes of a format-1 checkpoint and weights payload (magic, format u32 = 1, ...).
    let old_checkpoint = b"HIPPOCKP\x01\x00\x00\x00\x02\x00\x00\x00{}\x00\x00\x00\x00";
    let e = decode_checkpoint(old_checkpoint).unwrap_err();
    assert_eq!(e, DecodeError::Format1("checkpoint"));
    assert_eq!(
        e.to_string(),
        "a hippo checkpoint of format 1 (pre-safetensors), which is no longer read; retrain or \
         convert it"
    );
    let e = decode_weights(b"HIPPOWTS\x01\x00\x00\x00garbage")
        .err()
        .unwrap();
    assert_eq!(e, DecodeError::Format1("weights payload"));
    // Either magic is named whichever reader meets it.
    let e = decode_weights(old_checkpoint).err().unwrap();
    assert!(e.to_string().contains("checkpoint of format 1"), "{e}");
}
