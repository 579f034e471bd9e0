//! The live console's wire types: frames of one env (actor -> console, only while someone
//! watches), watch heartbeats and a person's commands (console -> actors).
//!
//! Same rules as the other wire types: `#[repr(C)]`, plain data (`bytemuck::Pod`), a type name
//! carrying [`PROTOCOL_VERSION`], a `protocol` field checked by `validate()`.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::WireError;
use crate::transport::spec::MAX_ACTORS;
use crate::wire::{BEND_NONE, NUM_BENDS, OBS_BYTES, OBS_SIDE, PROTOCOL_VERSION, TRANSLATION_DIM};

/// Most envs one actor steps (`actor.envs` is checked against the same bound).
pub const MAX_ENVS: u32 = 64;
/// Bytes of one depth map in a frame: one byte per pixel, 0 at the lens, 255 at
/// [`Frame::max_depth_m`] and beyond (the console only displays it).
pub const DEPTH_BYTES: usize = OBS_SIDE * OBS_SIDE;
/// Points of the centre line carried in every frame (the console's map).
pub const MAP_POINTS: usize = 64;
/// Largest |coordinate| of a map point or the tip, m: a colon is about 2 m long; 100 m leaves
/// room for any frame of reference a mesh comes in.
pub const MAX_ABS_POSITION_M: f32 = 100.0;

/// Who executed a frame's action ([`Frame::controller`]).
pub mod controller {
    /// The policy.
    pub const POLICY: u8 = 0;
    /// The scripted supervisor (the paper's human stand-in).
    pub const SCRIPTED: u8 = 1;
    /// A person at the console.
    pub const PERSON: u8 = 2;
    /// A recorded demonstration replayed as the intervention source.
    pub const DEMO: u8 = 3;
    /// Values a valid frame may carry.
    pub const COUNT: u8 = 4;
}

/// [`HumanCommand::kind`] values.
pub mod command {
    /// A key is held: the person controls the env with the command's action.
    pub const HOLD: u8 = 1;
    /// Every key is up: the person keeps the env for the grace period, then the policy is back.
    pub const RELEASE: u8 = 2;
    /// The person left (browser gone, page closed): the policy is back at once.
    pub const ABANDON: u8 = 3;
}

/// Console -> actors: "send frames of this env". Valid for `actor.watch_lapse_s` after it is
/// received; the console repeats it while anyone watches, so frames stop when nobody does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.WatchRequest")]
pub struct WatchRequest {
    pub protocol: u32,
    pub actor_id: u32,
    pub env_id: u32,
    /// Zero.
    pub _reserved: u32,
    /// Counts the console's heartbeats (diagnostics only).
    pub seq: u64,
}

impl WatchRequest {
    pub fn new(actor_id: u32, env_id: u32, seq: u64) -> WatchRequest {
        WatchRequest {
            protocol: PROTOCOL_VERSION,
            actor_id,
            env_id,
            _reserved: 0,
            seq,
        }
    }

    pub fn validate(&self) -> Result<(), WireError> {
        check_protocol(self.protocol)?;
        check_target(self.actor_id, self.env_id)
    }
}

/// Console -> actors: a person's command for one env. Every command is the person's whole state
/// (the held key's action, or released, or gone), so a dropped one is replaced by the next.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.HumanCommand")]
pub struct HumanCommand {
    pub protocol: u32,
    pub actor_id: u32,
    pub env_id: u32,
    /// One of [`command`].
    pub kind: u8,
    /// The bend code (0 forward, 1 backward, 2 left, 3 right, 4 none), as the policy's.
    pub bend: u8,
    /// Zero.
    pub _reserved: [u8; 2],
    /// Translation in the tip frame, each in [-1, 1]; zero with a bend (mode-exclusive).
    pub translation: [f32; TRANSLATION_DIM],
    /// Zero.
    pub _reserved2: u32,
    /// Counts the console's commands (diagnostics only).
    pub seq: u64,
}

impl HumanCommand {
    /// A command of `kind` with `translation` and `bend`.
    pub fn new(
        actor_id: u32,
        env_id: u32,
        kind: u8,
        translation: [f32; TRANSLATION_DIM],
        bend: u8,
        seq: u64,
    ) -> HumanCommand {
        HumanCommand {
            protocol: PROTOCOL_VERSION,
            actor_id,
            env_id,
            kind,
            bend,
            _reserved: [0; 2],
            translation,
            _reserved2: 0,
            seq,
        }
    }

