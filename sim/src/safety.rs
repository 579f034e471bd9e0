//! Safety override of the paper's Algorithm 1.
//!
//! When the target is lost (L = 0) the insertion speed is frozen (bending stays allowed) and a
//! timer τ accumulates dt. Once τ ≥ 5 s the tip retracts along a smoothed path of its last 50
//! pre-action positions, at no more than 0.5 mm/s, until the target is visible again (τ := 0) or
//! a safe zone is reached. It applies to the agent's and the human's actions alike (Algorithm 1
//! overrides `a_t` whoever chose it).
//!
//! What "frozen" means is [`FreezeMode`]: with [`FreezeMode::Insertion`] (as Algorithm 1 says)
//! only the insertion component is clamped: the translation is in the camera frame with +z
//! the viewing (insertion) axis, so z is clamped to ≤ 0 and lateral and backward motion pass, and
//! the agent can back off or look sideways to find the lumen again. [`FreezeMode::All`] zeroes
//! the whole translation (the earlier behaviour). Retraction and `Hold` are unchanged by the
//! mode: the retraction replaces the translation, `Hold` zeroes it.
//!
//! Choices the paper leaves open (documented here and in the config):
//! * τ is incremented before the test, as in Algorithm 1, so with dt = 0.1 s the 50th consecutive
//!   lost step (τ = 5.0 s) is the first retracting one; steps 1-49 are frozen.
//! * The trajectory buffer Q keeps a pre-action position only when it is at least
//!   `history_spacing_m` from the last one kept. Otherwise the 5 s freeze itself would fill the
//!   50-slot buffer with one position and leave nothing to retract along.
//! * Smoothing: centred moving average over `smoothing_window` points (shrunk at the ends).
//! * Speed: the text's "≤ 0.5 mm/s" (0.05 mm per step). Algorithm 1's line
//!   `-0.5 · sat(||q_t - q̃_{t-1}|| / 10 mm)` would be 5 mm/s in action units and contradicts it.
//! * Safe zone: the gap between the tip surface and the wall is at least `safe_clearance_m`
//!   (10 mm, the safe margin the paper cites in its Results); retraction stops there (still
//!   frozen until the target is seen). When the path is used up, it stops too. A zone defined by
//!   the distance to the centreline would stop the retraction at once for a centred tip in a
//!   narrow segment, where losing the target comes from the lumen ahead, not from the wall.
//! * A bend chosen during retraction is kept, and as any bend it locks the translation (the
//!   mode-exclusive rule); the retraction resumes at the next non-bending step.

use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::endoscope::{Action, EndoscopeConfig};

/// Which part of the translation the freeze (L = 0, τ below the timeout) stops.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum FreezeMode {
    /// Only insertion: the camera-frame z component is clamped to ≤ 0; lateral and backward
    /// motion pass (the paper's Algorithm 1 freezes the insertion speed).
    #[default]
    Insertion,
    /// The whole translation is zeroed (no way to back off while frozen).
    All,
}

impl FreezeMode {
    /// The translation this mode lets through while frozen.
    pub fn apply(self, translation: [f32; 3]) -> [f32; 3] {
        match self {
            FreezeMode::Insertion => [translation[0], translation[1], translation[2].min(0.0)],
            FreezeMode::All => [0.0; 3],
        }
    }
}

/// Constants of the override.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Apply the override at all.
    pub enabled: bool,
    /// Time lost before retracting, s, as in the paper.
    pub lost_timeout_s: f64,
    /// Positions kept in the trajectory buffer Q, as in the paper.
    pub history_len: usize,
    /// Minimum spacing of the positions kept in Q, m.
    pub history_spacing_m: f64,
    /// Moving-average window of the path smoothing, points.
    pub smoothing_window: usize,
    /// Retraction speed, m/s (paper: ≤ 0.5 mm/s).
    pub retract_speed_m_per_s: f64,
    /// Safe zone: tip-surface-to-wall gap at which retraction stops, m.
    pub safe_clearance_m: f64,
    /// What the freeze stops (Algorithm 1 stops insertion).
    pub freeze: FreezeMode,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            enabled: true,
            lost_timeout_s: 5.0,
            history_len: 50,
            history_spacing_m: 0.0005,
            smoothing_window: 5,
            retract_speed_m_per_s: 0.0005,
            safe_clearance_m: 0.010,
            freeze: FreezeMode::Insertion,
        }
    }
}

