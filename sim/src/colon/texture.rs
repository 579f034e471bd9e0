//! Procedural mucosa texture: a tile of `TEXTURE_U` texels around the tube by `TEXTURE_ROWS`
//! texels along it, periodic in both directions.
//!
//! 512 texels around: 128 looked blocky with the camera near the wall (NOTES). Several octaves
//! of value noise give mottling at every scale, thin dark-red "vessels" come from ridges of a
//! second noise field: enough high-frequency detail that a CNN sees the wall move.

/// Texels around the circumference (power of two: the renderer wraps with a mask).
pub const TEXTURE_U: usize = 512;
/// Texels along the tube in one tile (power of two).
pub const TEXTURE_ROWS: usize = 2048;
/// Length of one texel along the tube, m (one tile is 0.41 m). 0.4 mm looked blocky 12 mm from
/// the wall.
pub const TEXEL_LENGTH_M: f64 = 0.0002;

/// Mip levels: level k is the tile box-filtered by 2^k in both directions. The shading pass
/// picks the level from the viewing distance, so the far lumen reads a few kilobytes instead of
/// missing the cache on every pixel (and does not shimmer).
pub const MIP_LEVELS: usize = 5;

/// Palette-indexed texels in 8 x 8 tiles (one 64-byte cache line per tile: neighbouring pixels
/// read neighbouring texels in both directions), all mip levels concatenated. Index with
/// `Texture::index`.
#[derive(Debug, Clone)]
pub struct Texture {
    pub texels: Vec<u8>,
    /// Start of each mip level in `texels`.
    pub level_offset: [usize; MIP_LEVELS],
    /// RGB (+ unused) per palette entry: entry = shade level (0..32) * 8 + vessel level (0..8).
    pub palette: [[u8; 4]; 256],
}

/// Shade levels and vessel levels of the palette.
const SHADES: usize = 32;
const VESSELS: usize = 8;

fn palette() -> [[u8; 4]; 256] {
    let mut p = [[0u8; 4]; 256];
    for s in 0..SHADES {
        for v in 0..VESSELS {
            let shade = 0.55 + 0.6 * (s as f32 + 0.5) / SHADES as f32;
            let vessel = v as f32 / (VESSELS - 1) as f32;
            let r = (235.0 * shade) * (1.0 - 0.25 * vessel);
            let g = (140.0 * shade) * (1.0 - 0.65 * vessel);
            let b = (125.0 * shade) * (1.0 - 0.55 * vessel);
            p[s * VESSELS + v] = [
                r.clamp(0.0, 255.0) as u8,
                g.clamp(0.0, 255.0) as u8,
                b.clamp(0.0, 255.0) as u8,
                255,
            ];
        }
    }
    p
}

fn level_offsets() -> [usize; MIP_LEVELS] {
    let mut off = [0; MIP_LEVELS];
    let mut acc = 0;
    for (k, o) in off.iter_mut().enumerate() {
        *o = acc;
        acc += (TEXTURE_U >> k) * (TEXTURE_ROWS >> k);
    }
    off
}

fn total_texels() -> usize {
    (0..MIP_LEVELS)
        .map(|k| (TEXTURE_U >> k) * (TEXTURE_ROWS >> k))
        .sum()
}

/// Tiled position of texel (u, v) inside a level `u_size` texels wide.
#[inline(always)]
fn tiled(u: u32, v: u32, u_size: u32) -> usize {
    ((((v >> 3) * (u_size >> 3) + (u >> 3)) << 6) | ((v & 7) << 3) | (u & 7)) as usize
}

/// Number of distinct textures (each generated once per process on first use, shared by every
/// colon). 0-2: procedural colons (preset k gets k - 1; 2 is the test colon's), 3: the real mesh,
/// 4-15: only family colons (`Colon::family`), which use every variant but 2 and 3.
pub const TEXTURE_VARIANTS: usize = 16;

/// Texture variant `k % TEXTURE_VARIANTS`, generated on first use (about 0.1 s) and shared.
pub fn texture_variant(k: usize) -> std::sync::Arc<Texture> {
    use std::sync::{Arc, OnceLock};
    static CACHE: [OnceLock<Arc<Texture>>; TEXTURE_VARIANTS] =
        [const { OnceLock::new() }; TEXTURE_VARIANTS];
    let k = k % TEXTURE_VARIANTS;
    CACHE[k]
        .get_or_init(|| Arc::new(Texture::generate(0x7E57_0000 + k as u64)))
        .clone()
}

