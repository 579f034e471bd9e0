//! Looking at frames: PNG output for the `render` subcommand.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use nalgebra::Isometry3;

use super::{CameraConfig, Frame, IMG_H, IMG_W, Renderer};
use crate::colon::Colon;
use crate::target::{Detector, Target, TargetConfig};

/// Errors writing debug images.
#[derive(Debug, thiserror::Error)]
pub enum DebugImageError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot encode {path}: {source}")]
    Png {
        path: PathBuf,
        source: ::png::EncodingError,
    },
}

fn write_png(path: &Path, data: &[u8], color: ::png::ColorType) -> Result<(), DebugImageError> {
    let file = File::create(path).map_err(|source| DebugImageError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut enc = ::png::Encoder::new(BufWriter::new(file), IMG_W as u32, IMG_H as u32);
    enc.set_color(color);
    enc.set_depth(::png::BitDepth::Eight);
    let png_err = |source| DebugImageError::Png {
        path: path.to_path_buf(),
        source,
    };
    let mut writer = enc.write_header().map_err(png_err)?;
    writer.write_image_data(data).map_err(png_err)?;
    writer.finish().map_err(png_err)?;
    Ok(())
}

/// Draw a 9-pixel cross at `p` (pixels).
fn mark(rgb: &mut [u8], p: [f32; 2], color: [u8; 3]) {
    let (cx, cy) = (p[0].floor() as i64, p[1].floor() as i64);
    for d in -4i64..=4 {
        for (x, y) in [(cx + d, cy), (cx, cy + d)] {
            if x >= 0 && y >= 0 && (x as usize) < IMG_W && (y as usize) < IMG_H {
                let i = 3 * (y as usize * IMG_W + x as usize);
                rgb[i..i + 3].copy_from_slice(&color);
            }
        }
    }
}

fn marker_color(t: &Target) -> [u8; 3] {
    if t.visible { [0, 255, 0] } else { [255, 0, 0] }
}

/// Write the RGB frame with the target marked (green cross: visible, red: not).
pub fn write_rgb_png(path: &Path, frame: &Frame, target: &Target) -> Result<(), DebugImageError> {
    let mut rgb = frame.rgb.clone();
    mark(&mut rgb, target.p_px, marker_color(target));
    write_png(path, &rgb, ::png::ColorType::Rgb)
}

/// Write the depth map as an image: grey = 255 (near) to 0 at `max_depth_m` and beyond, far part
/// (deeper than the detector's threshold) tinted blue, nothing hit = dark blue, target marked.
pub fn write_depth_png(
    path: &Path,
    frame: &Frame,
    target: &Target,
    cfg: &TargetConfig,
) -> Result<(), DebugImageError> {
    let mut rgb = vec![0u8; IMG_W * IMG_H * 3];
    for (i, &d) in frame.depth_m.iter().enumerate() {
        let px = if d.is_finite() {
            let g = (255.0 * (1.0 - (d / cfg.max_depth_m).clamp(0.0, 1.0))) as u8;
            if d > cfg.far_depth_m {
                [g / 2, g / 2, 128 + g / 2]
            } else {
                [g, g, g]
            }
        } else {
            [0, 0, 90]
        };
        rgb[3 * i..3 * i + 3].copy_from_slice(&px);
    }
    mark(&mut rgb, target.p_px, marker_color(target));
    write_png(path, &rgb, ::png::ColorType::Rgb)
}

/// Render each pose, detect the target, write `frame_NNNN_rgb.png` and `frame_NNNN_depth.png`
/// into `dir` (created if missing). Returns the targets, one per pose.
pub fn render_debug_pngs(
    colon: &Colon,
    poses: &[Isometry3<f64>],
    dir: &Path,
    camera: &CameraConfig,
    target: &TargetConfig,
) -> Result<Vec<Target>, DebugImageError> {
    std::fs::create_dir_all(dir).map_err(|source| DebugImageError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut renderer = Renderer::new(camera);
    let mut detector = Detector::new(target);
    let mut frame = Frame::new();
    let mut out = Vec::with_capacity(poses.len());
    for (k, pose) in poses.iter().enumerate() {
        renderer.render(colon, pose, &mut frame);
        let t = detector.detect(&frame.depth_m);
        write_rgb_png(&dir.join(format!("frame_{k:04}_rgb.png")), &frame, &t)?;
        write_depth_png(
            &dir.join(format!("frame_{k:04}_depth.png")),
            &frame,
            &t,
            target,
        )?;
        out.push(t);
    }
    Ok(out)
}

/// Write `<base>_rgb.png` and `<base>_depth.png` (target marked; far-part tint with the default
/// `TargetConfig`).
pub fn write_frame_pngs(
    frame: &Frame,
    target: &Target,
    base: &Path,
) -> Result<(), DebugImageError> {
    let name = base
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let with = |suffix: &str| base.with_file_name(format!("{name}_{suffix}.png"));
    write_rgb_png(&with("rgb"), frame, target)?;
    write_depth_png(&with("depth"), frame, target, &TargetConfig::default())
}