/// What the override did this step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum SafetyMode {
    /// Target visible (or override disabled): the action passes unchanged.
    #[default]
    Normal,
    /// Target lost for less than the timeout: insertion (or all translation, see
    /// [`FreezeMode`]) frozen.
    Frozen,
    /// Retracting along the smoothed path.
    Retracting,
    /// Timeout passed, but in the safe zone or out of path: frozen, waiting for the target.
    Hold,
}

/// The override's state for one env.
#[derive(Clone, Debug)]
pub struct SafetyOverride {
    cfg: SafetyConfig,
    dt_s: f64,
    step_length_m: f64,
    lost_steps: u32,
    timeout_steps: u32,
    /// Ring buffer of pre-action positions, oldest at `head` once full.
    history: Vec<Point3<f64>>,
    head: usize,
    /// Smoothed path snapshot taken when the retraction starts, oldest first.
    path: Vec<Point3<f64>>,
    /// Next path point to retract to; `None` when no retraction is under way.
    cursor: Option<usize>,
}

impl SafetyOverride {
    /// Buffers are allocated here once.
    pub fn new(cfg: SafetyConfig, endo: &EndoscopeConfig) -> SafetyOverride {
        let cap = cfg.history_len.max(1);
        // τ ≥ timeout with τ = n dt, computed in whole steps to stay exact.
        let timeout_steps = ((cfg.lost_timeout_s / endo.dt_s) - 1e-9).ceil().max(1.0) as u32;
        SafetyOverride {
            history: Vec::with_capacity(cap),
            path: Vec::with_capacity(cap),
            cfg,
            dt_s: endo.dt_s,
            step_length_m: endo.step_length_m(),
            lost_steps: 0,
            timeout_steps,
            head: 0,
            cursor: None,
        }
    }

    /// Forgets everything (episode start).
    pub fn reset(&mut self) {
        self.lost_steps = 0;
        self.history.clear();
        self.head = 0;
        self.path.clear();
        self.cursor = None;
    }

    /// The safety timer τ, s.
    pub fn timer_s(&self) -> f64 {
        f64::from(self.lost_steps) * self.dt_s
    }

    /// Number of positions in Q.
    pub fn history_len(&self) -> usize {
        self.history.len()
    }

