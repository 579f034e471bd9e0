//! Procedural colons from a seed: a "turtle" centerline of straight pieces and circular arcs.
//!
//! Why a turtle: every piece has an exact arc length, so each segment gets exactly its sampled
//! anatomical length (a straight "fill" piece takes the remainder), and every arc's bend radius
//! is chosen from the lumen radius it carries, so curvature x radius stays under
//! `DESIGN_KAPPA_R` by construction. The layout is given as a sequence of headings in a body
//! frame (x = patient's left, y = anterior, z = cranial): rectum up the sacral curve, the
//! sigmoid loop, the descending colon up the left side, the splenic flexure, the sagging
//! transverse colon, the hepatic flexure, the ascending colon down the right side and the cecum.
//! Candidates that self-intersect are rejected and redrawn from the next sub-seed.

use nalgebra::{Point3, Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::build::{TubeSpec, any_perpendicular, build};
use super::segment::SEGMENT_SPECS;
use super::validate::geometry_report;
use super::{Colon, ColonError, ColonSource};

/// Curvature x radius the generator designs for (tests allow 0.7, the limit NOTES found safe).
pub const DESIGN_KAPPA_R: f64 = 0.6;
/// Integration step of the turtle, m.
const STEP_M: f64 = 0.0005;
/// Half width of the smooth radius transition between segments, m.
const BLEND_HALF_WIDTH_M: f64 = 0.015;
/// Attempts before giving up on a seed.
const MAX_ATTEMPTS: u64 = 64;

/// How tortuous the colon is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
pub enum Complexity {
    /// Gentle bends, shallow folds (preset 1).
    Simple,
    /// Extra loops and wiggles, tighter bends, deeper folds (presets 2 and 3).
    Complex,
}

impl Complexity {
    pub fn name(self) -> &'static str {
        match self {
            Complexity::Simple => "simple",
            Complexity::Complex => "complex",
        }
    }
}

/// One turtle instruction.
#[derive(Debug, Clone, Copy)]
enum Piece {
    Straight(f64),
    /// Straight piece taking a share of the segment's remaining length.
    Fill(f64),
    /// Circular arc turning the heading to `heading`, bend radius >= `radius_m` (raised to what
    /// the lumen radius needs).
    TurnTo {
        heading: Vector3<f64>,
        radius_m: f64,
    },
}

/// Smooth step on [0, 1].
fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// A per-segment value blended smoothly across segment boundaries.
#[derive(Debug, Clone, Copy)]
struct Blended {
    values: [f64; 6],
}

impl Blended {
    fn at(&self, bounds: &[f64; 7], s: f64) -> f64 {
        let w = BLEND_HALF_WIDTH_M;
        let mut v = self.values[0];
        for (pair, b) in self.values.windows(2).zip(&bounds[1..6]) {
            v += (pair[1] - pair[0]) * smoothstep((s - b + w) / (2.0 * w));
        }
        v
    }

    fn max_over(&self, bounds: &[f64; 7], a: f64, b: f64) -> f64 {
        let mut m = self.at(bounds, a).max(self.at(bounds, b));
        let mut s = a;
        while s < b {
            m = m.max(self.at(bounds, s));
            s += 0.002;
        }
        m
    }
}

/// The radius profile of a procedural colon (before the cecum cap).
#[derive(Debug, Clone, Copy)]
pub(crate) struct RadiusProfile {
    bounds: [f64; 7],
    base: Blended,
    fold_amplitude: Blended,
    fold_spacing_m: f64,
    fold_phase: f64,
}

impl RadiusProfile {
    /// Radius between folds, m.
    pub(crate) fn base_at(&self, s: f64) -> f64 {
        self.base.at(&self.bounds, s)
    }

    /// Radius with haustral folds, m: narrow ridges `((1 + cos)/2)^6` reducing the radius by
    /// up to `fold_amplitude`.
    pub(crate) fn at(&self, s: f64) -> f64 {
        let x = std::f64::consts::TAU * (s / self.fold_spacing_m + self.fold_phase);
        let bump = (0.5 + 0.5 * x.cos()).powi(6);
        self.base_at(s) * (1.0 - self.fold_amplitude.at(&self.bounds, s) * bump)
    }
}

fn jitter_dir(rng: &mut ChaCha8Rng, h: Vector3<f64>, max_angle: f64) -> Vector3<f64> {
    let h = h.normalize();
    let perp = any_perpendicular(&h);
    let spin = Rotation3::from_axis_angle(
        &Unit::new_normalize(h),
        rng.random_range(0.0..std::f64::consts::TAU),
    );
    let axis = spin * perp;
    let rot =
        Rotation3::from_axis_angle(&Unit::new_normalize(axis), rng.random_range(0.0..max_angle));
    rot * h
}

/// A wiggle: turn away by `angle` and back.
fn wiggle(rng: &mut ChaCha8Rng, h: Vector3<f64>, angle: f64, radius_m: f64, out: &mut Vec<Piece>) {
    let h = h.normalize();
    let spin = Rotation3::from_axis_angle(
        &Unit::new_normalize(h),
        rng.random_range(0.0..std::f64::consts::TAU),
    );
    let axis = spin * any_perpendicular(&h);
    let off = Rotation3::from_axis_angle(&Unit::new_normalize(axis), angle) * h;
    out.push(Piece::TurnTo {
        heading: off,
        radius_m,
    });
    out.push(Piece::Straight(0.015));
    out.push(Piece::TurnTo {
        heading: h,
        radius_m,
    });
}

