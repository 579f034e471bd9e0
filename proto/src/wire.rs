//! The wire types: every byte that crosses a process boundary has its layout here.
//!
//! All types are `#[repr(C)]`, contain no pointers, and carry an explicit iceoryx2 type name that
//! includes [`PROTOCOL_VERSION`], so two binaries built from different protocol versions refuse each
//! other when they open a service (`IncompatibleTypes`) instead of misreading bytes. Every message
//! also carries the version in its header, checked by [`validate`](Chunk::validate), for the peers
//! that get bytes some other way (snapshots on disk, TCP in the bench).
//!
//! Floating-point fields are in SI units or documented normalised ranges; see each field.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::WireError;
use crate::transport::spec::MAX_ACTORS;

/// Bumped on any change of a layout or of the meaning of a field.
pub const PROTOCOL_VERSION: u32 = 4;

/// Observation image width and height, pixels.
pub const OBS_SIDE: usize = 128;
/// RGB channels.
pub const OBS_CHANNELS: usize = 3;
/// Bytes of one RGB observation (row-major, RGB interleaved, u8).
pub const OBS_BYTES: usize = OBS_SIDE * OBS_SIDE * OBS_CHANNELS;
/// The state vector the policy reads besides the image, each entry in [-1, 1]: the paper's
/// target (x, y, d_target, L), then the simulator's wall cue (x, y, near), which is zero when the
/// cue is off (`hippo_sim::wall_cue`).
pub const TARGET_DIM: usize = 7;
/// Components of the privileged axis-offset label ([`StepRecord::axis_offset`]): x and y in the
/// camera frame.
pub const AXIS_OFFSET_DIM: usize = 2;
/// Continuous translation action dimensions (tip frame).
pub const TRANSLATION_DIM: usize = 3;
/// Bending choices: 0 forward, 1 backward, 2 left, 3 right (the paper's numbering), 4 no bend.
pub const NUM_BENDS: u8 = 5;
/// The "no bend" choice: translation is only possible with it (mode-exclusive rule).
pub const BEND_NONE: u8 = 4;
/// Steps per chunk. A chunk never spans two episodes: the last chunk of an episode is shorter.
pub const CHUNK_LEN: usize = 16;
/// Largest minibatch the replay server returns in one message.
pub const MAX_BATCH: usize = 256;

// Magnitude limits. `validate` refuses finite but absurd values: one actor's reward of 1e30 made
// every minibatch holding its rows overflow the learner's f32 loss (the batch was skipped and
// the rows kept their top priority, so learning stopped). Each limit is far above what the
// design produces and far below what overflows the arithmetic downstream.

