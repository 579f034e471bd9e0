//! The shading pass: one branch-free loop over all pixels turning (1/z, u/z, v/z, l/z) into
//! depth and RGB.
//!
//! Light: a point source at the tip. Irradiance = Lambert x (reference distance / distance)^2,
//! tone-mapped with x / (0.25 + x) x 1.25 (1.0 at the reference distance facing the tip) so the
//! wall near the tip saturates softly and the far lumen goes dark, as in endoscopy images.

use super::raster::Targets;
use super::{IMG_H, IMG_W};
use crate::colon::{MIP_LEVELS, TEXEL_LENGTH_M, TEXTURE_ROWS, TEXTURE_U, Texture};

/// Round to the nearest integer and keep the low bits, for |x| < 2^22, without a float-to-int
/// conversion (saturating casts block vectorisation): adding 1.5 * 2^23 puts the integer in
/// the low mantissa bits.
#[inline(always)]
fn round_bits(x: f32) -> u32 {
    (x + 12_582_912.0).to_bits()
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn shade(
    t: &mut Targets,
    ray_factor: &[f32],
    focal_px: f32,
    texture: &Texture,
    light_ref_m: f32,
    ambient: f32,
    rgb: &mut [u8],
    depth: &mut [f32],
) {
    let n = IMG_W * IMG_H;
    let inv_d1 = 1.0 / (focal_px * TEXEL_LENGTH_M as f32);
    let umask = (TEXTURE_U - 1) as u32;
    let vmask = (TEXTURE_ROWS - 1) as u32;
    let ref2 = light_ref_m * light_ref_m;
    const V_SHIFT: u32 = TEXTURE_U.trailing_zeros();
    const L_SHIFT: u32 = V_SHIFT + TEXTURE_ROWS.trailing_zeros();
    // Pass 1, no table lookups (vectorises): depth, light gain, packed texel address
    // (u | v << 9 | mip level << 20).
    let (inv_z, u_z, v_z, l_z) = (&t.inv_z[..n], &t.u_z[..n], &t.v_z[..n], &t.l_z[..n]);
    let (gain_out, addr_out) = (&mut t.gain[..n], &mut t.addr[..n]);
    let depth = &mut depth[..n];
    let ray_factor = &ray_factor[..n];
    for i in 0..n {
        let iz = inv_z[i];
        let hit = iz > 0.0;
        // Always divide, then select: a conditional division blocks vectorisation.
        let z_raw = 1.0 / iz;
        let z = if hit { z_raw } else { 0.0 };
        let u = u_z[i] * z;
        let v = v_z[i] * z;
        let l = (l_z[i] * z).clamp(0.0, 1.0);
        let d = z * ray_factor[i];
        let x = l * ref2 / (d * d).max(1e-12);
        let g = ambient + (1.0 - ambient) * 1.25 * x / (0.25 + x);
        gain_out[i] = if hit { g } else { 0.0 };
        // Mip level ~ log2(distance / distance at which one texel covers one pixel), from the
        // float exponent (0 for d = 0, clamped for d = inf).
        let level = (((d * inv_d1).to_bits() >> 23) as i32 - 127)
            .max(0)
            .min(MIP_LEVELS as i32 - 1) as u32;
        addr_out[i] = (round_bits(u - 0.5) & umask)
            | ((round_bits(v - 0.5) & vmask) << V_SHIFT)
            | (level << L_SHIFT);
        depth[i] = if hit { z_raw } else { f32::INFINITY };
    }
    // Pass 2: texel and palette lookups.
    let tex = &texture.texels[..];
    let pal = &texture.palette;
    for (i, px) in rgb[..3 * n].chunks_exact_mut(3).enumerate() {
        let a = t.addr[i];
        let level = (a >> L_SHIFT) as usize;
        let ti = texture.index(level, a & umask, (a >> V_SHIFT) & vmask);
        let texel = pal[tex[ti] as usize];
        let g = t.gain[i];
        px[0] = (texel[0] as f32 * g).min(255.0) as u8;
        px[1] = (texel[1] as f32 * g).min(255.0) as u8;
        px[2] = (texel[2] as f32 * g).min(255.0) as u8;
    }
}
