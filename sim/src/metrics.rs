//! Evaluation metrics of the paper's Table 1, per step, per episode and per anatomical segment.
//!
//! Definitions (SI inside; the CLI reports mm and mm/s³):
//! * **ATE** = mean over the episode's steps of the distance from the tip (after the step) to the
//!   nearest centreline point (the ground-truth path). Its standard deviation is kept too (the
//!   paper reports it).
//! * **Jerk index** = mean over t of `|p_t - 3 p_{t-1} + 3 p_{t-2} - p_{t-3}| / dt³`, the magnitude
//!   of the third backward finite difference of the tip positions, where `p_0` is the position at
//!   reset and `p_t` the position after step t; defined from the third step on (0 before).
//! * **f(D)** = number of steps whose tip clearance (gap between the tip surface and the wall)
//!   is below `D` (5 mm).
//! * **C** = number of collisions = contact onsets (no contact in the previous step, contact now).
//! * **F_i** = peak contact force of contact episode i (from its onset to the step before it
//!   ends), so `Σ F_i / C` is the mean peak force. A contact already present at reset is no
//!   collision and adds no F_i.
//! * **Security** `S = 1 - (α f(D)/N + β C/N + γ Σ F_i / (C F_thr))` with α, β, γ = 0.4, 0.5, 0.1
//!   and N the number of steps. Guard: with C = 0 the force term is 0 (no collision, no force);
//!   with N = 0 (no step) S = 1. S is not clamped (forces far above `F_thr` can push it below 0).
//!
//! Per segment: the steps are grouped by the segment the tip is in after the step; a contact
//! episode counts in the segment of its onset. Jerk terms go to the segment of their last step.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::colon::Segment;

/// Number of anatomical segments (`Segment::ALL.len()`).
pub const SEGMENTS: usize = 6;

/// Constants of the metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// Distance-violation threshold D on the tip clearance, m (paper: 5 mm).
    pub violation_distance_m: f64,
    /// Force normaliser F_thr of the Security score, N: the largest force the default physics can
    /// produce (`stiffness_n_per_m` × `max_penetration_m`), so the force term lies in [0, γ].
    pub force_threshold_n: f64,
    /// Weight α of the distance violations, as in the paper.
    pub alpha: f64,
    /// Weight β of the collisions, as in the paper.
    pub beta: f64,
    /// Weight γ of the forces, as in the paper.
    pub gamma: f64,
    /// Control period used by the jerk, s (the env overwrites it with its own dt).
    pub dt_s: f64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            violation_distance_m: 0.005,
            force_threshold_n: 1.0,
            alpha: 0.4,
            beta: 0.5,
            gamma: 0.1,
            dt_s: 0.1,
        }
    }
}

/// The paper's Security coefficient, with the C = 0 and N = 0 guards documented above.
pub fn security(
    steps: u32,
    violations: u32,
    collisions: u32,
    force_sum_n: f64,
    cfg: &MetricsConfig,
) -> f64 {
    if steps == 0 {
        return 1.0;
    }
    let n = f64::from(steps);
    let force_term = if collisions == 0 {
        0.0
    } else {
        force_sum_n / (f64::from(collisions) * cfg.force_threshold_n)
    };
    1.0 - (cfg.alpha * f64::from(violations) / n
        + cfg.beta * f64::from(collisions) / n
        + cfg.gamma * force_term)
}

/// Magnitude of the third backward difference divided by dt³ (m/s³).
pub fn jerk_magnitude(
    p3: &Point3<f64>,
    p2: &Point3<f64>,
    p1: &Point3<f64>,
    p0: &Point3<f64>,
    dt_s: f64,
) -> f64 {
    // p3 is the newest.
    let d = p3.coords - p2.coords * 3.0 + p1.coords * 3.0 - p0.coords;
    d.norm() / (dt_s * dt_s * dt_s)
}

/// Jerk index of a whole trajectory `p_0..p_N` (mean of [`jerk_magnitude`]; 0 for < 4 points).
pub fn jerk_index(positions: &[Point3<f64>], dt_s: f64) -> f64 {
    if positions.len() < 4 {
        return 0.0;
    }
    let sum: f64 = positions
        .windows(4)
        .map(|w| jerk_magnitude(&w[3], &w[2], &w[1], &w[0], dt_s))
        .sum();
    sum / (positions.len() - 3) as f64
}

