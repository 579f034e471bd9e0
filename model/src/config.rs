//! The architecture description. It travels inside every weights broadcast and checkpoint, so an
//! actor or a resumed learner builds exactly the network the bytes were written for.

use serde::{Deserialize, Serialize};

use crate::error::ModelError;

/// Conv layers of the encoder: (kernel, stride) each, Nature-DQN style (paper: "CNN encoder";
/// the 3rd layer strides 2 to keep the linear layer small at 128x128: 6x6x64 = 2,304 inputs).
pub const CONV_LAYERS: [(i64, i64); 3] = [(8, 4), (4, 2), (3, 2)];

/// `[learner.model]`: network shape. Changing any field changes the architecture: weights and
/// checkpoints of another shape are refused with the differing keys named.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Side of the square RGB input, pixels. Must be `hippo_proto::OBS_SIDE` (128) for real runs;
    /// tests use smaller images (at least 36 so the three convs have an output).
    pub obs_side: usize,
    /// Output channels of the three conv layers.
    pub conv_channels: [i64; 3],
    /// CNN feature width (paper: 128).
    pub feature_dim: i64,
    /// Width of the shared ReLU layer on the 135-d state before the heads; 0 puts the heads
    /// directly on the state.
    pub hidden_dim: i64,
    /// Initial value of the state-independent log standard deviation of the pre-tanh Gaussian
    /// (natural log, dimensionless).
    pub log_std_init: f32,
    /// Initial probability of the "no bend" code (the only one that translates), set through the
    /// bend head's bias; the four bends share the rest. A bend persists (the wires hold it) and is
    /// mode-exclusive with translation, so a uniform start (0.2) bends 80 % of the steps, turns the
    /// camera into the wall within a few dozen steps and never advances: the supervisor then holds
    /// control almost all the time. Must be in (0, 1).
    pub bend_none_prior: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            obs_side: hippo_proto::OBS_SIDE,
            conv_channels: [32, 64, 64],
            feature_dim: 128,
            hidden_dim: 128,
            log_std_init: -0.5,
            bend_none_prior: 0.8,
        }
    }
}

impl ModelConfig {
    /// A small network for tests about formulas and learning on synthetic tasks.
    pub fn tiny() -> Self {
        ModelConfig {
            obs_side: 36,
            conv_channels: [4, 8, 8],
            feature_dim: 16,
            hidden_dim: 32,
            log_std_init: -0.5,
            bend_none_prior: 0.2,
        }
    }

    /// Spatial side after each conv layer.
    pub fn conv_sides(&self) -> Result<[i64; 3], ModelError> {
        let mut side = self.obs_side as i64;
        let mut out = [0; 3];
        for (i, (k, s)) in CONV_LAYERS.iter().enumerate() {
            if side < *k {
                return Err(ModelError::Config(format!(
                    "obs_side {} is too small: conv layer {} (kernel {k}) sees {side} px",
                    self.obs_side,
                    i + 1
                )));
            }
            side = (side - k) / s + 1;
            out[i] = side;
        }
        Ok(out)
    }

    /// Range checks.
    pub fn validate(&self) -> Result<(), ModelError> {
        self.conv_sides()?;
        if self.conv_channels.iter().any(|c| *c <= 0)
            || self.feature_dim <= 0
            || self.hidden_dim < 0
        {
            return Err(ModelError::Config(
                "conv_channels and feature_dim must be > 0, hidden_dim >= 0".into(),
            ));
        }
        if !self.log_std_init.is_finite() {
            return Err(ModelError::Config("log_std_init must be finite".into()));
        }
        if !(self.bend_none_prior > 0.0 && self.bend_none_prior < 1.0) {
            return Err(ModelError::Config(
                "bend_none_prior must be in (0, 1)".into(),
            ));
        }
        Ok(())
    }

    /// Parameters of the network this describes (every `PolicyNet` variable's elements), None
    /// when the count overflows or the shape is invalid. A file names its architecture and holds
    /// the parameters: a reader compares the two before building anything, so a header cannot
    /// make it allocate what the file does not hold.
    pub fn parameter_count(&self) -> Option<u64> {
        self.validate().ok()?;
        let side = u64::try_from(self.conv_sides().ok()?[2]).ok()?;
        let linear = |i: u64, o: u64| i.checked_mul(o)?.checked_add(o);
        let mut total = 0u64;
        let mut in_ch = hippo_proto::OBS_CHANNELS as u64;
        for ((k, _), out) in CONV_LAYERS.iter().zip(self.conv_channels) {
            let (k, out) = (u64::try_from(*k).ok()?, u64::try_from(out).ok()?);
            total = total.checked_add(linear(in_ch.checked_mul(k * k)?, out)?)?;
            in_ch = out;
        }
        let feature = u64::try_from(self.feature_dim).ok()?;
        let flat = in_ch.checked_mul(side)?.checked_mul(side)?;
        total = total.checked_add(linear(flat, feature)?)?;
        let state = feature.checked_add(hippo_proto::TARGET_DIM as u64)?;
        let hidden = u64::try_from(self.hidden_dim).ok()?;
        let head_in = if hidden > 0 {
            total = total.checked_add(linear(state, hidden)?)?;
            hidden
        } else {
            state
        };
        // Heads: translation mean, bend logits, V, V^A; the offset head reads the features.
        let heads = hippo_proto::TRANSLATION_DIM as u64 + hippo_proto::NUM_BENDS as u64 + 2;
        total = total.checked_add(linear(head_in, heads)?)?;
        total = total.checked_add(linear(feature, hippo_proto::AXIS_OFFSET_DIM as u64)?)?;
        // The log standard deviation, one per translation dimension.
        total.checked_add(hippo_proto::TRANSLATION_DIM as u64)
    }

    /// Bytes of one observation at this size (RGB interleaved, row-major).
    pub fn obs_bytes(&self) -> usize {
        self.obs_side * self.obs_side * hippo_proto::OBS_CHANNELS
    }
}
