//! The actor-critic network: CNN encoder on the image, concatenated with the target vector
//! and the wall cue (paper: 128 + 4 = 132-d state; the cue adds 3, zero when off), an optional
//! shared ReLU layer, and five heads: translation mean, bend logits, the value V(s), the
//! agent-only value V^A(s) and the auxiliary axis offset (trained on a privileged label, used by
//! nothing that acts).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::blocked::blocked_conv2d;
use crate::config::{CONV_LAYERS, ModelConfig};
use crate::error::ModelError;
use crate::precision::Precision;
use hippo_proto::{AXIS_OFFSET_DIM, NUM_BENDS, TARGET_DIM, TRANSLATION_DIM};

/// Which of the three convolutions the bf16 path computes on pixel blocks ([`crate::blocked`]):
/// conv1 and conv2, whose weight gradients held up several times better so when the learner
/// shares the cores; conv3 (3x3, whose blocks need a zero-padded 4x4 kernel, 16/9 the work) ran
/// slower.
pub const BLOCKED_LAYERS: [bool; 3] = [true, true, false];

/// Bounds of the log standard deviation used in the forward pass (the parameter itself is free):
/// keeps sigma in [e^-5, e^2] so log-probabilities stay finite.
pub const LOG_STD_MIN: f64 = -5.0;
pub const LOG_STD_MAX: f64 = 2.0;

/// What the network outputs for a batch of B states: the parameters of the policy's
/// distributions and the value.
#[derive(Debug)]
pub struct PolicyOutput {
    /// Mean of the pre-tanh Gaussian over the translation, [B, 3].
    pub mean: Tensor,
    /// Log standard deviation of that Gaussian, [3] (state independent, clamped).
    pub log_std: Tensor,
    /// Unnormalised log-probabilities of the bends, [B, 5].
    pub logits: Tensor,
    /// V(s), [B]: the critic of every step (agent and human), the baseline of A^RL.
    pub value: Tensor,
    /// V^A(s), [B]: the agent-only value head, trained on agent steps (M_t = 0) only, so it
    /// estimates what the agent alone is expected to get from s. The replay server uses the
    /// behaviour network's V^A as the baseline of A^H on human steps.
    pub value_agent: Tensor,
    /// The auxiliary head's estimate of where the tip sits in the lumen, [B, 2]: the offset from
    /// the axis in the camera frame over the on-axis clearance (`StepRecord::axis_offset`).
    /// Only the loss reads it; its gradient shapes the shared features.
    pub axis_offset: Tensor,
}

/// The network and its parameters.
///
/// Parameters live in a tch `VarStore`; they are (re)initialised from a ChaCha RNG seeded by the
/// caller rather than from libtorch's global generator, so two networks built with the same seed
/// are bit-identical whatever else runs in the process (tests run in parallel threads).
pub struct PolicyNet {
    cfg: ModelConfig,
    vs: nn::VarStore,
    convs: Vec<nn::Conv2D>,
    fc: nn::Linear,
    hidden: Option<nn::Linear>,
    mean_head: nn::Linear,
    bend_head: nn::Linear,
    value_head: nn::Linear,
    value_agent_head: nn::Linear,
    offset_head: nn::Linear,
    log_std: Tensor,
    /// Arithmetic of the convolutions and the feature layer (see [`crate::precision`]).
    precision: Precision,
}