/// What one step contributes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepSample {
    /// Tip position after the step, m.
    pub position_m: Point3<f64>,
    /// Distance from the tip to the nearest centreline point, m (the ATE term).
    pub axis_distance_m: f64,
    /// Gap between the tip surface and the wall, m (negative while pressing into tissue).
    pub clearance_m: f64,
    /// The tip touches the wall after this step.
    pub in_contact: bool,
    /// Contact force after this step, N (0 without contact).
    pub contact_force_n: f64,
    /// Segment of the tip after the step.
    pub segment: Segment,
}

/// Per-step figures computed by the accumulator.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepMetrics {
    /// Contact onset (a collision).
    pub collision: bool,
    /// Clearance below D.
    pub violation: bool,
    /// Jerk magnitude of this step, m/s³ (`None` for the first two steps).
    pub jerk_m_per_s3: Option<f64>,
}

/// Running sums of one group of steps (the episode or one segment).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Tally {
    steps: u32,
    ate_sum: f64,
    ate_sq_sum: f64,
    jerk_sum: f64,
    jerk_terms: u32,
    violations: u32,
    collisions: u32,
    force_sum_n: f64,
    max_force_n: f64,
}

impl Tally {
    fn finish(&self, cfg: &MetricsConfig) -> SegmentMetrics {
        let n = f64::from(self.steps.max(1));
        let ate = self.ate_sum / n;
        let var = (self.ate_sq_sum / n - ate * ate).max(0.0);
        SegmentMetrics {
            steps: self.steps,
            ate_m: ate,
            ate_std_m: var.sqrt(),
            jerk_m_per_s3: if self.jerk_terms == 0 {
                0.0
            } else {
                self.jerk_sum / f64::from(self.jerk_terms)
            },
            violations: self.violations,
            collisions: self.collisions,
            force_sum_n: self.force_sum_n,
            max_force_n: self.max_force_n,
            security: security(
                self.steps,
                self.violations,
                self.collisions,
                self.force_sum_n,
                cfg,
            ),
        }
    }
}

/// Metrics of one group of steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SegmentMetrics {
    /// N, the number of steps.
    pub steps: u32,
    /// Average trajectory error, m.
    pub ate_m: f64,
    /// Standard deviation of the per-step trajectory error, m.
    pub ate_std_m: f64,
    /// Jerk index, m/s³.
    pub jerk_m_per_s3: f64,
    /// f(D): steps with the clearance below D.
    pub violations: u32,
    /// C: contact onsets.
    pub collisions: u32,
    /// Σ F_i: sum of the peak forces of the contact episodes, N.
    pub force_sum_n: f64,
    /// Largest contact force seen, N.
    pub max_force_n: f64,
    /// Security coefficient S.
    pub security: f64,
}

/// Metrics of an episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Whole-episode figures.
    pub total: SegmentMetrics,
    /// Per segment, indexed like `Segment::ALL`.
    pub per_segment: [SegmentMetrics; SEGMENTS],
    /// Reached the cecum end.
    pub success: bool,
    /// Largest arc-length fraction reached, in [0, 1].
    pub progress: f64,
    /// Episode length, steps.
    pub length_steps: u32,
}

/// Whole-episode figures averaged over episodes (0 when there are none): an evaluation's
/// summary, as `hippo-actor --eval` writes it and the launcher reads it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsSummary {
    pub episodes: u32,
    /// Episodes that reached the cecum.
    pub successes: u32,
    /// successes / episodes.
    pub success_rate: f64,
    /// Mean largest arc-length fraction reached, in [0, 1].
    pub mean_progress: f64,
    /// Mean whole-episode ATE, mm.
    pub mean_ate_mm: f64,
    /// Mean security coefficient S.
    pub mean_security: f64,
    /// Mean jerk index, mm/s^3.
    pub mean_jerk_mm_s3: f64,
    /// Contact onsets summed over the episodes.
    pub collisions: u64,
    /// Mean episode length, steps.
    pub mean_length_steps: f64,
}

impl MetricsSummary {
    pub fn of<'a>(episodes: impl IntoIterator<Item = &'a EpisodeMetrics>) -> MetricsSummary {
        let episodes: Vec<&EpisodeMetrics> = episodes.into_iter().collect();
        let n = episodes.len();
        if n == 0 {
            return MetricsSummary::default();
        }
        let mean = |f: &dyn Fn(&EpisodeMetrics) -> f64| {
            episodes.iter().map(|m| f(m)).sum::<f64>() / n as f64
        };
        let successes = episodes.iter().filter(|m| m.success).count() as u32;
        MetricsSummary {
            episodes: n as u32,
            successes,
            success_rate: successes as f64 / n as f64,
            mean_progress: mean(&|m| m.progress),
            mean_ate_mm: mean(&|m| m.total.ate_m * 1e3),
            mean_security: mean(&|m| m.total.security),
            mean_jerk_mm_s3: mean(&|m| m.total.jerk_m_per_s3 * 1e3),
            collisions: episodes.iter().map(|m| m.total.collisions as u64).sum(),
            mean_length_steps: mean(&|m| m.length_steps as f64),
        }
    }
}

