//! Demonstration files: a person's takeovers, saved by the actor that executed them, and their
//! replay as an intervention source.
//!
//! Layout (little-endian): magic `HIPPODEM`, format version (u32), record count (u64), the
//! records, then the CRC-32 of everything before it. A record is one executed human step: actor,
//! env, episode (u32, u32, u64), the step's index in its episode (u32), bend code (u8, three zero
//! bytes) and translation (3 x f32): [`RECORD_BYTES`]. Written whole and atomically, owner-only
//! (`hippo_proto::private_file::write_atomic`), after every takeover: a crash loses at most the
//! takeover under way.
//!
//! Replay ([`DemoSource`], a `Supervisor`): the file's takeovers (runs of consecutive steps of one
//! episode of one env) are replayed at the same steps of every episode: when an episode reaches
//! a takeover's first step, that takeover's actions are executed one per step (M_t = 1), as the
//! person executed them. The first takeover (in file order) starting at a step wins.

use std::io::Write;
use std::path::{Path, PathBuf};

use hippo_sim::endoscope::Action;
use hippo_sim::supervisor::{Supervisor, SupervisorView};

const MAGIC: &[u8; 8] = b"HIPPODEM";
/// Bumped on any change of the layout.
pub const DEMO_VERSION: u32 = 1;
const HEADER_BYTES: usize = 8 + 4 + 8;
/// Bytes of one record.
pub const RECORD_BYTES: usize = 4 + 4 + 8 + 4 + 4 + 12;
/// Most records a file may declare: a person's steps over a long run are far fewer (10 steps a
/// second for 10 hours is 360,000); bounds the allocation before the CRC is checked.
pub const MAX_RECORDS: u64 = 10_000_000;

/// One executed human step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemoStep {
    pub actor_id: u32,
    pub env_id: u32,
    pub episode: u64,
    /// The step's index in its episode (0 is the first step after reset).
    pub step: u32,
    pub action: Action,
}

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("demonstration {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("demonstration {path}: {what}")]
    Corrupt { path: PathBuf, what: String },
}

