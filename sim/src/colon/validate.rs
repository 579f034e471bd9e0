//! Geometry checks shared by the generator (reject bad candidates) and the tests: segment
//! lengths and diameters, self-intersection clearance, curvature x radius.

use super::{Colon, Segment};

/// Measured geometry of a colon.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometryReport {
    /// Arc length per segment, m (in `Segment::ALL` order).
    pub segment_length_m: [f64; 6],
    /// 90th percentile of the lumen diameter per segment, away from its ends (between folds), m.
    pub segment_diameter_p90_m: [f64; 6],
    /// Smallest lumen diameter per segment away from its ends (fold ridges), m.
    pub segment_diameter_min_m: [f64; 6],
    /// Minimum over non-neighbouring centerline pairs of distance - (r_i + r_j), m. Positive:
    /// the walls of different parts of the colon never touch. Pairs closer in arc length than
    /// 2 (r_i + r_j) are neighbours (their tubes overlap trivially).
    pub min_clearance_m: f64,
    /// Maximum of curvature x lumen radius (rings fold over each other as it nears 1).
    pub max_kappa_r: f64,
    /// Arc length where `max_kappa_r` occurs, m.
    pub max_kappa_r_at_m: f64,
}

/// Measure a colon.
pub fn geometry_report(colon: &Colon) -> GeometryReport {
    let c = colon.centerline();
    let n = c.len();
    let ds = colon.spacing_m();
    let mut segment_length_m = [0.0; 6];
    let mut segment_diameter_p90_m = [0.0; 6];
    let mut segment_diameter_min_m = [0.0; 6];
    let dome_start = colon.length_m() - colon.dome_radius_m();
    for seg in Segment::ALL {
        let (a, b) = colon.segment_range_m(seg);
        segment_length_m[seg.index()] = b - a;
        let margin = (0.02f64).min(0.2 * (b - a));
        let mut d: Vec<f64> = c
            .iter()
            .filter(|x| x.s_m >= a + margin && x.s_m <= b - margin && x.s_m < dome_start)
            .map(|x| 2.0 * x.radius_m)
            .collect();
        if d.is_empty() {
            continue;
        }
        d.sort_by(f64::total_cmp);
        segment_diameter_p90_m[seg.index()] = d[(d.len() - 1) * 9 / 10];
        segment_diameter_min_m[seg.index()] = d[0];
    }

    let mut max_kappa_r = 0.0;
    let mut max_kappa_r_at_m = 0.0;
    for i in 1..n - 1 {
        let kappa = (c[i + 1].tangent - c[i - 1].tangent).norm() / (2.0 * ds);
        let kr = kappa * c[i].radius_m;
        if kr > max_kappa_r {
            max_kappa_r = kr;
            max_kappa_r_at_m = c[i].s_m;
        }
    }

    // Pairs on a 2 mm grid: cheap, and the clearance between samples differs by well under the
    // margin the generator demands.
    let stride = ((0.002 / ds).round() as usize).max(1);
    let mut min_clearance_m = f64::INFINITY;
    for i in (0..n).step_by(stride) {
        for j in (i + stride..n).step_by(stride) {
            let rr = c[i].radius_m + c[j].radius_m;
            if c[j].s_m - c[i].s_m <= 2.0 * rr {
                continue;
            }
            let d = (c[j].position - c[i].position).norm() - rr;
            if d < min_clearance_m {
                min_clearance_m = d;
            }
        }
    }
    GeometryReport {
        segment_length_m,
        segment_diameter_p90_m,
        segment_diameter_min_m,
        min_clearance_m,
        max_kappa_r,
        max_kappa_r_at_m,
    }
}