/// Accumulates an episode step by step without allocating.
#[derive(Clone, Debug)]
pub struct MetricsAccumulator {
    cfg: MetricsConfig,
    total: Tally,
    per_segment: [Tally; SEGMENTS],
    /// Last positions, newest first: [p_t, p_{t-1}, p_{t-2}].
    recent: [Point3<f64>; 3],
    /// How many positions (including p_0) have been seen, saturating at 3 for the history.
    seen: u32,
    in_contact: bool,
    /// Peak force of the open contact episode and the segment of its onset.
    open_peak_n: f64,
    open_segment: usize,
    /// The open contact episode began with a counted onset (not already touching at reset).
    open_counted: bool,
}

impl MetricsAccumulator {
    /// A fresh accumulator; call [`Self::reset`] with the start position before the first step.
    pub fn new(cfg: MetricsConfig) -> MetricsAccumulator {
        MetricsAccumulator {
            cfg,
            total: Tally::default(),
            per_segment: [Tally::default(); SEGMENTS],
            recent: [Point3::origin(); 3],
            seen: 0,
            in_contact: false,
            open_peak_n: 0.0,
            open_segment: 0,
            open_counted: false,
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &MetricsConfig {
        &self.cfg
    }

    /// Starts an episode at `p0` (the tip position at reset); contact state at reset.
    pub fn reset(&mut self, p0: Point3<f64>, in_contact: bool) {
        self.total = Tally::default();
        self.per_segment = [Tally::default(); SEGMENTS];
        self.recent = [p0; 3];
        self.seen = 1;
        self.in_contact = in_contact;
        self.open_peak_n = 0.0;
        self.open_segment = 0;
        self.open_counted = false;
    }

    /// Adds one step; returns its per-step figures.
    pub fn push(&mut self, s: &StepSample) -> StepMetrics {
        let seg = s.segment as usize;
        let onset = s.in_contact && !self.in_contact;
        let jerk = if self.seen >= 3 {
            Some(jerk_magnitude(
                &s.position_m,
                &self.recent[0],
                &self.recent[1],
                &self.recent[2],
                self.cfg.dt_s,
            ))
        } else {
            None
        };
        self.recent = [s.position_m, self.recent[0], self.recent[1]];
        self.seen = (self.seen + 1).min(3);

        if self.in_contact && !s.in_contact {
            self.close_contact();
        }
        if onset {
            self.open_peak_n = 0.0;
            self.open_segment = seg;
            self.open_counted = true;
        }
        if s.in_contact {
            self.open_peak_n = self.open_peak_n.max(s.contact_force_n);
        }
        self.in_contact = s.in_contact;

        let violation = s.clearance_m < self.cfg.violation_distance_m;
        for t in [&mut self.total, &mut self.per_segment[seg]] {
            t.steps += 1;
            t.ate_sum += s.axis_distance_m;
            t.ate_sq_sum += s.axis_distance_m * s.axis_distance_m;
            if let Some(j) = jerk {
                t.jerk_sum += j;
                t.jerk_terms += 1;
            }
            if violation {
                t.violations += 1;
            }
            if onset {
                t.collisions += 1;
            }
            t.max_force_n = t.max_force_n.max(s.contact_force_n);
        }
        StepMetrics {
            collision: onset,
            violation,
            jerk_m_per_s3: jerk,
        }
    }

    fn close_contact(&mut self) {
        if self.open_counted {
            self.total.force_sum_n += self.open_peak_n;
            self.per_segment[self.open_segment].force_sum_n += self.open_peak_n;
        }
        self.open_peak_n = 0.0;
        self.open_counted = false;
    }

    /// The episode's metrics so far; an open contact episode counts with its peak so far.
    pub fn finish(&self, success: bool, progress: f64) -> EpisodeMetrics {
        let mut total = self.total;
        let mut per = self.per_segment;
        if self.in_contact && self.open_counted {
            total.force_sum_n += self.open_peak_n;
            per[self.open_segment].force_sum_n += self.open_peak_n;
        }
        let mut per_segment = [SegmentMetrics::default(); SEGMENTS];
        for (out, t) in per_segment.iter_mut().zip(per.iter()) {
            *out = t.finish(&self.cfg);
        }
        EpisodeMetrics {
            total: total.finish(&self.cfg),
            per_segment,
            success,
            progress,
            length_steps: total.steps,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(x_mm: f64, axis_mm: f64, clear_mm: f64, force: f64, seg: Segment) -> StepSample {
        StepSample {
            position_m: Point3::new(x_mm * 1e-3, 0.0, 0.0),
            axis_distance_m: axis_mm * 1e-3,
            clearance_m: clear_mm * 1e-3,
            in_contact: force > 0.0,
            contact_force_n: force,
            segment: seg,
        }
    }

    #[test]
    fn security_formula_by_hand() {
        let cfg = MetricsConfig::default();
        // N = 10, f = 2, C = 1, ΣF = 0.5 N: 1 - (0.4*0.2 + 0.5*0.1 + 0.1*0.5) = 0.82.
        assert!((security(10, 2, 1, 0.5, &cfg) - 0.82).abs() < 1e-12);
        // N = 20, f = 5, C = 4, ΣF = 2 N: 1 - (0.1 + 0.1 + 0.1*0.5) = 0.75.
        assert!((security(20, 5, 4, 2.0, &cfg) - 0.75).abs() < 1e-12);
        // C = 0 guard: force term 0 whatever the force sum says.
        assert!((security(10, 5, 0, 3.0, &cfg) - 0.8).abs() < 1e-12);
        assert_eq!(security(0, 0, 0, 0.0, &cfg), 1.0);
        // F_thr = 2 N halves the force term: 1 - (0 + 0.5*0.1 + 0.1 * 1/(1*2)) = 0.9.
        let cfg2 = MetricsConfig {
            force_threshold_n: 2.0,
            ..cfg
        };
        assert!((security(10, 0, 1, 1.0, &cfg2) - 0.9).abs() < 1e-12);
    }

    #[test]
    fn jerk_by_hand() {
        let dt = 0.1;
        // Constant velocity and constant acceleration have zero jerk.
        let line: Vec<_> = (0..6)
            .map(|i| Point3::new(i as f64 * 1e-3, 0.0, 0.0))
            .collect();
        assert!(jerk_index(&line, dt).abs() < 1e-9);
        let parabola: Vec<_> = (0..6)
            .map(|i| Point3::new((i * i) as f64 * 1e-3, 0.0, 0.0))
            .collect();
        assert!(jerk_index(&parabola, dt).abs() < 1e-9);
        // Cubic x = t³ (t in steps, mm): third difference = 6 mm, / 0.001 s³ = 6 m/s³.
        let cubic: Vec<_> = (0..6)
            .map(|i| Point3::new((i * i * i) as f64 * 1e-3, 0.0, 0.0))
            .collect();
        assert!((jerk_index(&cubic, dt) - 6.0).abs() < 1e-9);
        // Start-stop 0, 0, 0, 1 mm: one term |1 mm| / 1e-3 s³ = 1 m/s³.
        let step = [0.0, 0.0, 0.0, 1.0].map(|x| Point3::new(x * 1e-3, 0.0, 0.0));
        assert!((jerk_index(&step, dt) - 1.0).abs() < 1e-9);
        // 0,0,0,1,1: terms |1| and |1 - 3| = 2 -> mean 1.5 m/s³.
        let step = [0.0, 0.0, 0.0, 1.0, 1.0].map(|x| Point3::new(x * 1e-3, 0.0, 0.0));
        assert!((jerk_index(&step, dt) - 1.5).abs() < 1e-9);
        assert_eq!(jerk_index(&step[..3], dt), 0.0);
    }

    #[test]
    fn episode_and_segments_by_hand() {
        let cfg = MetricsConfig::default();
        let mut m = MetricsAccumulator::new(cfg.clone());
        m.reset(Point3::origin(), false);
        use Segment::*;
        // x (mm), axis distance (mm), clearance (mm), force (N), segment
        let steps = [
            sample(1.0, 2.0, 10.0, 0.0, Rectum),  // 1
            sample(2.0, 4.0, 4.0, 0.0, Rectum),   // 2 violation
            sample(3.0, 6.0, -1.0, 0.3, Rectum),  // 3 violation, onset A (Rectum)
            sample(4.0, 2.0, -2.0, 0.5, Sigmoid), // 4 violation, A continues, peak 0.5
            sample(5.0, 2.0, 6.0, 0.0, Sigmoid),  // 5 A ends
            sample(7.0, 4.0, -0.5, 0.2, Sigmoid), // 6 violation, onset B (Sigmoid), jerk
        ];
        let per_step: Vec<StepMetrics> = steps.iter().map(|s| m.push(s)).collect();
        let onsets: Vec<bool> = per_step.iter().map(|p| p.collision).collect();
        assert_eq!(onsets, [false, false, true, false, false, true]);
        let viol: Vec<bool> = per_step.iter().map(|p| p.violation).collect();
        assert_eq!(viol, [false, true, true, true, false, true]);
        assert_eq!(per_step[1].jerk_m_per_s3, None);
        assert!((per_step[5].jerk_m_per_s3.unwrap() - 1.0).abs() < 1e-9);
        let e = m.finish(false, 0.25);
        let t = e.total;
        assert_eq!(t.steps, 6);
        assert!((t.ate_m - 0.02 / 6.0).abs() < 1e-12); // (2+4+6+2+2+4)/6 mm
        assert_eq!(t.violations, 4);
        assert_eq!(t.collisions, 2);
        // Peaks: A 0.5 N, B 0.2 N (still open at the end).
        assert!((t.force_sum_n - 0.7).abs() < 1e-12);
        assert!((t.max_force_n - 0.5).abs() < 1e-12);
        // S = 1 - (0.4*4/6 + 0.5*2/6 + 0.1*0.7/(2*1)).
        let s = 1.0 - (0.4 * 4.0 / 6.0 + 0.5 * 2.0 / 6.0 + 0.1 * 0.35);
        assert!((t.security - s).abs() < 1e-12);
        // Positions 0,1,2,3,4,5,7 mm: third differences are 0 except the last (7-3*5+3*4-3 = 1
        // mm) -> terms at steps 3..6: 0, 0, 0, 1 m/s³ -> mean 0.25 m/s³.
        assert!((t.jerk_m_per_s3 - 0.25).abs() < 1e-9);
        // ATE std: values 2,4,6,2,2,4 mm, mean 10/3, E[x²] = 80/6.
        let mean: f64 = 10.0 / 3.0;
        let std = (80.0 / 6.0 - mean * mean).sqrt() * 1e-3;
        assert!((t.ate_std_m - std).abs() < 1e-12);

        let r = e.per_segment[Rectum as usize];
        assert_eq!((r.steps, r.violations, r.collisions), (3, 2, 1));
        assert!((r.ate_m - 0.004).abs() < 1e-12);
        assert!(
            (r.force_sum_n - 0.5).abs() < 1e-12,
            "A counts where it began"
        );
        let sr = 1.0 - (0.4 * 2.0 / 3.0 + 0.5 / 3.0 + 0.1 * 0.5);
        assert!((r.security - sr).abs() < 1e-12);
        // Rectum holds the jerk term of step 3 (0).
        assert_eq!(r.jerk_m_per_s3, 0.0);
        let g = e.per_segment[Sigmoid as usize];
        assert_eq!((g.steps, g.violations, g.collisions), (3, 2, 1));
        assert!((g.force_sum_n - 0.2).abs() < 1e-12);
        assert!((g.jerk_m_per_s3 - 1.0 / 3.0).abs() < 1e-9);
        let d = e.per_segment[Descending as usize];
        assert_eq!(d.steps, 0);
        assert_eq!(d.security, 1.0);
        assert_eq!(e.length_steps, 6);
        assert!(!e.success);
        assert_eq!(e.progress, 0.25);
    }

    #[test]
    fn contact_at_reset_is_not_an_onset() {
        let mut m = MetricsAccumulator::new(MetricsConfig::default());
        m.reset(Point3::origin(), true);
        assert!(
            !m.push(&sample(0.0, 0.0, -1.0, 0.2, Segment::Rectum))
                .collision
        );
        assert!(
            !m.push(&sample(0.0, 0.0, 3.0, 0.0, Segment::Rectum))
                .collision
        );
        assert!(
            m.push(&sample(0.0, 0.0, -1.0, 0.1, Segment::Rectum))
                .collision
        );
        let e = m.finish(true, 1.0);
        assert_eq!(e.total.collisions, 1);
        // The contact present at reset is no collision, so its force is no F_i either.
        assert!((e.total.force_sum_n - 0.1).abs() < 1e-12);
        assert!((e.total.max_force_n - 0.2).abs() < 1e-12);
    }
}
