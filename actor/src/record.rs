//! Builds the wire record of one step from what the policy chose and what the env did.

use hippo_proto::{BEND_NONE, StepRecord, TARGET_DIM, TRANSLATION_DIM, flags};
use hippo_sim::endoscope::Action;
use hippo_sim::env::Step;

// The sim's state vector is what travels as `StepRecord::target`.
const _: () = assert!(hippo_sim::env::STATE_VECTOR_DIM == TARGET_DIM);

/// The behaviour policy's choice for one env at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyChoice {
    /// Pre-squash Gaussian sample u (the space of `logp`).
    pub raw: [f32; TRANSLATION_DIM],
    /// tanh(u), the translation command in [-1, 1]^3.
    pub translation: [f32; TRANSLATION_DIM],
    pub bend: u8,
    /// Joint log-probability of (u, bend).
    pub logp: f32,
    /// The bend's part of `logp`.
    pub logp_bend: f32,
    /// V(s_t).
    pub value: f32,
    /// V^A(s_t), the agent-only value head.
    pub value_agent: f32,
}

impl PolicyChoice {
    /// The action the agent would execute.
    pub fn action(&self) -> Action {
        Action {
            translation: self.translation,
            bend: self.bend,
        }
    }
}

/// Writes the parts known before the step: the observation s_t, its privileged axis-offset label
/// (see [`StepRecord::axis_offset`]) and the policy's choice.
pub fn fill_before(
    rec: &mut StepRecord,
    rgb: &[u8],
    target: [f32; TARGET_DIM],
    axis_offset: [f32; 2],
    choice: &PolicyChoice,
) {
    rec.rgb.copy_from_slice(rgb);
    rec.target = target;
    rec.axis_offset = axis_offset;
    rec.policy_translation_raw = choice.raw;
    rec.policy_bend = choice.bend;
    rec.policy_logp = choice.logp;
    rec.policy_logp_bend = choice.logp_bend.min(0.0);
    rec.value = choice.value;
    rec.value_agent = choice.value_agent;
}

/// Writes the parts known after the step: executed action, human action, reward, flags, safety.
/// `shadow_onset`: the supervisor would have started a takeover here but was not allowed to
/// (ignored on a human step).
pub fn fill_after(
    rec: &mut StepRecord,
    human: Option<&Action>,
    onset: bool,
    shadow_onset: bool,
    step: &Step,
) {
    let info = &step.info;
    rec.exec_translation = info.executed.translation.map(|v| v.clamp(-1.0, 1.0));
    rec.exec_bend = info.executed.bend;
    match human {
        Some(h) => {
            rec.human_translation = h.translation.map(|v| v.clamp(-1.0, 1.0));
            rec.human_bend = h.bend;
        }
        None => {
            rec.human_translation = [0.0; TRANSLATION_DIM];
            rec.human_bend = BEND_NONE;
        }
    }
    rec.reward = step.reward;
    rec.wall_distance_m = info.wall_distance_m as f32;
    rec.contact_force_n = info.contact_force_n.max(0.0) as f32;
    let mut f = 0u8;
    if human.is_some() {
        f |= flags::INTERVENTION;
        if onset {
            f |= flags::RPA_ONSET;
        }
    } else if shadow_onset {
        f |= flags::SHADOW_ONSET;
    }
    if step.terminated {
        f |= flags::TERMINATED;
    } else if step.truncated {
        f |= flags::TRUNCATED;
    }
    if info.collision {
        f |= flags::COLLISION;
    }
    if info.safety_mode != hippo_sim::safety::SafetyMode::Normal {
        f |= flags::SAFETY_OVERRIDE;
    }
    if rec.target[3] > 0.0 {
        f |= flags::TARGET_VISIBLE;
    }
    rec.flags = f;
}
