//! Synthetic chunks for tests, the bench and the stand-in processes.
//!
//! Every step carries its identity in its first observation bytes (actor, incarnation, seq,
//! step index), so a test can check which chunks a store holds and that each is there once.

use hippo_proto::{CHUNK_LEN, Chunk, PROTOCOL_VERSION, StepRecord, flags};

use crate::pod::boxed_zeroed;

/// Where a synthetic chunk comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ChunkId {
    pub actor_id: u32,
    pub incarnation: u64,
    pub seq: u64,
}

/// A valid chunk of `len` steps (1..=CHUNK_LEN) acted by `policy_version`.
///
/// Rewards are 0.1 x step index, values 0.5, bootstrap 0.25; every third step is a human step
/// (the first of each run marked as the RPA onset).
pub fn chunk(id: ChunkId, len: usize, policy_version: u64) -> Box<Chunk> {
    let len = len.clamp(1, CHUNK_LEN);
    let mut c = boxed_zeroed::<Chunk>();
    c.header.protocol = PROTOCOL_VERSION;
    c.header.actor_id = id.actor_id;
    c.header.env_id = 0;
    c.header.len = len as u32;
    c.header.episode_id = id.seq;
    c.header.first_step = 0;
    c.header.policy_version = policy_version;
    c.header.seq = id.seq;
    c.header.incarnation = id.incarnation;
    c.bootstrap_value = 0.25;
    for (i, s) in c.steps[..len].iter_mut().enumerate() {
        stamp(s, id, i as u8);
        s.reward = 0.1 * i as f32;
        s.value = 0.5;
        s.value_agent = 0.5;
        s.policy_logp_bend = -0.5;
        s.policy_version = policy_version;
        s.policy_bend = hippo_proto::BEND_NONE;
        s.exec_bend = hippo_proto::BEND_NONE;
        s.human_bend = hippo_proto::BEND_NONE;
        if i % 3 == 0 {
            s.flags |= flags::INTERVENTION | flags::RPA_ONSET;
        }
    }
    c
}

/// Writes the identity into the first 21 observation bytes of `s`.
pub fn stamp(s: &mut StepRecord, id: ChunkId, step: u8) {
    s.rgb[0..4].copy_from_slice(&id.actor_id.to_le_bytes());
    s.rgb[4..12].copy_from_slice(&id.incarnation.to_le_bytes());
    s.rgb[12..20].copy_from_slice(&id.seq.to_le_bytes());
    s.rgb[20] = step;
}

/// Reads back what [`stamp`] wrote: (id, step index).
pub fn read_stamp(s: &StepRecord) -> (ChunkId, u8) {
    let mut b4 = [0u8; 4];
    let mut b8 = [0u8; 8];
    b4.copy_from_slice(&s.rgb[0..4]);
    let actor_id = u32::from_le_bytes(b4);
    b8.copy_from_slice(&s.rgb[4..12]);
    let incarnation = u64::from_le_bytes(b8);
    b8.copy_from_slice(&s.rgb[12..20]);
    let seq = u64::from_le_bytes(b8);
    (
        ChunkId {
            actor_id,
            incarnation,
            seq,
        },
        s.rgb[20],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_chunks_are_valid_and_stamped() {
        let id = ChunkId {
            actor_id: 7,
            incarnation: 0xabc,
            seq: 99,
        };
        let c = chunk(id, CHUNK_LEN, 3);
        c.validate().unwrap();
        assert_eq!(read_stamp(&c.steps[5]), (id, 5));
        assert_eq!(chunk(id, 0, 0).header.len, 1);
    }
}
