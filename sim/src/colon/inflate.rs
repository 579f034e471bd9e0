//! Real anatomy: a CT surface and its mid-line become an insufflated tube colon.
//!
//! CT colons are not distended the way colonoscopy distends them: the GCA and HuBMAP surfaces
//! measure a lumen radius of 9-17 mm in the median and collapse below 1 mm in places, where a
//! 12 mm endoscope cannot pass. Colonoscopy fills the colon with gas; so does this model.
//!
//! **The insufflation model.** Along the published mid-line (1 mm samples, from the anus):
//! 1. *measured radius* r(s): distance from the mid-line to the nearest point of the surface;
//! 2. *wall envelope* e(s): the fold crests, a moving maximum of r over ±`fold_window_m`
//!    (haustra are 2-3 cm apart), then a moving average over the same window;
//! 3. *fold depth* f(s) = min(e - r, `max_fold_depth` × T): how far a fold or a collapse reaches
//!    into the lumen, kept up to a fraction of the target (gas flattens deeper collapses);
//! 4. *target radius* T(s): `target_radius_m` per segment (the distended adult lumen), changing
//!    from one segment's to the next's over `transition_m` (a moving average of the steps);
//! 5. *distension*: the wall moves outward along its normals by max(0, T - e), the same for a
//!    fold's crest and its trough, so the folds keep their shape; where the CT colon is already
//!    wider than the target it keeps its own width. Radius = max(max(e, T) - f, `min_radius_m`),
//!    lightly smoothed over ±`radius_smoothing_m`;
//! 6. the mid-line is re-traced inside the distended lumen with a curvature-limited pursuit
//!    (`follow_midline`): curvature × radius ≤ `max_kappa_r` everywhere, because the renderer's
//!    and the physics' rings must not fold over each other; tight CT bends are rounded off;
//! 7. *neighbouring limbs*: the colon's loops lie against each other; where two distended
//!    stretches that are not neighbours along the colon would overlap, both radii shrink so that
//!    `limb_gap_m` stays between their walls (the simulated tube must not pass through itself).
//!
//! The result is checked: every sample of the re-traced mid-line lies inside the distended
//! surface (inside the published surface, or within the distance the wall was pushed out), and
//! the report gives the minimum radius along it (the clearance of the tip on the axis is that
//! minus the tip radius).
//!
//! **Segments** come from the landmarks (arc length along the published mid-line, mapped onto
//! the re-traced one): rectum = anus .. RSJ; sigmoid = .. DSJ; descending = DSJ .. SF;
//! transverse = SF .. HF; ascending = HF .. ICVc; cecum = ICVc .. AO (or the path end). A
//! missing landmark is placed by an anatomical rule: without a rectosigmoid junction (no GCA
//! model has one) the rectum is `rectum_length_m` from the anus (the usual 12-15 cm), at most
//! half the way to the next known landmark; any other missing junction divides the stretch
//! between its known neighbours in proportion to the typical adult segment lengths (the middle
//! of `SEGMENT_SPECS`). A colon with no landmarks at all (a surface with a computed mid-line) is
//! divided that way from end to end.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use super::build::{SAMPLE_SPACING_M, TubeSpec, arc_lengths, build, resample_uniform};
use super::gca::RealColonData;
use super::path_io::Landmarks;
use super::segment::SEGMENT_SPECS;
use super::skeleton::{SkeletonReport, midline_from_surface};
use super::surface::{SurfaceIndex, SurfaceReport};
use super::validate::geometry_report;
use super::{Colon, ColonError, ColonSource};

/// How a real surface is distended and rebuilt as a tube. Every length in metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct InsufflationConfig {
    /// Distended lumen radius per segment (rectum, sigmoid, descending, transverse, ascending,
    /// cecum), m: the distended adult diameters of `SEGMENT_SPECS` (rectum 30-40, sigmoid 23-28 mm
    /// at its upper end, descending 28-34, transverse 35-45, ascending 42-52, cecum 50-70 mm at its
    /// lower end).
    pub target_radius_m: [f64; 6],
    /// No stretch is narrower than this after insufflation, m: enough for the 6 mm tip to keep more
    /// than the metrics' 5 mm to the wall on the axis.
    pub min_radius_m: f64,
    /// Length over which the target changes from one segment's to the next's, m.
    pub transition_m: f64,
    /// Half width of the window the wall envelope (fold crests) is taken over, m.
    pub fold_window_m: f64,
    /// Deepest fold kept, as a fraction of the local target radius.
    pub max_fold_depth: f64,
    /// Half width of the final moving average of the radius, m.
    pub radius_smoothing_m: f64,
    /// Rectum length from the anus where there is no rectosigmoid landmark, m: the middle of the
    /// usual 12-15 cm.
    pub rectum_length_m: f64,
    /// Curvature × radius the re-traced mid-line must not exceed.
    pub max_kappa_r: f64,
    /// Look-ahead of the curvature-limited pursuit of the published mid-line, m.
    pub pursuit_look_ahead_m: f64,
    /// Gap kept between the walls of stretches that lie against each other, m.
    pub limb_gap_m: f64,
    /// Furthest the gas opens a tight bend (pushes its wall out beyond the distension) so that the
    /// re-traced mid-line stays in the lumen, m. Past it the lumen is narrowed there instead.
    pub max_bend_opening_m: f64,
    /// Tissue texture variant (`texture_variant`); procedural colons use the others.
    pub texture_variant: usize,
}

