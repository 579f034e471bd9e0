//! The inference API the actors use: batched sampling without gradients, with a seeded RNG, and
//! weight loading from the broadcast.
//!
//! Sampling noise comes from a ChaCha RNG owned by the `Policy` (not libtorch's global generator),
//! so an actor's samples depend only on its seed, its weights and its inputs; the RNG state can
//! be saved and restored ([`Policy::rng_state`]).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::config::ModelConfig;
use crate::dist;
use crate::error::ModelError;
use crate::net::PolicyNet;
use crate::tensor_io::{self, DecodeError};
use crate::weights;
use hippo_proto::{NUM_BENDS, TARGET_DIM, TRANSLATION_DIM};

/// A batch of B observations in wire layout.
#[derive(Debug, Clone, Copy)]
pub struct ObsBatch<'a> {
    /// B images, each `obs_side^2 * 3` bytes, RGB interleaved, row-major, concatenated.
    pub rgb: &'a [u8],
    /// B target vectors (x, y, d, L).
    pub target: &'a [[f32; TARGET_DIM]],
}

/// What the policy did for each of B observations.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActOutput {
    /// The pre-tanh Gaussian sample u (what `StepRecord::policy_translation_raw` stores).
    pub raw: Vec<[f32; TRANSLATION_DIM]>,
    /// tanh(u), in [-1, 1]^3: the translation to execute.
    pub action: Vec<[f32; TRANSLATION_DIM]>,
    /// The sampled bend, 0..NUM_BENDS.
    pub bend: Vec<u8>,
    /// log pi(tanh(u), bend | s): translation density with the tanh Jacobian, plus the bend's
    /// log-probability (what `StepRecord::policy_logp` stores).
    pub logp: Vec<f32>,
    /// log pi(bend | s), the bend's part of `logp` (what `StepRecord::policy_logp_bend` stores):
    /// the learner counts the translation part `logp - logp_bend` only on steps where the
    /// translation acted (bend "none", no safety override).
    pub logp_bend: Vec<f32>,
    /// V(s).
    pub value: Vec<f32>,
    /// V^A(s), the agent-only value head (what `StepRecord::value_agent` stores).
    pub value_agent: Vec<f32>,
}

/// RNG position, enough to continue the exact same random stream.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte ChaCha seed, hex.
    pub seed_hex: String,
    pub stream: u64,
    /// Word position (128-bit, as a decimal string: JSON numbers cannot hold it).
    pub word_pos: String,
}

