//! Fuzz entry points of the weights payload and the checkpoint file (ARCHITECTURE.md,
//! "Fuzzing"): shared by the property tests (`model/tests/fuzz_files.rs`) and the cargo-fuzz
//! targets (`fuzz/`). Each takes any bytes, returns whether they were accepted, and must never
//! panic nor allocate beyond what the input holds.
//!
//! The `*_restamped` entries first give the input a valid checksum ([`restamp`]), as a file
//! that is damaged before it is checksummed, or written by a hostile peer, arrives: without it
//! a fuzzer never gets past the CRC to the container, the JSON and the architecture.

use std::path::Path;

use tch::Device;

use crate::checkpoint_file::{decode_checkpoint, policy_weights_from_checkpoint};
use crate::container;
use crate::policy::Policy;

/// An actor's first weights: decoded, the architecture they name built, the parameters loaded.
pub fn weights(data: &[u8]) -> bool {
    Policy::from_weights(data, Device::Cpu, 0).is_ok()
}

/// A checkpoint file: the whole decode, and the policy-weights reader the actors use.
pub fn checkpoint(data: &[u8]) -> bool {
    let whole = decode_checkpoint(data).is_ok();
    let policy = policy_weights_from_checkpoint(Path::new("<fuzz>"), data).is_ok();
    whole && policy
}

/// [`weights`] of `data` with a valid checksum.
pub fn weights_restamped(data: &[u8]) -> bool {
    let mut v = data.to_vec();
    restamp(&mut v);
    weights(&v)
}

/// [`checkpoint`] of `data` with a valid checksum.
pub fn checkpoint_restamped(data: &[u8]) -> bool {
    let mut v = data.to_vec();
    restamp(&mut v);
    checkpoint(&v)
}

/// Writes the checksum the container would have written over `bytes` into its `crc32` field;
/// false (and `bytes` unchanged) when there is no single such field.
pub fn restamp(bytes: &mut [u8]) -> bool {
    container::restamp(bytes)
}
