//! hippo-sim: the colon simulator.
//!
//! Architecture invariant: a pure, deterministic library. It knows nothing of torch, iceoryx2 or
//! tokio; the same seed and the same actions give the same frames, rewards and metrics.

// Geometry and vision (colon shapes, meshes, camera, target detection).
pub mod colon;
/// The mesh loaders' fuzz entry point.
pub mod fuzz;
pub mod render;
pub mod target;
pub mod wall_cue;

// Dynamics, task and evaluation (endoscope, contacts, reward, safety, metrics, expert, env).
pub mod endoscope;
pub mod env;
pub mod expert;
pub mod metrics;
pub mod percentile;
pub mod physics;
pub mod reward;
pub mod safety;
pub mod segment_table;
pub mod supervisor;
mod validate;
pub mod vecenv;

// The task API most callers need.
pub use endoscope::{Action, ActionError};
pub use env::{ColonSpec, Env, EnvConfig, EnvError, Observation, Privileged, Step, StepInfo};
pub use metrics::{EpisodeMetrics, SegmentMetrics};
pub use reward::Outcome;
pub use safety::SafetyMode;
pub use supervisor::{ScriptedSupervisor, Supervisor, SupervisorConfig, SupervisorView};
pub use vecenv::VecEnv;