/// Largest |reward| of one step ([`StepRecord::reward`]). A step of the design earns at most a
/// few tens: eq. 1's dense term in [-0.5, 1], the terminal +-10 (`sim.reward.goal_reward`,
/// `return_penalty`), the graded wall term down to 2 x `wall_penalty` (-2), centring up to 0.5,
/// and the progress term, which pays `progress_reward_total` (600) once over a whole colon, far
/// less per step. 1e4 leaves an order of magnitude for retuned weights; the learner squares
/// returns built from it in f32, which stays finite.
pub const MAX_ABS_REWARD: f32 = 1e4;
/// Largest |V| ([`StepRecord::value`], [`StepRecord::value_agent`],
/// [`Chunk::bootstrap_value`]). A value estimates a discounted return: at most
/// [`MAX_ABS_REWARD`] per step over an episode of `sim.reward.max_episode_steps` (6,000) steps
/// even at gamma = 1, i.e. 6e7. Measured values stay below ~100 (below ~10 with return
/// normalisation).
pub const MAX_ABS_VALUE: f32 = 1e8;
/// Largest |u| of the pre-squash translation sample ([`StepRecord::policy_translation_raw`]).
/// tanh(u) is +-1 in f32 beyond |u| ~ 9, and a healthy policy's u stays within tens (a linear
/// mean head, sigma <= e^2); 1e3 leaves room for a drifted mean. The learner squares
/// (u - mean) / sigma with sigma >= e^-5: about 2e10 at this bound, finite in f32.
pub const MAX_ABS_RAW_TRANSLATION: f32 = 1e3;
/// Largest joint log-probability ([`StepRecord::policy_logp`]). The Gaussian density over the 3
/// pre-squash dimensions is at most (2 pi)^-3/2 e^15 (sigma >= e^-5), a log of 12.3, and the
/// bend's part is <= 0; 1e3 is generous.
pub const MAX_LOG_PROB: f32 = 1e3;
/// Smallest log-probability ([`StepRecord::policy_logp`], [`StepRecord::policy_logp_bend`]).
/// The actor samples what it stores, so a real value is that of a likely draw: a Gaussian
/// sample 8 sigma out costs 32 per dimension, a bend of probability 1e-20 costs 46. The learner
/// clamps the log-ratio, so only f32 overflow of the difference matters; -1e4 is generous.
pub const MIN_LOG_PROB: f32 = -1e4;
/// Largest |target| of a sampled transition ([`SampledTransition`]: `adv_rl`, `adv_h`,
/// `v_target`, `ret`, `reward_rpa`). The replay builds them from rewards within
/// [`MAX_ABS_REWARD`] scaled by the return normaliser (at most 1e4, `1 / sqrt(1e-8)`) over at
/// most [`CHUNK_LEN`] steps plus a bootstrap within [`MAX_ABS_VALUE`]: below 2e9. 1e12 keeps the
/// squares of a whole batch (2.6e26) finite in f32.
pub const MAX_ABS_TARGET: f32 = 1e12;
/// Largest priority rho ([`PriorityItem::priority`]): |V - V_target| + beta x gap + eps, of
/// values and targets within [`MAX_ABS_TARGET`]. One absurd priority would take every stratum of
/// every minibatch.
pub const MAX_PRIORITY: f32 = 1e12;
/// Largest [`ChunkHeader::seq`]. An actor sends a few hundred chunks a second: 2^53 is about a
/// million years at 100,000 a second, and `seq + 1` (the next expected) cannot overflow.
pub const MAX_SEQ: u64 = 1 << 53;
/// Largest [`ChunkHeader::first_step`]: an episode lasts at most `sim.reward.max_episode_steps`,
/// a u32, so `first_step + i` (the replay's step index) cannot overflow.
pub const MAX_FIRST_STEP: u64 = u32::MAX as u64;

/// Per-step flag bits ([`StepRecord::flags`]).
pub mod flags {
    /// M_t = 1: a human (or the scripted supervisor) controlled this step.
    pub const INTERVENTION: u8 = 1 << 0;
    /// The RPA penalty condition fired: M_t = 1 and M_{t-1} = 0 (intervention onset).
    pub const RPA_ONSET: u8 = 1 << 1;
    /// The episode terminated after this step (success, failure, perforation): no bootstrap.
    pub const TERMINATED: u8 = 1 << 2;
    /// The episode was cut by the time limit after this step: bootstrap from the chunk's value.
    pub const TRUNCATED: u8 = 1 << 3;
    /// A collision (contact onset) happened during this step.
    pub const COLLISION: u8 = 1 << 4;
    /// The safety override changed the executed action (freeze or retraction).
    pub const SAFETY_OVERRIDE: u8 = 1 << 5;
    /// The target was visible (L = 1) in this step's observation.
    pub const TARGET_VISIBLE: u8 = 1 << 6;
    /// The supervisor would have started a takeover here but was not allowed to (budget spent,
    /// schedule at zero, or the schedule's coin said no): the agent kept control (M_t = 0). The
    /// replay can charge the RPA penalty on it (`algo.rpa_shadow`), so the paper's safety signal
    /// outlives the human's presence.
    pub const SHADOW_ONSET: u8 = 1 << 7;
    /// Bits a valid record may have set.
    pub const ALL: u8 = u8::MAX;
}