impl Default for InsufflationConfig {
    fn default() -> Self {
        InsufflationConfig {
            target_radius_m: [0.0175, 0.014, 0.016, 0.020, 0.0235, 0.028],
            min_radius_m: 0.012,
            transition_m: 0.04,
            fold_window_m: 0.015,
            max_fold_depth: 0.25,
            radius_smoothing_m: 0.004,
            rectum_length_m: 0.13,
            max_kappa_r: 0.6,
            pursuit_look_ahead_m: 0.02,
            limb_gap_m: 0.002,
            max_bend_opening_m: 0.015,
            texture_variant: 3,
        }
    }
}

impl InsufflationConfig {
    /// Ranges: every length finite and positive (the gap may be 0), targets at least the floor.
    pub fn validate(&self) -> Result<(), ColonError> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ColonError::Config(format!(
                    "insufflation.{name} must be a finite number > 0, got {v}"
                )))
            }
        };
        for (i, &t) in self.target_radius_m.iter().enumerate() {
            pos(&format!("target_radius_m[{i}]"), t)?;
        }
        pos("min_radius_m", self.min_radius_m)?;
        pos("transition_m", self.transition_m)?;
        pos("fold_window_m", self.fold_window_m)?;
        pos("radius_smoothing_m", self.radius_smoothing_m)?;
        pos("rectum_length_m", self.rectum_length_m)?;
        pos("pursuit_look_ahead_m", self.pursuit_look_ahead_m)?;
        if !(self.max_fold_depth.is_finite() && (0.0..1.0).contains(&self.max_fold_depth)) {
            return Err(ColonError::Config(format!(
                "insufflation.max_fold_depth must be in [0, 1), got {}",
                self.max_fold_depth
            )));
        }
        if !(self.max_kappa_r > 0.0 && self.max_kappa_r < 1.0) {
            return Err(ColonError::Config(format!(
                "insufflation.max_kappa_r must be in (0, 1), got {}",
                self.max_kappa_r
            )));
        }
        for (name, v) in [
            ("limb_gap_m", self.limb_gap_m),
            ("max_bend_opening_m", self.max_bend_opening_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ColonError::Config(format!(
                    "insufflation.{name} must be a finite number >= 0, got {v}"
                )));
            }
        }
        if self.texture_variant >= super::TEXTURE_VARIANTS {
            return Err(ColonError::Config(format!(
                "insufflation.texture_variant must be below {}, got {}",
                super::TEXTURE_VARIANTS,
                self.texture_variant
            )));
        }
        Ok(())
    }
}

/// What insufflation measured and changed.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct InsufflationReport {
    /// The surface as read and repaired.
    pub surface: SurfaceReport,
    /// Where the mid-line came from: "published" or "computed from the surface".
    pub midline: String,
    /// The computed mid-line's report (none for a published one).
    pub skeleton: Option<SkeletonReport>,
    /// Where each segment boundary came from (RSJ, DSJ, SF, HF, ICVc, cecum end): a landmark's
    /// name or the rule that placed it.
    pub segment_sources: Vec<String>,
    /// Published mid-line points found outside the published surface (checked every 5 mm).
    pub path_points_outside: usize,
    pub path_points_checked: usize,
    /// Measured radius (mid-line to the surface): median, smallest, largest, m.
    pub measured_median_radius_m: f64,
    pub measured_min_radius_m: f64,
    pub measured_max_radius_m: f64,
    /// Fraction of mid-line samples the gas widened (measured radius below the result).
    pub fraction_distended: f64,
    /// Smallest radius after insufflation along the re-traced mid-line, outside the cecum cap,
    /// and where, m.
    pub min_radius_m: f64,
    pub min_radius_at_m: f64,
    /// Samples whose radius neighbouring limbs limited.
    pub limb_limited_samples: usize,
    /// Mid-line samples moved to push neighbouring loops apart, and the largest move, m.
    pub separated_samples: usize,
    pub max_separation_m: f64,
    /// Published samples whose wall the gas pushed further out to open a tight bend, and the
    /// largest such opening, m.
    pub bend_opened_samples: usize,
    pub max_bend_opening_m: f64,
    /// Published samples narrowed so that the re-traced mid-line stays in the lumen at tight
    /// bends.
    pub bend_narrowed_samples: usize,
    /// Length of the published mid-line used (anus to cecum end) and of the re-traced one, m.
    pub path_length_m: f64,
    pub retraced_length_m: f64,
    /// Largest distance between a re-traced point and the published point it follows, m.
    pub max_retrace_shift_m: f64,
    /// Re-traced mid-line samples outside the distended surface (must be 0).
    pub midline_outside_points: usize,
    /// Where the cecum ends: "AO" or "path end".
    pub cecum_end: String,
    /// Seconds spent building.
    pub build_s: f64,
}

