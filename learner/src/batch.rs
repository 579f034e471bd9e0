//! A sampled minibatch as tensors, built from the replay server's `SampledTransition`s.
//!
//! Besides the columns of the wire, the host derives the masks of the hybrid action once per row
//! (bends are mode-exclusive with translation: only bend code `BEND_NONE` translates):
//! - `translation_acted`: an agent step (M_t = 0) whose sampled bend is `BEND_NONE` and whose
//!   executed action the safety override left alone. Only there did the sampled translation
//!   reach the environment, so only there does its log-probability enter the PPO ratio.
//! - `human_translation_valid`: a human step whose bend is `BEND_NONE`. On a human bend step the
//!   stored human translation is a placeholder zero (`Action::bend`), not a demonstration.
//! - `human_gap`: the human-RL gap of the step, [`human_gap`].
//!
//! **Bad rows.** A row with a value that is not finite or beyond [`ROW_VALUE_LIMIT`] is *bad*:
//! its values are replaced by neutral ones and `TrainBatch::sound` is 0 there, so the loss gives
//! it zero weight in every term and leaves it out of every normalisation and statistic, and the
//! rest of the batch trains. Masking alone would not do: a mask multiplies, and 0 x NaN is NaN,
//! so the bad values must not reach the arithmetic at all. One actor sending absurd values
//! (reward 1e30: finite on the wire, an infinite squared error in the loss) used to make every
//! batch that held its rows skip, and those rows kept the top priority, so learning stopped.

use tch::{Device, Kind, Tensor};

use hippo_model::ModelError;
use hippo_proto::{
    AXIS_OFFSET_DIM, BEND_NONE, NUM_BENDS, SampledTransition, TARGET_DIM, TRANSLATION_DIM,
    TransitionKey, flags,
};

/// The human-RL gap of one step: max(0, A^H) on a human step, 0 on an agent step. The replay
/// crate's function, which its `priority` uses too, so omega and the priority share one gap:
/// A^H = G_t - V^A(s_t) already compares the human's actual return with what the agent alone is
/// expected to get from s_t; the paper's second term, the agent's advantage of its own,
/// unexecuted action at s_t, has expectation zero under its own policy and drops out.
pub use hippo_replay_client::human_gap;

/// The largest magnitude a row's value may have; beyond it the row is bad (module docs). Far
/// beyond anything the run produces (returns are normalised to order 1; unnormalised, |r| <= ~12
/// per step and gamma = 0.99 keep |G| below ~1,200; log-probabilities of a clamped log-std stay
/// above ~-100), and small enough that every squared term of a batch of 512 rows, times the
/// loss coefficients, stays far below f32's 3.4e38 (1e12 x 512 ~ 5e14), as do the gradients.
pub const ROW_VALUE_LIMIT: f32 = 1e6;