/// One environment step as an actor records it.
///
/// `policy_*` is what the behaviour policy sampled (it exists, and its log-probability is valid,
/// on every step, also under a takeover: the actor always samples); `exec_*` is what the
/// environment executed after a human takeover and the safety override; `human_*` is the human's
/// action, meaningful only when [`flags::INTERVENTION`] is set.
#[derive(Debug, Clone, Copy, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.StepRecord")]
pub struct StepRecord {
    /// RGB observation s_t, `OBS_SIDE` x `OBS_SIDE` x 3, row-major.
    pub rgb: [u8; OBS_BYTES],
    /// Weights version of the policy that acted on this step. Chunks span version changes (the
    /// learner publishes after every update, so chunks cut at each change would be a few steps
    /// long): each step says which policy sampled it. Never below the chunk header's version.
    pub policy_version: u64,
    /// State vector of s_t ([`TARGET_DIM`]): the target (x, y, d_target, L), then the wall cue
    /// (x, y, near); each in [-1, 1].
    pub target: [f32; TARGET_DIM],
    /// The policy's Gaussian sample before squashing (the space its log-probability lives in).
    pub policy_translation_raw: [f32; TRANSLATION_DIM],
    /// Translation executed, in [-1, 1]^3 (after takeover and safety override).
    pub exec_translation: [f32; TRANSLATION_DIM],
    /// The human's translation, in [-1, 1]^3; zero when no human action was given.
    pub human_translation: [f32; TRANSLATION_DIM],
    /// log pi_b(policy action | s_t): joint log-probability of the sampled translation and bend.
    pub policy_logp: f32,
    /// The bend's part of `policy_logp`: log pi_b(bend | s_t) (<= 0). The translation's part is
    /// the difference; the learner counts it only on steps where the translation acted (the
    /// bend was "none" and no safety override replaced it).
    pub policy_logp_bend: f32,
    /// Base reward r_t of paper eq. 1 plus terminal rewards, before the RPA penalty.
    pub reward: f32,
    /// V(s_t) of the behaviour policy's value head.
    pub value: f32,
    /// V^A(s_t): the behaviour network's agent-only value head (trained on steps the agent
    /// controlled), the baseline of the human advantage A^H.
    pub value_agent: f32,
    /// Distance from the tip to the wall, metres.
    pub wall_distance_m: f32,
    /// Contact force on the tissue, newtons.
    pub contact_force_n: f32,
    /// Privileged label of s_t, never a policy input: the tip's offset from the lumen's axis
    /// in the camera frame (x image right, y image down) over the on-axis clearance, each in
    /// [-2, 2] (`hippo_sim::env::Privileged::axis_offset_rel`). The learner's auxiliary offset
    /// head regresses it, so that the image features learn where the walls are.
    pub axis_offset: [f32; AXIS_OFFSET_DIM],
    /// The policy's sampled bend, 0..NUM_BENDS.
    pub policy_bend: u8,
    /// The executed bend, 0..NUM_BENDS.
    pub exec_bend: u8,
    /// The human's bend, 0..NUM_BENDS; `BEND_NONE` when no human action was given.
    pub human_bend: u8,
    /// [`flags`] bits.
    pub flags: u8,
    /// Zero; makes the padding explicit so the record has no hidden bytes.
    pub _reserved: [u8; 8],
}

impl StepRecord {
    /// True when M_t = 1.
    pub fn intervened(&self) -> bool {
        self.flags & flags::INTERVENTION != 0
    }
    /// True when the episode ended (terminated or truncated) after this step.
    pub fn episode_end(&self) -> bool {
        self.flags & (flags::TERMINATED | flags::TRUNCATED) != 0
    }