impl InsufflationReport {
    /// The report as four lines of text (surface, mid-line, segments, insufflation), with the
    /// tip clearance on the axis for a tip of `tip_radius_m`.
    pub fn describe(&self, tip_radius_m: f64) -> String {
        let r = self;
        let s = &r.surface;
        let mut lines = Vec::new();
        lines.push(format!(
            "surface: {} piece(s), {} vertices, {} triangles ({} welded, {} degenerate and {} repeated \
             triangles dropped), {} component(s), {} boundary loop(s), {} non-manifold edge(s)",
            s.pieces,
            s.vertices,
            s.triangles,
            s.welded_vertices,
            s.degenerate_triangles,
            s.duplicate_triangles,
            s.components,
            s.boundary_loops,
            s.non_manifold_edges
        ));
        lines.push(format!(
            "mid-line: {} ({:.0} mm to the {}), re-traced {:.0} mm (largest shift {:.1} mm), \
             {} of {} mid-line points outside the surface, {} re-traced samples outside the \
             distended surface",
            r.midline,
            r.path_length_m * 1e3,
            r.cecum_end,
            r.retraced_length_m * 1e3,
            r.max_retrace_shift_m * 1e3,
            r.path_points_outside,
            r.path_points_checked,
            r.midline_outside_points
        ));
        lines.push(format!("segments: {}", r.segment_sources.join("; ")));
        lines.push(format!(
            "insufflation: measured radius median {:.1} mm (min {:.1}, max {:.1}); {:.0} % of the \
             mid-line distended; loops pushed apart at {} samples (by up to {:.1} mm), tight bends \
             opened at {} samples (by up to {:.1} mm) and narrowed at {}, {} limited by neighbouring limbs; min radius {:.1} mm at \
             {:.0} mm: tip clearance on the axis {:.1} mm before, {:.1} mm after (tip radius {:.0} mm)",
            r.measured_median_radius_m * 1e3,
            r.measured_min_radius_m * 1e3,
            r.measured_max_radius_m * 1e3,
            r.fraction_distended * 100.0,
            r.separated_samples,
            r.max_separation_m * 1e3,
            r.bend_opened_samples,
            r.max_bend_opening_m * 1e3,
            r.bend_narrowed_samples,
            r.limb_limited_samples,
            r.min_radius_m * 1e3,
            r.min_radius_at_m * 1e3,
            (r.measured_min_radius_m - tip_radius_m) * 1e3,
            (r.min_radius_m - tip_radius_m) * 1e3,
            tip_radius_m * 1e3
        ));
        lines.join("\n")
    }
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

/// Most rounds of narrowing tight bends before the re-trace gives up (and reports the samples
/// still outside).
const RETRACE_ROUNDS: usize = 30;

/// Rounds of pushing neighbouring loops apart in one pass.
const SEPARATION_ROUNDS: usize = 40;

/// A separated mid-line keeps this far inside its published point's ball, m.
const SEPARATION_MARGIN_M: f64 = 0.002;

/// Half width of the last, gentle separation's spread along the colon, m.
const FINAL_SPREAD_M: f64 = 0.025;

/// Passes of separating loops and tracing the separated line again.
const SEPARATION_PASSES: usize = 4;

/// Rays of the enclosure test reach this far, m: past the widest lumen (a 70 mm cecum), short
/// of the open abdomen around the colon.
const ENCLOSURE_REACH_M: f64 = 0.06;

/// Typical adult segment lengths, m: the middle of each `SEGMENT_SPECS` range.
fn typical_lengths_m() -> [f64; 6] {
    SEGMENT_SPECS.map(|s| 0.5 * (s.length_m.0 + s.length_m.1))
}

/// Landmarks that start the sigmoid, descending, transverse, ascending and cecum.
const JUNCTIONS: [&str; 5] = ["RSJ", "DSJ", "SF", "HF", "ICVc"];

/// Segment starts along the published mid-line (arc length, m), then the total, and where each
/// junction came from. See the module docs for the rules.
fn segment_bounds(
    lm: &Landmarks,
    s_orig: &[f64],
    cfg: &InsufflationConfig,
    source: &std::path::Path,
) -> Result<([f64; 7], Vec<String>), ColonError> {
    let n = s_orig.len();
    let total = s_orig[n - 1];
    let bad = |message: String| ColonError::BadLandmarks {
        path: source.to_path_buf(),
        message,
    };
    let mut b: [Option<f64>; 7] = [Some(0.0), None, None, None, None, None, Some(total)];
    let mut sources: Vec<String> = vec![String::new(); 5];
    for (k, name) in JUNCTIONS.iter().enumerate() {
        if let Some(i) = lm.get(name) {
            if i >= n {
                return Err(bad(format!(
                    "{name} index {i} is past the colon's end (the path has {n} points up to it)"
                )));
            }
            b[k + 1] = Some(s_orig[i]);
            sources[k] = format!("landmark {name}");
        }
    }
    let known: Vec<(usize, f64)> = b
        .iter()
        .enumerate()
        .filter_map(|(k, v)| v.map(|x| (k, x)))
        .collect();
    if known.windows(2).any(|w| w[1].1 <= w[0].1) {
        let list: Vec<String> = known
            .iter()
            .map(|(k, x)| {
                let name = match k {
                    0 => "anus",
                    6 => "cecum end",
                    k => JUNCTIONS[k - 1],
                };
                format!("{name} {:.0} mm", x * 1e3)
            })
            .collect();
        return Err(bad(format!(
            "landmarks out of anatomical order along the path: {}",
            list.join(", ")
        )));
    }
    let next_known = |b: &[Option<f64>; 7], k: usize| (k..7).find_map(|m| b[m].map(|x| (m, x)));
    if b[1].is_none() {
        let (_, next) = next_known(&b, 2).unwrap_or((6, total));
        b[1] = Some(cfg.rectum_length_m.min(0.5 * next));
        sources[0] = format!(
            "rule: rectum {:.0} mm from the anus",
            cfg.rectum_length_m * 1e3
        );
    }
    let typical = typical_lengths_m();
    for k in 2..6 {
        if b[k].is_some() {
            continue;
        }
        let (lo, x_lo) = (0..k)
            .rev()
            .find_map(|j| b[j].map(|x| (j, x)))
            .unwrap_or((0, 0.0));
        let (hi, x_hi) = next_known(&b, k + 1).unwrap_or((6, total));
        let part: f64 = typical[lo..k].iter().sum();
        let whole: f64 = typical[lo..hi].iter().sum();
        b[k] = Some(x_lo + (x_hi - x_lo) * part / whole);
        sources[k - 1] = "rule: typical segment lengths".into();
    }
    Ok((b.map(|x| x.unwrap_or(total)), sources))
}

/// Moving maximum with half width `h` samples.
fn moving_max(v: &[f64], h: usize) -> Vec<f64> {
    moving_fold(v, h, f64::NEG_INFINITY, f64::max)
}

/// Moving minimum with half width `h` samples.
fn moving_min(v: &[f64], h: usize) -> Vec<f64> {
    moving_fold(v, h, f64::INFINITY, f64::min)
}

fn moving_fold(v: &[f64], h: usize, init: f64, f: fn(f64, f64) -> f64) -> Vec<f64> {
    let n = v.len();
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(h), (i + h).min(n - 1));
            v[a..=b].iter().copied().fold(init, f)
        })
        .collect()
}

