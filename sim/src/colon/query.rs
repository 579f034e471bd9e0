//! Point queries on a colon: interpolation, nearest centerline point, wall distance.

use nalgebra::Point3;

use super::{CenterlineSample, Colon, Projection};

/// Most pieces the local descent from a hint walks before falling back to the whole centerline.
const HINT_WINDOW_SAMPLES: usize = 80;

pub(crate) fn sample_at(colon: &Colon, s_m: f64) -> CenterlineSample {
    let n = colon.samples.len();
    let x = (s_m / colon.ds_m).clamp(0.0, (n - 1) as f64);
    let i = (x.floor() as usize).min(n - 2);
    let t = x - i as f64;
    let a = &colon.samples[i];
    let b = &colon.samples[i + 1];
    let tangent = (a.tangent * (1.0 - t) + b.tangent * t).normalize();
    let nrm = a.normal * (1.0 - t) + b.normal * t;
    let normal = (nrm - tangent * tangent.dot(&nrm)).normalize();
    let s = x * colon.ds_m;
    CenterlineSample {
        s_m: s,
        position: a.position + (b.position - a.position) * t,
        tangent,
        normal,
        radius_m: a.radius_m + (b.radius_m - a.radius_m) * t,
        segment: colon.segment_at(s),
    }
}

pub(crate) fn radius_at(colon: &Colon, s_m: f64) -> f64 {
    let n = colon.samples.len();
    let x = (s_m / colon.ds_m).clamp(0.0, (n - 1) as f64);
    let i = (x.floor() as usize).min(n - 2);
    let t = x - i as f64;
    colon.samples[i].radius_m * (1.0 - t) + colon.samples[i + 1].radius_m * t
}

/// Nearest point on the polyline pieces `lo..hi` (piece i joins samples i and i+1):
/// returns (squared distance, arc length).
fn nearest_in(colon: &Colon, p: &Point3<f64>, lo: usize, hi: usize) -> (f64, f64) {
    let mut best = (f64::INFINITY, 0.0);
    let ds = colon.ds_m;
    for i in lo..hi {
        let a = colon.samples[i].position;
        let ab = colon.samples[i + 1].position - a;
        let ap = p - a;
        let len2 = ab.norm_squared();
        let t = if len2 > 0.0 {
            (ap.dot(&ab) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d2 = (ap - ab * t).norm_squared();
        if d2 < best.0 {
            best = (d2, (i as f64 + t) * ds);
        }
    }
    best
}

pub(crate) fn project(colon: &Colon, p: &Point3<f64>, hint_s_m: Option<f64>) -> Projection {
    let pieces = colon.samples.len() - 1;
    let finish = |d2: f64, s: f64| {
        let radius_m = radius_at(colon, s);
        Projection {
            s_m: s,
            distance_m: d2.sqrt(),
            radius_m,
            segment: colon.segment_at(s),
        }
    };
    if let Some(h) = hint_s_m.filter(|h| h.is_finite()) {
        // Local descent from the hint: step piece by piece while the distance decreases.
        let mut c = ((h / colon.ds_m).max(0.0) as usize).min(pieces - 1);
        let mut best = nearest_in(colon, p, c, c + 1);
        for dir in [1isize, -1] {
            let mut steps = 0;
            loop {
                let next = c as isize + dir;
                if next < 0 || next as usize >= pieces || steps > HINT_WINDOW_SAMPLES {
                    break;
                }
                let cand = nearest_in(colon, p, next as usize, next as usize + 1);
                if cand.0 < best.0 {
                    best = cand;
                    c = next as usize;
                    steps += 1;
                } else {
                    break;
                }
            }
        }
        // Accept only if the point is inside the tube found there: otherwise another limb of
        // the colon may be nearer (after a reset or a jump). Tubes of non-neighbouring parts
        // never overlap, so a local minimum inside its tube is the answer.
        let (d2, s) = best;
        if d2.sqrt() <= radius_at(colon, s) {
            return finish(d2, s);
        }
    }
    let (d2, s) = nearest_in(colon, p, 0, pieces);
    finish(d2, s)
}

/// Local tube coordinates of `p`: (axial coordinate, distance from axis). The axial coordinate
/// extends past both ends along the end tangents, so points beyond the cecum cap are outside.
pub(crate) fn local_coords(colon: &Colon, p: &Point3<f64>, hint_s_m: Option<f64>) -> (f64, f64) {
    let proj = project(colon, p, hint_s_m);
    let n = colon.samples.len();
    let end = colon.length_m();
    let ends = [
        (0.0, &colon.samples[0], -1.0),
        (end, &colon.samples[n - 1], 1.0),
    ];
    for (s_end, sample, dir) in ends {
        if (proj.s_m - s_end).abs() < 1e-12 {
            let v = p - sample.position;
            let along = v.dot(&sample.tangent);
            if along * dir > 0.0 {
                let rho = (v - sample.tangent * along).norm();
                return (s_end + along, rho);
            }
        }
    }
    (proj.s_m, proj.distance_m)
}

pub(crate) fn wall_distance(colon: &Colon, p: &Point3<f64>, hint_s_m: Option<f64>) -> f64 {
    let (s, rho) = local_coords(colon, p, hint_s_m);
    let n = colon.samples.len();
    let ds = colon.ds_m;
    let end = colon.length_m();
    // Before the anus the tube continues open with the first radius.
    let r_here = if s < 0.0 {
        colon.samples[0].radius_m
    } else if s > end {
        0.0
    } else {
        radius_at(colon, s)
    };
    let inside = rho < r_here && s <= end;
    let reach = (r_here - rho).abs() + 2.0 * ds;
    let lo = (((s - reach) / ds).floor().max(0.0) as usize).min(n - 1);
    let hi = (((s + reach) / ds).ceil().max(0.0) as usize).min(n - 1);
    let mut best2 = if s < 0.0 {
        (r_here - rho).powi(2)
    } else {
        f64::INFINITY
    };
    // Distance to the profile polyline (s_i, r_i) in the (s, rho) half-plane.
    for i in lo..hi.max(lo + 1).min(n - 1) {
        let (s0, r0) = (i as f64 * ds, colon.samples[i].radius_m);
        let (s1, r1) = ((i + 1) as f64 * ds, colon.samples[i + 1].radius_m);
        let (ex, ey) = (s1 - s0, r1 - r0);
        let (px, py) = (s - s0, rho - r0);
        let len2 = ex * ex + ey * ey;
        let t = if len2 > 0.0 {
            ((px * ex + py * ey) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (dx, dy) = (px - ex * t, py - ey * t);
        best2 = best2.min(dx * dx + dy * dy);
    }
    if s > end {
        // Beyond the cap tip: also the distance to the tip point itself.
        best2 = best2.min((s - end).powi(2) + rho * rho);
    }
    let d = best2.sqrt();
    if inside { d } else { -d }
}
