//! Which wire types travel on which service, and what makes them safe to write in place.

use std::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;

use super::spec::{self, ServiceSpec};
use crate::error::WireError;
use crate::wire::*;

/// Plain old data: `Copy`, no pointers, no padding, and *every* bit pattern of every field is a
/// valid value. The transport relies on it to hand out `&mut T` over loaned shared memory that
/// still holds the bytes of an earlier message (the OS zero-fills new shared memory and
/// afterwards only values of `T` are written there), instead of zeroing ~0.8-12 MB per send.
/// Every wire type derives it (`bytemuck`), so the compiler checks those properties.
pub use bytemuck::Pod;

/// A zero-filled `T` on the heap, built without a stack temporary (a `Chunk` is 788 KB, a
/// `SampledBatch` 12.6 MB). All-zero is a valid value of every [`Pod`] type.
pub fn boxed_zeroed<T: Pod>() -> Box<T> {
    bytemuck::zeroed_box()
}

// The layouts have no padding where code relies on reading them as bytes (the bench, tests).
const _: () = assert!(
    std::mem::size_of::<StepRecord>()
        == OBS_BYTES + 8 + 4 * (TARGET_DIM + 3 * TRANSLATION_DIM + 7 + AXIS_OFFSET_DIM) + 4 + 8
);
const _: () = assert!(std::mem::size_of::<ChunkHeader>() == 4 * 4 + 8 * 5);
const _: () = assert!(
    std::mem::size_of::<Chunk>()
        == std::mem::size_of::<ChunkHeader>() + 8 + CHUNK_LEN * std::mem::size_of::<StepRecord>()
);

/// A fixed-size message with its home service and its receive-side check.
pub trait Message: Pod + ZeroCopySend + Debug + Send + Sync {
    /// The service this type travels on by default.
    const SERVICE: &'static ServiceSpec;
    /// Run on every received message; a failure drops it (counted by cause).
    fn check(&self) -> Result<(), WireError>;
}

impl Message for Chunk {
    const SERVICE: &'static ServiceSpec = &spec::TRANSITIONS;
    fn check(&self) -> Result<(), WireError> {
        self.validate()
    }
}

impl Message for SampleRequest {
    const SERVICE: &'static ServiceSpec = &spec::SAMPLE_REQUESTS;
    fn check(&self) -> Result<(), WireError> {
        self.validate()
    }
}

impl Message for SampledBatch {
    const SERVICE: &'static ServiceSpec = &spec::BATCHES;
    fn check(&self) -> Result<(), WireError> {
        self.validate()
    }
}

impl Message for PriorityUpdate {
    const SERVICE: &'static ServiceSpec = &spec::PRIORITIES;
    fn check(&self) -> Result<(), WireError> {
        self.validate()
    }
}