    /// Checks every field a consumer relies on.
    pub fn validate(&self) -> Result<(), WireError> {
        finite("target", &self.target)?;
        finite("policy_translation_raw", &self.policy_translation_raw)?;
        finite("exec_translation", &self.exec_translation)?;
        finite("human_translation", &self.human_translation)?;
        finite(
            "scalars",
            &[
                self.policy_logp,
                self.policy_logp_bend,
                self.reward,
                self.value,
                self.value_agent,
                self.wall_distance_m,
                self.contact_force_n,
            ],
        )?;
        finite("axis_offset", &self.axis_offset)?;
        in_range("target", &self.target, -1.0, 1.0)?;
        in_range("axis_offset", &self.axis_offset, -2.0, 2.0)?;
        in_range("exec_translation", &self.exec_translation, -1.0, 1.0)?;
        in_range("human_translation", &self.human_translation, -1.0, 1.0)?;
        in_range(
            "policy_translation_raw",
            &self.policy_translation_raw,
            -MAX_ABS_RAW_TRANSLATION,
            MAX_ABS_RAW_TRANSLATION,
        )?;
        in_range(
            "policy_logp",
            &[self.policy_logp],
            MIN_LOG_PROB,
            MAX_LOG_PROB,
        )?;
        // A categorical log-probability is <= 0; the slack admits f32 rounding of log-softmax.
        in_range(
            "policy_logp_bend",
            &[self.policy_logp_bend],
            MIN_LOG_PROB,
            1e-3,
        )?;
        in_range("reward", &[self.reward], -MAX_ABS_REWARD, MAX_ABS_REWARD)?;
        in_range(
            "value",
            &[self.value, self.value_agent],
            -MAX_ABS_VALUE,
            MAX_ABS_VALUE,
        )?;
        // `wall_distance_m` and `contact_force_n` are telemetry: only finiteness (and the sign
        // of the force) matters, as no learning arithmetic reads them.
        if self.contact_force_n < 0.0 {
            return Err(WireError::OutOfRange {
                field: "contact_force_n",
                value: self.contact_force_n as f64,
            });
        }
        for (field, bend) in [
            ("policy_bend", self.policy_bend),
            ("exec_bend", self.exec_bend),
            ("human_bend", self.human_bend),
        ] {
            if bend >= NUM_BENDS {
                return Err(WireError::OutOfRange {
                    field,
                    value: bend as f64,
                });
            }
        }
        // Every bit of `flags` has a meaning (`flags::ALL` is all eight): only combinations can
        // be wrong.
        if self.flags & flags::TERMINATED != 0 && self.flags & flags::TRUNCATED != 0 {
            return Err(WireError::BadFlags(self.flags));
        }
        if self.flags & flags::RPA_ONSET != 0 && self.flags & flags::INTERVENTION == 0 {
            return Err(WireError::BadFlags(self.flags));
        }
        if self.flags & flags::SHADOW_ONSET != 0 && self.flags & flags::INTERVENTION != 0 {
            return Err(WireError::BadFlags(self.flags));
        }
        Ok(())
    }
}

/// Identifies a chunk and the policy that produced it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.ChunkHeader")]
pub struct ChunkHeader {
    /// Must equal [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// The sending actor process (unique within a run).
    pub actor_id: u32,
    /// The env within that actor.
    pub env_id: u32,
    /// Valid steps in `steps[..len]`, 1..=CHUNK_LEN.
    pub len: u32,
    /// Episode counter of this env (unique per (actor_id, env_id, actor incarnation)).
    pub episode_id: u64,
    /// Index of `steps[0]` within its episode.
    pub first_step: u64,
    /// Policy version (weights version) that acted on the chunk's first step, the oldest of its
    /// steps (each step carries its own, [`StepRecord::policy_version`]; versions never decrease
    /// inside a chunk). Lag eviction uses this one, so a chunk is evicted as a whole.
    pub policy_version: u64,
    /// Per-actor sequence number, increasing by one per chunk sent: lets receivers count loss and
    /// duplicates exactly.
    pub seq: u64,
    /// Random per-incarnation id of the actor process, so a restarted actor's `seq` restarting at
    /// zero is not mistaken for duplicates.
    pub incarnation: u64,
}

impl ChunkHeader {
    /// The identity fields receivers count with or label by (the protocol and the length are
    /// [`Chunk::validate`]'s).
    pub fn validate(&self) -> Result<(), WireError> {
        // Receivers label metrics by actor id: ids beyond the run's limit would let a stray
        // publisher create unbounded series (the actor binary refuses them at start too).
        if self.actor_id as usize >= MAX_ACTORS {
            return Err(WireError::OutOfRange {
                field: "actor_id",
                value: self.actor_id as f64,
            });
        }
        if self.seq > MAX_SEQ {
            return Err(WireError::OutOfRange {
                field: "seq",
                value: self.seq as f64,
            });
        }
        if self.first_step > MAX_FIRST_STEP {
            return Err(WireError::OutOfRange {
                field: "first_step",
                value: self.first_step as f64,
            });
        }
        Ok(())
    }
}

