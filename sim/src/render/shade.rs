//! The shading pass: one branch-free loop over all pixels turning (1/z, u/z, v/z, l/z) into
//! depth and RGB.
//!
//! Light: a point source at the tip. Irradiance = Lambert x (reference distance / distance)^2,
//! tone-mapped with x / (0.25 + x) x 1.25 (1.0 at the reference distance facing the tip) so the
//! wall near the tip saturates softly and the far lumen goes dark, as in endoscopy images.

use super::kernels::Kernel;
use super::raster::Targets;
use super::{IMG_H, IMG_W};
use crate::colon::{MIP_LEVELS, TEXEL_LENGTH_M, TEXTURE_ROWS, TEXTURE_U, Texture, texel_index};

/// Round to the nearest integer and keep the low bits, for |x| < 2^22, without a float-to-int
/// conversion (saturating casts block vectorisation): adding 1.5 * 2^23 puts the integer in
/// the low mantissa bits.
#[inline(always)]
fn round_bits(x: f32) -> u32 {
    (x + 12_582_912.0).to_bits()
}

/// What a frame is shaded with, besides the targets.
pub(crate) struct Light<'a> {
    /// Per pixel: the ray's length per unit of depth.
    pub ray_factor: &'a [f32],
    pub focal_px: f32,
    pub texture: &'a Texture,
    /// Distance at which a wall facing the tip is lit fully, m.
    pub light_ref_m: f32,
    pub ambient: f32,
}

/// Shades a frame with the targets' kernel: the same code, compiled for AVX2 where the CPU has
/// it (8-wide instead of 4-wide vectors; the same IEEE operations, so the same bits).
pub(crate) fn shade(t: &mut Targets, light: &Light, rgb: &mut [u8], depth: &mut [f32]) {
    match t.kernel {
        Kernel::Scalar => shade_any(t, light, rgb, depth),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx2` is only chosen where the CPU has AVX2.
        Kernel::Avx2 => unsafe { shade_avx2(t, light, rgb, depth) },
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn shade_avx2(t: &mut Targets, light: &Light, rgb: &mut [u8], depth: &mut [f32]) {
    shade_any(t, light, rgb, depth)
}

#[inline(always)]
fn shade_any(t: &mut Targets, light: &Light, rgb: &mut [u8], depth: &mut [f32]) {
    let Light {
        ray_factor,
        focal_px,
        texture,
        light_ref_m,
        ambient,
    } = *light;
    let n = IMG_W * IMG_H;
    let inv_d1 = 1.0 / (focal_px * TEXEL_LENGTH_M as f32);
    let umask = (TEXTURE_U - 1) as u32;
    let vmask = (TEXTURE_ROWS - 1) as u32;
    let ref2 = light_ref_m * light_ref_m;
    // Pass 1, no table lookups (vectorises): depth, light gain, and the storage index of the
    // texel (`texel_index`: arithmetic only, variable shifts).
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
        addr_out[i] = texel_index(
            level,
            round_bits(u - 0.5) & umask,
            round_bits(v - 0.5) & vmask,
        );
        depth[i] = if hit { z_raw } else { f32::INFINITY };
    }
    // Pass 2: texel and palette lookups (gathers, scalar), one packed RGB word per pixel.
    let tex = &texture.texels[..];
    let pal = &texture.palette;
    let (addr, texel_out) = (&t.addr[..n], &mut t.texel[..n]);
    for (&ti, out) in addr.iter().zip(texel_out.iter_mut()) {
        *out = u32::from_le_bytes(pal[tex[ti as usize] as usize]);
    }
    // Pass 3, no lookups (vectorises): channel x gain, clamped to 0..=255, truncated.
    let (texel, gain) = (&t.texel[..n], &t.gain[..n]);
    for ((px, &w), &g) in rgb[..3 * n].chunks_exact_mut(3).zip(texel).zip(gain) {
        for (c, out) in px.iter_mut().enumerate() {
            *out = to_u8(((w >> (8 * c)) & 0xFF) as f32 * g);
        }
    }
}

/// `x as u8` for `x` clamped to 0..=255 first (NaN gives 0, as `as` does), without the
/// saturating conversion, which blocks vectorisation.
#[inline(always)]
// Not `clamp`: it keeps NaN, and the conversion below needs a number.
#[allow(clippy::manual_clamp)]
fn to_u8(x: f32) -> u8 {
    let c = x.max(0.0).min(255.0);
    // SAFETY: c is finite and within 0..=255, where the unchecked conversion is exact.
    unsafe { c.to_int_unchecked::<i32>() as u8 }
}
