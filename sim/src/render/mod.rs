//! The endoscope camera: 128x128 RGB + depth from the tip pose.
//!
//! A software rasterizer of the tube as rings (see NOTES "Rendering the tube fast"): only a
//! window of arc length around the camera's ring is drawn, with level of detail along the tube
//! (rings skipped where the chords stay within `lod_error_px`) and around it (64/32/16/8 sides
//! sharing vertex angles), strips drawn near to far. Rasterization only writes per-pixel
//! attributes (1/z, texture coordinates / z, Lambert / z); one branch-free shading pass then
//! turns them into depth and colour.
//!
//! Camera frame: looks along the pose's local +Z; image x right = local +X, image y down =
//! local +Y. Pinhole, square pixels, principal point at the image centre (64, 64).

mod bench;
mod kernels;
pub mod png;
mod raster;
mod rings;
mod shade;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::colon::{Colon, TEXEL_LENGTH_M, TEXTURE_ROWS};
pub use bench::{RenderBench, bench_render, centerline_poses, perturbed_poses};
pub use png::{
    DebugImageError, render_debug_pngs, write_depth_png, write_frame_pngs, write_rgb_png,
};
pub use raster::RasterStats;
use raster::{Projector, Targets};
use rings::{Ring, RingScratch, View};

pub const IMG_W: usize = 128;
pub const IMG_H: usize = 128;

/// Camera settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Field of view across the image width (and height), rad.
    pub fov_rad: f64,
    /// Near clipping plane, m: 0.2 mm left holes with the camera 0.3 mm from the wall (NOTES).
    pub near_m: f64,
    /// Half-width of the arc-length window drawn around the camera, m. Beyond it nothing is drawn
    /// (depth `INFINITY`); symmetric so retroflexed views stay complete.
    pub window_m: f64,
    /// Level-of-detail budget: largest geometric error of the simplified tube, px.
    pub lod_error_px: f64,
    /// Distance at which a wall facing the tip is lit at full brightness, m.
    pub light_reference_m: f64,
    /// Ambient light fraction (0..1).
    pub ambient: f32,
    /// Relative standard deviation of multiplicative depth noise (0: exact depth). Approximately
    /// Gaussian (Irwin-Hall sum of 4 uniforms), per pixel and frame.
    pub depth_noise_rel: f32,
    /// Seed of the depth noise.
    pub depth_noise_seed: u64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            fov_rad: 110f64.to_radians(),
            near_m: 2e-5,
            window_m: 0.45,
            lod_error_px: 0.25,
            light_reference_m: 0.02,
            ambient: 0.02,
            depth_noise_rel: 0.0,
            depth_noise_seed: 0,
        }
    }
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// `IMG_W * IMG_H * 3` bytes, row-major RGB.
    pub rgb: Vec<u8>,
    /// `IMG_W * IMG_H` depths along the view axis, m; `f32::INFINITY` where nothing is hit.
    pub depth_m: Vec<f32>,
}

impl Frame {
    pub fn new() -> Frame {
        Frame {
            rgb: vec![0; IMG_W * IMG_H * 3],
            depth_m: vec![f32::INFINITY; IMG_W * IMG_H],
        }
    }
}

impl Default for Frame {
    fn default() -> Self {
        Frame::new()
    }
}

/// Per-env renderer with its scratch buffers (no allocation per frame after the first).
#[derive(Debug, Clone)]
pub struct Renderer {
    cfg: CameraConfig,
    focal_px: f64,
    ray_factor: Vec<f32>,
    targets: Targets,
    scratch: RingScratch,
    fwd: Vec<Ring>,
    bwd: Vec<Ring>,
    /// Arc length of the camera's ring last frame (search hint).
    last_s_m: Option<f64>,
    /// Frames rendered since construction or `reseed` (depth noise stream position).
    frame_index: u64,
    noise_seed: u64,
    stats: RasterStats,
    sag_per_radius: [f64; 4],
}

