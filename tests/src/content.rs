//! Chunk contents derived from (seed, actor, incarnation, seq): the sender writes them, the
//! receiver regenerates and compares every valid byte, so loss, duplication, reordering and
//! corruption (a stale or mixed-up slot, another run's data) are all visible.

use hippo_proto::*;

/// Number of valid steps of chunk `seq` (varies over 1..=CHUNK_LEN to cover both bounds).
pub fn len_of(seq: u64) -> u32 {
    1 + (seq % CHUNK_LEN as u64) as u32
}

fn mix(mut x: u64) -> u64 {
    // splitmix64 finalizer: a cheap, well-spread hash.
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d049bb133111eb);
    x ^ (x >> 31)
}

fn step_key(seed: u64, actor: u32, incarnation: u64, seq: u64, k: usize) -> u64 {
    mix(seed ^ mix(actor as u64 ^ mix(incarnation ^ mix(seq.wrapping_mul(64) + k as u64))))
}

/// Writes the valid part of a chunk: header, bootstrap value and `len_of(seq)` steps.
pub fn fill(c: &mut Chunk, seed: u64, actor: u32, incarnation: u64, seq: u64) {
    let len = len_of(seq);
    c.header = ChunkHeader {
        protocol: PROTOCOL_VERSION,
        actor_id: actor,
        env_id: (seq % 3) as u32,
        len,
        episode_id: seq / 4,
        first_step: seq * CHUNK_LEN as u64,
        policy_version: seq / 100,
        seq,
        incarnation,
    };
    c.bootstrap_value = (seq % 10) as f32 * 0.1;
    c._reserved = 0;
    for k in 0..len as usize {
        let key = step_key(seed, actor, incarnation, seq, k);
        fill_step(&mut c.steps[k], key, k + 1 == len as usize);
        // Versions rise inside a chunk (chunks span the learner's publications).
        c.steps[k].policy_version = seq / 100 + (k as u64) / 5;
    }
}

fn fill_step(s: &mut StepRecord, key: u64, last: bool) {
    let mul = (key as u8) | 1;
    let xor = (key >> 8) as u8;
    for (i, b) in s.rgb.iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(mul) ^ xor;
    }
    let f = |shift: u32| ((key >> shift) & 0xff) as f32 / 255.0 * 2.0 - 1.0;
    s.target = [f(16), f(24), f(32), f(40), f(12), f(4), f(44)];
    s.policy_translation_raw = [f(48), f(56), 3.5];
    s.exec_translation = [f(20), f(28), f(36)];
    s.human_translation = [0.0; 3];
    s.policy_logp = -f(44).abs() - 0.1;
    s.policy_logp_bend = -f(60).abs();
    s.reward = f(52);
    s.value = f(12);
    s.value_agent = f(2);
    s.wall_distance_m = 0.001 + f(4).abs() * 0.01;
    s.contact_force_n = f(8).abs();
    s.policy_bend = (key % NUM_BENDS as u64) as u8;
    s.exec_bend = ((key >> 3) % NUM_BENDS as u64) as u8;
    s.human_bend = BEND_NONE;
    s.flags = if last && key.is_multiple_of(4) {
        flags::TERMINATED
    } else {
        0
    } | ((key >> 59) as u8 & flags::COLLISION);
}

