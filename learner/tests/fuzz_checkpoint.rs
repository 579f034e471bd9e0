//! Checkpoint loading over arbitrary bytes and over a real checkpoint with its header's numbers
//! and bytes edited and the checksum re-stamped (hippo_learner::fuzz; the cargo-fuzz target
//! `learner_checkpoint` runs the same entry): a resume restores or refuses, never panics.

use hippo_learner::encode_checkpoint;
use hippo_learner::fuzz::{checkpoint, checkpoint_restamped, resume_config};
use hippo_model::fuzz::restamp;
use hippo_testkit::fuzz::fuzz;
use proptest::prelude::*;

mod common;

fn valid_checkpoint() -> Vec<u8> {
    let c = resume_config();
    encode_checkpoint(&common::learner_for(&c), &c).unwrap()
}

const NUMBERS: [&str; 8] = [
    "0",
    "-1",
    "1e30",
    "18446744073709551615",
    "9223372036854775807",
    "4294967296",
    "null",
    "\"x\"",
];

#[derive(Debug, Clone)]
enum Edit {
    /// The `which`-th run of digits in the header replaced by `NUMBERS[by]`.
    Number(usize, usize),
    Byte(usize, u8),
}

fn edited(file: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut f = file.to_vec();
    for e in edits {
        match *e {
            Edit::Number(which, by) => {
                let n = u64::from_le_bytes(f[..8].try_into().unwrap()) as usize;
                let Some(Ok(h)) = f.get(8..8 + n).map(std::str::from_utf8) else {
                    continue;
                };
                let starts: Vec<usize> = h
                    .char_indices()
                    .filter(|(i, c)| {
                        c.is_ascii_digit() && (*i == 0 || !h.as_bytes()[i - 1].is_ascii_digit())
                    })
                    .map(|(i, _)| i)
                    .collect();
                let Some(&s) = starts.get(which % starts.len().max(1)) else {
                    continue;
                };
                let e = h[s..]
                    .find(|c: char| !c.is_ascii_digit())
                    .map_or(h.len(), |k| s + k);
                let mut new = format!("{}{}{}", &h[..s], NUMBERS[by], &h[e..]).into_bytes();
                new.resize(new.len().next_multiple_of(8), b' ');
                let mut g = (new.len() as u64).to_le_bytes().to_vec();
                g.extend_from_slice(&new);
                g.extend_from_slice(&f[8 + n..]);
                f = g;
            }
            Edit::Byte(p, b) => {
                let at = p % f.len();
                f[at] = b;
            }
        }
    }
    restamp(&mut f);
    f
}

#[test]
fn arbitrary_bytes_never_panic_a_resume() {
    fuzz(
        "learner/checkpoint-bytes",
        1_000,
        prop::collection::vec(any::<u8>(), 0..1024),
        |b| checkpoint(b),
    );
}

#[test]
fn edited_checkpoints_are_restored_or_refused_never_panic() {
    let file = valid_checkpoint();
    assert!(checkpoint(&file) && checkpoint_restamped(&file));
    let edit = prop_oneof![
        3 => (any::<usize>(), 0..NUMBERS.len()).prop_map(|(w, b)| Edit::Number(w, b)),
        1 => (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Byte(p, b)),
    ];
    let run = fuzz(
        "learner/checkpoint-edited",
        2_000,
        prop::collection::vec(edit, 0..3),
        |e| checkpoint(&edited(&file, e)),
    );
    assert!(run.accepted > 0 && run.accepted < run.cases, "{run:?}");
}