/// The learner's view of B sampled transitions. Every tensor has B rows.
#[derive(Debug)]
pub struct TrainBatch {
    /// u8 [B, H, W, 3], wire layout.
    pub obs: Tensor,
    /// The state vector (target, then wall cue), f32 [B, TARGET_DIM].
    pub target: Tensor,
    /// The privileged axis-offset label of s_t, f32 [B, 2] (`StepRecord::axis_offset`).
    pub axis_offset: Tensor,
    /// The behaviour policy's pre-tanh translation sample, f32 [B, 3].
    pub policy_raw: Tensor,
    /// The behaviour policy's sampled bend, i64 [B].
    pub policy_bend: Tensor,
    /// log pi_b of (policy_raw, policy_bend), f32 [B].
    pub behaviour_logp: Tensor,
    /// log pi_b(policy_bend), the bend part of `behaviour_logp`, f32 [B].
    pub behaviour_logp_bend: Tensor,
    /// 1.0 where the sampled translation acted (agent step, bend `BEND_NONE`, no safety
    /// override), else 0.0; f32 [B]. See the module docs.
    pub translation_acted: Tensor,
    /// The human's translation in [-1, 1], f32 [B, 3] (meaningful where `intervened` = 1).
    pub human_translation: Tensor,
    /// The human's bend, i64 [B].
    pub human_bend: Tensor,
    /// 1.0 on human steps whose bend is `BEND_NONE` (the human translation is a real
    /// demonstration), else 0.0; f32 [B].
    pub human_translation_valid: Tensor,
    /// M_t as 0.0 / 1.0, f32 [B].
    pub intervened: Tensor,
    /// A^RL (GAE with behaviour values), f32 [B].
    pub adv_rl: Tensor,
    /// A^H = G - V^A (0 on agent steps), f32 [B].
    pub adv_h: Tensor,
    /// [`human_gap`] of each row, f32 [B] (data for omega; no gradient).
    pub human_gap: Tensor,
    /// n-step V_target, f32 [B] (priorities).
    pub v_target: Tensor,
    /// lambda-return, f32 [B] (value-loss target).
    pub ret: Tensor,
    /// Prioritized-replay importance weight, f32 [B].
    pub is_weight: Tensor,
    /// V_b(s) of the behaviour policy, f32 [B] (value clipping).
    pub behaviour_value: Tensor,
    /// r' (reward after RPA) of each row, f32 [B] (diagnostics only).
    pub reward_rpa: Tensor,
    /// Versions the learner is ahead of the acting policy, f32 [B] (0 when the data claims a
    /// newer version than the learner's, see [`BatchInfo::future_version`]).
    pub lag: Tensor,
    /// 1.0 on rows drawn from the learner's demonstration memory ([`crate::demo`]), else 0.0;
    /// f32 [B]. Such rows are old human steps: they enter the imitation terms (BCS, KL) and the
    /// auxiliary regression only, whatever their lag. They come after the sampled rows, and
    /// [`BatchInfo`] describes the sampled rows only (no priority goes back for a demo row).
    pub demo: Tensor,
    /// 1.0 on sound rows, 0.0 on bad ones (module docs), whose values in every other column are
    /// neutral stand-ins; f32 [B]. Every term of the loss, every normalisation and every
    /// statistic counts sound rows only.
    pub sound: Tensor,
}

/// Host-side facts about a batch (the keys for the priority answer, lag statistics).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BatchInfo {
    pub keys: Vec<TransitionKey>,
    pub lags: Vec<u64>,
    /// Items whose policy version is newer than the learner's (possible right after a resume
    /// from an older checkpoint): treated as lag 0 and counted.
    pub future_version: usize,
    pub human: usize,
    /// Rows from the demonstration memory, after the sampled ones (not in `keys`, `lags`,
    /// `prio`, `human`).
    pub demo: usize,
    /// Per item, what the priority formula needs besides the new value.
    pub prio: Vec<PriorityInputs>,
    /// Per item, whether it is a bad row (module docs): not trained on, and sent back with a low
    /// priority so the replay stops drawing it.
    pub bad: Vec<bool>,
}

impl BatchInfo {
    /// Bad sampled rows.
    pub fn bad_rows(&self) -> usize {
        self.bad.iter().filter(|b| **b).count()
    }
}

/// The sampled-transition fields of rho_i (paper sec. 3.3).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PriorityInputs {
    pub v_target: f32,
    pub adv_h: f32,
    pub adv_rl: f32,
    pub intervened: bool,
}