/// Shrinks the radii where two stretches that are not neighbours along the colon would overlap
/// (walls closer than `gap`); returns the number of samples limited.
fn limit_to_neighbours(pts: &[Point3<f64>], r: &mut [f64], ds: f64, gap: f64, h: usize) -> usize {
    let n = pts.len();
    let stride = ((0.002 / ds).round() as usize).max(1);
    let mut factor = vec![1.0f64; n];
    for i in (0..n).step_by(stride) {
        for j in (i + stride..n).step_by(stride) {
            let rr = r[i] + r[j];
            if (j - i) as f64 * ds <= 2.0 * rr {
                continue;
            }
            let d = (pts[j] - pts[i]).norm();
            if d < rr + gap {
                let f = ((d - gap) / rr).max(0.05);
                factor[i] = factor[i].min(f);
                factor[j] = factor[j].min(f);
            }
        }
    }
    scale_by_factors(r, &factor, h.max(stride))
}

/// Multiplies `r` by `factor` (each at most 1), eroded then averaged over +-`w` samples: each
/// sample ends at or under its own factor, the samples between checked ones are covered, and no
/// step is cut into the wall. Returns the number of samples scaled down.
fn scale_by_factors(r: &mut [f64], factor: &[f64], w: usize) -> usize {
    let smooth = moving_average(&moving_min(factor, w), w);
    let mut scaled = 0;
    for (x, f) in r.iter_mut().zip(smooth) {
        if f < 1.0 {
            *x *= f;
            scaled += 1;
        }
    }
    scaled
}

/// Pushes that move overlapping stretches apart: for every pair of samples on the `stride`
/// grid that are not neighbours along the colon (farther apart than twice their summed radii)
/// and whose walls at radii `want` come nearer than `gap`, half the overlap each, relaxed by
/// half again (neighbouring pairs share the work). `None` when nothing overlaps.
fn overlap_pushes(
    pts: &[Point3<f64>],
    want: &[f64],
    ds: f64,
    gap: f64,
    stride: usize,
) -> Option<Vec<nalgebra::Vector3<f64>>> {
    let n = pts.len();
    let mut disp = vec![nalgebra::Vector3::zeros(); n];
    let mut any = false;
    for i in (0..n).step_by(stride) {
        for j in (i + stride..n).step_by(stride) {
            let rr = want[i] + want[j];
            if (j - i) as f64 * ds <= 2.0 * rr {
                continue;
            }
            let v = pts[i] - pts[j];
            let d = v.norm();
            if d >= rr + gap || d <= 1e-9 {
                continue;
            }
            let u = v / d * (0.25 * (rr + gap - d));
            disp[i] += u;
            disp[j] -= u;
            any = true;
        }
    }
    any.then_some(disp)
}

/// Gas pushes neighbouring loops apart: where two stretches that are not neighbours along the
/// colon would overlap at their distended radii (`want`), move both mid-lines apart, each by
/// half the overlap, spread smoothly along the colon, but never farther from the published
/// point than its ball less a margin (so the mid-line stays inside the distended lumen). Returns
/// the number of samples moved and the largest move, m.
fn separate_limbs(
    pts: &mut [Point3<f64>],
    published: &[Point3<f64>],
    want: &[f64],
    ball_m: &[f64],
    ds: f64,
    gap: f64,
    spread_m: f64,
) -> (usize, f64) {
    let n = pts.len();
    let before = pts.to_vec();
    let stride = ((0.002 / ds).round() as usize).max(1);
    let spread = ((spread_m / ds).round() as usize).max(stride);
    for _ in 0..SEPARATION_ROUNDS {
        let Some(disp) = overlap_pushes(pts, want, ds, gap, stride) else {
            break;
        };
        // Spread along the colon (covers the samples between the checked ones); the sum over
        // the window keeps the total push of a checked sample.
        let scale = stride as f64 / (2 * spread + 1) as f64;
        for i in 0..n {
            let (a, b) = (i.saturating_sub(spread), (i + spread).min(n - 1));
            let d: nalgebra::Vector3<f64> =
                disp[a..=b].iter().sum::<nalgebra::Vector3<f64>>() * scale;
            let moved = pts[i] + d;
            let off = moved - published[i];
            let limit = (ball_m[i] - SEPARATION_MARGIN_M).max(0.5 * ball_m[i]);
            pts[i] = if off.norm() > limit {
                published[i] + off * (limit / off.norm())
            } else {
                moved
            };
        }
    }
    moves(pts, &before)
}

/// Samples moved (by more than 0.1 mm) from `before` to `pts`, and the largest move, m.
fn moves(pts: &[Point3<f64>], before: &[Point3<f64>]) -> (usize, f64) {
    let d: Vec<f64> = pts
        .iter()
        .zip(before)
        .map(|(a, b)| (a - b).norm())
        .collect();
    (
        d.iter().filter(|&&x| x > 1e-4).count(),
        d.iter().copied().fold(0.0, f64::max),
    )
}