impl PolicyNet {
    /// Builds the network on `device` with parameters drawn from `seed`.
    pub fn new(cfg: &ModelConfig, device: Device, seed: u64) -> Result<PolicyNet, ModelError> {
        cfg.validate()?;
        let sides = cfg.conv_sides()?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let mut convs = Vec::with_capacity(3);
        let mut in_ch = hippo_proto::OBS_CHANNELS as i64;
        for (i, ((k, s), out_ch)) in CONV_LAYERS.iter().zip(cfg.conv_channels).enumerate() {
            let c = nn::ConvConfig {
                stride: *s,
                ..Default::default()
            };
            convs.push(nn::conv2d(
                &root / format!("conv{}", i + 1),
                in_ch,
                out_ch,
                *k,
                c,
            ));
            in_ch = out_ch;
        }
        let flat = in_ch * sides[2] * sides[2];
        let fc = nn::linear(&root / "fc", flat, cfg.feature_dim, Default::default());
        let state_dim = cfg.feature_dim + TARGET_DIM as i64;
        let (hidden, head_in) = if cfg.hidden_dim > 0 {
            let h = nn::linear(
                &root / "hidden",
                state_dim,
                cfg.hidden_dim,
                Default::default(),
            );
            (Some(h), cfg.hidden_dim)
        } else {
            (None, state_dim)
        };
        let lin = |name: &str, out: i64| nn::linear(&root / name, head_in, out, Default::default());
        let mean_head = lin("mean", TRANSLATION_DIM as i64);
        let bend_head = lin("bend", NUM_BENDS as i64);
        let value_head = lin("value", 1);
        // Named so it sorts after every other parameter ("value." < "value_"): the seeded
        // initialisation of all the others is the same as before this head existed.
        let value_agent_head = lin("value_agent", 1);
        // "xy_offset" sorts after every other name too, for the same reason. It reads the CNN
        // features, not the shared hidden layer: its gradient shapes what the encoder sees
        // without moving the layer every policy head reads (on the hidden layer, weight 1, the
        // policy drifted to bending on 82 % of its steps and stopped advancing).
        let offset_head = nn::linear(
            &root / "xy_offset",
            cfg.feature_dim,
            AXIS_OFFSET_DIM as i64,
            Default::default(),
        );
        let log_std = root.var(
            "log_std",
            &[TRANSLATION_DIM as i64],
            nn::Init::Const(cfg.log_std_init as f64),
        );
        let net = PolicyNet {
            cfg: cfg.clone(),
            vs,
            convs,
            fc,
            hidden,
            mean_head,
            bend_head,
            value_head,
            value_agent_head,
            offset_head,
            log_std,
            precision: Precision::F32,
        };
        net.init_params(seed);
        Ok(net)
    }

    /// Uniform fan-in initialisation U(-g sqrt(3 / fan_in), +g sqrt(3 / fan_in)) with gain g:
    /// sqrt(2) for ReLU layers, 0.01 for the policy heads (a near-constant initial policy, as
    /// PPO implementations do), 1 for both value heads and the offset head; biases 0 except the
    /// bend head's, which sets the initial probability of "no bend" (`bend_none_prior`); log_std
    /// at its configured value.
    fn init_params(&self, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let _guard = tch::no_grad_guard();
        for (name, mut t) in self.sorted_variables() {
            let dims = t.size();
            if name == "log_std" {
                let _ = t.fill_(self.cfg.log_std_init as f64);
                continue;
            }
            if name == "bend.bias" {
                // softmax(b)_none = p with b_none = ln(4 p / (1 - p)) and the four bends at 0.
                let p = self.cfg.bend_none_prior;
                let mut b = vec![0f32; dims.iter().product::<i64>() as usize];
                if let Some(last) = b.get_mut(hippo_proto::BEND_NONE as usize) {
                    *last = (4.0 * p / (1.0 - p)).ln() as f32;
                }
                let src = Tensor::from_slice(&b).to_device(t.device());
                t.copy_(&src);
                continue;
            }
            if name.ends_with(".bias") {
                let _ = t.zero_();
                continue;
            }
            let gain = if name.starts_with("mean.") || name.starts_with("bend.") {
                0.01
            } else if name.starts_with("value.")
                || name.starts_with("value_agent.")
                || name.starts_with("xy_offset.")
            {
                1.0
            } else {
                std::f64::consts::SQRT_2
            };
            let fan_in: i64 = dims.iter().skip(1).product();
            let bound = gain * (3.0 / fan_in.max(1) as f64).sqrt();
            let n: i64 = dims.iter().product();
            let vals: Vec<f32> = (0..n)
                .map(|_| ((rng.random::<f64>() * 2.0 - 1.0) * bound) as f32)
                .collect();
            let src = Tensor::from_slice(&vals)
                .view(dims.as_slice())
                .to_device(t.device());
            t.copy_(&src);
        }
    }

    /// Lowers the log standard deviation parameter to at most `max` (a projection after an
    /// optimiser step, no gradient; see `LearnerConfig::exploration_std_final`).
    pub fn cap_log_std(&self, max: f64) {
        tch::no_grad(|| {
            let _ = self.log_std.shallow_clone().clamp_max_(max);
        });
    }

    /// Computes the convolutions and the feature layer in `p` from now on (the parameters stay
    /// f32; see [`crate::precision`]).
    pub fn set_precision(&mut self, p: Precision) {
        self.precision = p;
    }