impl TrainBatch {
    pub fn len(&self) -> usize {
        self.adv_rl.size()[0] as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Gathers `items` (already validated by the transport) into tensors on `device`.
    /// `learner_version` is the version of the weights being trained (lag = it minus the acting
    /// version).
    pub fn from_sampled(
        items: &[SampledTransition],
        obs_side: usize,
        learner_version: u64,
        device: Device,
    ) -> Result<(TrainBatch, BatchInfo), ModelError> {
        Self::from_sampled_with_demos(items, &[], obs_side, learner_version, device)
    }

    /// [`from_sampled`](Self::from_sampled), then `demos` (human steps from the learner's
    /// demonstration memory) as demo rows after the sampled ones.
    pub fn from_sampled_with_demos(
        items: &[SampledTransition],
        demos: &[SampledTransition],
        obs_side: usize,
        learner_version: u64,
        device: Device,
    ) -> Result<(TrainBatch, BatchInfo), ModelError> {
        let b = items.len() + demos.len();
        if b == 0 {
            return Err(ModelError::Input("empty batch".into()));
        }
        if obs_side != hippo_proto::OBS_SIDE {
            return Err(ModelError::Input(format!(
                "the wire carries {0}x{0} images; the model expects {obs_side}",
                hippo_proto::OBS_SIDE
            )));
        }
        let mut rgb = Vec::with_capacity(b * hippo_proto::OBS_BYTES);
        let mut cols = Columns::with_capacity(b);
        let tagged = items.iter().map(|it| (it, false));
        for (it, demo) in tagged.chain(demos.iter().map(|it| (it, true))) {
            rgb.extend_from_slice(&it.step.rgb);
            let (lag, future) = match learner_version.checked_sub(it.policy_version) {
                Some(l) => (l, false),
                None => (0, true),
            };
            cols.push_keyed(Row::of(it, lag, demo), it.key, future)?;
        }
        let obs = Tensor::f_from_slice(&rgb)?.f_view([
            b as i64,
            obs_side as i64,
            obs_side as i64,
            hippo_proto::OBS_CHANNELS as i64,
        ])?;
        cols.into_batch(obs, device)
    }
}

/// One transition's scalar columns (the builder for synthetic batches in tests and benches).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Row {
    pub target: [f32; TARGET_DIM],
    /// The privileged axis-offset label (`StepRecord::axis_offset`).
    pub axis_offset: [f32; AXIS_OFFSET_DIM],
    pub policy_raw: [f32; TRANSLATION_DIM],
    pub policy_bend: u8,
    pub behaviour_logp: f32,
    /// The bend part of `behaviour_logp` (<= 0).
    pub behaviour_logp_bend: f32,
    pub human_translation: [f32; TRANSLATION_DIM],
    pub human_bend: u8,
    pub intervened: bool,
    /// `flags::SAFETY_OVERRIDE`: the safety override changed the executed action.
    pub safety_override: bool,
    pub adv_rl: f32,
    pub adv_h: f32,
    pub v_target: f32,
    pub ret: f32,
    pub is_weight: f32,
    pub behaviour_value: f32,
    /// r' after RPA (diagnostics only).
    pub reward_rpa: f32,
    /// Versions behind the learner.
    pub lag: u64,
    /// A row from the demonstration memory (see [`TrainBatch::demo`]); must be a human step.
    pub demo: bool,
}

impl Row {
    /// The row of a sampled transition, `lag` versions behind the learner.
    pub fn of(it: &SampledTransition, lag: u64, demo: bool) -> Row {
        let s = &it.step;
        Row {
            target: s.target,
            axis_offset: s.axis_offset,
            policy_raw: s.policy_translation_raw,
            policy_bend: s.policy_bend,
            behaviour_logp: s.policy_logp,
            behaviour_logp_bend: s.policy_logp_bend,
            human_translation: s.human_translation,
            human_bend: s.human_bend,
            intervened: s.intervened(),
            safety_override: s.flags & flags::SAFETY_OVERRIDE != 0,
            adv_rl: it.adv_rl,
            adv_h: it.adv_h,
            v_target: it.v_target,
            ret: it.ret,
            is_weight: it.is_weight,
            behaviour_value: s.value,
            reward_rpa: it.reward_rpa,
            lag,
            demo,
        }
    }

    /// Every value finite and within [`ROW_VALUE_LIMIT`] (the module docs' sound row).
    pub fn is_sound(&self) -> bool {
        let vectors = [
            &self.target[..],
            &self.axis_offset[..],
            &self.policy_raw[..],
            &self.human_translation[..],
        ];
        let scalars = [
            self.behaviour_logp,
            self.behaviour_logp_bend,
            self.adv_rl,
            self.adv_h,
            self.v_target,
            self.ret,
            self.is_weight,
            self.behaviour_value,
            self.reward_rpa,
        ];
        let ok = |x: &f32| x.is_finite() && x.abs() <= ROW_VALUE_LIMIT;
        vectors.iter().all(|v| v.iter().all(ok)) && scalars.iter().all(ok)
    }