/// The unit actors send: up to [`CHUNK_LEN`] consecutive steps of one env.
#[derive(Debug, Clone, Copy, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.Chunk")]
pub struct Chunk {
    pub header: ChunkHeader,
    /// V(s_{len}) of the observation after the last step, for GAE and n-step targets; ignored
    /// (and should be 0) when the last step terminated.
    pub bootstrap_value: f32,
    pub _reserved: u32,
    pub steps: [StepRecord; CHUNK_LEN],
}

impl Chunk {
    /// The valid steps.
    pub fn valid_steps(&self) -> &[StepRecord] {
        let n = (self.header.len as usize).min(CHUNK_LEN);
        &self.steps[..n]
    }

    /// Checks the header and every valid step; a chunk failing this must not be stored.
    pub fn validate(&self) -> Result<(), WireError> {
        check_protocol(self.header.protocol)?;
        let len = self.header.len as usize;
        if len == 0 || len > CHUNK_LEN {
            return Err(WireError::BadLength {
                field: "chunk.len",
                len,
                max: CHUNK_LEN,
            });
        }
        self.header.validate()?;
        if !self.bootstrap_value.is_finite() {
            return Err(WireError::NotFinite {
                field: "bootstrap_value",
            });
        }
        in_range(
            "bootstrap_value",
            &[self.bootstrap_value],
            -MAX_ABS_VALUE,
            MAX_ABS_VALUE,
        )?;
        for (i, s) in self.steps[..len].iter().enumerate() {
            s.validate().map_err(|e| WireError::Step {
                index: i,
                source: Box::new(e),
            })?;
            // Only the last step may end the episode: a chunk never spans episodes.
            if s.episode_end() && i + 1 != len {
                return Err(WireError::EpisodeEndInsideChunk { index: i });
            }
            let floor = if i == 0 {
                self.header.policy_version
            } else {
                self.steps[i - 1].policy_version
            };
            if s.policy_version < floor {
                return Err(WireError::Step {
                    index: i,
                    source: Box::new(WireError::OutOfRange {
                        field: "policy_version (below the chunk's or the previous step's)",
                        value: s.policy_version as f64,
                    }),
                });
            }
        }
        Ok(())
    }
}

/// Header of a weights broadcast; the payload is `len` bytes of serialized parameters.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("hippo.v4.WeightsHeader")]
pub struct WeightsHeader {
    pub protocol: u32,
    /// CRC-32 (IEEE) of the payload bytes.
    pub checksum: u32,
    /// Policy version, strictly increasing per learner run.
    pub version: u64,
    /// Payload length in bytes.
    pub len: u64,
}

impl WeightsHeader {
    /// Builds the header of `payload` at `version`.
    pub fn for_payload(version: u64, payload: &[u8]) -> Self {
        WeightsHeader {
            protocol: PROTOCOL_VERSION,
            checksum: crc32fast::hash(payload),
            version,
            len: payload.len() as u64,
        }
    }

    /// Checks the protocol, the length and the checksum against `payload`.
    pub fn validate(&self, payload: &[u8]) -> Result<(), WireError> {
        check_protocol(self.protocol)?;
        if self.len != payload.len() as u64 {
            return Err(WireError::BadLength {
                field: "weights.len",
                len: payload.len(),
                max: self.len as usize,
            });
        }
        let sum = crc32fast::hash(payload);
        if sum != self.checksum {
            return Err(WireError::Checksum {
                expected: self.checksum,
                actual: sum,
            });
        }
        Ok(())
    }
}

/// The learner asks the replay server for a prioritized minibatch.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.SampleRequest")]
pub struct SampleRequest {
    pub protocol: u32,
    /// Transitions wanted, 1..=MAX_BATCH.
    pub batch: u32,
    /// Echoed in the answer so the learner can match it.
    pub request_id: u64,
    /// The newest policy version the learner has published to the actors (drives lag eviction
    /// and the lag metric; the learner's own later, unpublished updates do not age any data).
    pub learner_version: u64,
    /// Importance-sampling exponent beta_IS in [0, 1] (annealed by the learner).
    pub beta_is: f32,
    pub _reserved: u32,
}

