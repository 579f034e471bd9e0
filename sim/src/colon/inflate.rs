//! Real anatomy: a CT surface mesh and its mid-line become an inflated tube colon.
//!
//! CT colons are not insufflated: measured from the mid-line to the nearest mesh vertex the
//! lumen radius has a median of about 12 mm and collapses below 1 mm in places, so a 12 mm
//! endoscope cannot pass. Colonoscopy inflates the colon; so do we:
//! 1. keep the real mid-line (from the anus to the appendix orifice: the appendix is not part of
//!    the lumen the endoscope drives; without an AO landmark, to the end of the path);
//! 2. measure the radius profile along it (distance to the nearest mesh vertex);
//! 3. inflate: radius = max(measured, `min_radius_m`), then a moving average over
//!    +-`radius_smoothing_m` (never below the minimum, and where the mesh is wider its radius is
//!    kept, only smoothed);
//! 4. follow the real mid-line with a curvature-limited pursuit (`follow_midline`) so that
//!    curvature x radius <= `max_kappa_r` everywhere (the renderer and the physics wall need
//!    rings that do not fold over each other); tight CT bends are rounded off;
//! 5. rebuild the wall as a tube around that mid-line with that radius profile.
//!
//! Segments from the landmarks (arc length along the final mid-line): rectum = anus ..
//! `rectum_length_m` (no rectosigmoid landmark in this model; 13 cm, the middle of the usual
//! 12-15 cm); sigmoid = .. DSJ; descending = DSJ .. SF; transverse = SF .. HF; ascending =
//! HF .. ICVc; cecum = ICVc .. AO (or the path end).

use std::path::Path;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use super::build::{SAMPLE_SPACING_M, TubeSpec, arc_lengths, build, resample_uniform};
use super::mesh_io::{SurfaceMesh, load_mesh_with};
use super::path_io::{Landmarks, load_landmarks, load_midline_path};
use super::validate::geometry_report;
use super::{Colon, ColonError, ColonSource};

/// How a real mesh is turned into a tube.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct InflationConfig {
    /// Minimum lumen radius after inflation, m. Default 0.015 m: a 12 mm endoscope (6 mm tip
    /// radius) keeps at least 9 mm to the wall on the axis, and the wall-distance limit of the
    /// metrics (5 mm) can be respected; the procedural sigmoid is 11.5-14 mm.
    pub min_radius_m: f64,
    /// Length of the rectum from the anus (no rectosigmoid landmark), m. Default 0.13 m.
    pub rectum_length_m: f64,
    /// Half width of the moving average applied to the inflated radius profile, m. Default 0.01.
    pub radius_smoothing_m: f64,
    /// Curvature x radius the smoothed mid-line must not exceed. Default 0.6.
    pub max_kappa_r: f64,
    /// Look-ahead of the curvature-limited pursuit of the real mid-line, m. Default 0.02 m.
    pub pursuit_look_ahead_m: f64,
    /// Tissue texture variant (`texture_variant`). Default 3 (procedural colons use 0-2).
    pub texture_variant: usize,
    /// Accept a mesh of open tubes whose boundaries are closed loops (see `load_mesh_with`).
    /// Default false (closed meshes only); `Colon::real_vhm` sets it for the bundled model.
    pub allow_boundary_loops: bool,
}

impl Default for InflationConfig {
    fn default() -> Self {
        InflationConfig {
            min_radius_m: 0.015,
            rectum_length_m: 0.13,
            radius_smoothing_m: 0.01,
            max_kappa_r: 0.6,
            pursuit_look_ahead_m: 0.02,
            texture_variant: 3,
            allow_boundary_loops: false,
        }
    }
}

/// What inflation measured and changed.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct InflationReport {
    /// Median of the measured radius (mid-line to nearest mesh vertex), m.
    pub measured_median_radius_m: f64,
    /// Smallest / largest measured radius, m.
    pub measured_min_radius_m: f64,
    pub measured_max_radius_m: f64,
    /// Fraction of mid-line samples whose measured radius was below the minimum.
    pub fraction_inflated: f64,
    /// Minimum radius asked for, m.
    pub min_radius_m: f64,
    /// Length of the real mid-line used (anus to cecum end) and of the smoothed one, m.
    pub path_length_m: f64,
    pub smoothed_length_m: f64,
    /// Largest distance the smoothing moved a mid-line point, m.
    pub max_smoothing_shift_m: f64,
    /// Samples of the followed mid-line.
    pub smoothing_iterations: usize,
    /// Where the cecum ends: "AO" or "path end".
    pub cecum_end: String,
    /// Mesh size.
    pub mesh_vertices: usize,
    pub mesh_triangles: usize,
}

/// Lumen radius profile: distance from each point to the nearest mesh vertex, m (brute force:
/// about 1,500 x 15,000 distances, a few tens of milliseconds, done once per load).
pub fn measure_radius_profile(mesh: &SurfaceMesh, points: &[Point3<f64>]) -> Vec<f64> {
    points
        .iter()
        .map(|p| {
            let mut best = f64::INFINITY;
            for v in &mesh.vertices {
                let d = (v[0] - p.x).powi(2) + (v[1] - p.y).powi(2) + (v[2] - p.z).powi(2);
                if d < best {
                    best = d;
                }
            }
            best.sqrt()
        })
        .collect()
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() { 0.0 } else { s[s.len() / 2] }
}