impl Renderer {
    pub fn new(cfg: &CameraConfig) -> Renderer {
        let focal_px = (IMG_W as f64 * 0.5) / (cfg.fov_rad * 0.5).tan();
        let mut ray_factor = vec![0.0; IMG_W * IMG_H];
        for y in 0..IMG_H {
            for x in 0..IMG_W {
                let dx = (x as f64 + 0.5 - IMG_W as f64 * 0.5) / focal_px;
                let dy = (y as f64 + 0.5 - IMG_H as f64 * 0.5) / focal_px;
                ray_factor[y * IMG_W + x] = (1.0 + dx * dx + dy * dy).sqrt() as f32;
            }
        }
        Renderer {
            cfg: cfg.clone(),
            focal_px,
            ray_factor,
            targets: Targets::new(),
            scratch: RingScratch::new(1024),
            fwd: Vec::with_capacity(512),
            bwd: Vec::with_capacity(512),
            last_s_m: None,
            frame_index: 0,
            noise_seed: cfg.depth_noise_seed,
            stats: RasterStats::default(),
            sag_per_radius: rings::sag_per_radius(),
        }
    }

    pub fn config(&self) -> &CameraConfig {
        &self.cfg
    }

    /// Focal length, px.
    pub fn focal_px(&self) -> f64 {
        self.focal_px
    }

    /// Restart the depth-noise stream with a new seed and forget the ring hint (call on env
    /// reset for per-episode determinism).
    pub fn reseed(&mut self, seed: u64) {
        self.noise_seed = seed;
        self.frame_index = 0;
        self.last_s_m = None;
    }

    /// Counters of the last frame.
    pub fn last_stats(&self) -> RasterStats {
        self.stats
    }

    /// The rasterizer's and shader's vector kernels ("avx2") where the CPU has them, or the
    /// portable ones ("scalar"). Both give the same frames bit for bit; the switch is for
    /// benchmarks and tests.
    pub fn set_vector_kernels(&mut self, on: bool) {
        self.targets.kernel = if on {
            kernels::Kernel::detect()
        } else {
            kernels::Kernel::Scalar
        };
    }

    /// The kernels in use: "avx2" or "scalar".
    pub fn kernel_name(&self) -> &'static str {
        self.targets.kernel.name()
    }

    /// Render `colon` from `camera` (camera-to-world pose) into `out`.
    pub fn render(&mut self, colon: &Colon, camera: &Isometry3<f64>, out: &mut Frame) {
        if out.rgb.len() != IMG_W * IMG_H * 3 || out.depth_m.len() != IMG_W * IMG_H {
            *out = Frame::new();
        }
        self.stats = RasterStats::default();
        self.targets.clear();
        self.scratch.verts.clear();

        let origin = camera.translation.vector.into();
        // Ring search: hint from last frame, but `project` verifies the camera is inside the
        // tube found there and otherwise searches the whole colon (after resets and jumps).
        let proj = colon.project(&origin, self.last_s_m);
        self.last_s_m = Some(proj.s_m);
        // A camera pushed outside the lumen would see only back faces: draw both sides then.
        let cull = proj.distance_m <= proj.radius_m;

        let n = colon.centerline().len();
        let ds = colon.spacing_m();
        let ic = ((proj.s_m / ds).round() as usize).min(n - 1);
        let w = (self.cfg.window_m / ds).round() as usize;
        let lo = ic.saturating_sub(w);
        let hi = (ic + w).min(n - 1);
        let half_fov = 0.5 * self.cfg.fov_rad;
        // The frustum side planes are widened by the diagonal so corner pixels are covered.
        let half_diag = (half_fov.tan() * std::f64::consts::SQRT_2).atan();
        let tile_texels = TEXTURE_ROWS as f64;
        let view = View {
            rot: camera.rotation.to_rotation_matrix().matrix().transpose(),
            origin,
            proj: Projector {
                focal_px: self.focal_px as f32,
                cx: IMG_W as f32 * 0.5,
                cy: IMG_H as f32 * 0.5,
                near_m: self.cfg.near_m as f32,
                tan_half_fov: half_fov.tan() as f32,
            },
            err_per_m: self.cfg.lod_error_px / self.focal_px,
            half_fov_sin: half_diag.sin() as f32,
            half_fov_cos: half_diag.cos() as f32,
            v_base: ((proj.s_m / TEXEL_LENGTH_M) / tile_texels).floor() * tile_texels,
            sag_per_radius: self.sag_per_radius,
        };
        rings::walk(colon, &view, ic, hi, 1, &mut self.fwd);
        rings::walk(colon, &view, ic, lo, -1, &mut self.bwd);

        // Strips near to far, alternating ahead and behind (early z rejection). Both walks start
        // at ring `ic`: once a first strip has set that ring's texture base, the other side's
        // copy takes it, so the two sides' textures meet without a seam.
        let (nf, nb) = (self.fwd.len(), self.bwd.len());
        let (scratch, targets, stats) = (&mut self.scratch, &mut self.targets, &mut self.stats);
        let mut strip = |a: &mut rings::Ring, b: &mut rings::Ring| {
            rings::strip(colon, &view, scratch, targets, stats, cull, a, b)
        };
        for k in 0..nf.max(nb) {
            if k + 1 < nf {
                let (near, far) = self.fwd.split_at_mut(k + 1);
                strip(&mut near[k], &mut far[0]);
                if k == 0 {
                    self.bwd[0].vbase = near[0].vbase;
                }
            }
            if k + 1 < nb {
                let (near, far) = self.bwd.split_at_mut(k + 1);
                strip(&mut far[0], &mut near[k]);
                if k == 0 && nf > 0 {
                    self.fwd[0].vbase = near[0].vbase;
                }
            }
        }

        let light = shade::Light {
            ray_factor: &self.ray_factor,
            focal_px: self.focal_px as f32,
            texture: colon.texture(),
            light_ref_m: self.cfg.light_reference_m as f32,
            ambient: self.cfg.ambient,
        };
        shade::shade(&mut self.targets, &light, &mut out.rgb, &mut out.depth_m);
        if self.cfg.depth_noise_rel > 0.0 {
            add_depth_noise(
                &mut out.depth_m,
                self.cfg.depth_noise_rel,
                self.noise_seed,
                self.frame_index,
            );
        }
        self.frame_index += 1;
    }
}

