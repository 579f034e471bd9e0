//! hippo-proto: the wire types, the shared-memory transport and the metrics server.
//!
//! Architecture invariant: this is the only crate that names iceoryx2. Every other crate talks
//! through the typed wrappers here, so the shared-memory format lives in exactly one place.
//!
//! * [`wire`]: every `#[repr(C)]` type that crosses a process boundary, with `validate()`
//!   (the live console's in `wire_console`).
//! * [`transport`]: typed publishers / subscribers over iceoryx2 (see its module docs).
//! * [`metrics`]: a Prometheus registry per process served at `/metrics`.
//! * [`config`]: the run config sections shared by several processes.
//! * [`fuzz`]: the fuzz entry point of the wire types (ARCHITECTURE.md, "Fuzzing").
//! * [`stop`]: SIGTERM / SIGINT latched into one sticky stop flag (installed first in `main`).

pub mod config;
mod console_config;
mod error;
pub mod fuzz;
pub mod metrics;
pub mod private_file;
pub mod stop;
pub mod transport;
mod wire;
mod wire_console;

pub use error::WireError;
pub use transport::boxed_zeroed;
pub use wire::*;
pub use wire_console::*;
