//! Cuts each env's steps into chunks: at most `CHUNK_LEN` consecutive steps of one episode.
//!
//! A chunk ends when it is full or when its episode ends, so a chunk never spans two episodes and
//! the replay server can compute GAE and n-step targets inside it with the chunk's bootstrap
//! value. A chunk *does* span policy versions: the learner publishes after every update, and
//! cutting a chunk at each new version made chunks about 64 / envs steps long (1 with 16 actors),
//! which cut GAE, the n-step targets and A^H down to one-step TD errors. Every step records the
//! version that sampled it instead; only a version that goes *down* (a learner resumed from an
//! older checkpoint) closes the chunk, so versions never decrease inside one.

use hippo_proto::{CHUNK_LEN, Chunk, ChunkHeader, PROTOCOL_VERSION, StepRecord};

/// A heap-allocated chunk, zeroed (never built on the stack: it is ~788 KB).
pub fn boxed_chunk() -> Box<Chunk> {
    hippo_proto::transport::boxed_zeroed::<Chunk>()
}

/// Where a chunk came from; fixed per env for an actor's lifetime.
#[derive(Debug, Clone, Copy)]
pub struct Origin {
    pub actor_id: u32,
    pub env_id: u32,
    pub incarnation: u64,
}

/// The steps of one env not yet sent.
pub struct Chunker {
    origin: Origin,
    chunk: Box<Chunk>,
    len: usize,
    episode_id: u64,
    /// Index within the episode of the next step.
    step_in_episode: u64,
    /// Version of the chunk's first step (its header's).
    policy_version: u64,
    /// Version of its newest step.
    last_version: u64,
}