/// Multiplicative depth noise: depth *= 1 + sigma * g, g approximately standard normal (sum of
/// four 16-bit uniforms, centred and scaled), a pure function of (seed, frame, pixel).
fn add_depth_noise(depth: &mut [f32], sigma: f32, seed: u64, frame: u64) {
    let base = crate::colon::mix64(seed ^ frame.wrapping_mul(0xD6E8_FEB8_6659_FD93));
    // Irwin-Hall of 4 uniforms on [0,1): mean 2, variance 4/12.
    let scale = sigma / (4.0f32 / 12.0).sqrt();
    for (i, d) in depth.iter_mut().enumerate() {
        let h = crate::colon::mix64(base ^ i as u64);
        let sum = (h & 0xFFFF) + ((h >> 16) & 0xFFFF) + ((h >> 32) & 0xFFFF) + (h >> 48);
        let g = sum as f32 / 65536.0 - 2.0;
        *d *= (1.0 + scale * g).max(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector kernels must not change a single bit of any frame: the sim is deterministic
    /// across CPUs. Poses off the axis and tilted (small and clipped triangles alike), plus
    /// a camera pushed through the wall (no culling) and one at the wall (huge near triangles).
    #[test]
    fn vector_kernels_give_the_same_frames_as_the_scalar_ones() {
        let mut portable = Renderer::new(&CameraConfig::default());
        portable.set_vector_kernels(false);
        let mut vector = Renderer::new(&CameraConfig::default());
        vector.set_vector_kernels(true);
        if vector.kernel_name() == "scalar" {
            eprintln!("no vector kernel on this CPU: the comparison is scalar against scalar");
        }
        let (mut a, mut b) = (Frame::new(), Frame::new());
        for preset in [1, 2] {
            let colon = Colon::preset(preset).expect("preset colon");
            let mut poses = perturbed_poses(&colon, 150, 11);
            for s in [0.05, 0.3, 0.6] {
                let c = colon.sample_at(s);
                for frac in [0.97, 1.0, 1.3] {
                    let base = colon.pose_at(s);
                    let off = c.normal * (frac * c.radius_m);
                    poses.push(Isometry3::from_parts(
                        nalgebra::Translation3::from(c.position.coords + off),
                        base.rotation,
                    ));
                }
            }
            let mut pixels = 0u64;
            for p in &poses {
                portable.render(&colon, p, &mut a);
                vector.render(&colon, p, &mut b);
                assert_eq!(portable.last_stats(), vector.last_stats());
                assert!(a.rgb == b.rgb, "rgb differs at {p:?}");
                let same_depth = a
                    .depth_m
                    .iter()
                    .zip(&b.depth_m)
                    .all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same_depth, "depth differs at {p:?}");
                pixels += a.depth_m.iter().filter(|d| d.is_finite()).count() as u64;
            }
            // The frames are not empty (the comparison compares something).
            assert!(pixels > (poses.len() * IMG_W * IMG_H / 2) as u64);
        }
    }
}