/// SplitMix64 finaliser: a good 64-bit hash.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Periodic value noise layer: `cells_u` x `cells_v` lattice, smooth interpolation, in [0, 1].
struct Layer {
    cells_u: usize,
    cells_v: usize,
    values: Vec<f32>,
}

impl Layer {
    fn new(seed: u64, cells_u: usize, cells_v: usize) -> Layer {
        debug_assert!(cells_u.is_power_of_two() && cells_v.is_power_of_two());
        let values = (0..cells_u * cells_v)
            .map(|i| {
                (mix64(seed ^ (i as u64).wrapping_mul(0x1000_0000_01B3)) >> 40) as f32
                    / (1u64 << 24) as f32
            })
            .collect();
        Layer {
            cells_u,
            cells_v,
            values,
        }
    }

    /// Value at texel (u, v); the lattice sizes are powers of two (masks, no division).
    #[inline]
    fn at(&self, u: usize, v: usize) -> f32 {
        let fu = u as f32 * self.cells_u as f32 / TEXTURE_U as f32;
        let fv = v as f32 * self.cells_v as f32 / TEXTURE_ROWS as f32;
        let (iu, iv) = (fu as usize, fv as usize);
        let (tu, tv) = (fu - iu as f32, fv - iv as f32);
        let (su, sv) = (tu * tu * (3.0 - 2.0 * tu), tv * tv * (3.0 - 2.0 * tv));
        let (mu, mv) = (self.cells_u - 1, self.cells_v - 1);
        let (u0, u1) = (iu & mu, (iu + 1) & mu);
        let (r0, r1) = ((iv & mv) * self.cells_u, ((iv + 1) & mv) * self.cells_u);
        let val = &self.values;
        let top = val[r0 + u0] * (1.0 - su) + val[r0 + u1] * su;
        let bottom = val[r1 + u0] * (1.0 - su) + val[r1 + u1] * su;
        top * (1.0 - sv) + bottom * sv
    }
}

impl Texture {
    /// A uniform texture (placeholder until `generate` runs).
    pub fn blank() -> Texture {
        Texture {
            texels: vec![(SHADES / 2 * VESSELS) as u8; total_texels()],
            level_offset: level_offsets(),
            palette: palette(),
        }
    }

    /// Storage index of level-0 texel (u, v) (already wrapped to the tile) at mip `level`.
    #[inline(always)]
    pub fn index(&self, level: usize, u: u32, v: u32) -> usize {
        texel_index(level.min(MIP_LEVELS - 1) as u32, u, v) as usize
    }
}

/// [`Texture::index`]: the layout `generate` writes, by arithmetic alone, no table (so the
/// shading pass vectorises it):
/// `level < MIP_LEVELS`, `u < TEXTURE_U`, `v < TEXTURE_ROWS`. Level l starts after the levels
/// above it, 4/3 x (1 - 4^-l) x the texels of level 0 (a geometric series, exact in integers);
/// inside a level, 8x8 tiles in rows of `(TEXTURE_U >> l) / 8`.
#[inline(always)]
pub fn texel_index(level: u32, u: u32, v: u32) -> u32 {
    const FOUR_LEVEL0: u32 = 4 * (TEXTURE_U * TEXTURE_ROWS) as u32;
    const TILES_LOG: u32 = (TEXTURE_U / 8).trailing_zeros();
    let offset = (FOUR_LEVEL0 - (FOUR_LEVEL0 >> (2 * level))) / 3;
    let (u, v) = (u >> level, v >> level);
    let tile = ((v >> 3) << (TILES_LOG - level)) + (u >> 3);
    offset + ((tile << 6) | ((v & 7) << 3) | (u & 7))
}

impl Texture {
    /// RGB of level-0 texel (u, v) (wrapped) at mip `level`.
    pub fn rgb(&self, level: usize, u: u32, v: u32) -> [u8; 3] {
        let u = u % TEXTURE_U as u32;
        let v = v % TEXTURE_ROWS as u32;
        let p = self.palette[self.texels[self.index(level, u, v)] as usize];
        [p[0], p[1], p[2]]
    }

