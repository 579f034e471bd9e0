//! Heap allocation of the large wire types without building them on the stack.
//!
//! A `Chunk` is ~788 KB and a `SampledBatch` ~12.6 MB: a stack temporary would overflow a thread's
//! stack, and `vec![x; n]` of a struct writes every byte through a clone. These helpers hand out
//! zero-filled heap memory, valid for proto's [`Pod`] types (every bit pattern is a valid value;
//! `bytemuck` checks it at compile time).

use std::collections::TryReserveError;

use hippo_proto::transport::Pod;

/// A zero-filled `Box<T>` (proto's, re-exported for the replay crate's users).
pub use hippo_proto::transport::boxed_zeroed;

/// A zero-filled `Vec<T>` of length `n`, every page written (committed) now, or an error when the
/// allocation is refused, instead of an abort.
pub fn zeroed_vec<T: Pod>(n: usize) -> Result<Vec<T>, TryReserveError> {
    let mut v: Vec<T> = Vec::new();
    v.try_reserve_exact(n)?;
    v.resize(n, T::zeroed());
    Ok(v)
}