    /// The architecture this network was built with.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// Every parameter with its name, sorted by name: the one order used by the weights format,
    /// checkpoints and the optimizer.
    pub fn sorted_variables(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.vs
            .trainable_variables()
            .iter()
            .map(|t| t.numel())
            .sum()
    }

    /// Forward pass. `obs` is u8 [B, H, W, 3] exactly as on the wire (RGB interleaved), `target`
    /// f32 [B, 4]. The permute to NCHW is a view, which libtorch treats as channels-last memory.
    pub fn forward(&self, obs: &Tensor, target: &Tensor) -> PolicyOutput {
        let feat = match self.precision {
            Precision::F32 => self.features_f32(obs),
            p @ Precision::Bf16 => self.features_in(obs, p.kind()),
        };
        let axis_offset = self.offset_head.forward(&feat);
        let state = Tensor::cat(&[feat, target.shallow_clone()], 1);
        let h = match &self.hidden {
            Some(l) => l.forward(&state).relu(),
            None => state,
        };
        PolicyOutput {
            mean: self.mean_head.forward(&h),
            log_std: self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX),
            logits: self.bend_head.forward(&h),
            value: self.value_head.forward(&h).squeeze_dim(1),
            value_agent: self.value_agent_head.forward(&h).squeeze_dim(1),
            axis_offset,
        }
    }

    /// The 128 CNN features in f32 arithmetic.
    fn features_f32(&self, obs: &Tensor) -> Tensor {
        let mut x = obs.permute([0, 3, 1, 2]).to_kind(Kind::Float) * (1.0 / 255.0);
        for c in &self.convs {
            x = c.forward(&x).relu();
        }
        self.fc.forward(&x.flatten(1, -1)).relu()
    }

    /// The 128 CNN features computed in `kind` from f32 parameters cast on the fly (the casts are
    /// differentiable: gradients reach the f32 parameters), returned as f32. The layers marked
    /// in [`BLOCKED_LAYERS`] run as the same convolution on pixel blocks ([`crate::blocked`]);
    /// the image's 1 / 255 is folded into conv1's weights, so the u8 pixels go to `kind` (exact:
    /// bf16 holds every integer to 256) in the one pass that also gathers them into blocks.
    fn features_in(&self, obs: &Tensor, kind: Kind) -> Tensor {
        // The current activation in NHWC order (the wire batch is NHWC; every conv output is
        // channels-last, so its NHWC permute is a view).
        let mut nhwc = obs.shallow_clone();
        for (i, (c, (_, stride))) in self.convs.iter().zip(CONV_LAYERS).enumerate() {
            let w = if i == 0 {
                (&c.ws * (1.0 / 255.0)).to_kind(kind)
            } else {
                c.ws.to_kind(kind)
            };
            let bias = c.bs.as_ref().map(|b| b.to_kind(kind));
            let y = if BLOCKED_LAYERS[i] {
                blocked_conv2d(&nhwc, &w, bias.as_ref(), stride, kind)
            } else {
                nhwc.permute([0, 3, 1, 2]).to_kind(kind).conv2d(
                    &w,
                    bias,
                    [stride, stride],
                    [0, 0],
                    [1, 1],
                    1,
                )
            };
            nhwc = y.relu().permute([0, 2, 3, 1]);
        }
        let bias = self.fc.bs.as_ref().map(|b| b.to_kind(kind));
        nhwc.permute([0, 3, 1, 2])
            .flatten(1, -1)
            .linear(&self.fc.ws.to_kind(kind), bias)
            .relu()
            .to_kind(Kind::Float)
    }

    /// Checks a batch's shapes before [`forward`](Self::forward) (which assumes them).
    pub fn check_input(&self, obs: &Tensor, target: &Tensor) -> Result<(), ModelError> {
        let s = self.cfg.obs_side as i64;
        let os = obs.size();
        let b = os.first().copied().unwrap_or(0);
        if os.len() != 4 || os[1] != s || os[2] != s || os[3] != 3 || obs.kind() != Kind::Uint8 {
            return Err(ModelError::Input(format!(
                "obs must be u8 [B, {s}, {s}, 3], got {:?} {:?}",
                obs.kind(),
                os
            )));
        }
        if target.size() != [b, TARGET_DIM as i64] || target.kind() != Kind::Float {
            return Err(ModelError::Input(format!(
                "target must be f32 [{b}, {TARGET_DIM}], got {:?} {:?}",
                target.kind(),
                target.size()
            )));
        }
        Ok(())
    }
}
