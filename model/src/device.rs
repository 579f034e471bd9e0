//! Where the network's tensors live, and libtorch's thread count.

use serde::{Deserialize, Serialize};
use tch::Device;

use crate::error::ModelError;

/// Where tensors live.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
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
    pub fn device(self) -> Result<Device, ModelError> {
        match self {
            DevicePref::Auto => Ok(Device::cuda_if_available()),
            DevicePref::Cpu => Ok(Device::Cpu),
            DevicePref::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
            DevicePref::Cuda => Err(ModelError::Config(
                "device = cuda but libtorch sees no CUDA device".into(),
            )),
        }
    }
}

/// Sets libtorch's intra-op thread count (process-wide) and one inter-op thread.
pub fn set_threads(n: usize) {
    tch::set_num_threads(n.max(1) as i32);
}