impl Chunker {
    pub fn new(origin: Origin) -> Self {
        Chunker {
            origin,
            chunk: boxed_chunk(),
            len: 0,
            episode_id: 0,
            step_in_episode: 0,
            policy_version: 0,
            last_version: 0,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The episode the next step belongs to.
    #[cfg(test)]
    pub fn episode_id(&self) -> u64 {
        self.episode_id
    }

    /// True when the next step must start a new chunk because the policy version went down
    /// (a resumed learner): versions never decrease inside a chunk.
    pub fn version_went_down(&self, version: u64) -> bool {
        self.len > 0 && version < self.last_version
    }

    /// True when the chunk holds steps and `version` is not the version of its first step (for
    /// `actor.cut_chunks_at_version_change`).
    pub fn version_differs(&self, version: u64) -> bool {
        self.len > 0 && version != self.policy_version
    }

    /// Adds a step acted by `policy_version` (written into the step's record). Returns true when
    /// the chunk is full or the episode ended with this step: the caller must then
    /// [`finish`](Self::finish) it.
    pub fn push(&mut self, step: &StepRecord, policy_version: u64) -> bool {
        debug_assert!(self.len < CHUNK_LEN);
        if self.len == 0 {
            self.policy_version = policy_version;
        }
        self.last_version = policy_version;
        self.chunk.steps[self.len] = *step;
        self.chunk.steps[self.len].policy_version = policy_version;
        self.len += 1;
        self.step_in_episode += 1;
        self.len == CHUNK_LEN || step.episode_end()
    }

    /// Completes the chunk with `bootstrap_value` (V of the observation after its last step; 0
    /// when the episode terminated) and `seq`, and returns it; the chunker starts the next one.
    pub fn finish(&mut self, bootstrap_value: f32, seq: u64) -> Option<Box<Chunk>> {
        if self.len == 0 {
            return None;
        }
        let len = self.len;
        let last_end = self.chunk.steps[len - 1].episode_end();
        let terminated = self.chunk.steps[len - 1].flags & hippo_proto::flags::TERMINATED != 0;
        let first_step = self.step_in_episode - len as u64;
        self.chunk.header = ChunkHeader {
            protocol: PROTOCOL_VERSION,
            actor_id: self.origin.actor_id,
            env_id: self.origin.env_id,
            len: len as u32,
            episode_id: self.episode_id,
            first_step,
            policy_version: self.policy_version,
            seq,
            incarnation: self.origin.incarnation,
        };
        self.chunk.bootstrap_value = if terminated { 0.0 } else { bootstrap_value };
        self.len = 0;
        if last_end {
            self.episode_id += 1;
            self.step_in_episode = 0;
        }
        Some(std::mem::replace(&mut self.chunk, boxed_chunk()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hippo_proto::flags;

    fn step(i: u8, f: u8) -> StepRecord {
        let mut s = boxed_chunk().steps[0];
        s.rgb[0] = i;
        s.flags = f;
        s.policy_bend = 4;
        s.exec_bend = 4;
        s.human_bend = 4;
        s
    }

    #[test]
    fn full_chunks_then_episode_end_chunk() {
        let mut c = Chunker::new(Origin {
            actor_id: 1,
            env_id: 2,
            incarnation: 9,
        });
        let mut out = Vec::new();
        let mut seq = 0;
        for i in 0..40u8 {
            let f = if i == 39 { flags::TRUNCATED } else { 0 };
            if c.push(&step(i, f), 3) {
                out.push(c.finish(0.5, seq).unwrap());
                seq += 1;
            }
        }
        assert!(c.is_empty());
        assert_eq!(out.len(), 3);
        assert_eq!(
            out.iter().map(|c| c.header.len).collect::<Vec<_>>(),
            vec![16, 16, 8]
        );
        assert_eq!(out[1].header.first_step, 16);
        assert_eq!(out[2].header.first_step, 32);
        assert_eq!(out[2].steps[7].rgb[0], 39);
        assert_eq!(out[2].header.seq, 2);
        assert_eq!(out[2].bootstrap_value, 0.5, "truncation bootstraps");
        for ch in &out {
            ch.validate().unwrap();
            assert_eq!(ch.header.episode_id, 0);
        }
        assert_eq!(c.episode_id(), 1, "next episode");
    }

    #[test]
    fn termination_zeroes_bootstrap_and_restarts_the_step_index() {
        let mut c = Chunker::new(Origin {
            actor_id: 0,
            env_id: 0,
            incarnation: 1,
        });
        assert!(!c.push(&step(0, 0), 1));
        assert!(c.push(&step(1, flags::TERMINATED), 1));
        let ch = c.finish(7.0, 0).unwrap();
        assert_eq!(ch.bootstrap_value, 0.0);
        assert_eq!(ch.header.len, 2);
        c.push(&step(2, 0), 2);
        let ch2 = c.finish(1.0, 1).unwrap();
        assert_eq!(
            (
                ch2.header.episode_id,
                ch2.header.first_step,
                ch2.header.policy_version
            ),
            (1, 0, 2)
        );
        assert!(c.finish(0.0, 2).is_none());
    }

    #[test]
    fn chunks_span_rising_versions_and_record_each_step_s_version() {
        let mut c = Chunker::new(Origin {
            actor_id: 0,
            env_id: 0,
            incarnation: 1,
        });
        assert!(!c.version_went_down(5));
        let mut full = false;
        for i in 0..16u8 {
            // A new version every 3 steps, as when the learner publishes after every update.
            assert!(!c.version_went_down(4 + i as u64 / 3));
            full = c.push(&step(i, 0), 4 + i as u64 / 3);
        }
        assert!(
            full,
            "16 steps fill the chunk although the version changed 5 times"
        );
        let ch = c.finish(0.0, 0).unwrap();
        assert_eq!(ch.header.len, 16);
        assert_eq!(ch.header.policy_version, 4, "the header names the oldest");
        let versions: Vec<u64> = ch.steps.iter().map(|s| s.policy_version).collect();
        assert_eq!(
            versions,
            vec![4, 4, 4, 5, 5, 5, 6, 6, 6, 7, 7, 7, 8, 8, 8, 9]
        );
        ch.validate().unwrap();
        c.push(&step(0, 0), 9);
        assert!(c.version_went_down(3), "a resumed learner's lower version");
        assert!(!c.version_went_down(9));
        assert!(!c.version_went_down(12));
        // The ablation's old rule: any other version than the chunk's first.
        assert!(c.version_differs(12));
        assert!(!c.version_differs(9));
    }
}
