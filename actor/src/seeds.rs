//! Reproducible per-episode seeds.

/// SplitMix64 finaliser: a cheap, well-mixed hash of one word.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The reset seed of episode `episode` of env `env` of actor `actor` in a run seeded `base`.
/// Distinct inputs give (with overwhelming probability) distinct seeds; equal inputs equal ones.
pub fn episode_seed(base: u64, actor: u32, env: u32, episode: u64) -> u64 {
    mix(mix(mix(base) ^ actor as u64) ^ ((env as u64) << 32) ^ mix(episode))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn seeds_are_stable_and_distinct() {
        assert_eq!(episode_seed(1, 2, 3, 4), episode_seed(1, 2, 3, 4));
        let mut seen = HashSet::new();
        for a in 0..4 {
            for e in 0..8 {
                for ep in 0..100 {
                    assert!(seen.insert(episode_seed(7, a, e, ep)));
                }
            }
        }
    }
}
