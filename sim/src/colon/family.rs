//! Procedural colon families: a fresh procedural colon per episode, for training diversity.
//!
//! A family member is fixed by (family seed, reset seed): both are hashed into a generator seed,
//! a complexity (for [`FamilyComplexity::Mixed`]) and a texture variant. Held out of every
//! family: the preset seeds (preset 3 is the test colon and must never be trained on; presets 1
//! and 2 are benchmark colons), every seed whose generator candidates coincide with a preset's,
//! and the texture variants of the test colon and of the real mesh.

use serde::{Deserialize, Serialize};

use super::procedural::shares_candidates;
use super::texture::{TEXTURE_VARIANTS, mix64};
use super::{Colon, ColonError, Complexity, PRESET_SEEDS};

/// Texture variants no family colon gets: 2 (preset 3, the test colon) and 3 (the real mesh,
/// see `InflationConfig::texture_variant`), so the held-out colons also look new.
pub const HELD_OUT_TEXTURE_VARIANTS: [usize; 2] = [2, 3];

/// Members drawn for one (family seed, reset seed) before giving up: a draw is skipped when it
/// hits a preset seed and redrawn when the generator fails on it (both very rare).
pub const FAMILY_DRAWS: u64 = 16;

/// Tortuosity of a family's colons.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum FamilyComplexity {
    /// Every member is [`Complexity::Simple`].
    #[serde(alias = "Simple")]
    Simple,
    /// Every member is [`Complexity::Complex`].
    #[serde(alias = "Complex")]
    Complex,
    /// Each member is simple or complex with probability 1/2 (from its hash).
    #[default]
    #[serde(alias = "Mixed")]
    Mixed,
}

/// What one family member is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FamilyMember {
    /// Seed of the procedural generator (never a preset's).
    pub seed: u64,
    /// Its complexity.
    pub complexity: Complexity,
    /// Its texture variant (never one of [`HELD_OUT_TEXTURE_VARIANTS`]).
    pub texture_variant: usize,
}

/// A seed the family must never use: a preset's, or one whose generator attempts reproduce a
/// preset's candidates.
pub fn is_held_out_seed(seed: u64) -> bool {
    PRESET_SEEDS
        .iter()
        .any(|&p| seed == p || shares_candidates(seed, p))
}

/// The `draw`-th candidate member of (family seed, reset seed); `None` when it is held out.
pub fn family_member(
    family_seed: u64,
    reset_seed: u64,
    complexity: FamilyComplexity,
    draw: u64,
) -> Option<FamilyMember> {
    let h = mix64(mix64(mix64(family_seed ^ 0xFA11_7C0B) ^ reset_seed).wrapping_add(draw));
    if is_held_out_seed(h) {
        return None;
    }
    let complexity = match complexity {
        FamilyComplexity::Simple => Complexity::Simple,
        FamilyComplexity::Complex => Complexity::Complex,
        FamilyComplexity::Mixed => {
            if mix64(h ^ 0xC0C0) & 1 == 0 {
                Complexity::Simple
            } else {
                Complexity::Complex
            }
        }
    };
    let allowed = TEXTURE_VARIANTS - HELD_OUT_TEXTURE_VARIANTS.len();
    let mut texture_variant = (mix64(h ^ 0x7E57) % allowed as u64) as usize;
    // Map 0..allowed onto the variants that are not held out (sorted ascending).
    for held in HELD_OUT_TEXTURE_VARIANTS {
        if texture_variant >= held {
            texture_variant += 1;
        }
    }
    Some(FamilyMember {
        seed: h,
        complexity,
        texture_variant,
    })
}

