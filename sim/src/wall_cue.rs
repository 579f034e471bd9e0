//! The wall cue: how much room the camera sees on each side, read from the same depth map as the
//! navigation target.
//!
//! *Why.* The paper's state is the image features plus the target vector (x, y, d, L): where the
//! lumen *ahead* is. Nothing in that vector says where the tip sits *in* the lumen, and policies
//! trained on it drove to one wall and slid along it (ARCHITECTURE.md, "The wall cue"). The border
//! of the depth map measures this directly: a ray at angle theta off the view axis meets a wall at
//! lateral distance r at depth r / tan(theta) along the axis. So, in a lumen along the view, the
//! depths at two opposite borders are in the ratio of the wall distances on those sides.
//!
//! *What.* Four border bands, `BAND_PX` wide, over the middle half of their side (the corners see
//! two walls at once). Each band's depth is the mean of its pixels' depths, clamped to
//! `TargetConfig::max_depth_m`; nothing-hit pixels count as the clamp, NaN pixels are skipped. Then
//! - x = (right - left) / (right + left) and y = (bottom - top) / (bottom + top), in [-1, 1]:
//!   the balance of room, > 0 where there is more room to the image's right (down). Both are
//!   ratios, so a depth map known only up to scale (the paper's Depth Anything estimate) gives the
//!   same values. On the axis of a straight tube both are 0; touching the left wall x is 1.
//! - near = 1 - 2 min(1, nearest band / `wall_cue_range_m`): +1 with a band at depth 0, -1 with
//!   every band at least `wall_cue_range_m` away.
//!
//! Off (`TargetConfig::wall_cue = false`) the cue is (0, 0, 0): zero inputs add nothing to the
//! network's first layer, so the policy sees exactly the paper's state.

use crate::render::{IMG_H, IMG_W};
use crate::target::TargetConfig;

/// Width of each border band, pixels.
pub const BAND_PX: usize = 8;
/// Entries of the cue: (x, y, near).
pub const CUE_DIM: usize = 3;

/// The cue of an `IMG_W * IMG_H` depth map (m, `INFINITY` where nothing is hit); (0, 0, 0) when
/// the cue is off or the map has another size.
pub fn wall_cue(depth_m: &[f32], cfg: &TargetConfig) -> [f32; CUE_DIM] {
    if !cfg.wall_cue || depth_m.len() != IMG_W * IMG_H {
        return [0.0; CUE_DIM];
    }
    let clamp = cfg.max_depth_m;
    let band = |xs: std::ops::Range<usize>, ys: std::ops::Range<usize>| -> f32 {
        let (mut sum, mut n) = (0.0f64, 0u32);
        for y in ys {
            for x in xs.clone() {
                let d = depth_m[y * IMG_W + x];
                if !d.is_nan() {
                    sum += d.max(0.0).min(clamp) as f64;
                    n += 1;
                }
            }
        }
        if n == 0 {
            clamp
        } else {
            (sum / n as f64) as f32
        }
    };
    let (qx, qy) = (IMG_W / 4, IMG_H / 4);
    let left = band(0..BAND_PX, qy..IMG_H - qy);
    let right = band(IMG_W - BAND_PX..IMG_W, qy..IMG_H - qy);
    let top = band(qx..IMG_W - qx, 0..BAND_PX);
    let bottom = band(qx..IMG_W - qx, IMG_H - BAND_PX..IMG_H);
    let balance = |lo: f32, hi: f32| {
        let s = lo + hi;
        if s > 0.0 {
            ((hi - lo) / s).clamp(-1.0, 1.0)
        } else {
            0.0
        }
    };
    let nearest = left.min(right).min(top).min(bottom);
    let near = 1.0 - 2.0 * (nearest / cfg.wall_cue_range_m).clamp(0.0, 1.0);
    // A config no one validated (a NaN or infinite range or clamp) must not put a NaN on the
    // wire, which refuses it: such an entry reads 0, "no information".
    [balance(left, right), balance(top, bottom), near].map(|v| if v.is_finite() { v } else { 0.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> TargetConfig {
        TargetConfig {
            wall_cue: true,
            ..TargetConfig::default()
        }
    }

    /// A map whose four borders have the given depths (everything else far).
    fn map(left: f32, right: f32, top: f32, bottom: f32) -> Vec<f32> {
        let mut d = vec![f32::INFINITY; IMG_W * IMG_H];
        for y in 0..IMG_H {
            for x in 0..IMG_W {
                let v = if x < BAND_PX {
                    left
                } else if x >= IMG_W - BAND_PX {
                    right
                } else if y < BAND_PX {
                    top
                } else if y >= IMG_H - BAND_PX {
                    bottom
                } else {
                    continue;
                };
                d[y * IMG_W + x] = v;
            }
        }
        d
    }

    #[test]
    fn balanced_room_gives_zero_balance() {
        let c = wall_cue(&map(0.01, 0.01, 0.01, 0.01), &cfg());
        assert_eq!(c[0], 0.0);
        assert_eq!(c[1], 0.0);
        // nearest 10 mm of a 20 mm range: 1 - 2 x 0.5 = 0.
        assert!(c[2].abs() < 1e-6, "{c:?}");
    }

    #[test]
    fn values_by_hand() {
        // left 4 mm, right 12 mm: (12 - 4) / 16 = 0.5; top 10, bottom 30: (30 - 10) / 40 = 0.5;
        // nearest 4 mm: 1 - 2 x 4 / 20 = 0.6.
        let c = wall_cue(&map(0.004, 0.012, 0.010, 0.030), &cfg());
        assert!((c[0] - 0.5).abs() < 1e-5, "{c:?}");
        assert!((c[1] - 0.5).abs() < 1e-5, "{c:?}");
        assert!((c[2] - 0.6).abs() < 1e-5, "{c:?}");
    }

    #[test]
    fn touching_a_wall_saturates() {
        let c = wall_cue(&map(0.0, 0.05, 0.05, 0.05), &cfg());
        assert_eq!(c, [1.0, 0.0, 1.0]);
        // Nothing hit anywhere: all bands at the clamp, no wall near.
        let far = wall_cue(&vec![f32::INFINITY; IMG_W * IMG_H], &cfg());
        assert_eq!(far, [0.0, 0.0, -1.0]);
    }

    #[test]
    fn nan_pixels_are_skipped_and_off_is_zero() {
        let mut d = map(0.01, 0.03, 0.02, 0.02);
        // Half the left band NaN: its mean is still 10 mm.
        for y in 0..IMG_H {
            d[y * IMG_W] = f32::NAN;
        }
        let c = wall_cue(&d, &cfg());
        assert!((c[0] - 0.5).abs() < 1e-5, "{c:?}");
        assert!(c.iter().all(|v| v.is_finite()));
        assert_eq!(
            wall_cue(&d, &TargetConfig::default()),
            [0.0; CUE_DIM],
            "off by default"
        );
        assert_eq!(wall_cue(&d[..10], &cfg()), [0.0; CUE_DIM]);
        let bad = TargetConfig {
            wall_cue_range_m: f32::NAN,
            max_depth_m: f32::INFINITY,
            ..cfg()
        };
        let c = wall_cue(&vec![f32::INFINITY; IMG_W * IMG_H], &bad);
        assert!(c.iter().all(|v| v.is_finite()), "{c:?}");
    }
}