/// The layout: per segment, its pieces (headings in the body frame).
fn layout(rng: &mut ChaCha8Rng, complexity: Complexity) -> [Vec<Piece>; 6] {
    let complex = complexity == Complexity::Complex;
    let jit = if complex { 0.26 } else { 0.12 };
    let mut j = |v: [f64; 3]| jitter_dir(rng, Vector3::new(v[0], v[1], v[2]), jit);
    let up = j([0.0, 0.2, 1.0]);
    let sig_a = j([-1.0, 0.8, 0.6]);
    let sig_b = j([1.0, 0.3, 0.5]);
    let sig_c = j([0.3, -0.2, -1.0]);
    let desc = j([0.05, -0.1, 1.0]);
    let trans_a = j([-0.6, 0.45, -0.65]);
    let trans_b = j([-0.6, -0.1, 0.75]);
    let asc = j([0.05, -0.3, -1.0]);
    let cec = j([0.1, 0.1, -1.0]);
    let half = |a: Vector3<f64>, b: Vector3<f64>| (a.normalize() + b.normalize()).normalize();
    let r_tight = if complex { 0.03 } else { 0.05 };

    let turn = |heading: Vector3<f64>, radius_m: f64| Piece::TurnTo { heading, radius_m };
    // An extra twist in the sigmoid and wiggles along the long segments, on the complex colon.
    let wiggles = |rng: &mut ChaCha8Rng,
                   h: Vector3<f64>,
                   amplitude_rad: std::ops::Range<f64>,
                   radius_m: f64,
                   out: &mut Vec<Piece>| {
        if complex {
            let a = rng.random_range(amplitude_rad);
            wiggle(rng, h, a, radius_m, out);
        }
    };

    let rectum = vec![
        Piece::Straight(0.02),
        turn(Vector3::new(0.0, -0.35, 1.0), 0.08),
        Piece::Fill(1.0),
        turn(up, 0.08),
    ];
    let mut sigmoid = vec![
        turn(sig_a, r_tight + 0.01),
        Piece::Straight(0.03),
        turn(sig_b, r_tight),
        Piece::Fill(1.0),
        turn(sig_c, r_tight),
    ];
    let mut descending = Vec::new();
    let mut transverse = vec![turn(trans_a, 0.04)];
    let mut ascending = vec![turn(asc, 0.04)];
    wiggles(rng, sig_c, 0.5..0.9, r_tight, &mut sigmoid);
    sigmoid.push(Piece::Straight(0.02));
    sigmoid.push(turn(half(sig_c, desc), r_tight));
    descending.push(turn(desc, r_tight));
    descending.push(Piece::Fill(1.0));
    wiggles(rng, desc, 0.3..0.6, 0.05, &mut descending);
    descending.push(turn(half(desc, trans_a), 0.04));
    transverse.push(Piece::Fill(0.5));
    wiggles(rng, trans_a, 0.4..0.8, 0.045, &mut transverse);
    transverse.push(turn(trans_b, 0.06));
    transverse.push(Piece::Fill(0.5));
    transverse.push(turn(half(trans_b, asc), 0.04));
    ascending.push(Piece::Fill(1.0));
    wiggles(rng, asc, 0.2..0.4, 0.06, &mut ascending);
    ascending.push(turn(cec, 0.06));
    let cecum = vec![Piece::Fill(1.0)];
    [rectum, sigmoid, descending, transverse, ascending, cecum]
}

/// Sample a value in the middle 80 % of a range.
fn inner(rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)) -> f64 {
    let m = 0.1 * (hi - lo);
    rng.random_range(lo + m..hi - m)
}

/// Turning angle and bend radius of a `TurnTo` from `t`.
fn turn_geometry(t: &Vector3<f64>, heading: &Vector3<f64>) -> (f64, Vector3<f64>) {
    let h = heading.normalize();
    let axis = t.cross(&h);
    let angle = axis.norm().atan2(t.dot(&h));
    let axis = if axis.norm() > 1e-9 {
        axis.normalize()
    } else {
        any_perpendicular(t)
    };
    (angle, axis)
}

struct Candidate {
    points: Vec<Point3<f64>>,
    profile: RadiusProfile,
}

/// Multiplier of the seed in the generator's per-attempt RNG seed.
pub(crate) const ATTEMPT_SEED_MUL: u64 = 0x9E37_79B9;

/// The RNG seed of a seed's attempt.
fn attempt_rng_seed(seed: u64, attempt: u64) -> u64 {
    seed.wrapping_mul(ATTEMPT_SEED_MUL).wrapping_add(attempt)
}