/// A curvature-limited mid-line that follows the real one (pure pursuit, as a car follows a
/// road): every 1 mm step turns towards the point `look_m` ahead on the real mid-line with
/// curvature 2 sin(alpha) / look, clamped to `max_kr / radius` there. So curvature x radius
/// stays under the limit by construction, the curve is the real mid-line wherever that is
/// gentle enough, and tight bends are rounded off instead of folding the tube. (Laplacian
/// smoothing shortened the tortuous CT mid-line by 23 %; adding length constraints did not
/// converge.)
///
/// Returns the new points and, per new point, the (fractional) index of the real sample it
/// tracks (for radius and landmark lookup).
fn follow_midline(
    p: &[Point3<f64>],
    r: &[f64],
    ds: f64,
    max_kr: f64,
    look_m: f64,
) -> (Vec<Point3<f64>>, Vec<f64>) {
    let n = p.len();
    let look = ((look_m / ds).round() as usize).max(2);
    let mut x = p[0];
    let mut h = (p[(look / 2).min(n - 1)] - p[0]).normalize();
    let mut j = 0usize;
    let mut out = vec![x];
    let mut idx = vec![0.0];
    // Generous cap: the followed curve is never much longer than the real one.
    for _ in 0..4 * n {
        // Progress: nearest real sample in a window ahead of the last one.
        let hi = (j + 3 * look).min(n - 1);
        let mut best = (f64::INFINITY, j);
        for (k, q) in p.iter().enumerate().take(hi + 1).skip(j) {
            let d = (q - x).norm_squared();
            if d < best.0 {
                best = (d, k);
            }
        }
        j = best.1;
        if j + 1 >= n || (p[n - 1] - x).norm() < ds {
            break;
        }
        let target = p[(j + look).min(n - 1)];
        let to = target - x;
        let dist = to.norm();
        if dist <= 1e-12 {
            break;
        }
        let desired = to / dist;
        let axis = h.cross(&desired);
        let sin = axis.norm();
        let alpha = sin.atan2(h.dot(&desired));
        let kappa_cmd = 2.0
            * alpha
                .sin()
                .abs()
                .max(if alpha > std::f64::consts::FRAC_PI_2 {
                    1.0
                } else {
                    0.0
                })
            / dist.max(ds);
        let kappa = kappa_cmd.min(max_kr / r[j]);
        let turn = (kappa * ds).min(alpha);
        if sin > 1e-12 && turn > 0.0 {
            let rot =
                nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), turn);
            // Midpoint rule: move along the half-turned heading.
            let half = nalgebra::Rotation3::from_axis_angle(
                &nalgebra::Unit::new_normalize(axis),
                0.5 * turn,
            );
            x += (half * h) * ds;
            h = (rot * h).normalize();
        } else {
            x += h * ds;
        }
        out.push(x);
        idx.push(j as f64);
    }
    (out, idx)
}

/// Moving average with half width `h` samples (shrinking at the ends).
fn moving_average(v: &[f64], h: usize) -> Vec<f64> {
    let n = v.len();
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(h), (i + h).min(n - 1));
            v[a..=b].iter().sum::<f64>() / (b - a + 1) as f64
        })
        .collect()
}

fn landmark(lm: &Landmarks, path: &Path, abbrev: &str, n: usize) -> Result<usize, ColonError> {
    let i = lm.get(abbrev).ok_or_else(|| ColonError::BadLandmarks {
        path: path.to_path_buf(),
        message: format!("missing landmark {abbrev}"),
    })?;
    if i >= n {
        return Err(ColonError::BadLandmarks {
            path: path.to_path_buf(),
            message: format!("{abbrev} index {i} out of range (path has {n} points)"),
        });
    }
    Ok(i)
}

