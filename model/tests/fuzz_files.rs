//! The weights payload and the checkpoint file over arbitrary bytes and over valid files edited
//! and re-checksummed (hippo_model::fuzz; the cargo-fuzz targets `weights`, `checkpoint` and
//! their `_restamped` forms run the same entries): decoding returns Ok or a typed error, never
//! panics, never allocates what the file does not hold.

use hippo_model::fuzz::{checkpoint, checkpoint_restamped, restamp, weights, weights_restamped};
use hippo_model::{ModelConfig, PolicyNet, encode_weights};
use hippo_testkit::fuzz::fuzz;
use proptest::prelude::*;
use tch::Device;

mod common;

fn tiny_weights() -> Vec<u8> {
    encode_weights(&PolicyNet::new(&ModelConfig::tiny(), Device::Cpu, 3).unwrap()).unwrap()
}

fn tiny_checkpoint() -> Vec<u8> {
    common::checkpoint_of(&PolicyNet::new(&ModelConfig::tiny(), Device::Cpu, 3).unwrap())
}

/// `file` with its JSON header replaced by `edit(header)`, re-padded, re-prefixed and
/// re-checksummed: a well-formed file with wrong contents.
fn with_header(file: &[u8], edit: impl Fn(&str) -> String) -> Vec<u8> {
    // An earlier edit may have broken the framing: then this edit leaves the file as it is.
    let Some(n) = file
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap()) as usize)
    else {
        return file.to_vec();
    };
    let Some(Ok(header)) = file
        .get(8..8usize.saturating_add(n))
        .map(std::str::from_utf8)
    else {
        return file.to_vec();
    };
    let mut new = edit(header.trim_end()).into_bytes();
    new.resize(new.len().next_multiple_of(8), b' ');
    let mut out = (new.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&new);
    out.extend_from_slice(&file[8 + n..]);
    restamp(&mut out);
    out
}

/// Numbers a header edit puts in place of one of the header's numbers.
const NUMBERS: [&str; 12] = [
    "0",
    "1",
    "-1",
    "3",
    "36",
    "35",
    "4294967296",
    "1099511627776",
    "9223372036854775807",
    "18446744073709551615",
    "1e30",
    "0.5",
];

/// Replaces the `which`-th number of `header` (a run of digits) by `NUMBERS[by]`.
fn replace_number(header: &str, which: usize, by: usize) -> String {
    let b = header.as_bytes();
    let runs: Vec<(usize, usize)> = {
        let mut v = Vec::new();
        let mut i = 0;
        while i < b.len() {
            if b[i].is_ascii_digit() {
                let s = i;
                while i < b.len() && b[i].is_ascii_digit() {
                    i += 1;
                }
                v.push((s, i));
            } else {
                i += 1;
            }
        }
        v
    };
    // The checksum's digits are not a number of the contents.
    let Some(&(s, e)) = runs.get(which % runs.len().max(1)) else {
        return header.to_owned();
    };
    format!("{}{}{}", &header[..s], NUMBERS[by], &header[e..])
}

#[derive(Debug, Clone)]
enum Edit {
    /// A number of the header replaced.
    Number(usize, usize),
    /// A byte anywhere, then the checksum re-stamped.
    Byte(usize, u8),
    /// The file cut at a point.
    Cut(usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let e = prop_oneof![
        3 => (any::<usize>(), 0..NUMBERS.len()).prop_map(|(w, b)| Edit::Number(w, b)),
        2 => (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Byte(p, b)),
        1 => any::<usize>().prop_map(Edit::Cut),
    ];
    prop::collection::vec(e, 0..3)
}

fn edited(file: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut f = file.to_vec();
    for e in edits {
        match *e {
            Edit::Number(w, b) => f = with_header(&f, |h| replace_number(h, w, b)),
            Edit::Byte(p, b) => {
                if !f.is_empty() {
                    let at = p % f.len();
                    f[at] = b;
                }
            }
            Edit::Cut(p) => f.truncate(p % (f.len() + 1)),
        }
    }
    f
}

#[test]
fn arbitrary_bytes_never_panic_a_decoder() {
    let bytes = prop::collection::vec(any::<u8>(), 0..2048);
    fuzz("model/weights-bytes", 1_000, bytes.clone(), |b| weights(b));
    fuzz("model/checkpoint-bytes", 1_000, bytes.clone(), |b| {
        checkpoint(b)
    });
    // Past the checksum: arbitrary bytes behind a header that names the CRC field.
    let framed = bytes.prop_map(|tail| {
        let head = br#"{"__metadata__":{"crc32":"00000000","format":"hippo-weights/2"}"#;
        let mut h = head.to_vec();
        h.extend_from_slice(&tail);
        let mut f = (h.len() as u64).to_le_bytes().to_vec();
        f.extend_from_slice(&h);
        f
    });
    fuzz("model/weights-framed", 1_000, framed, |b| {
        weights_restamped(b)
    });
}

#[test]
fn edited_valid_files_are_decoded_or_refused_never_panic() {
    let (w, c) = (tiny_weights(), tiny_checkpoint());
    let run = fuzz("model/weights-edited", 2_000, edits(), |e| {
        weights(&edited(&w, e))
    });
    assert!(run.accepted > 0 && run.accepted < run.cases, "{run:?}");
    let run = fuzz("model/checkpoint-edited", 1_500, edits(), |e| {
        checkpoint(&edited(&c, e))
    });
    assert!(run.accepted > 0 && run.accepted < run.cases, "{run:?}");
    // The restamping entries on the unedited files (what the cargo-fuzz corpus starts from).
    assert!(weights_restamped(&w) && checkpoint_restamped(&c));
}

/// Regression (found by `edited_valid_files_are_decoded_or_refused_never_panic`): a payload
/// whose architecture names layers far larger than the parameters it holds. Building that
/// network allocated what the header said (a terabyte here) and aborted the process; the
/// architecture's parameter count must now match the values in the file before anything is
/// built.
#[test]
fn an_architecture_larger_than_the_file_is_refused_before_it_is_built() {
    for (file, entry) in [
        (tiny_weights(), weights as fn(&[u8]) -> bool),
        (tiny_checkpoint(), checkpoint),
    ] {
        for key in ["feature_dim", "hidden_dim"] {
            // The architecture is JSON inside a JSON string in the weights (quotes escaped),
            // plain JSON in the checkpoint: the digits after the key, either way.
            let bad = with_header(&file, |h| {
                let at = h.find(key).unwrap();
                let s = at + h[at..].find(|c: char| c.is_ascii_digit()).unwrap();
                let e = s + h[s..].find(|c: char| !c.is_ascii_digit()).unwrap();
                format!("{}1099511627776{}", &h[..s], &h[e..])
            });
            assert!(!entry(&bad), "{key}");
        }
        assert!(entry(&file));
    }
}

/// The count the readers compare with a file is the network's own.
#[test]
fn the_parameter_count_of_an_architecture_is_its_networks() {
    let no_hidden = ModelConfig {
        hidden_dim: 0,
        ..ModelConfig::tiny()
    };
    for cfg in [ModelConfig::default(), ModelConfig::tiny(), no_hidden] {
        let net = PolicyNet::new(&cfg, Device::Cpu, 0).unwrap();
        let n: i64 = net
            .sorted_variables()
            .iter()
            .map(|(_, t)| t.numel() as i64)
            .sum();
        assert_eq!(cfg.parameter_count(), Some(n as u64), "{cfg:?}");
    }
    let overflow = ModelConfig {
        feature_dim: i64::MAX,
        ..ModelConfig::tiny()
    };
    assert_eq!(overflow.parameter_count(), None);
}