    /// The stand-in of a bad row: every value 0, importance weight 1 (so the batch's smallest
    /// weight is that of its sound rows); bends, flags, lag and the demo mark as they were.
    fn neutral(self) -> Row {
        Row {
            policy_bend: self.policy_bend,
            human_bend: self.human_bend,
            intervened: self.intervened,
            safety_override: self.safety_override,
            lag: self.lag,
            demo: self.demo,
            is_weight: 1.0,
            ..Row::default()
        }
    }
}

/// Whether a sampled transition makes a sound row ([`Row::is_sound`]).
pub fn is_sound(it: &SampledTransition) -> bool {
    Row::of(it, 0, false).is_sound()
}

/// Column-wise accumulation of [`Row`]s.
#[derive(Debug, Default)]
pub struct Columns {
    target: Vec<f32>,
    axis_offset: Vec<f32>,
    policy_raw: Vec<f32>,
    policy_bend: Vec<i64>,
    behaviour_logp: Vec<f32>,
    behaviour_logp_bend: Vec<f32>,
    translation_acted: Vec<f32>,
    human_translation: Vec<f32>,
    human_bend: Vec<i64>,
    human_translation_valid: Vec<f32>,
    intervened: Vec<f32>,
    adv_rl: Vec<f32>,
    adv_h: Vec<f32>,
    human_gap: Vec<f32>,
    v_target: Vec<f32>,
    ret: Vec<f32>,
    is_weight: Vec<f32>,
    behaviour_value: Vec<f32>,
    reward_rpa: Vec<f32>,
    lag: Vec<f32>,
    demo: Vec<f32>,
    sound: Vec<f32>,
    info: BatchInfo,
}

impl Columns {
    pub fn with_capacity(b: usize) -> Self {
        Columns {
            target: Vec::with_capacity(b * TARGET_DIM),
            axis_offset: Vec::with_capacity(b * AXIS_OFFSET_DIM),
            policy_raw: Vec::with_capacity(b * TRANSLATION_DIM),
            human_translation: Vec::with_capacity(b * TRANSLATION_DIM),
            ..Default::default()
        }
    }

    /// Appends a row with a default key; see [`push_keyed`](Self::push_keyed).
    pub fn push(&mut self, r: Row) -> Result<(), ModelError> {
        self.push_keyed(r, TransitionKey::default(), false)
    }