impl SampleRequest {
    pub fn validate(&self) -> Result<(), WireError> {
        check_protocol(self.protocol)?;
        let b = self.batch as usize;
        if b == 0 || b > MAX_BATCH {
            return Err(WireError::BadLength {
                field: "sample.batch",
                len: b,
                max: MAX_BATCH,
            });
        }
        if !self.beta_is.is_finite() || !(0.0..=1.0).contains(&self.beta_is) {
            return Err(WireError::OutOfRange {
                field: "beta_is",
                value: self.beta_is as f64,
            });
        }
        Ok(())
    }
}

/// Address of a stored transition: the slot and the generation it was written in, so a priority
/// update for a transition that was overwritten meanwhile is recognised and dropped.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    Default,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("hippo.v4.TransitionKey")]
pub struct TransitionKey {
    pub slot: u64,
    pub generation: u64,
}

/// One sampled transition with the learning targets the replay server computed at insert.
#[derive(Debug, Clone, Copy, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.SampledTransition")]
pub struct SampledTransition {
    pub key: TransitionKey,
    pub step: StepRecord,
    /// Policy version that acted.
    pub policy_version: u64,
    /// A^RL: GAE(gamma, lambda) advantage with the behaviour values.
    pub adv_rl: f32,
    /// A^H: discounted actual return from this step minus V(s_t); 0 on agent steps.
    pub adv_h: f32,
    /// n-step V_target = sum_k gamma^k r'_{t+k} + gamma^n V(s_{t+n}).
    pub v_target: f32,
    /// GAE lambda-return (adv_rl + value): the value-loss target.
    pub ret: f32,
    /// Normalised importance weight w_i = (N P(i))^-beta / max_j w_j, in (0, 1].
    pub is_weight: f32,
    /// Reward after RPA, r'_t, as used for the targets.
    pub reward_rpa: f32,
}

/// Header of a sampled minibatch.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.BatchHeader")]
pub struct BatchHeader {
    pub protocol: u32,
    /// Valid items, 0..=MAX_BATCH (0 with a non-zero `status`).
    pub len: u32,
    pub request_id: u64,
    /// 0 ok; see [`BatchStatus`].
    pub status: u32,
    /// With `status` `RateLimited`: why, a [`LimitCause`] (0, `Unknown`, otherwise; what an
    /// older server sent in this once reserved field).
    pub limited_by: u32,
    /// Transitions stored when the batch was drawn (or refused).
    pub replay_size: u64,
}

/// Why a batch is empty.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum BatchStatus {
    Ok = 0,
    /// The rate limiter would not serve within its timeout (too little data, or the
    /// samples-per-insert ratio is ahead of the inserts).
    RateLimited = 1,
    /// The request failed validation.
    BadRequest = 2,
}

impl BatchStatus {
    pub fn from_u32(v: u32) -> Option<BatchStatus> {
        match v {
            0 => Some(BatchStatus::Ok),
            1 => Some(BatchStatus::RateLimited),
            2 => Some(BatchStatus::BadRequest),
            _ => None,
        }
    }
}

/// Why the replay's rate limiter did not serve a request (`BatchHeader::limited_by`), so that a
/// starved learner can say which of the replay's counters stops it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum LimitCause {
    /// Not reported.
    Unknown = 0,
    /// Chunks arrived since the last batch but were dropped as too old: acted more than
    /// `algo.max_policy_lag` versions before the published weights
    /// (`hippo_replay_evicted_total{cause="lag_at_insert"}`).
    TooOldChunks = 1,
    /// Lag eviction emptied the store since the last batch and nothing newer has arrived
    /// (`hippo_replay_evicted_total{cause="lag"}`).
    LagEvicted = 2,
    /// No sample served yet and fewer than `replay.min_size_to_sample` transitions stored.
    BelowMinSize = 3,
    /// The store is empty: nothing has arrived.
    Empty = 4,
    /// Sampling is ahead of inserting by more than `replay.samples_per_insert` allows: the
    /// actors are slower than the learner.
    SampleRatio = 5,
}

impl LimitCause {
    /// The cause of a `limited_by` value; an unknown value is `Unknown` (the field is advice, not
    /// a reason to refuse the answer).
    pub fn from_u32(v: u32) -> LimitCause {
        match v {
            1 => LimitCause::TooOldChunks,
            2 => LimitCause::LagEvicted,
            3 => LimitCause::BelowMinSize,
            4 => LimitCause::Empty,
            5 => LimitCause::SampleRatio,
            _ => LimitCause::Unknown,
        }
    }