    /// Applies the override to `action` (already validated), then appends the pre-action
    /// position `tip` to Q. `camera_rot` converts the retraction into the tip frame.
    pub fn apply(
        &mut self,
        action: &Action,
        visible: bool,
        tip: &Point3<f64>,
        camera_rot: &UnitQuaternion<f64>,
        in_safe_zone: bool,
    ) -> (Action, SafetyMode) {
        let result = 'decide: {
            if !self.cfg.enabled || visible {
                self.lost_steps = 0;
                self.cursor = None;
                break 'decide (*action, SafetyMode::Normal);
            }
            self.lost_steps = self.lost_steps.saturating_add(1);
            let frozen = Action {
                translation: [0.0; 3],
                bend: action.bend,
            };
            if self.lost_steps < self.timeout_steps {
                let partial = Action {
                    translation: self.cfg.freeze.apply(action.translation),
                    bend: action.bend,
                };
                break 'decide (partial, SafetyMode::Frozen);
            }
            if self.cursor.is_none() {
                self.snapshot_path();
            }
            if in_safe_zone {
                break 'decide (frozen, SafetyMode::Hold);
            }
            let Some(delta) = self.retract_delta(tip) else {
                break 'decide (frozen, SafetyMode::Hold);
            };
            if action.is_bend() {
                // The bend is kept and locks the translation (mode exclusivity).
                break 'decide (frozen, SafetyMode::Retracting);
            }
            let v = camera_rot.inverse() * (delta / self.step_length_m);
            let executed = Action {
                translation: [v.x as f32, v.y as f32, v.z as f32],
                bend: action.bend,
            };
            (executed, SafetyMode::Retracting)
        };
        self.record(tip);
        result
    }

    /// The world displacement of this retraction step, or `None` when the path is used up.
    fn retract_delta(&mut self, tip: &Point3<f64>) -> Option<Vector3<f64>> {
        let max_step = self.cfg.retract_speed_m_per_s * self.dt_s;
        let mut k = self.cursor?;
        // Skip the path points this step would reach anyway.
        while (self.path[k] - tip).norm() <= max_step * 0.5 {
            if k == 0 {
                self.cursor = Some(0);
                return None;
            }
            k -= 1;
        }
        self.cursor = Some(k);
        let to = self.path[k] - tip;
        let dist = to.norm();
        Some(to * (dist.min(max_step) / dist))
    }

    fn record(&mut self, p: &Point3<f64>) {
        let cap = self.cfg.history_len.max(1);
        if let Some(last) = self.newest()
            && (p - last).norm() < self.cfg.history_spacing_m
        {
            return;
        }
        if self.history.len() < cap {
            self.history.push(*p);
        } else {
            self.history[self.head] = *p;
            self.head = (self.head + 1) % cap;
        }
    }

    fn newest(&self) -> Option<Point3<f64>> {
        let n = self.history.len();
        if n == 0 {
            None
        } else if n < self.cfg.history_len.max(1) {
            Some(self.history[n - 1])
        } else {
            Some(self.history[(self.head + n - 1) % n])
        }
    }

    /// The i-th oldest position of Q.
    fn ordered(&self, i: usize) -> Point3<f64> {
        let n = self.history.len();
        self.history[(self.head + i) % n]
    }

    fn snapshot_path(&mut self) {
        self.path.clear();
        let n = self.history.len();
        let half = self.cfg.smoothing_window / 2;
        for i in 0..n {
            let lo = i.saturating_sub(half);
            let hi = (i + half).min(n - 1);
            let mut sum = Vector3::zeros();
            for j in lo..=hi {
                sum += self.ordered(j).coords;
            }
            self.path.push(Point3::from(sum / (hi - lo + 1) as f64));
        }
        self.cursor = if n == 0 { None } else { Some(n - 1) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::endoscope::{BEND_LEFT, BEND_NONE};

    fn ident() -> UnitQuaternion<f64> {
        UnitQuaternion::identity()
    }

    /// Drives 60 visible steps of 1 mm along +z, then loses the target.
    fn primed() -> (SafetyOverride, Point3<f64>) {
        let mut s = SafetyOverride::new(SafetyConfig::default(), &EndoscopeConfig::default());
        let fwd = Action::translate([0.0, 0.0, 1.0]);
        let mut p = Point3::origin();
        for _ in 0..60 {
            let (a, mode) = s.apply(&fwd, true, &p, &ident(), false);
            assert_eq!((a, mode), (fwd, SafetyMode::Normal));
            p.z += 0.001;
        }
        assert_eq!(s.history_len(), 50);
        (s, p)
    }

    #[test]
    fn freezes_for_49_steps_then_retracts_on_the_50th() {
        let (mut s, p) = primed();
        let push = Action {
            translation: [0.3, 0.0, 1.0],
            bend: BEND_NONE,
        };
        for i in 1..=49 {
            let (a, mode) = s.apply(&push, false, &p, &ident(), false);
            assert_eq!(mode, SafetyMode::Frozen, "lost step {i}");
            // Insertion frozen, the lateral part passes.
            assert_eq!(a.translation, [0.3, 0.0, 0.0]);
            assert!((s.timer_s() - 0.1 * i as f64).abs() < 1e-12);
        }
        // Bending is still allowed while frozen.
        let mut s2 = s.clone();
        let (a, _) = s2.apply(&Action::bend(BEND_LEFT), false, &p, &ident(), false);
        assert_eq!(a.bend, BEND_LEFT);
        // 50th lost step: τ = 5.0 s -> retract.
        let (a, mode) = s.apply(&push, false, &p, &ident(), false);
        assert_eq!(mode, SafetyMode::Retracting);
        assert!((s.timer_s() - 5.0).abs() < 1e-12);
        // Backwards along the path (−z), at 0.5 mm/s = 0.05 mm per step = 0.05 action units.
        let v = Vector3::new(a.translation[0], a.translation[1], a.translation[2]);
        assert!((v.norm() - 0.05).abs() < 1e-6, "{v:?}");
        assert!(v.z < -0.0499 && v.x.abs() < 1e-6);
    }

    #[test]
    fn retraction_follows_the_smoothed_path_and_stops_when_seen() {
        let (mut s, mut p) = primed();
        for _ in 0..49 {
            s.apply(&Action::IDLE, false, &p, &ident(), false);
        }
        // Retract for 100 steps: 5 mm back, each step exactly 0.05 mm.
        for _ in 0..100 {
            let (a, mode) = s.apply(&Action::IDLE, false, &p, &ident(), false);
            assert_eq!(mode, SafetyMode::Retracting);
            let d = Vector3::new(a.translation[0], a.translation[1], a.translation[2]);
            let d = d.cast::<f64>() * 0.001;
            assert!((d.norm() - 0.00005).abs() < 1e-9);
            p += d;
        }
        assert!((p.z - (0.060 - 0.005)).abs() < 1e-6, "{}", p.z);
        // Safe zone: hold.
        let (a, mode) = s.apply(&Action::IDLE, false, &p, &ident(), true);
        assert_eq!((a.translation, mode), ([0.0; 3], SafetyMode::Hold));
        // Target visible again: the agent's action passes and τ is 0.
        let fwd = Action::translate([0.0, 0.0, 1.0]);
        let (a, mode) = s.apply(&fwd, true, &p, &ident(), false);
        assert_eq!((a, mode), (fwd, SafetyMode::Normal));
        assert_eq!(s.timer_s(), 0.0);
    }

    #[test]
    fn retraction_is_expressed_in_the_tip_frame() {
        let (mut s, p) = primed();
        // Camera looking along world +x: world −z is tip-frame +x... rotate about y by +90°.
        let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
        for _ in 0..49 {
            s.apply(&Action::IDLE, false, &p, &rot, false);
        }
        let (a, _) = s.apply(&Action::IDLE, false, &p, &rot, false);
        let world = rot * Vector3::new(a.translation[0], a.translation[1], a.translation[2]).cast();
        assert!((world - Vector3::new(0.0, 0.0, -0.05)).norm() < 1e-6);
    }

    #[test]
    fn a_bend_during_retraction_locks_translation() {
        let (mut s, p) = primed();
        for _ in 0..49 {
            s.apply(&Action::IDLE, false, &p, &ident(), false);
        }
        let (a, mode) = s.apply(&Action::bend(BEND_LEFT), false, &p, &ident(), false);
        assert_eq!(mode, SafetyMode::Retracting);
        assert_eq!((a.translation, a.bend), ([0.0; 3], BEND_LEFT));
    }

    #[test]
    fn frozen_steps_do_not_flood_the_history() {
        let (mut s, p) = primed();
        // The first lost step still records the (new) current position, then nothing more.
        s.apply(&Action::IDLE, false, &p, &ident(), false);
        let oldest = s.ordered(0);
        for _ in 0..40 {
            s.apply(&Action::IDLE, false, &p, &ident(), false);
        }
        assert_eq!(s.ordered(0), oldest);
    }

    #[test]
    fn freeze_modes_clamp_insertion_or_everything() {
        // Insertion: z clamped to <= 0, x and y pass; backward motion passes whole.
        let ins = FreezeMode::Insertion;
        assert_eq!(ins.apply([0.3, -0.2, 1.0]), [0.3, -0.2, 0.0]);
        assert_eq!(ins.apply([0.0, 0.5, -0.7]), [0.0, 0.5, -0.7]);
        assert_eq!(FreezeMode::All.apply([0.3, -0.2, -1.0]), [0.0; 3]);
        assert_eq!(SafetyConfig::default().freeze, FreezeMode::Insertion);
        // Serde names.
        let cfg: SafetyConfig = toml::from_str("freeze = \"all\"").unwrap();
        assert_eq!(cfg.freeze, FreezeMode::All);
        let cfg: SafetyConfig = toml::from_str("freeze = \"insertion\"").unwrap();
        assert_eq!(cfg.freeze, FreezeMode::Insertion);

        // In the override: a backing-off action passes while frozen under Insertion ...
        let (mut s, p) = primed();
        let back = Action::translate([0.2, 0.0, -1.0]);
        let (a, mode) = s.apply(&back, false, &p, &ident(), false);
        assert_eq!((a, mode), (back, SafetyMode::Frozen));
        // ... and is zeroed under All (the old behaviour).
        let mut s = SafetyOverride::new(
            SafetyConfig {
                freeze: FreezeMode::All,
                ..SafetyConfig::default()
            },
            &EndoscopeConfig::default(),
        );
        let (a, mode) = s.apply(&back, false, &p, &ident(), false);
        assert_eq!((a.translation, mode), ([0.0; 3], SafetyMode::Frozen));
    }

    #[test]
    fn hold_zeroes_translation_in_either_mode() {
        let (mut s, p) = primed();
        for _ in 0..49 {
            s.apply(&Action::IDLE, false, &p, &ident(), false);
        }
        let back = Action::translate([0.2, 0.0, -1.0]);
        let (a, mode) = s.apply(&back, false, &p, &ident(), true);
        assert_eq!((a.translation, mode), ([0.0; 3], SafetyMode::Hold));
    }

    #[test]
    fn disabled_passes_everything() {
        let cfg = SafetyConfig {
            enabled: false,
            ..SafetyConfig::default()
        };
        let mut s = SafetyOverride::new(cfg, &EndoscopeConfig::default());
        let fwd = Action::translate([0.0, 0.0, 1.0]);
        for _ in 0..100 {
            let (a, m) = s.apply(&fwd, false, &Point3::origin(), &ident(), false);
            assert_eq!((a, m), (fwd, SafetyMode::Normal));
        }
    }

    #[test]
    fn smoothing_averages_neighbours() {
        let cfg = SafetyConfig {
            history_len: 5,
            smoothing_window: 3,
            history_spacing_m: 0.0,
            ..SafetyConfig::default()
        };
        let mut s = SafetyOverride::new(cfg, &EndoscopeConfig::default());
        // Zig-zag in x: 0, 1, 0, 1, 0 mm.
        for (i, x) in [0.0, 1.0, 0.0, 1.0, 0.0].iter().enumerate() {
            let p = Point3::new(x * 1e-3, 0.0, i as f64 * 1e-3);
            s.apply(&Action::IDLE, true, &p, &ident(), false);
        }
        s.snapshot_path();
        let xs: Vec<f64> = s.path.iter().map(|p| p.x * 1e3).collect();
        let expect = [0.5, 1.0 / 3.0, 2.0 / 3.0, 1.0 / 3.0, 0.5];
        for (x, e) in xs.iter().zip(expect) {
            assert!((x - e).abs() < 1e-9, "{xs:?}");
        }
    }
}