    /// Appends a row; bends outside 0..NUM_BENDS are refused (they would index out of range).
    /// `future` marks an item whose version was newer than the learner's (its lag is 0). A bad
    /// row (module docs) goes in as its neutral stand-in, marked in `sound` and `BatchInfo::bad`.
    pub fn push_keyed(
        &mut self,
        r: Row,
        key: TransitionKey,
        future: bool,
    ) -> Result<(), ModelError> {
        let sound = r.is_sound();
        if r.demo && !sound {
            return Err(ModelError::Input(
                "a demonstration row must be sound (the memory admits none other)".into(),
            ));
        }
        let r = if sound { r } else { r.neutral() };
        if r.demo && !r.intervened {
            return Err(ModelError::Input(
                "a demonstration row must be a human step".into(),
            ));
        }
        if r.policy_bend >= NUM_BENDS || r.human_bend >= NUM_BENDS {
            return Err(ModelError::Input(format!(
                "bend out of range: policy {}, human {}",
                r.policy_bend, r.human_bend
            )));
        }
        self.target.extend_from_slice(&r.target);
        self.axis_offset.extend_from_slice(&r.axis_offset);
        self.policy_raw.extend_from_slice(&r.policy_raw);
        self.policy_bend.push(r.policy_bend as i64);
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        self.behaviour_logp.push(r.behaviour_logp);
        self.behaviour_logp_bend.push(r.behaviour_logp_bend);
        self.translation_acted.push(flag(
            !r.intervened && r.policy_bend == BEND_NONE && !r.safety_override,
        ));
        self.human_translation
            .extend_from_slice(&r.human_translation);
        self.human_bend.push(r.human_bend as i64);
        self.human_translation_valid
            .push(flag(r.intervened && r.human_bend == BEND_NONE));
        self.intervened.push(flag(r.intervened));
        self.adv_rl.push(r.adv_rl);
        self.adv_h.push(r.adv_h);
        self.human_gap.push(human_gap(r.adv_h, r.intervened));
        self.v_target.push(r.v_target);
        self.ret.push(r.ret);
        self.is_weight.push(r.is_weight);
        self.behaviour_value.push(r.behaviour_value);
        self.reward_rpa.push(r.reward_rpa);
        self.lag.push(r.lag as f32);
        self.demo.push(flag(r.demo));
        self.sound.push(flag(sound));
        if r.demo {
            self.info.demo += 1;
            return Ok(());
        }
        self.info.keys.push(key);
        self.info.lags.push(r.lag);
        self.info.future_version += future as usize;
        self.info.human += r.intervened as usize;
        self.info.prio.push(PriorityInputs {
            v_target: r.v_target,
            adv_h: r.adv_h,
            adv_rl: r.adv_rl,
            intervened: r.intervened,
        });
        self.info.bad.push(!sound);
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.adv_rl.len()
    }

    pub fn is_empty(&self) -> bool {
        self.adv_rl.is_empty()
    }

    /// Builds the batch with `obs` (u8 [B, H, W, 3]) on `device`.
    pub fn into_batch(
        self,
        obs: Tensor,
        device: Device,
    ) -> Result<(TrainBatch, BatchInfo), ModelError> {
        let b = self.len() as i64;
        if obs.size().first() != Some(&b) || obs.kind() != Kind::Uint8 {
            return Err(ModelError::Input(format!(
                "obs {:?} {:?} for {b} rows",
                obs.kind(),
                obs.size()
            )));
        }
        let f = |v: &[f32], cols: i64| -> Result<Tensor, ModelError> {
            let t = Tensor::f_from_slice(v)?;
            let t = if cols > 1 { t.f_view([b, cols])? } else { t };
            Ok(t.f_to_device(device)?)
        };
        let i = |v: &[i64]| -> Result<Tensor, ModelError> {
            Ok(Tensor::f_from_slice(v)?.f_to_device(device)?)
        };
        let batch = TrainBatch {
            obs: obs.f_to_device(device)?,
            target: f(&self.target, TARGET_DIM as i64)?,
            axis_offset: f(&self.axis_offset, AXIS_OFFSET_DIM as i64)?,
            policy_raw: f(&self.policy_raw, TRANSLATION_DIM as i64)?,
            policy_bend: i(&self.policy_bend)?,
            behaviour_logp: f(&self.behaviour_logp, 1)?,
            behaviour_logp_bend: f(&self.behaviour_logp_bend, 1)?,
            translation_acted: f(&self.translation_acted, 1)?,
            human_translation: f(&self.human_translation, TRANSLATION_DIM as i64)?,
            human_bend: i(&self.human_bend)?,
            human_translation_valid: f(&self.human_translation_valid, 1)?,
            intervened: f(&self.intervened, 1)?,
            adv_rl: f(&self.adv_rl, 1)?,
            adv_h: f(&self.adv_h, 1)?,
            human_gap: f(&self.human_gap, 1)?,
            v_target: f(&self.v_target, 1)?,
            ret: f(&self.ret, 1)?,
            is_weight: f(&self.is_weight, 1)?,
            behaviour_value: f(&self.behaviour_value, 1)?,
            reward_rpa: f(&self.reward_rpa, 1)?,
            lag: f(&self.lag, 1)?,
            demo: f(&self.demo, 1)?,
            sound: f(&self.sound, 1)?,
        };
        Ok((batch, self.info))
    }
}
