//! hippo-config: the one front-end to a run's TOML file, shared by every binary.
//!
//! A run has one config file with a section per concern (`[run]`, `[algo]`, `[transport]`,
//! `[launch]`, `[actor]`, `[supervisor]`, `[sim]`, `[replay]`, `[learner]`); each crate defines
//! the types of its own sections. This crate only knows the file's shape:
//!
//! - [`RunFileArgs`]: the `--config FILE` (repeatable, later files win key by key) and
//!   `--set section.key=value` flags every binary takes, in the same form;
//! - [`RunFile`]: the merged table, which refuses an unknown section and any non-finite number
//!   (NaN or infinity is never a meaningful setting), and hands out typed sections;
//! - [`off`]: the explicit `"off"` of an optional setting, which TOML cannot write as `None`;
//! - [`check`]: range checks that name the offending key;
//! - [`init_logging`]: the one logging set-up (stderr, plain text unless a terminal);
//! - [`fuzz`]: the fuzz entry point of `--set` parsing.
//!
//! It sits at the bottom of the crate graph with `hippo-proto`, and knows nothing of the
//! transport, torch or the simulator, so `hippo-sim` can read the same file.

mod args;
pub mod check;
mod error;
mod file;
pub mod fuzz;
mod logging;
pub mod off;

pub use args::RunFileArgs;
pub use error::ConfigError;
pub use file::{RunFile, SECTIONS, parse_table};
pub use logging::init_logging;
