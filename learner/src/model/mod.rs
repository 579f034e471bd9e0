//! The policy network: used with gradients by the learner and without by the actors.
//!
//! Architecture (paper sec. 3.1): a Nature-style CNN (conv 8/4, 4/2, 3/2, ReLU, linear to 128)
//! on the 128x128 RGB image scaled to [0, 1], concatenated with the state vector (the paper's 4-d
//! target vector, then our 3-d wall cue, zero when off: `hippo_proto::TARGET_DIM`) into the
//! 135-d state (the paper's 132 plus the cue), a shared ReLU layer, and four heads:
//! - translation: a Gaussian over the pre-squash u in R^3 whose mean is a linear head and whose
//!   log standard deviation is one state-independent parameter per dimension (as in PPO's
//!   continuous-control setups: simple, stable, and its entropy is a plain function of it);
//!   the executed translation is tanh(u) in [-1, 1]^3, with the exact density including the tanh
//!   Jacobian (see [`dist`]);
//! - bend: a categorical over 0 forward, 1 backward, 2 left, 3 right, 4 none;
//! - value: V(s), and the agent-only value V^A(s) (trained on agent steps only; the baseline of
//!   the human advantage A^H).

pub mod config;
pub mod dist;
pub mod drive;
pub mod net;
pub mod policy;
pub mod precision;
pub mod weights;

pub use config::ModelConfig;
pub use net::{PolicyNet, PolicyOutput};
pub use policy::{ActOutput, ObsBatch, Policy, RngState};
pub use precision::{Precision, PrecisionPref};

use serde::{Deserialize, Serialize};
use tch::Device;

/// Where tensors live.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DevicePref {
    /// CUDA when libtorch sees a GPU, else the CPU.
    #[default]
    Auto,
    Cpu,
    Cuda,
}

impl DevicePref {
    /// The device to build on. `Cuda` without a GPU is an error rather than a silent CPU run.
    pub fn device(self) -> Result<Device, crate::error::ModelError> {
        match self {
            DevicePref::Auto => Ok(Device::cuda_if_available()),
            DevicePref::Cpu => Ok(Device::Cpu),
            DevicePref::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
            DevicePref::Cuda => Err(crate::error::ModelError::Config(
                "device = cuda but libtorch sees no CUDA device".into(),
            )),
        }
    }
}

/// Sets libtorch's intra-op thread count (process-wide) and one inter-op thread.
pub fn set_threads(n: usize) {
    tch::set_num_threads(n.max(1) as i32);
}