/// Build an inflated tube colon from already loaded data.
pub fn inflate(
    name: &str,
    mesh: &SurfaceMesh,
    path_points: &[Point3<f64>],
    landmarks: &Landmarks,
    landmarks_path: &Path,
    cfg: &InflationConfig,
) -> Result<Colon, ColonError> {
    if !(cfg.min_radius_m.is_finite()
        && cfg.min_radius_m > 0.0
        && cfg.max_kappa_r > 0.0
        && cfg.max_kappa_r < 1.0)
    {
        return Err(ColonError::Config(format!("bad inflation config {cfg:?}")));
    }
    let n = path_points.len();
    let dsj = landmark(landmarks, landmarks_path, "DSJ", n)?;
    let sf = landmark(landmarks, landmarks_path, "SF", n)?;
    let hf = landmark(landmarks, landmarks_path, "HF", n)?;
    let icv = landmark(landmarks, landmarks_path, "ICVc", n)?;
    let (end, cecum_end) = match landmarks.get("AO") {
        Some(ao) if ao < n => (ao, "AO"),
        _ => (n - 1, "path end"),
    };
    if let Some(anus) = landmarks.get("anus")
        && anus != 0
    {
        return Err(ColonError::BadLandmarks {
            path: landmarks_path.to_path_buf(),
            message: format!("the path must start at the anus (anus index {anus})"),
        });
    }
    if !(0 < dsj && dsj < sf && sf < hf && hf < icv && icv < end) {
        return Err(ColonError::BadLandmarks {
            path: landmarks_path.to_path_buf(),
            message: format!(
                "landmarks out of anatomical order: DSJ {dsj}, SF {sf}, HF {hf}, ICVc {icv}, end {end}"
            ),
        });
    }
    let orig = &path_points[..=end];
    let s_orig = arc_lengths(orig);
    let path_length = s_orig[end];

    // Uniform 1 mm samples; landmark positions as fractional sample indices.
    let (mut pts, ds0) = resample_uniform(orig, SAMPLE_SPACING_M);
    let at = |i: usize| s_orig[i] / ds0;
    let rectum_end = (cfg.rectum_length_m / ds0).min(at(dsj) * 0.5);
    let marks = [0.0, rectum_end, at(dsj), at(sf), at(hf), at(icv)];

    let measured = measure_radius_profile(mesh, &pts);
    let inflated: Vec<f64> = measured.iter().map(|&r| r.max(cfg.min_radius_m)).collect();
    let h = (cfg.radius_smoothing_m / ds0).round() as usize;
    let radius = moving_average(&inflated, h);
    // Light smoothing first: the CT mid-line has millimetre noise that reads as curvature.
    for _ in 0..3 {
        let copy = pts.clone();
        for i in 1..pts.len() - 1 {
            pts[i] = Point3::from(
                (copy[i - 1].coords + copy[i].coords * 2.0 + copy[i + 1].coords) * 0.25,
            );
        }
    }
    let (followed, tracked) = follow_midline(
        &pts,
        &radius,
        ds0,
        cfg.max_kappa_r,
        cfg.pursuit_look_ahead_m,
    );
    // Shift: distance of each new point from the real sample it tracks.
    let max_shift = followed
        .iter()
        .zip(&tracked)
        .map(|(a, &j)| (a - pts[j as usize]).norm())
        .fold(0.0, f64::max);
    let iterations = followed.len();
    // Segment bounds: the first new point that tracks a sample at or past each landmark.
    let ds_new = ds0;
    let mut bounds = [0.0; 7];
    for (b, &m) in bounds.iter_mut().zip(&marks).skip(1) {
        let k = tracked.partition_point(|&j| j < m.floor());
        *b = k as f64 * ds_new;
    }
    let total = (followed.len() - 1) as f64 * ds_new;
    bounds[6] = total;
    let radius_fn = |s: f64| {
        let k = ((s / ds_new) as usize).min(tracked.len() - 1);
        radius[(tracked[k] as usize).min(radius.len() - 1)]
    };
    let pts = followed;
    let report = InflationReport {
        measured_median_radius_m: median(&measured),
        measured_min_radius_m: measured.iter().copied().fold(f64::INFINITY, f64::min),
        measured_max_radius_m: measured.iter().copied().fold(0.0, f64::max),
        fraction_inflated: measured.iter().filter(|&&r| r < cfg.min_radius_m).count() as f64
            / measured.len() as f64,
        min_radius_m: cfg.min_radius_m,
        path_length_m: path_length,
        smoothed_length_m: total,
        max_smoothing_shift_m: max_shift,
        smoothing_iterations: iterations,
        cecum_end: cecum_end.into(),
        mesh_vertices: mesh.vertices.len(),
        mesh_triangles: mesh.triangles.len(),
    };
    let mut colon = build(TubeSpec {
        points: &pts,
        radius: &radius_fn,
        bounds_m: bounds,
        source: ColonSource::Mesh {
            name: name.to_string(),
            inflation: report,
        },
    })?;
    let g = geometry_report(&colon);
    tracing::info!(
        name,
        median_radius_mm = colon_report(&colon).measured_median_radius_m * 1e3,
        max_kappa_r = g.max_kappa_r,
        min_clearance_mm = g.min_clearance_m * 1e3,
        "real colon inflated"
    );
    colon.attach_texture(cfg.texture_variant);
    Ok(colon)
}

fn colon_report(c: &Colon) -> InflationReport {
    match c.source() {
        ColonSource::Mesh { inflation, .. } => inflation.clone(),
        _ => InflationReport::default(),
    }
}

pub(crate) fn from_files(
    mesh: &Path,
    path: &Path,
    landmarks: &Path,
    cfg: &InflationConfig,
) -> Result<Colon, ColonError> {
    let m = load_mesh_with(mesh, cfg.allow_boundary_loops)?;
    let p = load_midline_path(path)?;
    let l = load_landmarks(landmarks)?;
    let name = mesh
        .parent()
        .and_then(|d| d.file_name())
        .map(|d| d.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".into());
    inflate(&name, &m, &p.points, &l, landmarks, cfg)
}
