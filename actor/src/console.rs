//! The actor's side of the live console: watch heartbeats and a person's commands in, frames of
//! the watched envs out. Frames are built and sent only for an env whose watch has not lapsed,
//! so an actor nobody watches pays one empty receive per turn on each of two services.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use hippo_proto::transport::{
    PortOptions, Publisher, Subscriber, Transport, TransportError, console,
};
use hippo_proto::{Frame, HumanCommand, MAP_POINTS, PROTOCOL_VERSION, WatchRequest, controller};
use hippo_sim::endoscope::Action;
use hippo_sim::env::{Env, Step};

use crate::config::ActorConfig;
use crate::metrics::ActorMetrics;
use crate::person::PersonControl;

/// A frame send never waits longer than this: the envs do not wait for a console.
const FRAME_DEADLINE: Duration = Duration::from_millis(1);

/// Messages of each console service taken per turn; the queues hold fewer.
const MAX_PER_TURN: usize = 64;

/// Shortest time between two frames of one env. Building a frame costs about 200 us
/// (`console-bench`: a third of an env step); an env steps at hundreds of Hz while a screen
/// shows 60 frames a second at most, so frames beyond 30 a second would only slow the actor.
const FRAME_INTERVAL: Duration = Duration::from_micros(33_333);

/// What the frame of one env needs beyond the env itself.
#[derive(Debug, Clone, Copy)]
pub struct FrameInfo {
    pub episode: u64,
    pub policy_version: u64,
    pub controller: u8,
    pub collisions: u32,
    pub last_security: f32,
}

/// The console's ports and each env's watch and person.
pub struct ConsoleLink {
    actor_id: u32,
    watch: Subscriber<WatchRequest>,
    commands: Subscriber<HumanCommand>,
    frames: Publisher<Frame>,
    watch_lapse: Duration,
    watched_until: Vec<Option<Instant>>,
    /// When each env's last frame was sent.
    last_frame: Vec<Option<Instant>>,
    persons: Vec<PersonControl>,
}

impl ConsoleLink {
    pub fn open(
        transport: &Transport,
        actor_id: u32,
        envs: usize,
        cfg: &ActorConfig,
    ) -> Result<ConsoleLink, TransportError> {
        let opts = PortOptions {
            send_deadline: Some(FRAME_DEADLINE),
            receive_spin: None,
        };
        let person = PersonControl::new(
            Duration::from_secs_f64(cfg.person_grace_s),
            Duration::from_secs_f64(cfg.person_lapse_s),
        );
        Ok(ConsoleLink {
            actor_id,
            watch: transport.subscriber()?,
            commands: transport.subscriber()?,
            frames: transport.port(&console::FRAMES, &opts)?,
            watch_lapse: Duration::from_secs_f64(cfg.watch_lapse_s),
            watched_until: vec![None; envs],
            last_frame: vec![None; envs],
            persons: vec![person; envs],
        })
    }

    /// Takes the queued heartbeats and commands addressed to this actor (at most
    /// [`MAX_PER_TURN`] of each, so a flood cannot stall the envs).
    pub fn poll(&mut self, now: Instant, metrics: &ActorMetrics) {
        for _ in 0..MAX_PER_TURN {
            match self.watch.try_receive() {
                Ok(Some(w)) => {
                    if w.actor_id == self.actor_id
                        && let Some(slot) = self.watched_until.get_mut(w.env_id as usize)
                    {
                        *slot = Some(now + self.watch_lapse);
                    }
                }
                Ok(None) => break,
                // Refusals are counted by the transport; the next message may be fine.
                Err(e) if !e.is_fatal() => continue,
                Err(e) => {
                    tracing::warn!(error = %e, "console watch receive failed");
                    break;
                }
            }
        }
        for _ in 0..MAX_PER_TURN {
            match self.commands.try_receive() {
                Ok(Some(c)) => {
                    if c.actor_id != self.actor_id {
                        continue;
                    }
                    let Some(p) = self.persons.get_mut(c.env_id as usize) else {
                        metrics.person_commands.with_label_values(&["no_env"]).inc();
                        continue;
                    };
                    let action = Action {
                        translation: c.translation,
                        bend: c.bend,
                    };
                    p.command(c.kind, action, now);
                    let kind = match c.kind {
                        hippo_proto::command::HOLD => "hold",
                        hippo_proto::command::RELEASE => "release",
                        _ => "abandon",
                    };
                    metrics.person_commands.with_label_values(&[kind]).inc();
                }
                Ok(None) => break,
                Err(e) if !e.is_fatal() => continue,
                Err(e) => {
                    tracing::warn!(error = %e, "console command receive failed");
                    break;
                }
            }
        }
    }

    /// The person's action for env `i` at `now`, `None` when the person does not control it.
    pub fn person_action(&mut self, i: usize, now: Instant) -> Option<Action> {
        self.persons.get_mut(i)?.action(now)
    }

    /// Some person holds any env now.
    pub fn any_person(&self) -> bool {
        self.persons.iter().any(PersonControl::in_control)
    }

