//! Fuzz entry point of the wire types: what a receiver does with bytes it finds in shared memory.
//!
//! One function per decoder of untrusted bytes, shared by the property tests
//! (`proto/tests/fuzz_wire.rs`, stable, fixed seed and case count) and the cargo-fuzz targets
//! (`fuzz/`, nightly); ARCHITECTURE.md, "Fuzzing". An entry takes any bytes, must return (never
//! panic, never allocate beyond a fixed bound) and says whether the input was accepted, so a
//! test can show that its generator reaches past the first check.
//!
//! Input layout: the first byte picks the [`WireKind`] (modulo the number of kinds); the rest
//! fills the value's bytes in order, the rest zero, skipping the RGB images, which no check reads
//! (so a short input reaches every step's fields, not only the first image). A
//! [`WireKind::WeightsHeader`] takes its header first, the rest of the input is its payload.

use std::mem::{offset_of, size_of};
use std::ops::Range;

use bytemuck::Pod;

use crate::transport::boxed_zeroed;
use crate::wire::{
    CHUNK_LEN, Chunk, ChunkHeader, MAX_BATCH, OBS_BYTES, PriorityUpdate, SampleRequest,
    SampledBatch, SampledTransition, StepRecord, WeightsHeader,
};
use crate::wire_console::{DEPTH_BYTES, Frame, HumanCommand, WatchRequest};

/// Every wire type decoded from shared memory, in selector order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WireKind {
    StepRecord,
    ChunkHeader,
    Chunk,
    WeightsHeader,
    SampleRequest,
    SampledBatch,
    PriorityUpdate,
    WatchRequest,
    HumanCommand,
    Frame,
}

impl WireKind {
    pub const ALL: [WireKind; 10] = [
        WireKind::StepRecord,
        WireKind::ChunkHeader,
        WireKind::Chunk,
        WireKind::WeightsHeader,
        WireKind::SampleRequest,
        WireKind::SampledBatch,
        WireKind::PriorityUpdate,
        WireKind::WatchRequest,
        WireKind::HumanCommand,
        WireKind::Frame,
    ];

    fn size(self) -> usize {
        match self {
            WireKind::StepRecord => size_of::<StepRecord>(),
            WireKind::ChunkHeader => size_of::<ChunkHeader>(),
            WireKind::Chunk => size_of::<Chunk>(),
            WireKind::WeightsHeader => size_of::<WeightsHeader>(),
            WireKind::SampleRequest => size_of::<SampleRequest>(),
            WireKind::SampledBatch => size_of::<SampledBatch>(),
            WireKind::PriorityUpdate => size_of::<PriorityUpdate>(),
            WireKind::WatchRequest => size_of::<WatchRequest>(),
            WireKind::HumanCommand => size_of::<HumanCommand>(),
            WireKind::Frame => size_of::<Frame>(),
        }
    }

    /// The byte ranges of the value that the input fills: all but the images.
    fn filled(self) -> Vec<Range<usize>> {
        let step_images = |first: usize, stride: usize, n: usize| -> Vec<Range<usize>> {
            (0..n)
                .map(|i| {
                    let at = first + i * stride + offset_of!(StepRecord, rgb);
                    at..at + OBS_BYTES
                })
                .collect()
        };
        let images = match self {
            WireKind::StepRecord => step_images(0, 0, 1),
            WireKind::Chunk => {
                step_images(offset_of!(Chunk, steps), size_of::<StepRecord>(), CHUNK_LEN)
            }
            WireKind::SampledBatch => step_images(
                offset_of!(SampledBatch, items) + offset_of!(SampledTransition, step),
                size_of::<SampledTransition>(),
                MAX_BATCH,
            ),
            // The RGB image and the depth map lie side by side at the frame's start.
            WireKind::Frame => {
                let rgb_and_depth = 0..offset_of!(Frame, depth) + DEPTH_BYTES;
                vec![rgb_and_depth]
            }
            _ => Vec::new(),
        };
        let mut out = Vec::with_capacity(images.len() + 1);
        let mut at = 0;
        for img in images {
            out.push(at..img.start);
            at = img.end;
        }
        out.push(at..self.size());
        out
    }
}

/// Decodes `data` as the wire type its first byte picks and validates it; true when accepted.
pub fn wire(data: &[u8]) -> bool {
    let Some((&sel, rest)) = data.split_first() else {
        return false;
    };
    let kind = WireKind::ALL[sel as usize % WireKind::ALL.len()];
    match kind {
        WireKind::StepRecord => fill::<StepRecord>(kind, rest).validate().is_ok(),
        WireKind::ChunkHeader => fill::<ChunkHeader>(kind, rest).validate().is_ok(),
        WireKind::Chunk => {
            let c = fill::<Chunk>(kind, rest);
            // What receivers read after validation must be in bounds too.
            let _ = c.valid_steps().len();
            c.validate().is_ok()
        }
        WireKind::WeightsHeader => {
            let n = size_of::<WeightsHeader>().min(rest.len());
            let (head, payload) = rest.split_at(n);
            fill::<WeightsHeader>(kind, head).validate(payload).is_ok()
        }
        WireKind::SampleRequest => fill::<SampleRequest>(kind, rest).validate().is_ok(),
        WireKind::SampledBatch => {
            let b = fill::<SampledBatch>(kind, rest);
            let _ = b.valid_items().len();
            b.validate().is_ok()
        }
        WireKind::PriorityUpdate => {
            let u = fill::<PriorityUpdate>(kind, rest);
            let _ = u.valid_items().len();
            u.validate().is_ok()
        }
        WireKind::WatchRequest => fill::<WatchRequest>(kind, rest).validate().is_ok(),
        WireKind::HumanCommand => fill::<HumanCommand>(kind, rest).validate().is_ok(),
        WireKind::Frame => fill::<Frame>(kind, rest).validate().is_ok(),
    }
}

/// The fuzz input that decodes as exactly `value` (its images zero): for seeds and for
/// generators that mutate valid values.
pub fn wire_input<T: Pod>(kind: WireKind, value: &T) -> Vec<u8> {
    let bytes = bytemuck::bytes_of(value);
    let sel = WireKind::ALL.iter().position(|k| *k == kind).unwrap_or(0) as u8;
    let mut out = vec![sel];
    if bytes.len() == kind.size() {
        for r in kind.filled() {
            out.extend_from_slice(&bytes[r]);
        }
    }
    out
}

/// A zeroed `T` with `input` laid over its filled ranges (see the module docs).
fn fill<T: Pod>(kind: WireKind, input: &[u8]) -> Box<T> {
    let mut v = boxed_zeroed::<T>();
    let dst = bytemuck::bytes_of_mut(&mut *v);
    let mut src = input;
    for r in kind.filled() {
        if src.is_empty() {
            break;
        }
        let n = r.len().min(src.len());
        dst[r.start..r.start + n].copy_from_slice(&src[..n]);
        src = &src[n..];
    }
    v
}