/// The traced line as one point per published sample (the first traced point that follows
/// each; samples it skipped interpolated; the tail it did not reach kept from `old`).
fn on_published(
    followed: &[Point3<f64>],
    tracked: &[f64],
    old: &[Point3<f64>],
) -> Vec<Point3<f64>> {
    let m = old.len();
    let mut at: Vec<Option<Point3<f64>>> = vec![None; m];
    for (p, &j) in followed.iter().zip(tracked) {
        let j = (j as usize).min(m - 1);
        if at[j].is_none() {
            at[j] = Some(*p);
        }
    }
    let mut out = old.to_vec();
    let mut last: Option<(usize, Point3<f64>)> = None;
    for j in 0..m {
        if let Some(p) = at[j] {
            if let Some((i, q)) = last {
                for (k, o) in out.iter_mut().enumerate().take(j).skip(i + 1) {
                    let t = (k - i) as f64 / (j - i) as f64;
                    *o = q + (p - q) * t;
                }
            }
            out[j] = p;
            last = Some((j, p));
        }
    }
    out
}

/// The last separation of loops: as `separate_limbs` on the traced line itself, with the push
/// spread over +-`FINAL_SPREAD_M` along the colon (a smooth move bends the line little).
fn separate_gently(pts: &mut [Point3<f64>], want: &[f64], ds: f64, gap: f64) -> (usize, f64) {
    let n = pts.len();
    let before = pts.to_vec();
    let stride = ((0.002 / ds).round() as usize).max(1);
    let spread = ((FINAL_SPREAD_M / ds).round() as usize).max(stride);
    // Triangle weights: the smoothest cheap kernel with a compact support.
    let weights: Vec<f64> = (0..=2 * spread)
        .map(|k| 1.0 - (k as f64 - spread as f64).abs() / (spread as f64 + 1.0))
        .collect();
    let wsum: f64 = weights.iter().sum();
    for _ in 0..SEPARATION_ROUNDS {
        let Some(disp) = overlap_pushes(pts, want, ds, gap, stride) else {
            break;
        };
        // Each checked sample's push, spread by the kernel: over a stretch in contact the
        // kernels add up to about the push; a round moves no sample more than 1 mm, so the
        // relaxation settles instead of overshooting.
        let scale = stride as f64 / wsum;
        let mut moved = vec![nalgebra::Vector3::zeros(); n];
        for (i, d) in disp.iter().enumerate() {
            if d.norm_squared() == 0.0 {
                continue;
            }
            let lo = i.saturating_sub(spread);
            for k in lo..=(i + spread).min(n - 1) {
                moved[k] += d * (weights[k + spread - i] * scale);
            }
        }
        // The ends stay where they are (the anus and the cecum are fixed).
        // One scale for the whole round keeps the move as smooth as the kernel.
        let largest = moved.iter().map(|m| m.norm()).fold(0.0, f64::max);
        let step = if largest > 0.001 {
            0.001 / largest
        } else {
            1.0
        };
        for (k, m) in moved.iter().enumerate() {
            if k > 0 && k + 1 < n {
                pts[k] += m * step;
            }
        }
    }
    moves(pts, &before)
}

/// Narrows the radius wherever curvature x radius exceeds `max_kr` (curvature over +-5 mm, the
/// scale the rings see), smoothly.
fn narrow_to_curvature(pts: &[Point3<f64>], r: &mut [f64], ds: f64, max_kr: f64, h: usize) {
    let n = pts.len();
    let w = ((0.005 / ds).round() as usize).max(1);
    let mut factor = vec![1.0f64; n];
    for k in w..n.saturating_sub(w) {
        let a = pts[k] - pts[k - w];
        let b = pts[k + w] - pts[k];
        if a.norm() <= 0.0 || b.norm() <= 0.0 {
            continue;
        }
        let kappa = (b.normalize() - a.normalize()).norm() / (w as f64 * ds);
        let kr = kappa * r[k];
        if kr > max_kr {
            factor[k] = max_kr / kr;
        }
    }
    scale_by_factors(r, &factor, h.max(w));
}

/// Re-traced samples outside the distended lumen, with how far outside, m: a sample is inside
/// when it lies in the ball of a published sample near the one it follows (that ball, as wide
/// as the published point's distance to the wall plus the push there, is inside the distended
/// surface).
fn outside_samples(
    followed: &[Point3<f64>],
    tracked: &[f64],
    published: &[Point3<f64>],
    ball_m: &[f64],
    window: usize,
) -> Vec<(usize, f64)> {
    let m = published.len();
    followed
        .iter()
        .enumerate()
        .filter_map(|(k, p)| {
            let j = (tracked[k] as usize).min(m - 1);
            let (lo, hi) = (j.saturating_sub(window), (j + window).min(m - 1));
            let excess = (lo..=hi)
                .map(|i| (p - published[i]).norm() - ball_m[i])
                .fold(f64::INFINITY, f64::min);
            (excess > 0.0).then_some((k, excess))
        })
        .collect()
}