/// Whether some attempt of `a` draws the same candidate as some attempt of `b` (then `a` could
/// generate `b`'s colon). The multiplier is odd, so this happens only for the 2 × 64 - 1 seeds
/// with `(a - b) × multiplier` within `MAX_ATTEMPTS` of 0.
pub(crate) fn shares_candidates(a: u64, b: u64) -> bool {
    let diff = attempt_rng_seed(a, 0).wrapping_sub(attempt_rng_seed(b, 0)) as i64;
    diff.unsigned_abs() < MAX_ATTEMPTS
}

fn candidate(seed: u64, attempt: u64, complexity: Complexity) -> Result<Candidate, String> {
    let mut rng = ChaCha8Rng::seed_from_u64(attempt_rng_seed(seed, attempt));
    let complex = complexity == Complexity::Complex;
    let mut lengths = [0.0; 6];
    let mut base = [0.0; 6];
    for (i, spec) in SEGMENT_SPECS.iter().enumerate() {
        lengths[i] = inner(&mut rng, spec.length_m);
        base[i] = 0.5 * inner(&mut rng, spec.diameter_m);
    }
    let mut bounds = [0.0; 7];
    for i in 0..6 {
        bounds[i + 1] = bounds[i] + lengths[i];
    }
    let amp = if complex { 0.17 } else { 0.10 };
    let fold_amplitude = Blended {
        values: [0.0, amp * 0.8, amp, amp * 1.3, amp, amp * 0.6],
    };
    let profile = RadiusProfile {
        bounds,
        base: Blended { values: base },
        fold_amplitude,
        fold_spacing_m: rng.random_range(0.024..0.034),
        fold_phase: rng.random_range(0.0..1.0),
    };
    let pieces = layout(&mut rng, complexity);

    let mut p = Point3::origin();
    let mut t = Vector3::new(0.0, -0.1, 1.0).normalize();
    let mut points = vec![p];
    let mut s = 0.0;
    for (seg, seg_pieces) in pieces.iter().enumerate() {
        // Pass 1: arc lengths of the turns (straights do not change the heading).
        let r_max = profile.base.max_over(
            &bounds,
            (bounds[seg] - 0.02).max(0.0),
            bounds[seg + 1] + 0.02,
        );
        let min_bend = r_max / DESIGN_KAPPA_R;
        let mut fixed = 0.0;
        let mut fill_weight = 0.0;
        let mut th = t;
        for piece in seg_pieces {
            match *piece {
                Piece::Straight(l) => fixed += l,
                Piece::Fill(w) => fill_weight += w,
                Piece::TurnTo { heading, radius_m } => {
                    let (angle, axis) = turn_geometry(&th, &heading);
                    fixed += angle * radius_m.max(min_bend);
                    th = Rotation3::from_axis_angle(&Unit::new_unchecked(axis), angle) * th;
                }
            }
        }
        let remainder = lengths[seg] - fixed;
        if remainder < 0.005 * fill_weight.max(1.0) {
            return Err(format!(
                "segment {seg}: turns need {fixed:.3} m of {:.3} m",
                lengths[seg]
            ));
        }
        // Pass 2: walk.
        for piece in seg_pieces {
            let (len, turn) = match *piece {
                Piece::Straight(l) => (l, None),
                Piece::Fill(w) => (remainder * w / fill_weight, None),
                Piece::TurnTo { heading, radius_m } => {
                    let (angle, axis) = turn_geometry(&t, &heading);
                    let r = radius_m.max(min_bend);
                    (angle * r, Some((axis, 1.0 / r)))
                }
            };
            let steps = (len / STEP_M).ceil().max(1.0) as usize;
            let h = len / steps as f64;
            for _ in 0..steps {
                match turn {
                    None => p += t * h,
                    Some((axis, kappa)) => {
                        let half =
                            Rotation3::from_axis_angle(&Unit::new_unchecked(axis), 0.5 * kappa * h);
                        p += (half * t) * h;
                        t = (half * half * t).normalize();
                    }
                }
                points.push(p);
            }
            s += len;
        }
        // Exact bookkeeping: the walked length equals the segment length.
        let _ = s;
    }
    Ok(Candidate { points, profile })
}

pub(crate) fn generate(seed: u64, complexity: Complexity) -> Result<Colon, ColonError> {
    let mut last_reason = String::new();
    for attempt in 0..MAX_ATTEMPTS {
        let cand = match candidate(seed, attempt, complexity) {
            Ok(c) => c,
            Err(e) => {
                last_reason = e;
                continue;
            }
        };
        let profile = cand.profile;
        let radius = move |s: f64| profile.at(s);
        let mut colon = build(TubeSpec {
            points: &cand.points,
            radius: &radius,
            bounds_m: profile.bounds,
            source: ColonSource::Procedural { seed, complexity },
        })?;
        let report = geometry_report(&colon);
        if report.min_clearance_m > 0.002 && report.max_kappa_r <= 0.7 {
            colon.attach_texture((super::texture::mix64(seed) % 3) as usize);
            return Ok(colon);
        }
        last_reason = format!(
            "attempt {attempt}: clearance {:.4} m, curvature x radius {:.3}",
            report.min_clearance_m, report.max_kappa_r
        );
    }
    Err(ColonError::Generation {
        seed,
        message: last_reason,
    })
}
