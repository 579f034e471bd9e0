//! hippo-model: the policy network, used with gradients by the learner and without by the actors,
//! and the two file formats that carry its parameters (the weights broadcast payload and the
//! learner checkpoint).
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
//!
//! Files: [`encode_weights`] / [`decode_weights`] (the broadcast payload),
//! [`encode_checkpoint`] / [`decode_checkpoint`] (the learner checkpoint's framing; its header
//! is the learner's business) and [`checkpoint_policy_weights`] (only the policy's parameters of
//! a checkpoint file, as a broadcast payload, without building a learner). Both are plain
//! safetensors files (readable from Python), told apart by a `format` entry in `__metadata__`
//! and checked by a CRC-32 there (`container` documents what it covers). [`fuzz`]: their fuzz
//! entry points.

mod checkpoint_file;
mod config;
mod container;
mod device;
// A namespace of formulas on purpose: callers read as `dist::gaussian_kl(..)`.
mod blocked;
pub mod dist;
mod drive;
mod error;
pub mod fuzz;
mod json_diff;
mod net;
mod policy;
mod precision;
mod tensor_io;
mod weights;

pub use checkpoint_file::{
    CHECKPOINT_FORMAT, CheckpointContents, CheckpointReadError, MAX_CHECKPOINT_BYTES,
    checkpoint_policy_weights, decode_checkpoint, encode_checkpoint,
    policy_weights_from_checkpoint, read_checkpoint_file,
};
pub use config::{CONV_LAYERS, ModelConfig};
pub use device::{DevicePref, set_threads};
pub use drive::{DriveError, DriveState};
pub use error::ModelError;
pub use json_diff::{json_diff, to_json_value};
pub use net::{PolicyNet, PolicyOutput};
pub use policy::{ActOutput, ObsBatch, Policy, RngState, sample_categorical, to_vec};
pub use precision::{Precision, PrecisionPref, cpu_has_native_bf16};
pub use tensor_io::{DecodeError, NamedArray, assign_tensors};
pub use weights::{DecodedWeights, WEIGHTS_FORMAT, decode_weights, encode_weights};