    pub fn validate(&self) -> Result<(), WireError> {
        check_protocol(self.protocol)?;
        check_target(self.actor_id, self.env_id)?;
        if !(command::HOLD..=command::ABANDON).contains(&self.kind) {
            return Err(WireError::OutOfRange {
                field: "kind",
                value: self.kind as f64,
            });
        }
        if self.bend >= NUM_BENDS {
            return Err(WireError::OutOfRange {
                field: "bend",
                value: self.bend as f64,
            });
        }
        for &v in &self.translation {
            if !v.is_finite() {
                return Err(WireError::NotFinite {
                    field: "translation",
                });
            }
            if v.abs() > 1.0 {
                return Err(WireError::OutOfRange {
                    field: "translation",
                    value: v as f64,
                });
            }
        }
        // Bends exclude translation (the action space's mode-exclusive rule).
        if self.bend != BEND_NONE && self.translation.iter().any(|v| *v != 0.0) {
            return Err(WireError::OutOfRange {
                field: "translation",
                value: self.translation.iter().map(|v| v.abs()).fold(0.0, f32::max) as f64,
            });
        }
        Ok(())
    }
}

/// Actor -> console: one env's view after a step, sent only while it is watched.
#[derive(Debug, Clone, Copy, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("hippo.v4.Frame")]
pub struct Frame {
    /// RGB camera image, `OBS_SIDE` x `OBS_SIDE` x 3, row-major.
    pub rgb: [u8; OBS_BYTES],
    /// Depth map, one byte per pixel (see [`DEPTH_BYTES`]).
    pub depth: [u8; DEPTH_BYTES],
    /// The colon's centre line, [`MAP_POINTS`] points evenly spaced by arc length, m.
    pub map_m: [[f32; 3]; MAP_POINTS],
    pub protocol: u32,
    pub actor_id: u32,
    pub env_id: u32,
    /// Envs this actor steps (the console offers each).
    pub envs: u32,
    /// Steps of the episode so far.
    pub step: u64,
    /// The env's episode number.
    pub episode: u64,
    /// When the actor sent it (Unix time, ns): the console measures the view's latency from it.
    pub sent_unix_ns: u64,
    /// Weights version of the policy.
    pub policy_version: u64,
    /// Tip position, m (the map's frame).
    pub tip_m: [f32; 3],
    /// The detected target's centroid, pixels (x right, y down).
    pub target_px: [f32; 2],
    /// Executed translation, each in [-1, 1].
    pub translation: [f32; TRANSLATION_DIM],
    /// Episode progress along the centre line, in [0, 1].
    pub progress: f32,
    /// S (security) of the env's last finished episode, in [0, 1]; 0 before the first.
    pub security: f32,
    /// Collisions so far in this episode.
    pub collisions: u32,
    /// The depth that maps to 255, m.
    pub max_depth_m: f32,
    /// The segment (0 rectum .. 5 cecum) of each map point.
    pub map_segments: [u8; MAP_POINTS],
    /// Executed bend code.
    pub bend: u8,
    /// Who acted ([`controller`]).
    pub controller: u8,
    /// L: 1 when the target is visible.
    pub visible: u8,
    /// The tip's segment (0 rectum .. 5 cecum).
    pub segment: u8,
    /// 1 when the safety override changed the executed action.
    pub safety_override: u8,
    /// Zero.
    pub _reserved: [u8; 3],
}

/// Segments of the colon (rectum .. cecum).
const SEGMENTS: u8 = 6;