impl RngState {
    pub fn capture(rng: &ChaCha8Rng) -> Self {
        let seed = rng.get_seed();
        RngState {
            seed_hex: seed.iter().map(|b| format!("{b:02x}")).collect(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    pub fn restore(&self) -> Result<ChaCha8Rng, String> {
        if self.seed_hex.len() != 64 {
            return Err(format!(
                "rng seed must be 64 hex digits, got {}",
                self.seed_hex.len()
            ));
        }
        let mut seed = [0u8; 32];
        for (i, b) in seed.iter_mut().enumerate() {
            *b = u8::from_str_radix(&self.seed_hex[2 * i..2 * i + 2], 16)
                .map_err(|e| format!("rng seed: {e}"))?;
        }
        let pos: u128 = self
            .word_pos
            .parse()
            .map_err(|e| format!("rng word_pos: {e}"))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

/// The policy for inference.
pub struct Policy {
    net: PolicyNet,
    rng: ChaCha8Rng,
}

impl Policy {
    /// A freshly initialised policy (parameters from `init_seed`, sampling from `rng_seed`).
    pub fn new(
        cfg: &ModelConfig,
        device: Device,
        init_seed: u64,
        rng_seed: u64,
    ) -> Result<Policy, ModelError> {
        Ok(Policy {
            net: PolicyNet::new(cfg, device, init_seed)?,
            rng: ChaCha8Rng::seed_from_u64(rng_seed),
        })
    }

    /// Builds the architecture named in a weights payload and loads it.
    pub fn from_weights(
        bytes: &[u8],
        device: Device,
        rng_seed: u64,
    ) -> Result<Policy, DecodeError> {
        let d = weights::decode_weights(bytes)?;
        let cfg = d.model_config()?;
        tensor_io::check_holds(&cfg, &d.tensors)?;
        let p = Policy::new(&cfg, device, 0, rng_seed)
            .map_err(|e| DecodeError::Architecture(vec![e.to_string()]))?;
        p.load_weights(bytes)?;
        Ok(p)
    }

    /// Replaces the parameters with a broadcast payload (same architecture, else a typed error
    /// naming what differs; the current parameters are untouched on error).
    pub fn load_weights(&self, bytes: &[u8]) -> Result<(), DecodeError> {
        weights::load_into(&self.net, bytes)
    }

    /// The parameters as a broadcast payload.
    pub fn weights_bytes(&self) -> Result<Vec<u8>, tch::TchError> {
        weights::encode_weights(&self.net)
    }

    pub fn net(&self) -> &PolicyNet {
        &self.net
    }

    /// Runs inference in `p` from now on (see [`crate::precision`]).
    pub fn set_precision(&mut self, p: crate::precision::Precision) {
        self.net.set_precision(p);
    }

    pub fn rng_state(&self) -> RngState {
        RngState::capture(&self.rng)
    }

    pub fn set_rng_state(&mut self, s: &RngState) -> Result<(), String> {
        self.rng = s.restore()?;
        Ok(())
    }

    /// Forward pass without gradients on a batch, returned as host vectors
    /// (mean [B*3], log_std [3], logits [B*5], value [B], value_agent [B]).
    fn forward_host(&self, obs: &ObsBatch) -> Result<HostOutput, ModelError> {
        let b = obs.target.len();
        let per = self.net.config().obs_bytes();
        if b == 0 || obs.rgb.len() != b * per {
            return Err(ModelError::Input(format!(
                "{} image bytes for {b} targets; expected {} ({per} each, B >= 1)",
                obs.rgb.len(),
                b * per
            )));
        }
        let side = self.net.config().obs_side as i64;
        let dev = self.net.device();
        let _guard = tch::no_grad_guard();
        let x = Tensor::f_from_slice(obs.rgb)?
            .f_view([b as i64, side, side, 3])?
            .f_to_device(dev)?;
        let flat: Vec<f32> = obs.target.iter().flatten().copied().collect();
        let t = Tensor::f_from_slice(&flat)?
            .f_view([b as i64, TARGET_DIM as i64])?
            .f_to_device(dev)?;
        let out = self.net.forward(&x, &t);
        Ok(HostOutput {
            mean: to_vec(&out.mean)?,
            log_std: to_vec(&out.log_std)?,
            logits: to_vec(&out.logits)?,
            value: to_vec(&out.value)?,
            value_agent: to_vec(&out.value_agent)?,
        })
    }

    /// Samples an action for every observation.
    pub fn act(&mut self, obs: &ObsBatch) -> Result<ActOutput, ModelError> {
        let h = self.forward_host(obs)?;
        let b = obs.target.len();
        let k = NUM_BENDS as usize;
        let mut out = ActOutput {
            raw: Vec::with_capacity(b),
            action: Vec::with_capacity(b),
            bend: Vec::with_capacity(b),
            logp: Vec::with_capacity(b),
            logp_bend: Vec::with_capacity(b),
            value: h.value.clone(),
            value_agent: h.value_agent.clone(),
        };
        for i in 0..b {
            let mut u = [0f32; TRANSLATION_DIM];
            let mut a = [0f32; TRANSLATION_DIM];
            for d in 0..TRANSLATION_DIM {
                let eps: f32 = self.rng.sample(StandardNormal);
                u[d] = h.mean[i * TRANSLATION_DIM + d] + h.log_std[d].exp() * eps;
                a[d] = u[d].tanh();
            }
            let bend = sample_categorical(&h.logits[i * k..(i + 1) * k], self.rng.random::<f64>());
            out.raw.push(u);
            out.action.push(a);
            out.bend.push(bend);
        }
        self.fill_log_probs(&h, &mut out)?;
        Ok(out)
    }

    /// The mode of each branch: tanh(mean) and the most probable bend (evaluation runs). The
    /// log-probability reported is that of this action.
    pub fn act_greedy(&self, obs: &ObsBatch) -> Result<ActOutput, ModelError> {
        let h = self.forward_host(obs)?;
        let b = obs.target.len();
        let k = NUM_BENDS as usize;
        let mut out = ActOutput {
            value: h.value.clone(),
            value_agent: h.value_agent.clone(),
            ..Default::default()
        };
        for i in 0..b {
            let mut u = [0f32; TRANSLATION_DIM];
            u.copy_from_slice(&h.mean[i * TRANSLATION_DIM..(i + 1) * TRANSLATION_DIM]);
            out.raw.push(u);
            out.action.push(u.map(f32::tanh));
            let row = &h.logits[i * k..(i + 1) * k];
            let mut best = 0;
            for (j, x) in row.iter().enumerate() {
                if *x > row[best] {
                    best = j;
                }
            }
            out.bend.push(best as u8);
        }
        self.fill_log_probs(&h, &mut out)?;
        Ok(out)
    }

    /// Sets `out.logp` and `out.logp_bend` for the action in `out.raw` / `out.bend`.
    fn fill_log_probs(&self, h: &HostOutput, out: &mut ActOutput) -> Result<(), ModelError> {
        let (joint, bend) = self.log_prob_host(h, &out.raw, &out.bend)?;
        out.logp = joint;
        out.logp_bend = bend;
        Ok(())
    }

    /// Joint log-probability and its bend part, with the same tensor formulas as the learner's
    /// loss.
    fn log_prob_host(
        &self,
        h: &HostOutput,
        raw: &[[f32; TRANSLATION_DIM]],
        bend: &[u8],
    ) -> Result<(Vec<f32>, Vec<f32>), ModelError> {
        let b = raw.len() as i64;
        let _guard = tch::no_grad_guard();
        let flat: Vec<f32> = raw.iter().flatten().copied().collect();
        let u = Tensor::f_from_slice(&flat)?.f_view([b, TRANSLATION_DIM as i64])?;
        let mean = Tensor::f_from_slice(&h.mean)?.f_view([b, TRANSLATION_DIM as i64])?;
        let log_std = Tensor::f_from_slice(&h.log_std)?;
        let logits = Tensor::f_from_slice(&h.logits)?.f_view([b, NUM_BENDS as i64])?;
        let idx: Vec<i64> = bend.iter().map(|x| *x as i64).collect();
        let idx = Tensor::f_from_slice(&idx)?;
        let lp_bend = dist::categorical_log_prob(&logits, &idx);
        // The bend part is reported on its own: the loss counts the translation part
        // (joint - bend) only where the translation acted.
        let lp = dist::tanh_gaussian_log_prob(&u, &mean, &log_std) + &lp_bend;
        Ok((to_vec(&lp)?, to_vec(&lp_bend)?))
    }

    /// The deterministic action that drives (evaluation of the policy alone): translation
    /// tanh(mean), bend by error diffusion over the bend probabilities ([`crate::drive`]), so
    /// the tip translates as often as under [`Policy::act`] (the argmax bend of
    /// [`Policy::act_greedy`] may never translate). `state` holds one accumulator per
    /// observation; reset an env's entry when its episode restarts. No RNG is used. The
    /// log-probability reported is that of this action.
    pub fn act_deterministic(
        &self,
        obs: &ObsBatch,
        state: &mut [crate::drive::DriveState],
    ) -> Result<ActOutput, ModelError> {
        if state.len() != obs.target.len() {
            return Err(ModelError::Input(format!(
                "{} drive states for {} observations",
                state.len(),
                obs.target.len()
            )));
        }
        let h = self.forward_host(obs)?;
        let mut out = ActOutput {
            value: h.value.clone(),
            value_agent: h.value_agent.clone(),
            ..Default::default()
        };
        for (i, st) in state.iter_mut().enumerate() {
            let mut u = [0f32; TRANSLATION_DIM];
            u.copy_from_slice(&h.mean[i * TRANSLATION_DIM..(i + 1) * TRANSLATION_DIM]);
            out.raw.push(u);
            out.action.push(u.map(f32::tanh));
            let bend = st
                .choose(&Self::bend_probabilities(&h, i))
                .map_err(|e| ModelError::Input(e.to_string()))?;
            out.bend.push(bend);
        }
        self.fill_log_probs(&h, &mut out)?;
        Ok(out)
    }

    /// Softmax of row `i` of the forward pass's bend logits.
    fn bend_probabilities(h: &HostOutput, i: usize) -> [f64; NUM_BENDS as usize] {
        let k = NUM_BENDS as usize;
        let mut row = [0f32; NUM_BENDS as usize];
        row.copy_from_slice(&h.logits[i * k..(i + 1) * k]);
        crate::drive::softmax(&row)
    }
}

struct HostOutput {
    mean: Vec<f32>,
    log_std: Vec<f32>,
    logits: Vec<f32>,
    value: Vec<f32>,
    value_agent: Vec<f32>,
}

/// Copies a tensor to a host vector of f32.
pub fn to_vec(t: &Tensor) -> Result<Vec<f32>, ModelError> {
    let t = t
        .f_to_kind(Kind::Float)?
        .f_to_device(Device::Cpu)?
        .f_contiguous()?;
    let n = t.numel();
    let mut v = vec![0f32; n];
    t.f_copy_data(&mut v, n)?;
    Ok(v)
}

/// Inverse-CDF sample of a categorical given logits and a uniform draw in [0, 1).
pub fn sample_categorical(logits: &[f32], uniform: f64) -> u8 {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let w: Vec<f64> = logits.iter().map(|x| ((x - m) as f64).exp()).collect();
    let total: f64 = w.iter().sum();
    let mut acc = 0.0;
    let target = uniform * total;
    for (i, wi) in w.iter().enumerate() {
        acc += wi;
        if target < acc {
            return i as u8;
        }
    }
    (w.len() - 1) as u8
}
