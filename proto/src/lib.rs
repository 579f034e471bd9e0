//! hippo-proto: the wire types and the shared-memory transport.
//!
//! Architecture invariant: this is the only crate that names iceoryx2. Every other crate talks
//! through the typed wrappers here, so the shared-memory format lives in exactly one place.

pub mod error;
pub mod wire;

pub use error::WireError;
pub use wire::*;
pub mod config;