impl Frame {
    pub fn validate(&self) -> Result<(), WireError> {
        check_protocol(self.protocol)?;
        check_target(self.actor_id, self.env_id)?;
        if self.envs == 0 || self.envs > MAX_ENVS || self.env_id >= self.envs {
            return Err(WireError::OutOfRange {
                field: "envs",
                value: self.envs as f64,
            });
        }
        let positions = self.map_m.iter().flatten().chain(self.tip_m.iter());
        for &v in positions {
            finite("map_m", v)?;
            if v.abs() > MAX_ABS_POSITION_M {
                return Err(WireError::OutOfRange {
                    field: "map_m",
                    value: v as f64,
                });
            }
        }
        for &v in &self.target_px {
            finite("target_px", v)?;
            if !(-1.0..=OBS_SIDE as f32 + 1.0).contains(&v) {
                return Err(WireError::OutOfRange {
                    field: "target_px",
                    value: v as f64,
                });
            }
        }
        for (field, v, lo, hi) in [
            ("translation", self.translation[0], -1.0, 1.0),
            ("translation", self.translation[1], -1.0, 1.0),
            ("translation", self.translation[2], -1.0, 1.0),
            ("progress", self.progress, 0.0, 1.0),
            ("security", self.security, 0.0, 1.0),
            ("max_depth_m", self.max_depth_m, 1e-3, 10.0),
        ] {
            finite(field, v)?;
            if !(lo..=hi).contains(&v) {
                return Err(WireError::OutOfRange {
                    field,
                    value: v as f64,
                });
            }
        }
        let small = [
            ("bend", self.bend, NUM_BENDS),
            ("controller", self.controller, controller::COUNT),
            ("visible", self.visible, 2),
            ("segment", self.segment, SEGMENTS),
            ("safety_override", self.safety_override, 2),
        ];
        for (field, v, n) in small {
            if v >= n {
                return Err(WireError::OutOfRange {
                    field,
                    value: v as f64,
                });
            }
        }
        if let Some(&s) = self.map_segments.iter().find(|s| **s >= SEGMENTS) {
            return Err(WireError::OutOfRange {
                field: "map_segments",
                value: s as f64,
            });
        }
        Ok(())
    }
}

fn check_protocol(found: u32) -> Result<(), WireError> {
    if found != PROTOCOL_VERSION {
        return Err(WireError::ProtocolMismatch {
            expected: PROTOCOL_VERSION,
            found,
        });
    }
    Ok(())
}

/// Receivers label and index by actor and env: a stray message cannot name one beyond the bounds.
fn check_target(actor_id: u32, env_id: u32) -> Result<(), WireError> {
    if actor_id as usize >= MAX_ACTORS {
        return Err(WireError::OutOfRange {
            field: "actor_id",
            value: actor_id as f64,
        });
    }
    if env_id >= MAX_ENVS {
        return Err(WireError::OutOfRange {
            field: "env_id",
            value: env_id as f64,
        });
    }
    Ok(())
}

fn finite(field: &'static str, v: f32) -> Result<(), WireError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(WireError::NotFinite { field })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hold(t: [f32; 3], bend: u8) -> HumanCommand {
        HumanCommand::new(0, 0, command::HOLD, t, bend, 1)
    }

    #[test]
    fn commands_outside_the_action_space_are_refused() {
        assert!(hold([0.0, 0.0, 0.5], BEND_NONE).validate().is_ok());
        assert!(hold([0.0; 3], 0).validate().is_ok());
        let bad = [
            hold([0.0, 0.0, 1.5], BEND_NONE),
            hold([f32::NAN, 0.0, 0.0], BEND_NONE),
            hold([0.0; 3], NUM_BENDS),
            // A bend with a translation breaks the mode-exclusive rule.
            hold([0.0, 0.0, 0.5], 0),
            HumanCommand::new(0, 0, 0, [0.0; 3], BEND_NONE, 1),
            HumanCommand::new(MAX_ACTORS as u32, 0, command::HOLD, [0.0; 3], BEND_NONE, 1),
            HumanCommand::new(0, MAX_ENVS, command::HOLD, [0.0; 3], BEND_NONE, 1),
        ];
        for c in bad {
            assert!(c.validate().is_err(), "{c:?}");
        }
        let mut c = hold([0.0; 3], BEND_NONE);
        c.protocol += 1;
        assert_eq!(c.validate().unwrap_err().cause(), "protocol");
    }

    #[test]
    fn frames_and_watch_requests_are_checked() {
        let mut f: Frame = bytemuck::Zeroable::zeroed();
        f.protocol = PROTOCOL_VERSION;
        f.envs = 2;
        f.env_id = 1;
        f.max_depth_m = 0.2;
        assert!(f.validate().is_ok());
        let mut g = f;
        g.env_id = 2;
        assert!(g.validate().is_err());
        let mut g = f;
        g.map_m[3][1] = f32::INFINITY;
        assert_eq!(g.validate().unwrap_err().cause(), "not_finite");
        let mut g = f;
        g.controller = controller::COUNT;
        assert!(g.validate().is_err());
        assert!(WatchRequest::new(3, 7, 0).validate().is_ok());
        assert!(
            WatchRequest::new(MAX_ACTORS as u32, 0, 0)
                .validate()
                .is_err()
        );
    }
}