/// Builds an insufflated tube colon from a real colon's data.
pub fn insufflate(data: &RealColonData, cfg: &InsufflationConfig) -> Result<Colon, ColonError> {
    cfg.validate()?;
    let started = std::time::Instant::now();
    let source = std::path::Path::new(&data.name);
    let index = SurfaceIndex::new(&data.mesh)?;
    let (path, midline, skeleton) = match &data.path {
        Some(p) => (p.clone(), "published", None),
        None => {
            let (p, r) = midline_from_surface(&data.mesh)?;
            (p, "computed from the surface", Some(r))
        }
    };
    let n = path.len();
    if n < 2 {
        return Err(ColonError::BadPath {
            path: source.to_path_buf(),
            message: format!("the mid-line needs at least 2 points, has {n}"),
        });
    }
    let lm = &data.landmarks;
    if let Some(anus) = lm.get("anus")
        && anus != 0
    {
        return Err(ColonError::BadLandmarks {
            path: source.to_path_buf(),
            message: format!("the path must start at the anus (anus index {anus})"),
        });
    }
    let (end, cecum_end) = match lm.get("AO") {
        Some(ao) if ao > 0 && ao < n => (ao, "AO"),
        _ => (n - 1, "path end"),
    };
    let orig = &path[..=end];
    let s_orig = arc_lengths(orig);
    let path_length = s_orig[end];
    let (bounds_orig, segment_sources) = segment_bounds(lm, &s_orig, cfg, source)?;
    let mut segment_sources = segment_sources;
    segment_sources.push(format!("cecum end: {cecum_end}"));

    // A path outside its surface is broken data, not anatomy. Published mid-lines graze the
    // wall where the CT colon collapsed, so a few outside points are tolerated.
    let (mut outside, mut checked) = (0, 0);
    let stride = ((0.005 / (path_length / end.max(1) as f64)).round() as usize).max(1);
    for i in (0..orig.len()).step_by(stride) {
        let t = orig[(i + 1).min(end)] - orig[i.saturating_sub(1)];
        if t.norm() <= 0.0 {
            continue;
        }
        checked += 1;
        if !index.enclosed(&orig[i], &t, ENCLOSURE_REACH_M) {
            outside += 1;
        }
    }
    if checked == 0 || outside * 4 > checked {
        return Err(ColonError::PathOutsideSurface {
            path: source.to_path_buf(),
            outside,
            checked,
        });
    }

    // The insufflation model on 1 mm samples of the published mid-line.
    let (pts_raw, ds0) = resample_uniform(orig, SAMPLE_SPACING_M);
    let mut pts = pts_raw.clone();
    let m = pts.len();
    let measured: Vec<f64> = pts_raw.iter().map(|p| index.distance_m(p)).collect();
    let seg_at = |s: f64| super::segment::segment_at(&bounds_orig, s).index();
    let steps: Vec<f64> = (0..m)
        .map(|i| cfg.target_radius_m[seg_at(i as f64 * ds0)])
        .collect();
    let half = |len: f64| ((len / ds0).round() as usize).max(1);
    let target = moving_average(&steps, half(0.5 * cfg.transition_m));
    let hw = half(cfg.fold_window_m);
    let envelope = moving_average(&moving_max(&measured, hw), hw);
    let mut push = Vec::with_capacity(m);
    let raw: Vec<f64> = (0..m)
        .map(|i| {
            let fold = (envelope[i] - measured[i])
                .max(0.0)
                .min(cfg.max_fold_depth * target[i]);
            push.push((target[i] - envelope[i]).max(0.0));
            (envelope[i].max(target[i]) - fold).max(cfg.min_radius_m)
        })
        .collect();
    let radius = moving_average(&raw, half(cfg.radius_smoothing_m));

    // Light smoothing first: the CT mid-line has millimetre noise that reads as curvature.
    for _ in 0..3 {
        let copy = pts.clone();
        for i in 1..pts.len() - 1 {
            pts[i] = Point3::from(
                (copy[i - 1].coords + copy[i].coords * 2.0 + copy[i + 1].coords) * 0.25,
            );
        }
    }
    let mut ball: Vec<f64> = (0..m).map(|i| measured[i] + push[i]).collect();
    let mut opening = vec![0.0f64; m];
    // Re-trace: where the pursuit's rounding of a tight bend would leave the distended lumen,
    // narrow the lumen there instead (a narrower tube may bend tighter) and trace again; then
    // push loops that would overlap apart and trace the separated line again.
    let window = half(0.05);
    let look = half(cfg.pursuit_look_ahead_m);
    let mut r_follow = radius.clone();
    let mut line = pts.clone();
    let (mut narrowed, mut separations) = (0, 0);
    let (mut separated, mut max_separation) = (0, 0.0f64);
    let (followed, tracked) = loop {
        let (f, t) = follow_midline(
            &line,
            &r_follow,
            ds0,
            cfg.max_kappa_r,
            cfg.pursuit_look_ahead_m,
        );
        let out = outside_samples(&f, &t, &pts_raw, &ball, window);
        if !out.is_empty() && narrowed < RETRACE_ROUNDS {
            narrowed += 1;
            // Open the bend: push its wall out as far as the traced line needs, up to the
            // limit; past the limit, narrow the lumen there so it may bend tighter.
            let mut need = vec![0.0f64; m];
            for (k, excess) in out {
                let j = (t[k] as usize).min(m - 1);
                for x in &mut need[j.saturating_sub(look)..=(j + look).min(m - 1)] {
                    *x = x.max(excess + 0.0005);
                }
            }
            for i in 0..m {
                if need[i] <= 0.0 {
                    continue;
                }
                let room = cfg.max_bend_opening_m - opening[i];
                if room > 0.0 {
                    let add = need[i].min(room);
                    opening[i] += add;
                    ball[i] += add;
                } else {
                    r_follow[i] *= 0.92;
                }
            }
            continue;
        }
        if separations >= SEPARATION_PASSES {
            break (f, t);
        }
        let mut next = on_published(&f, &t, &line);
        let (moved, largest) = separate_limbs(
            &mut next,
            &pts_raw,
            &r_follow,
            &ball,
            ds0,
            cfg.limb_gap_m,
            0.008,
        );
        if moved == 0 {
            break (f, t);
        }
        separations += 1;
        separated = separated.max(moved);
        max_separation = max_separation.max(largest);
        line = next;
    };
    let max_shift = followed
        .iter()
        .zip(&tracked)
        .map(|(a, &j)| (a - pts_raw[j as usize]).norm())
        .fold(0.0, f64::max);
    let k_of = |j: f64| (j as usize).min(m - 1);
    let mut r_new: Vec<f64> = tracked.iter().map(|&j| r_follow[k_of(j)]).collect();
    // The trace rounds tight bends and brings loops of a coil closer again: push them apart
    // once more, gently (the push spread wide along the colon, so the curvature barely
    // changes), then narrow wherever curvature x radius would exceed the limit.
    let mut followed = followed;
    let (moved, largest) = separate_gently(&mut followed, &r_new, ds0, cfg.limb_gap_m);
    // Where that moved the line out of the distended lumen, the gas pushes the wall there
    // further out, as for a tight bend, up to the same limit.
    for (k, excess) in outside_samples(&followed, &tracked, &pts_raw, &ball, window) {
        let j = k_of(tracked[k]);
        let add = excess + 0.0005;
        let lo = j.saturating_sub(look);
        for i in lo..=(j + look).min(m - 1) {
            if opening[i] + add <= cfg.max_bend_opening_m {
                opening[i] += add;
                ball[i] += add;
            }
        }
    }
    separated = separated.max(moved);
    max_separation = max_separation.max(largest);
    narrow_to_curvature(
        &followed,
        &mut r_new,
        ds0,
        cfg.max_kappa_r,
        half(cfg.radius_smoothing_m),
    );
    let limb_limited = limit_to_neighbours(
        &followed,
        &mut r_new,
        ds0,
        cfg.limb_gap_m,
        half(cfg.radius_smoothing_m),
    );
    let midline_outside = outside_samples(&followed, &tracked, &pts_raw, &ball, window).len();
    let opened_samples = opening.iter().filter(|&&x| x > 0.0).count();
    let max_opening = opening.iter().copied().fold(0.0, f64::max);
    let narrowed_samples = (0..m).filter(|&i| r_follow[i] < radius[i]).count();

    // Segment bounds: the first re-traced point that follows a sample at or past each boundary.
    let mut bounds = [0.0; 7];
    for (b, &s) in bounds.iter_mut().zip(&bounds_orig).skip(1).take(5) {
        let mark = s / ds0;
        let k = tracked.partition_point(|&j| j < mark.floor());
        *b = k as f64 * ds0;
    }
    let total = (followed.len() - 1) as f64 * ds0;
    bounds[6] = total;
    let radius_fn = |s: f64| r_new[((s / ds0) as usize).min(r_new.len() - 1)];
    let distended = (0..m).filter(|&i| measured[i] < radius[i]).count();
    let mut report = InsufflationReport {
        surface: data.surface.clone(),
        midline: midline.into(),
        skeleton,
        segment_sources,
        path_points_outside: outside,
        path_points_checked: checked,
        measured_median_radius_m: median(&measured),
        measured_min_radius_m: measured.iter().copied().fold(f64::INFINITY, f64::min),
        measured_max_radius_m: measured.iter().copied().fold(0.0, f64::max),
        fraction_distended: distended as f64 / m as f64,
        min_radius_m: 0.0,
        min_radius_at_m: 0.0,
        limb_limited_samples: limb_limited,
        bend_narrowed_samples: narrowed_samples,
        bend_opened_samples: opened_samples,
        max_bend_opening_m: max_opening,
        separated_samples: separated,
        max_separation_m: max_separation,
        path_length_m: path_length,
        retraced_length_m: total,
        max_retrace_shift_m: max_shift,
        midline_outside_points: midline_outside,
        cecum_end: cecum_end.into(),
        build_s: 0.0,
    };
    let mut colon = build(TubeSpec {
        points: &followed,
        radius: &radius_fn,
        bounds_m: bounds,
        source: ColonSource::Mesh {
            name: data.name.clone(),
            insufflation: Box::new(report.clone()),
        },
    })?;
    let cap = colon.length_m() - colon.dome_radius_m();
    let (min_r, at) = colon
        .centerline()
        .iter()
        .filter(|c| c.s_m < cap)
        .map(|c| (c.radius_m, c.s_m))
        .fold((f64::INFINITY, 0.0), |a, b| if b.0 < a.0 { b } else { a });
    report.min_radius_m = min_r;
    report.min_radius_at_m = at;
    report.build_s = started.elapsed().as_secs_f64();
    let g = geometry_report(&colon);
    tracing::info!(
        name = data.name,
        midline,
        min_radius_mm = min_r * 1e3,
        max_kappa_r = g.max_kappa_r,
        min_clearance_mm = g.min_clearance_m * 1e3,
        build_s = report.build_s,
        "real colon insufflated"
    );
    colon.set_mesh_report(report);
    colon.attach_texture(cfg.texture_variant);
    Ok(colon)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// Arc lengths of a straight 1.45 m path in 1 mm steps.
    fn path() -> Vec<f64> {
        (0..=1450).map(|i| i as f64 * 0.001).collect()
    }

    fn lm(entries: &[(&str, usize)]) -> Landmarks {
        Landmarks {
            entries: entries.iter().map(|(a, i)| (a.to_string(), *i)).collect(),
        }
    }

    #[test]
    fn segments_come_from_the_landmarks_and_the_rectum_from_its_rule() {
        let cfg = InsufflationConfig::default();
        let s = path();
        let l = lm(&[
            ("anus", 0),
            ("DSJ", 500),
            ("SF", 720),
            ("HF", 1150),
            ("ICVc", 1350),
        ]);
        let (b, src) = segment_bounds(&l, &s, &cfg, Path::new("t")).unwrap();
        let want = [0.0, 0.13, 0.5, 0.72, 1.15, 1.35, 1.45];
        assert!(
            b.iter().zip(want).all(|(x, w)| (x - w).abs() < 1e-9),
            "{b:?}"
        );
        assert_eq!(src[0], "rule: rectum 130 mm from the anus");
        assert_eq!(
            src[1..],
            [
                "landmark DSJ",
                "landmark SF",
                "landmark HF",
                "landmark ICVc"
            ]
        );
        // An RSJ landmark wins over the rule; the rectum is never more than half the way to
        // the next known junction.
        let l = lm(&[
            ("RSJ", 150),
            ("DSJ", 500),
            ("SF", 720),
            ("HF", 1150),
            ("ICVc", 1350),
        ]);
        assert_eq!(
            segment_bounds(&l, &s, &cfg, Path::new("t")).unwrap().0[1],
            0.15
        );
        let l = lm(&[("DSJ", 200), ("SF", 720), ("HF", 1150), ("ICVc", 1350)]);
        assert_eq!(
            segment_bounds(&l, &s, &cfg, Path::new("t")).unwrap().0[1],
            0.1
        );
    }

    #[test]
    fn missing_junctions_divide_their_stretch_by_the_typical_lengths() {
        let cfg = InsufflationConfig::default();
        let s = path();
        // Typical lengths (the middle of SEGMENT_SPECS): 135, 400, 225, 450, 175, 70 mm.
        // Only SF known at 0.72 m: rectum by the rule (0.13); DSJ splits 0.13..0.72 as
        // 400 : 225; HF and ICVc split 0.72..1.45 as 450 : 175 : 70.
        let l = lm(&[("SF", 720)]);
        let (b, src) = segment_bounds(&l, &s, &cfg, Path::new("t")).unwrap();
        let close = |a: f64, e: f64| (a - e).abs() < 1e-9;
        assert!(close(b[1], 0.13));
        assert!(close(b[2], 0.13 + 0.59 * 400.0 / 625.0), "{}", b[2]);
        assert!(close(b[3], 0.72));
        assert!(close(b[4], 0.72 + 0.73 * 450.0 / 695.0), "{}", b[4]);
        assert!(close(b[5], 0.72 + 0.73 * 625.0 / 695.0), "{}", b[5]);
        assert_eq!(src[1], "rule: typical segment lengths");
        // No landmark at all: the whole colon by the typical lengths after the rectum.
        let (b, _) = segment_bounds(&Landmarks::default(), &s, &cfg, Path::new("t")).unwrap();
        assert!(close(b[2], 0.13 + 1.32 * 400.0 / 1320.0), "{}", b[2]);
        assert!(b.windows(2).all(|w| w[0] < w[1]), "{b:?}");
    }

    #[test]
    fn landmarks_out_of_order_or_range_are_refused() {
        let cfg = InsufflationConfig::default();
        let s = path();
        let l = lm(&[("DSJ", 700), ("SF", 600)]);
        match segment_bounds(&l, &s, &cfg, Path::new("t")) {
            Err(ColonError::BadLandmarks { message, .. }) => {
                assert!(message.contains("DSJ 700 mm, SF 600 mm"), "{message}")
            }
            other => panic!("{other:?}"),
        }
        let l = lm(&[("HF", 1451)]);
        assert!(matches!(
            segment_bounds(&l, &s, &cfg, Path::new("t")),
            Err(ColonError::BadLandmarks { .. })
        ));
    }

    #[test]
    fn moving_windows_and_neighbouring_limbs() {
        assert_eq!(
            moving_max(&[1.0, 3.0, 2.0, 0.0], 1),
            vec![3.0, 3.0, 3.0, 2.0]
        );
        assert_eq!(
            moving_min(&[1.0, 3.0, 2.0, 0.0], 1),
            vec![1.0, 1.0, 0.0, 0.0]
        );
        // Two parallel straight legs 20 mm apart joined far away: radii of 12 mm would overlap
        // (24 + 2 > 20), so both shrink to (20 - 2) / 24 of their radius (the pairs are
        // checked on a 2 mm grid: the nearest checked partner is 20.025 mm away).
        let mut pts = Vec::new();
        for i in 0..200 {
            pts.push(Point3::new(0.0, 0.0, i as f64 * 0.001));
        }
        for i in 0..200 {
            pts.push(Point3::new(0.02, 0.0, (199 - i) as f64 * 0.001));
        }
        let mut r = vec![0.012; pts.len()];
        let limited = limit_to_neighbours(&pts, &mut r, 0.001, 0.002, 4);
        assert!(limited > 300, "{limited}");
        let mid = r[100];
        let d = (0.02f64.powi(2) + 0.001f64.powi(2)).sqrt();
        assert!((mid - 0.012 * (d - 0.002) / 0.024).abs() < 1e-9, "{mid}");
        // Far apart: untouched.
        let mut far = pts.clone();
        for p in far.iter_mut().skip(200) {
            p.x = 0.1;
        }
        let mut r = vec![0.012; far.len()];
        assert_eq!(limit_to_neighbours(&far, &mut r, 0.001, 0.002, 4), 0);
    }
}