    /// Deterministic texture from a seed.
    pub fn generate(seed: u64) -> Texture {
        // Mottling octaves (cells around, cells along), weights summing to 1.
        let mottle: Vec<(Layer, f32)> = [
            (8usize, 16usize, 0.35f32),
            (32, 64, 0.3),
            (128, 256, 0.22),
            (256, 512, 0.13),
        ]
        .iter()
        .enumerate()
        .map(|(k, &(cu, cv, w))| (Layer::new(mix64(seed ^ (k as u64 + 1)), cu, cv), w))
        .collect();
        let vessel_a = Layer::new(mix64(seed ^ 0xAAAA), 32, 64);
        let vessel_b = Layer::new(mix64(seed ^ 0xBBBB), 64, 128);
        let n0 = TEXTURE_U * TEXTURE_ROWS;
        let mut shade = vec![0f32; n0];
        let mut vessel = vec![0f32; n0];
        for v in 0..TEXTURE_ROWS {
            for u in 0..TEXTURE_U {
                let m: f32 = mottle.iter().map(|(l, w)| l.at(u, v) * w).sum();
                // Vessels: thin ridges where the noise crosses 0.5.
                let ra = 1.0 - (vessel_a.at(u, v) - 0.5).abs() * 2.0;
                let rb = 1.0 - (vessel_b.at(u, v) - 0.5).abs() * 2.0;
                let ve = ((ra - 0.93) / 0.07).clamp(0.0, 1.0) * 0.8
                    + ((rb - 0.95) / 0.05).clamp(0.0, 1.0) * 0.5;
                shade[v * TEXTURE_U + u] = m;
                vessel[v * TEXTURE_U + u] = ve.min(1.0);
            }
        }
        let mut tex = Texture::blank();
        let offsets = tex.level_offset;
        for (level, &off) in offsets.iter().enumerate() {
            let (us, rs) = (TEXTURE_U >> level, TEXTURE_ROWS >> level);
            if level > 0 {
                // Box filter the previous level in place (row-major scratch of the new size).
                let (pu, _) = (us * 2, rs * 2);
                let mut ns = vec![0f32; us * rs];
                let mut nv = vec![0f32; us * rs];
                for v in 0..rs {
                    for u in 0..us {
                        let at =
                            |a: &[f32], du: usize, dv: usize| a[(2 * v + dv) * pu + 2 * u + du];
                        ns[v * us + u] = 0.25
                            * (at(&shade, 0, 0)
                                + at(&shade, 1, 0)
                                + at(&shade, 0, 1)
                                + at(&shade, 1, 1));
                        nv[v * us + u] = 0.25
                            * (at(&vessel, 0, 0)
                                + at(&vessel, 1, 0)
                                + at(&vessel, 0, 1)
                                + at(&vessel, 1, 1));
                    }
                }
                shade = ns;
                vessel = nv;
            }
            for v in 0..rs {
                for u in 0..us {
                    let s = ((shade[v * us + u] * SHADES as f32) as usize).min(SHADES - 1);
                    let vl = ((vessel[v * us + u] * (VESSELS - 1) as f32).round() as usize)
                        .min(VESSELS - 1);
                    tex.texels[off + tiled(u as u32, v as u32, us as u32)] =
                        (s * VESSELS + vl) as u8;
                }
            }
        }
        tex
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texel_index_reads_where_generation_writes() {
        // `generate` writes level l at `level_offset[l] + tiled(..)`.
        let tex = Texture::blank();
        for level in 0..MIP_LEVELS {
            let rows = (0..TEXTURE_ROWS as u32)
                .step_by(7)
                .chain([TEXTURE_ROWS as u32 - 1]);
            for v in rows {
                let cols = (0..TEXTURE_U as u32)
                    .step_by(3)
                    .chain([TEXTURE_U as u32 - 1]);
                for u in cols {
                    let written = tex.level_offset[level]
                        + tiled(u >> level, v >> level, (TEXTURE_U >> level) as u32);
                    assert_eq!(
                        texel_index(level as u32, u, v) as usize,
                        written,
                        "level {level} u {u} v {v}"
                    );
                }
            }
        }
    }
}