    /// A short name (metric labels, logs).
    pub fn name(self) -> &'static str {
        match self {
            LimitCause::Unknown => "rate_limited",
            LimitCause::TooOldChunks => "too_old_chunks",
            LimitCause::LagEvicted => "lag_evicted",
            LimitCause::BelowMinSize => "below_min_size",
            LimitCause::Empty => "empty_store",
            LimitCause::SampleRatio => "sample_ratio",
        }
    }
}

/// A prioritized minibatch (answer to a [`SampleRequest`]).
#[derive(Debug, Clone, Copy, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.SampledBatch")]
pub struct SampledBatch {
    pub header: BatchHeader,
    pub items: [SampledTransition; MAX_BATCH],
}

impl SampledBatch {
    pub fn valid_items(&self) -> &[SampledTransition] {
        &self.items[..(self.header.len as usize).min(MAX_BATCH)]
    }

    pub fn validate(&self) -> Result<(), WireError> {
        check_protocol(self.header.protocol)?;
        let len = self.header.len as usize;
        if len > MAX_BATCH {
            return Err(WireError::BadLength {
                field: "batch.len",
                len,
                max: MAX_BATCH,
            });
        }
        if BatchStatus::from_u32(self.header.status).is_none() {
            return Err(WireError::OutOfRange {
                field: "batch.status",
                value: self.header.status as f64,
            });
        }
        for (i, t) in self.valid_items().iter().enumerate() {
            t.step.validate().map_err(|e| WireError::Step {
                index: i,
                source: Box::new(e),
            })?;
            let targets = [t.adv_rl, t.adv_h, t.v_target, t.ret, t.reward_rpa];
            finite("targets", &targets)?;
            in_range("targets", &targets, -MAX_ABS_TARGET, MAX_ABS_TARGET)?;
            if !(t.is_weight > 0.0 && t.is_weight <= 1.0 + 1e-6) {
                return Err(WireError::OutOfRange {
                    field: "is_weight",
                    value: t.is_weight as f64,
                });
            }
        }
        Ok(())
    }
}

/// One new priority, keyed by the transition it was computed for.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("hippo.v4.PriorityItem")]
pub struct PriorityItem {
    pub key: TransitionKey,
    /// rho_i > 0 (paper sec. 3.3), before the exponent alpha.
    pub priority: f32,
    pub _reserved: u32,
}

/// Learner -> replay: new priorities for the transitions of a minibatch.
#[derive(Debug, Clone, Copy, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.PriorityUpdate")]
pub struct PriorityUpdate {
    pub protocol: u32,
    pub len: u32,
    pub items: [PriorityItem; MAX_BATCH],
}

impl PriorityUpdate {
    pub fn valid_items(&self) -> &[PriorityItem] {
        &self.items[..(self.len as usize).min(MAX_BATCH)]
    }

    pub fn validate(&self) -> Result<(), WireError> {
        check_protocol(self.protocol)?;
        let len = self.len as usize;
        if len > MAX_BATCH {
            return Err(WireError::BadLength {
                field: "priority.len",
                len,
                max: MAX_BATCH,
            });
        }
        for it in self.valid_items() {
            if !it.priority.is_finite() || it.priority <= 0.0 || it.priority > MAX_PRIORITY {
                return Err(WireError::OutOfRange {
                    field: "priority",
                    value: it.priority as f64,
                });
            }
        }
        Ok(())
    }
}

fn check_protocol(v: u32) -> Result<(), WireError> {
    if v != PROTOCOL_VERSION {
        return Err(WireError::ProtocolMismatch {
            expected: PROTOCOL_VERSION,
            found: v,
        });
    }
    Ok(())
}

fn finite(field: &'static str, xs: &[f32]) -> Result<(), WireError> {
    if xs.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(WireError::NotFinite { field })
    }
}

fn in_range(field: &'static str, xs: &[f32], lo: f32, hi: f32) -> Result<(), WireError> {
    match xs.iter().find(|x| **x < lo || **x > hi) {
        Some(x) => Err(WireError::OutOfRange {
            field,
            value: *x as f64,
        }),
        None => Ok(()),
    }
}