fn corrupt(path: &Path, what: impl Into<String>) -> DemoError {
    DemoError::Corrupt {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// The bytes of a file holding `steps`.
pub fn encode(steps: &[DemoStep]) -> Vec<u8> {
    let mut b = Vec::with_capacity(HEADER_BYTES + steps.len() * RECORD_BYTES + 4);
    b.extend_from_slice(MAGIC);
    b.extend_from_slice(&DEMO_VERSION.to_le_bytes());
    b.extend_from_slice(&(steps.len() as u64).to_le_bytes());
    for s in steps {
        b.extend_from_slice(&s.actor_id.to_le_bytes());
        b.extend_from_slice(&s.env_id.to_le_bytes());
        b.extend_from_slice(&s.episode.to_le_bytes());
        b.extend_from_slice(&s.step.to_le_bytes());
        b.extend_from_slice(&[s.action.bend, 0, 0, 0]);
        for v in s.action.translation {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    let crc = crc32fast::hash(&b);
    b.extend_from_slice(&crc.to_le_bytes());
    b
}

/// Reads a file's bytes: every check (magic, version, declared count against the length, CRC,
/// each action within the action space) before a step is returned.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<Vec<DemoStep>, DemoError> {
    if bytes.len() < HEADER_BYTES + 4 || &bytes[..8] != MAGIC {
        return Err(corrupt(path, "not a demonstration file (magic)"));
    }
    let u32_at =
        |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    let u64_at = |o: usize| (u64::from(u32_at(o + 4)) << 32) | u64::from(u32_at(o));
    let version = u32_at(8);
    if version != DEMO_VERSION {
        return Err(corrupt(
            path,
            format!("format version {version}, this build reads {DEMO_VERSION}"),
        ));
    }
    let n = u64_at(12);
    let want = (n <= MAX_RECORDS).then(|| HEADER_BYTES + n as usize * RECORD_BYTES + 4);
    if want != Some(bytes.len()) {
        return Err(corrupt(
            path,
            format!("{n} records declared, {} bytes in the file", bytes.len()),
        ));
    }
    let body = bytes.len() - 4;
    let (crc, actual) = (u32_at(body), crc32fast::hash(&bytes[..body]));
    if crc != actual {
        return Err(corrupt(
            path,
            format!("checksum {crc:#010x}, contents {actual:#010x}"),
        ));
    }
    let mut steps = Vec::with_capacity(n as usize);
    for i in 0..n as usize {
        let o = HEADER_BYTES + i * RECORD_BYTES;
        let f = |k: usize| f32::from_bits(u32_at(o + 24 + 4 * k));
        let action = Action {
            translation: [f(0), f(1), f(2)],
            bend: bytes[o + 20],
        };
        action
            .validate()
            .map_err(|e| corrupt(path, format!("record {i}: {e}")))?;
        steps.push(DemoStep {
            actor_id: u32_at(o),
            env_id: u32_at(o + 4),
            episode: u64_at(o + 8),
            step: u32_at(o + 16),
            action,
        });
    }
    Ok(steps)
}

/// Writes `steps` to `path` atomically, owner-only.
pub fn write(path: &Path, steps: &[DemoStep]) -> Result<(), DemoError> {
    let io = |source| DemoError::Io {
        path: path.to_path_buf(),
        source,
    };
    let bytes = encode(steps);
    hippo_proto::private_file::write_atomic(path, io, |f| f.write_all(&bytes).map_err(io))
}

/// Reads the file at `path`.
pub fn read(path: &Path) -> Result<Vec<DemoStep>, DemoError> {
    let bytes = std::fs::read(path).map_err(|source| DemoError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode(path, &bytes)
}

/// One takeover: consecutive steps of one episode of one env.
#[derive(Debug, Clone, PartialEq)]
pub struct Takeover {
    pub first_step: u32,
    pub actions: Vec<Action>,
}

/// Cuts `steps` into takeovers (file order kept).
pub fn takeovers(steps: &[DemoStep]) -> Vec<Takeover> {
    let mut out: Vec<Takeover> = Vec::new();
    let mut prev: Option<&DemoStep> = None;
    for s in steps {
        let continues = prev.is_some_and(|p| {
            (p.actor_id, p.env_id, p.episode) == (s.actor_id, s.env_id, s.episode)
                && p.step.checked_add(1) == Some(s.step)
        });
        match out.last_mut() {
            Some(t) if continues => t.actions.push(s.action),
            _ => out.push(Takeover {
                first_step: s.step,
                actions: vec![s.action],
            }),
        }
        prev = Some(s);
    }
    out
}

/// A demonstration replayed as an intervention source (one per env).
#[derive(Debug, Clone)]
pub struct DemoSource {
    takeovers: Vec<Takeover>,
    /// The takeover being replayed and the next action's index in it.
    playing: Option<(usize, usize)>,
}

impl DemoSource {
    pub fn new(steps: &[DemoStep]) -> DemoSource {
        DemoSource {
            takeovers: takeovers(steps),
            playing: None,
        }
    }
}

impl Supervisor for DemoSource {
    fn intervene(&mut self, view: &SupervisorView<'_>) -> Option<Action> {
        let step = view.privileged.steps;
        if self.playing.is_none() {
            self.playing = self
                .takeovers
                .iter()
                .position(|t| t.first_step == step)
                .map(|k| (k, 0));
        }
        let (k, i) = self.playing?;
        let t = &self.takeovers[k];
        let action = t.actions.get(i).copied();
        self.playing = (i + 1 < t.actions.len()).then_some((k, i + 1));
        action
    }

    fn on_reset(&mut self) {
        self.playing = None;
    }
}

/// Collects one actor's person-controlled steps and saves them after every takeover.
#[derive(Debug)]
pub struct DemoRecorder {
    path: PathBuf,
    steps: Vec<DemoStep>,
    unsaved: bool,
}

impl DemoRecorder {
    pub fn new(path: PathBuf) -> DemoRecorder {
        DemoRecorder {
            path,
            steps: Vec::new(),
            unsaved: false,
        }
    }

    pub fn push(&mut self, step: DemoStep) {
        if (self.steps.len() as u64) < MAX_RECORDS {
            self.steps.push(step);
            self.unsaved = true;
        }
    }

    /// Saves what is new (no person holds an env now, or the actor stops).
    pub fn save(&mut self) -> Result<(), DemoError> {
        if !self.unsaved {
            return Ok(());
        }
        write(&self.path, &self.steps)?;
        self.unsaved = false;
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.steps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hippo_sim::env::{Env, EnvConfig};
    use std::os::unix::fs::MetadataExt;

    fn step(env_id: u32, episode: u64, step: u32, action: Action) -> DemoStep {
        DemoStep {
            actor_id: 1,
            env_id,
            episode,
            step,
            action,
        }
    }

    fn sample() -> Vec<DemoStep> {
        vec![
            step(0, 2, 3, Action::translate([0.0, 0.0, 0.25])),
            step(0, 2, 4, Action::translate([0.0, 0.0, 0.5])),
            step(0, 2, 5, Action::translate([-0.75, 0.0, 0.0])),
            step(
                1,
                0,
                7,
                Action {
                    translation: [0.0; 3],
                    bend: 2,
                },
            ),
            step(
                1,
                0,
                8,
                Action {
                    translation: [0.0; 3],
                    bend: 2,
                },
            ),
        ]
    }

    #[test]
    fn a_demonstration_file_round_trips_owner_only_and_refuses_damage() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("demo.hdemo");
        let steps = sample();
        write(&path, &steps).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().mode() & 0o777, 0o600);
        assert_eq!(read(&path).unwrap(), steps);
        let good = std::fs::read(&path).unwrap();
        assert_eq!(good.len(), HEADER_BYTES + 5 * RECORD_BYTES + 4);
        // One flipped bit anywhere, a cut file, another version: refused with a reason.
        for at in [0, 9, 13, HEADER_BYTES + 21, good.len() - 1] {
            let mut b = good.clone();
            b[at] ^= 0x10;
            assert!(decode(&path, &b).is_err(), "bit flip at {at} accepted");
        }
        assert!(decode(&path, &good[..good.len() - 3]).is_err());
        // A record outside the action space is refused even with a valid checksum.
        let mut bad = sample();
        bad[1].action.translation[2] = 1.5;
        let e = decode(&path, &encode(&bad)).unwrap_err().to_string();
        assert!(e.contains("record 1"), "{e}");
    }

    #[test]
    fn takeovers_are_runs_of_consecutive_steps_of_one_episode() {
        let t = takeovers(&sample());
        assert_eq!(t.len(), 2);
        assert_eq!((t[0].first_step, t[0].actions.len()), (3, 3));
        assert_eq!((t[1].first_step, t[1].actions.len()), (7, 2));
    }

    #[test]
    fn a_replayed_demonstration_executes_its_actions_at_their_steps() {
        // Through the simulator: the replay source is a Supervisor, as the actor uses one.
        let steps = sample();
        let mut src = DemoSource::new(&steps);
        let mut env = Env::new(EnvConfig::default()).unwrap();
        for episode in 0..2 {
            env.reset(11 + episode);
            src.on_reset();
            let mut executed = Vec::new();
            for k in 0..12u32 {
                let h = src.intervene(&SupervisorView::of(&env));
                let a = h.unwrap_or(Action::IDLE);
                let s = env.step(&a, h.is_some()).unwrap();
                assert_eq!(s.info.human, h.is_some());
                if let Some(a) = h {
                    executed.push((k, a));
                }
            }
            // Every episode replays both takeovers at their steps, exactly.
            let want: Vec<(u32, Action)> = steps.iter().map(|s| (s.step, s.action)).collect();
            assert_eq!(executed, want, "episode {episode}");
        }
    }
}