    /// Env `i` is watched at `now`.
    pub fn watched(&mut self, i: usize, now: Instant) -> bool {
        let Some(slot) = self.watched_until.get_mut(i) else {
            return false;
        };
        if slot.is_some_and(|t| now >= t) {
            *slot = None;
        }
        slot.is_some()
    }

    /// Env `i` is watched at `now` and its last frame is at least [`FRAME_INTERVAL`] old: send
    /// one with [`ConsoleLink::send_frame`].
    pub fn frame_due(&mut self, i: usize, now: Instant) -> bool {
        self.watched(i, now) && self.last_frame.get(i).is_some_and(|&t| frame_due(t, now))
    }

    /// Sends env `i`'s frame after `step`. A frame nobody takes in time is dropped (counted).
    pub fn send_frame(
        &mut self,
        i: usize,
        env: &Env,
        step: &Step,
        info: FrameInfo,
        metrics: &ActorMetrics,
    ) {
        let envs = self.watched_until.len() as u32;
        let actor_id = self.actor_id;
        if let Some(t) = self.last_frame.get_mut(i) {
            *t = Some(Instant::now());
        }
        let sent = self.frames.send_with(|f| {
            fill_frame(f, actor_id, i as u32, envs, env, step, &info);
        });
        match sent {
            Ok(_) => metrics.frames_sent.inc(),
            Err(_) => metrics.frames_dropped.inc(),
        }
    }
}

/// A frame whose predecessor went out at `last` may go out at `now`.
fn frame_due(last: Option<Instant>, now: Instant) -> bool {
    last.is_none_or(|t| now.saturating_duration_since(t) >= FRAME_INTERVAL)
}

fn fill_frame(
    f: &mut Frame,
    actor_id: u32,
    env_id: u32,
    envs: u32,
    env: &Env,
    step: &Step,
    info: &FrameInfo,
) {
    let obs = env.observation();
    let n = f.rgb.len().min(obs.rgb.len());
    f.rgb[..n].copy_from_slice(&obs.rgb[..n]);
    let max_depth = env.config().target.max_depth_m.clamp(1e-3, 10.0);
    for (d, &m) in f.depth.iter_mut().zip(&obs.depth_m) {
        let x = if m.is_finite() { m / max_depth } else { 1.0 };
        *d = (x.clamp(0.0, 1.0) * 255.0).round() as u8;
    }
    let colon = env.colon();
    let length = colon.length_m();
    for k in 0..MAP_POINTS {
        let s = length * k as f64 / (MAP_POINTS - 1) as f64;
        let p = colon.sample_at(s).position;
        f.map_m[k] = [p.x as f32, p.y as f32, p.z as f32].map(position);
        f.map_segments[k] = colon.segment_at(s).index() as u8;
    }
    let si = &step.info;
    f.protocol = PROTOCOL_VERSION;
    f.actor_id = actor_id;
    f.env_id = env_id;
    f.envs = envs;
    f.step = u64::from(env.privileged().steps);
    f.episode = info.episode;
    f.sent_unix_ns = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    f.policy_version = info.policy_version;
    f.tip_m = si.tip_m.map(|v| position(v as f32));
    let t = env.target();
    f.target_px = t.p_px.map(|v| {
        if v.is_finite() {
            v.clamp(0.0, 128.0)
        } else {
            64.0
        }
    });
    f.translation = si.executed.translation.map(|v| v.clamp(-1.0, 1.0));
    f.progress = (si.progress as f32).clamp(0.0, 1.0);
    f.security = if info.last_security.is_finite() {
        info.last_security.clamp(0.0, 1.0)
    } else {
        0.0
    };
    f.collisions = info.collisions;
    f.max_depth_m = max_depth;
    f.bend = si.executed.bend.min(hippo_proto::BEND_NONE);
    f.controller = info.controller.min(controller::COUNT - 1);
    f.visible = u8::from(t.visible);
    f.segment = si.segment.index() as u8;
    f.safety_override = u8::from(si.safety_mode != hippo_sim::safety::SafetyMode::Normal);
    f._reserved = [0; 3];
}

/// A coordinate within the wire's bound (a NaN becomes 0: the frame is for display only).
fn position(v: f32) -> f32 {
    if v.is_finite() {
        v.clamp(
            -hippo_proto::MAX_ABS_POSITION_M,
            hippo_proto::MAX_ABS_POSITION_M,
        )
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_of_one_env_are_at_least_an_interval_apart() {
        let t0 = Instant::now();
        assert!(frame_due(None, t0), "the first frame goes at once");
        assert!(!frame_due(Some(t0), t0));
        assert!(!frame_due(Some(t0), t0 + FRAME_INTERVAL / 2));
        assert!(frame_due(Some(t0), t0 + FRAME_INTERVAL));
        // A clock read before the last frame (another thread's instant) is not due, not a panic.
        assert!(!frame_due(Some(t0 + FRAME_INTERVAL), t0));
    }
}
