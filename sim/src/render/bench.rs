//! Render micro-benchmark and pose sets for looking at / timing the camera.

use crate::percentile::percentile;
use std::time::Instant;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::{CameraConfig, Frame, Renderer};
use crate::colon::{Colon, mix64};
use crate::target::{Detector, TargetConfig};

/// Poses for looking at a colon: every `step_m` along the centerline, on the axis, looking
/// along the tangent.
pub fn centerline_poses(colon: &Colon, step_m: f64) -> Vec<Isometry3<f64>> {
    let mut poses = Vec::new();
    let mut s = 0.01;
    while s < colon.length_m() - 0.01 {
        poses.push(colon.pose_at(s));
        s += step_m.max(1e-3);
    }
    poses
}

/// Deterministic "realistic" poses: spread along the colon, off the axis by up to 60 % of the
/// radius, tilted by up to 40 degrees (what an agent sees while driving).
pub fn perturbed_poses(colon: &Colon, count: usize, seed: u64) -> Vec<Isometry3<f64>> {
    let unit = |h: u64| (h >> 11) as f64 / (1u64 << 53) as f64;
    (0..count)
        .map(|k| {
            let h = |i: u64| unit(mix64(seed ^ ((k as u64) << 8 | i)));
            let s = 0.02 + (colon.length_m() - 0.08) * (k as f64 + h(0)) / count as f64;
            let c = colon.sample_at(s);
            let base = colon.pose_at(s);
            let ang = std::f64::consts::TAU * h(1);
            let off = (c.normal * ang.cos() + c.binormal() * ang.sin()) * (0.6 * c.radius_m * h(2));
            let tilt_axis = Vector3::new(h(3) - 0.5, h(4) - 0.5, 0.0);
            let tilt = if tilt_axis.norm() > 1e-9 {
                UnitQuaternion::from_scaled_axis(tilt_axis.normalize() * 40f64.to_radians() * h(5))
            } else {
                UnitQuaternion::identity()
            };
            Isometry3::from_parts(
                Translation3::from(c.position.coords + off),
                base.rotation * tilt,
            )
        })
        .collect()
}

/// Render micro-benchmark result (one thread).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderBench {
    pub colon: String,
    pub frames: usize,
    pub render_ms_p50: f64,
    pub render_ms_p95: f64,
    pub render_ms_mean: f64,
    pub detect_ms_p50: f64,
    /// Triangles submitted / rasterized per frame (mean).
    pub triangles_mean: f64,
    pub rasterized_mean: f64,
}

/// Time `frames` renders (and target detections) of perturbed poses on the current thread.
pub fn bench_render(
    colon: &Colon,
    camera: &CameraConfig,
    target: &TargetConfig,
    frames: usize,
) -> RenderBench {
    let poses = perturbed_poses(colon, frames.max(1), 7);
    let mut renderer = Renderer::new(camera);
    let mut detector = Detector::new(target);
    let mut frame = Frame::new();
    // Warm up caches and buffers.
    for p in poses.iter().take(8) {
        renderer.render(colon, p, &mut frame);
    }
    let mut render_ms = Vec::with_capacity(poses.len());
    let mut detect_ms = Vec::with_capacity(poses.len());
    let (mut tri, mut ras) = (0u64, 0u64);
    for p in &poses {
        let t0 = Instant::now();
        renderer.render(colon, p, &mut frame);
        let t1 = Instant::now();
        let t = detector.detect(&frame.depth_m);
        let t2 = Instant::now();
        std::hint::black_box(t);
        render_ms.push((t1 - t0).as_secs_f64() * 1e3);
        detect_ms.push((t2 - t1).as_secs_f64() * 1e3);
        let st = renderer.last_stats();
        tri += st.triangles as u64;
        ras += st.rasterized as u64;
    }
    let n = poses.len() as f64;
    let mean = render_ms.iter().sum::<f64>() / n;
    RenderBench {
        colon: colon.name(),
        frames: poses.len(),
        render_ms_p50: percentile(&mut render_ms, 0.5),
        render_ms_p95: percentile(&mut render_ms, 0.95),
        render_ms_mean: mean,
        detect_ms_p50: percentile(&mut detect_ms, 0.5),
        triangles_mean: tri as f64 / n,
        rasterized_mean: ras as f64 / n,
    }
}
