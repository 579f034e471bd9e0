//! What the browsers' tasks and the transport thread share: who watches and who controls which
//! env, the command queue to the actors, and the frames on their way to the browsers.

use std::collections::HashMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::Sender;

use axum::body::Bytes;
use hippo_proto::config::ConsoleConfig;
use hippo_proto::{Frame, HumanCommand, MAP_POINTS};
use tokio::sync::broadcast;

use crate::metrics::ConsoleMetrics;

/// (actor, env).
pub type EnvKey = (u32, u32);

/// One frame as the page reads it: a little-endian u32 length, that many bytes of JSON (the
/// figures), the RGB image (128 x 128 x 3), then the depth map (128 x 128, one byte a pixel).
#[derive(Debug, Clone)]
pub struct EncodedFrame {
    pub key: EnvKey,
    pub bytes: Bytes,
}

impl EncodedFrame {
    pub fn of(f: &Frame) -> EncodedFrame {
        let map: Vec<[f32; 3]> = f.map_m.to_vec();
        let meta = serde_json::json!({
            "actor": f.actor_id,
            "env": f.env_id,
            "envs": f.envs,
            "step": f.step,
            "episode": f.episode,
            "sent_unix_ms": f.sent_unix_ns as f64 / 1e6,
            "policy_version": f.policy_version,
            "tip": f.tip_m,
            "target_px": f.target_px,
            "visible": f.visible == 1,
            "translation": f.translation,
            "bend": f.bend,
            "controller": f.controller,
            "progress": f.progress,
            "security": f.security,
            "collisions": f.collisions,
            "segment": f.segment,
            "safety_override": f.safety_override == 1,
            "map": map,
            "map_segments": f.map_segments[..MAP_POINTS].to_vec(),
        })
        .to_string();
        let mut b = Vec::with_capacity(4 + meta.len() + f.rgb.len() + f.depth.len());
        b.extend_from_slice(&(meta.len() as u32).to_le_bytes());
        b.extend_from_slice(meta.as_bytes());
        b.extend_from_slice(&f.rgb);
        b.extend_from_slice(&f.depth);
        EncodedFrame {
            key: (f.actor_id, f.env_id),
            bytes: Bytes::from(b),
        }
    }
}

pub struct Shared {
    pub cfg: ConsoleConfig,
    pub metrics: ConsoleMetrics,
    commands: Mutex<Sender<HumanCommand>>,
    frames: broadcast::Sender<EncodedFrame>,
    watchers: Mutex<HashMap<EnvKey, usize>>,
    controllers: Mutex<HashMap<EnvKey, u64>>,
    next_id: AtomicU64,
    command_seq: AtomicU64,
}

impl Shared {
    pub fn new(
        cfg: ConsoleConfig,
        metrics: ConsoleMetrics,
        commands: Sender<HumanCommand>,
    ) -> Shared {
        // A browser that falls this many frames behind skips to the newest.
        let (frames, _) = broadcast::channel(8);
        Shared {
            cfg,
            metrics,
            commands: Mutex::new(commands),
            frames,
            watchers: Mutex::new(HashMap::new()),
            controllers: Mutex::new(HashMap::new()),
            next_id: AtomicU64::new(1),
            command_seq: AtomicU64::new(0),
        }
    }

    pub fn client_id(&self) -> u64 {
        self.next_id.fetch_add(1, Ordering::Relaxed)
    }

    pub fn subscribe(&self) -> broadcast::Receiver<EncodedFrame> {
        self.frames.subscribe()
    }

    pub fn publish(&self, f: EncodedFrame) {
        // No browser connected: nothing to do.
        let _ = self.frames.send(f);
    }

    /// Queues a command of `kind` for `key`'s env.
    pub fn command(&self, key: EnvKey, kind: u8, translation: [f32; 3], bend: u8) {
        let seq = self.command_seq.fetch_add(1, Ordering::Relaxed);
        let c = HumanCommand::new(key.0, key.1, kind, translation, bend, seq);
        let tx = self.commands.lock().unwrap_or_else(|p| p.into_inner());
        if tx.send(c).is_err() {
            self.metrics.commands_undelivered.inc();
        }
    }

    pub fn watch(&self, key: EnvKey) {
        let mut w = self.watchers.lock().unwrap_or_else(|p| p.into_inner());
        *w.entry(key).or_insert(0) += 1;
        self.metrics.watched_envs.set(w.len() as i64);
    }

    pub fn unwatch(&self, key: EnvKey) {
        let mut w = self.watchers.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(n) = w.get_mut(&key) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                w.remove(&key);
            }
        }
        self.metrics.watched_envs.set(w.len() as i64);
    }

    /// The envs someone watches now.
    pub fn watched(&self) -> Vec<EnvKey> {
        let w = self.watchers.lock().unwrap_or_else(|p| p.into_inner());
        w.keys().copied().collect()
    }

    /// Makes `client` the controller of `key` unless another client is; true when it is now.
    pub fn take_control(&self, key: EnvKey, client: u64) -> bool {
        let mut c = self.controllers.lock().unwrap_or_else(|p| p.into_inner());
        match c.get(&key) {
            Some(&other) if other != client => false,
            _ => {
                c.insert(key, client);
                true
            }
        }
    }

    pub fn drop_control(&self, key: EnvKey, client: u64) {
        let mut c = self.controllers.lock().unwrap_or_else(|p| p.into_inner());
        if c.get(&key) == Some(&client) {
            c.remove(&key);
        }
    }
}