/// Checks a received chunk against what [`fill`] wrote for its header's (actor, incarnation,
/// seq); the header's own fields are checked too.
pub fn check(c: &Chunk, seed: u64) -> Result<(), String> {
    let h = &c.header;
    if h.len != len_of(h.seq) {
        return Err(format!("seq {}: len {} != {}", h.seq, h.len, len_of(h.seq)));
    }
    if h.env_id != (h.seq % 3) as u32
        || h.episode_id != h.seq / 4
        || h.first_step != h.seq * CHUNK_LEN as u64
    {
        return Err(format!("seq {}: header fields differ", h.seq));
    }
    if c.bootstrap_value.to_bits() != ((h.seq % 10) as f32 * 0.1).to_bits() {
        return Err(format!("seq {}: bootstrap value differs", h.seq));
    }
    // One reference step on the heap, regenerated per step (a StepRecord is 49 KB).
    let mut want: Box<StepRecord> = Box::new(c.steps[0]);
    for k in 0..h.len as usize {
        let key = step_key(seed, h.actor_id, h.incarnation, h.seq, k);
        fill_step(&mut want, key, k + 1 == h.len as usize);
        let got = &c.steps[k];
        let diff = got
            .rgb
            .iter()
            .zip(want.rgb.iter())
            .fold(0u8, |acc, (a, b)| acc | (a ^ b));
        if diff != 0 {
            return Err(format!("seq {} step {k}: image bytes differ", h.seq));
        }
        let same = bits(&got.target) == bits(&want.target)
            && bits(&got.policy_translation_raw) == bits(&want.policy_translation_raw)
            && bits(&got.exec_translation) == bits(&want.exec_translation)
            && bits(&got.human_translation) == bits(&want.human_translation)
            && got.policy_version == h.policy_version + (k as u64) / 5
            && bits(&[
                got.policy_logp,
                got.policy_logp_bend,
                got.reward,
                got.value,
                got.value_agent,
                got.wall_distance_m,
                got.contact_force_n,
            ]) == bits(&[
                want.policy_logp,
                want.policy_logp_bend,
                want.reward,
                want.value,
                want.value_agent,
                want.wall_distance_m,
                want.contact_force_n,
            ])
            && (got.policy_bend, got.exec_bend, got.human_bend, got.flags)
                == (
                    want.policy_bend,
                    want.exec_bend,
                    want.human_bend,
                    want.flags,
                );
        if !same {
            return Err(format!("seq {} step {k}: scalar fields differ", h.seq));
        }
    }
    Ok(())
}

fn bits(xs: &[f32]) -> Vec<u32> {
    xs.iter().map(|x| x.to_bits()).collect()
}

/// Ways a stand-in publisher can break a chunk on purpose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Corruption {
    None,
    Nan,
    Inf,
    Range,
    Bend,
    Flags,
    Len,
    Protocol,
}

impl Corruption {
    /// Breaks a chunk [`fill`] wrote.
    pub fn apply(self, c: &mut Chunk) {
        let last = c.header.len as usize - 1;
        match self {
            Corruption::None => {}
            Corruption::Nan => c.steps[last].reward = f32::NAN,
            Corruption::Inf => c.steps[0].target[1] = f32::INFINITY,
            Corruption::Range => c.steps[0].exec_translation[2] = 1.5,
            Corruption::Bend => c.steps[last].policy_bend = NUM_BENDS + 3,
            // A shadow onset on an intervened step: a combination no actor writes.
            Corruption::Flags => c.steps[0].flags |= flags::SHADOW_ONSET | flags::INTERVENTION,
            Corruption::Len => c.header.len = CHUNK_LEN as u32 + 1,
            Corruption::Protocol => c.header.protocol = 999,
        }
    }

    /// The `hippo_rejected_total` cause the receiver must count.
    pub fn expected_cause(self) -> Option<&'static str> {
        match self {
            Corruption::None => None,
            Corruption::Nan | Corruption::Inf => Some("not_finite"),
            Corruption::Range | Corruption::Bend => Some("out_of_range"),
            Corruption::Flags => Some("bad_flags"),
            Corruption::Len => Some("bad_length"),
            Corruption::Protocol => Some("protocol"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boxed() -> Box<Chunk> {
        hippo_proto::boxed_zeroed()
    }

    #[test]
    fn filled_chunks_validate_and_check() {
        let mut c = boxed();
        for seq in [0u64, 1, 15, 16, 12345] {
            fill(&mut c, 9, 3, 77, seq);
            c.validate().unwrap();
            check(&c, 9).unwrap();
            assert!(check(&c, 10).is_err(), "another seed must not pass");
        }
    }

    #[test]
    fn a_flipped_byte_or_a_different_seq_is_caught() {
        let mut c = boxed();
        fill(&mut c, 1, 2, 3, 20);
        c.steps[4].rgb[40000] ^= 1;
        assert!(check(&c, 1).is_err());
        fill(&mut c, 1, 2, 3, 20);
        c.header.seq = 36; // same len, other content
        assert!(check(&c, 1).is_err());
    }

    #[test]
    fn each_corruption_is_rejected_with_its_cause() {
        let mut c = boxed();
        for k in [
            Corruption::Nan,
            Corruption::Inf,
            Corruption::Range,
            Corruption::Bend,
            Corruption::Flags,
            Corruption::Len,
            Corruption::Protocol,
        ] {
            fill(&mut c, 1, 1, 1, 5);
            k.apply(&mut c);
            let e = c.validate().unwrap_err();
            assert_eq!(Some(e.cause()), k.expected_cause(), "{k:?}: {e}");
        }
    }
}
