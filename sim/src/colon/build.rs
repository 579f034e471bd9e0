//! Turning a polyline and a radius profile into a `Colon` (uniform resampling, rotation-minimising
//! frame, cecum cap, texture, LOD tables).

use std::sync::Arc;

use nalgebra::{Point3, Vector3};

use super::lod::LodTables;
use super::segment::segment_at;
use super::{CenterlineSample, Colon, ColonError, ColonSource};

/// Target spacing of the dense centerline, m.
pub(crate) const SAMPLE_SPACING_M: f64 = 0.001;

/// Everything needed to build a colon.
pub(crate) struct TubeSpec<'a> {
    /// Axis polyline from the anus, m (any spacing, at least 2 distinct points).
    pub points: &'a [Point3<f64>],
    /// Lumen radius as a function of arc length along `points`, m (before the cecum cap).
    pub radius: &'a dyn Fn(f64) -> f64,
    /// Segment starts in polyline arc length, then the total (the last is overwritten).
    pub bounds_m: [f64; 7],
    pub source: ColonSource,
}

/// Cumulative arc length of a polyline.
pub(crate) fn arc_lengths(points: &[Point3<f64>]) -> Vec<f64> {
    let mut s = Vec::with_capacity(points.len());
    let mut acc = 0.0;
    for (i, p) in points.iter().enumerate() {
        if i > 0 {
            acc += (p - points[i - 1]).norm();
        }
        s.push(acc);
    }
    s
}

/// Resample a polyline uniformly in arc length: returns (points, spacing).
pub(crate) fn resample_uniform(points: &[Point3<f64>], spacing_m: f64) -> (Vec<Point3<f64>>, f64) {
    let s = arc_lengths(points);
    let total = s.last().copied().unwrap_or(0.0);
    let n = ((total / spacing_m).ceil() as usize).max(1) + 1;
    let ds = total / (n - 1) as f64;
    let mut out = Vec::with_capacity(n);
    let mut seg = 0usize;
    for i in 0..n {
        let target = (i as f64 * ds).min(total);
        while seg + 2 < points.len() && s[seg + 1] < target {
            seg += 1;
        }
        let len = s[seg + 1] - s[seg];
        let t = if len > 0.0 {
            ((target - s[seg]) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.push(points[seg] + (points[seg + 1] - points[seg]) * t);
    }
    (out, ds)
}

/// Any unit vector perpendicular to `t`.
pub(crate) fn any_perpendicular(t: &Vector3<f64>) -> Vector3<f64> {
    let helper = if t.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    (helper - t * t.dot(&helper)).normalize()
}

pub(crate) fn build(spec: TubeSpec<'_>) -> Result<Colon, ColonError> {
    let seed = match spec.source {
        ColonSource::Procedural { seed, .. } | ColonSource::Preset { seed, .. } => seed,
        ColonSource::Mesh { .. } => 0,
    };
    let fail = |message: String| ColonError::Generation { seed, message };
    if spec.points.len() < 2
        || spec
            .points
            .iter()
            .any(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(fail("centerline needs at least 2 finite points".into()));
    }
    let (pos, ds) = resample_uniform(spec.points, SAMPLE_SPACING_M);
    let n = pos.len();
    let total = ds * (n - 1) as f64;
    if n < 16 {
        return Err(fail(format!("centerline too short ({total:.4} m)")));
    }
    let mut bounds = spec.bounds_m;
    bounds[6] = total;
    for i in 1..7 {
        if bounds[i].is_nan() || bounds[i] < bounds[i - 1] {
            return Err(fail(format!("segment bounds not increasing: {bounds:?}")));
        }
    }

    // Tangents by central differences.
    let mut tangents = Vec::with_capacity(n);
    for i in 0..n {
        let a = pos[i.saturating_sub(1)];
        let b = pos[(i + 1).min(n - 1)];
        let d = b - a;
        if d.norm() <= 0.0 {
            return Err(fail(format!("repeated centerline point at sample {i}")));
        }
        tangents.push(d.normalize());
    }
    // Rotation-minimising frame by parallel transport (the texture must not twist).
    let mut normals = Vec::with_capacity(n);
    let mut nrm = any_perpendicular(&tangents[0]);
    for i in 0..n {
        if i > 0 {
            let t0 = tangents[i - 1];
            let t1 = tangents[i];
            let axis = t0.cross(&t1);
            let sin = axis.norm();
            if sin > 1e-12 {
                let angle = sin.atan2(t0.dot(&t1));
                let rot = nalgebra::Rotation3::from_axis_angle(
                    &nalgebra::Unit::new_normalize(axis),
                    angle,
                );
                nrm = rot * nrm;
            }
            nrm = (nrm - tangents[i] * tangents[i].dot(&nrm)).normalize();
        }
        normals.push(nrm);
    }

    // Radius with the hemispherical cap over the last `dome` metres.
    let mut radii: Vec<f64> = (0..n).map(|i| (spec.radius)(i as f64 * ds)).collect();
    if radii.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
        return Err(fail("radius profile must be finite and positive".into()));
    }
    let mut dome = radii[n - 1];
    for _ in 0..4 {
        dome = (spec.radius)((total - dome).max(0.0));
    }
    dome = dome.min(total * 0.25);
    let dome_start = total - dome;
    for (i, r) in radii.iter_mut().enumerate() {
        let s = i as f64 * ds;
        if s > dome_start {
            let u = ((s - dome_start) / dome).min(1.0);
            // Below the cap the sphere has radius `dome`; the tube radius there is replaced by
            // the sphere's so the cap is a true hemisphere.
            *r = dome * (1.0 - u * u).max(0.0).sqrt();
        }
    }
    let dr_ds: Vec<f64> = (0..n)
        .map(|i| {
            let a = i.saturating_sub(1);
            let b = (i + 1).min(n - 1);
            (radii[b] - radii[a]) / ((b - a) as f64 * ds)
        })
        .collect();
    // The last sample has radius zero; the slope there is infinite in the limit. Clamp it so
    // shading normals stay finite (they point along the axis at the cap tip anyway).
    let mut dr_ds = dr_ds;
    for d in dr_ds.iter_mut() {
        *d = d.clamp(-50.0, 50.0);
    }

    let samples: Vec<CenterlineSample> = (0..n)
        .map(|i| {
            let s = i as f64 * ds;
            CenterlineSample {
                s_m: s,
                position: pos[i],
                tangent: tangents[i],
                normal: normals[i],
                radius_m: radii[i],
                segment: segment_at(&bounds, s),
            }
        })
        .collect();
    let lod = LodTables::build(&samples);
    Ok(Colon {
        samples,
        dr_ds,
        ds_m: ds,
        bounds_m: bounds,
        dome_radius_m: dome,
        texture: super::texture::texture_variant(0),
        lod: Arc::new(lod),
        source: spec.source,
    })
}

impl Colon {
    /// Attach one of the shared tissue textures (`texture_variant`).
    pub(crate) fn attach_texture(&mut self, variant: usize) {
        self.texture = super::texture::texture_variant(variant);
    }
}