impl Colon {
    /// The family member of (family seed, reset seed): deterministic, never a preset. Returns
    /// the colon and the member it was built from.
    pub fn family(
        family_seed: u64,
        reset_seed: u64,
        complexity: FamilyComplexity,
    ) -> Result<(Colon, FamilyMember), ColonError> {
        let mut last = None;
        for draw in 0..FAMILY_DRAWS {
            let Some(m) = family_member(family_seed, reset_seed, complexity, draw) else {
                continue;
            };
            match Colon::procedural(m.seed, m.complexity) {
                Ok(mut colon) => {
                    colon.attach_texture(m.texture_variant);
                    return Ok((colon, m));
                }
                Err(e) => last = Some(e),
            }
        }
        Err(last.unwrap_or(ColonError::Generation {
            seed: family_seed,
            message: format!("no family member for reset seed {reset_seed}"),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn members_are_deterministic_and_differ_by_seed() {
        let a = family_member(7, 3, FamilyComplexity::Mixed, 0).unwrap();
        assert_eq!(family_member(7, 3, FamilyComplexity::Mixed, 0), Some(a));
        assert_ne!(
            family_member(7, 4, FamilyComplexity::Mixed, 0)
                .unwrap()
                .seed,
            a.seed
        );
        assert_ne!(
            family_member(8, 3, FamilyComplexity::Mixed, 0)
                .unwrap()
                .seed,
            a.seed
        );
        assert_ne!(
            family_member(7, 3, FamilyComplexity::Mixed, 1)
                .unwrap()
                .seed,
            a.seed
        );
        // The complexity choice does not change the seed.
        let s = family_member(7, 3, FamilyComplexity::Simple, 0).unwrap();
        assert_eq!((s.seed, s.complexity), (a.seed, Complexity::Simple));
    }

    #[test]
    fn members_avoid_held_out_seeds_and_textures_and_mix_complexities() {
        let mut textures = [0usize; TEXTURE_VARIANTS];
        let mut complex = 0;
        for reset in 0..2000 {
            let m = family_member(1, reset, FamilyComplexity::Mixed, 0).unwrap();
            assert!(!PRESET_SEEDS.contains(&m.seed));
            textures[m.texture_variant] += 1;
            complex += usize::from(m.complexity == Complexity::Complex);
        }
        for (k, &n) in textures.iter().enumerate() {
            if HELD_OUT_TEXTURE_VARIANTS.contains(&k) {
                assert_eq!(n, 0, "variant {k} is held out");
            } else {
                // 2000 draws over 14 variants: ~143 each.
                assert!(n > 80, "variant {k}: {n} of 2000");
            }
        }
        assert!((800..1200).contains(&complex), "{complex}");
        // The preset seeds themselves and their generator aliases are held out: with
        // `inv = ATTEMPT_SEED_MUL^-1 mod 2^64`, seed `p + 5 inv` draws at attempt a what p draws
        // at attempt a + 5.
        let m = super::super::procedural::ATTEMPT_SEED_MUL;
        let mut inv = m;
        for _ in 0..6 {
            inv = inv.wrapping_mul(2u64.wrapping_sub(m.wrapping_mul(inv)));
        }
        assert_eq!(m.wrapping_mul(inv), 1);
        for p in PRESET_SEEDS {
            assert!(is_held_out_seed(p));
            let alias = p.wrapping_add(5u64.wrapping_mul(inv));
            assert_eq!(alias.wrapping_mul(m), p.wrapping_mul(m).wrapping_add(5));
            assert!(is_held_out_seed(alias));
            assert!(!is_held_out_seed(p ^ 0x8000_0000_0000));
            assert!(!is_held_out_seed(p.wrapping_add(1)));
        }
    }

    #[test]
    fn a_family_colon_is_a_new_procedural_colon() {
        let (a, m) = Colon::family(5, 11, FamilyComplexity::Complex).unwrap();
        let (b, _) = Colon::family(5, 11, FamilyComplexity::Complex).unwrap();
        assert_eq!(a.centerline(), b.centerline());
        assert!(Arc::ptr_eq(&a.texture, &b.texture));
        assert!(Arc::ptr_eq(
            &a.texture,
            &super::super::texture::texture_variant(m.texture_variant)
        ));
        let (c, _) = Colon::family(5, 12, FamilyComplexity::Complex).unwrap();
        assert_ne!(a.centerline().len(), 0);
        assert_ne!(a.length_m(), c.length_m());
        let test_colon = Colon::preset(3).unwrap();
        assert_ne!(a.length_m(), test_colon.length_m());
    }

    use std::sync::Arc;
}
