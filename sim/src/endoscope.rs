//! Endoscope tip kinematics: the paper's hybrid action space (Action Space section).
//!
//! # Model
//! The state is the distal tip position `tip` (the camera centre, also the centre of the tip's
//! ball collider), the orientation of the end of the rigid shaft `base_rot` (the proximal end of
//! the bending section) and the two wire angles `theta_rad = [θx, θy]`.
//!
//! * The bending section is a constant-curvature arc of length `bending_section_length_m`. Its
//!   bend is the rotation vector `(θx, θy, 0)` in the base frame, so the camera orientation is
//!   `base_rot * exp((θx, θy, 0))`: "forward" (+θx) tilts the view towards image up (-Y),
//!   "right" (+θy) towards image right (+X). Bending sweeps the tip along the arc's chord
//!   (the base point stays where it is), which is how a bending section moves in a lumen.
//! * Translation `v ∈ [-1, 1]^3` is expressed in the camera (tip) frame; the tip moves by exactly
//!   `v · speed · dt` (1 mm at |v| = 1 with the defaults).
//! * Follow-the-leader: when the tip advances by `d` along its view axis, the shaft behind it
//!   follows the bent section, so the base turns about the bend axis by `|θ| · d / length`.
//!   Without this a straight shaft could never follow a 180° flexure with a ±90° bend; with it a
//!   held bend steers like a bicycle (turning radius `length / |θ|`). Lateral components do not
//!   turn the base.
//! * Bending: `bend` 0 forward (+θx), 1 backward (-θx), 2 left (-θy), 3 right (+θy), each ±5°;
//!   4 = no bend. The value 4 is our addition: the paper lists only the four bends, but with its
//!   mode-exclusive rule (translation locked while bending) some choice must leave the wires
//!   alone for the tip to translate at all.
//! * Mode exclusivity: a step with a bend (0-3) does not translate.
//! * Joint limit ±90° per axis: a bend that would leave the range is not applied; the axis instead
//!   starts the paper's progressive reset `θ(t+1) = θ(t) - sgn(θ(t)) · 5°` once per step (in
//!   every step, whatever the action) until it is straight again ("safe posture" = 0°). While an
//!   axis resets, bend actions on it are ignored.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Bend codes of [`Action::bend`].
pub const BEND_FORWARD: u8 = 0;
/// Bend backward (-θx, view towards image down).
pub const BEND_BACKWARD: u8 = 1;
/// Bend left (-θy, view towards image left).
pub const BEND_LEFT: u8 = 2;
/// Bend right (+θy, view towards image right).
pub const BEND_RIGHT: u8 = 3;
/// No bend: the only bend code that lets the tip translate (our addition to the paper).
pub const BEND_NONE: u8 = 4;
/// Number of bend codes.
pub const BEND_CHOICES: u8 = 5;

/// One action of the hybrid action space.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Action {
    /// Translation command in the tip (camera) frame, each component in [-1, 1]
    /// (x image right, y image down, z along the view).
    pub translation: [f32; 3],
    /// Bend code: 0 forward, 1 backward, 2 left, 3 right, 4 none.
    pub bend: u8,
}

/// An action that cannot be executed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActionError {
    /// A translation component is NaN or infinite.
    #[error("translation component {axis} is not finite ({value})")]
    NonFinite {
        /// Component index (0 x, 1 y, 2 z).
        axis: usize,
        /// The offending value.
        value: f32,
    },
    /// A translation component lies outside [-1, 1].
    #[error("translation component {axis} = {value} lies outside [-1, 1]")]
    OutOfRange {
        /// Component index (0 x, 1 y, 2 z).
        axis: usize,
        /// The offending value.
        value: f32,
    },
    /// The bend code is not one of 0..=4.
    #[error("bend code {0} is not one of 0 forward, 1 backward, 2 left, 3 right, 4 none")]
    BadBend(u8),
}

impl Action {
    /// Do nothing.
    pub const IDLE: Action = Action {
        translation: [0.0; 3],
        bend: BEND_NONE,
    };

    /// A pure translation.
    pub fn translate(v: [f32; 3]) -> Action {
        Action {
            translation: v,
            bend: BEND_NONE,
        }
    }

    /// A pure bend (the translation is locked anyway).
    pub fn bend(code: u8) -> Action {
        Action {
            translation: [0.0; 3],
            bend: code,
        }
    }

    /// Checks the ranges. Called by the env on every action it receives.
    pub fn validate(&self) -> Result<(), ActionError> {
        for (axis, &value) in self.translation.iter().enumerate() {
            if !value.is_finite() {
                return Err(ActionError::NonFinite { axis, value });
            }
            if !(-1.0..=1.0).contains(&value) {
                return Err(ActionError::OutOfRange { axis, value });
            }
        }
        if self.bend >= BEND_CHOICES {
            return Err(ActionError::BadBend(self.bend));
        }
        Ok(())
    }

    /// Whether this action bends (and therefore does not translate).
    pub fn is_bend(&self) -> bool {
        self.bend < BEND_NONE
    }
}

/// Kinematic constants of the endoscope.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct EndoscopeConfig {
    /// Translation speed at |v| = 1, m/s (paper: 10 mm/s).
    pub speed_m_per_s: f64,
    /// Control period, s (paper: 0.1 s).
    pub dt_s: f64,
    /// Bend increment per bend action, rad.
    pub bend_step_rad: f64,
    /// Joint limit per axis, rad.
    pub bend_limit_rad: f64,
    /// Progressive reset per step once a limit was hit, rad.
    pub bend_reset_rad: f64,
    /// Length of the bending section, m. Short, so that a bend sweeps the tip sideways by at most
    /// about 0.64 of this length (at 90°), little in a lumen of 25-70 mm, and so that the tightest
    /// follow-the-leader turning radius (this length / 90°) is below the tightest flexure.
    pub bending_section_length_m: f64,
}

impl Default for EndoscopeConfig {
    fn default() -> Self {
        EndoscopeConfig {
            speed_m_per_s: 0.010,
            dt_s: 0.1,
            bend_step_rad: 5f64.to_radians(),
            bend_limit_rad: 90f64.to_radians(),
            bend_reset_rad: 5f64.to_radians(),
            bending_section_length_m: 0.010,
        }
    }
}

impl EndoscopeConfig {
    /// Tip displacement at |v| = 1 in one step, m (1 mm with the defaults).
    pub fn step_length_m(&self) -> f64 {
        self.speed_m_per_s * self.dt_s
    }
}

/// Tolerance for comparing angles that were built from whole bend increments.
const ANGLE_EPS: f64 = 1e-9;

/// The endoscope state. Small and `Copy`: the physics tries candidate states freely.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Endoscope {
    /// Distal tip (camera centre), world frame, m.
    pub tip: Point3<f64>,
    /// Orientation of the shaft end (bending section base), world frame.
    pub base_rot: UnitQuaternion<f64>,
    /// Wire angles [θx forward(+)/backward(-), θy right(+)/left(-)], rad.
    pub theta_rad: [f64; 2],
    /// Per axis: a progressive reset is under way.
    pub resetting: [bool; 2],
}

impl Endoscope {
    /// A straight endoscope whose camera has the given pose.
    pub fn new(camera_pose: &Isometry3<f64>) -> Endoscope {
        Endoscope {
            tip: Point3::from(camera_pose.translation.vector),
            base_rot: camera_pose.rotation,
            theta_rad: [0.0; 2],
            resetting: [false; 2],
        }
    }

    /// Rotation of the bending section (base frame to camera frame).
    pub fn bend_rotation(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(Vector3::new(self.theta_rad[0], self.theta_rad[1], 0.0))
    }

    /// Camera orientation, world frame.
    pub fn camera_rotation(&self) -> UnitQuaternion<f64> {
        self.base_rot * self.bend_rotation()
    }

    /// Camera pose (looks along local +Z, image x = local +X, image y = local +Y).
    pub fn camera_pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.tip.coords), self.camera_rotation())
    }

    /// Viewing direction, world frame (unit).
    pub fn view_dir(&self) -> Vector3<f64> {
        self.camera_rotation() * Vector3::z()
    }

    /// Chord of the bending arc from base to tip, base frame, m.
    fn chord(theta: [f64; 2], length_m: f64) -> Vector3<f64> {
        let bend = Vector3::new(theta[0], theta[1], 0.0);
        let phi = bend.norm();
        let half = UnitQuaternion::from_scaled_axis(bend * 0.5);
        // Chord length of an arc of length L bent by phi: L * sin(phi/2) / (phi/2).
        let len = if phi < 1e-9 {
            length_m
        } else {
            length_m * (0.5 * phi).sin() / (0.5 * phi)
        };
        half * Vector3::z() * len
    }

    /// Base of the bending section, world frame, m.
    pub fn base_position(&self, cfg: &EndoscopeConfig) -> Point3<f64> {
        self.tip - self.base_rot * Self::chord(self.theta_rad, cfg.bending_section_length_m)
    }

    /// The bend change an action asks for, per axis (-1, 0, +1 increments), honouring resets.
    fn bend_request(&self, bend: u8) -> [i8; 2] {
        let mut req = [0i8; 2];
        match bend {
            BEND_FORWARD => req[0] = 1,
            BEND_BACKWARD => req[0] = -1,
            BEND_LEFT => req[1] = -1,
            BEND_RIGHT => req[1] = 1,
            _ => {}
        }
        req
    }

    /// The state after the wire part of `action`: bend increments, limits and resets.
    /// Translation is not applied here.
    pub fn after_bend(&self, action: &Action, cfg: &EndoscopeConfig) -> Endoscope {
        let req = self.bend_request(action.bend);
        let base = self.base_position(cfg);
        let mut next = *self;
        for (axis, &request) in req.iter().enumerate() {
            let theta = self.theta_rad[axis];
            if self.resetting[axis] {
                let mag = (theta.abs() - cfg.bend_reset_rad).max(0.0);
                next.theta_rad[axis] = mag.copysign(theta);
                if mag <= ANGLE_EPS {
                    next.theta_rad[axis] = 0.0;
                    next.resetting[axis] = false;
                }
            } else if request != 0 {
                let wanted = theta + f64::from(request) * cfg.bend_step_rad;
                if wanted.abs() > cfg.bend_limit_rad + ANGLE_EPS {
                    // Limit hit: reset progressively, starting with this step.
                    let mag = (theta.abs() - cfg.bend_reset_rad).max(0.0);
                    next.theta_rad[axis] = mag.copysign(theta);
                    next.resetting[axis] = mag > ANGLE_EPS;
                    if mag <= ANGLE_EPS {
                        next.theta_rad[axis] = 0.0;
                    }
                } else {
                    next.theta_rad[axis] = wanted;
                }
            }
        }
        if next.theta_rad != self.theta_rad {
            // The base stays put; the tip sweeps along the new chord.
            next.tip =
                base + next.base_rot * Self::chord(next.theta_rad, cfg.bending_section_length_m);
        }
        next
    }

    /// The state after translating by `fraction` (in [0, 1]) of the action's translation.
    /// Bending actions do not translate (mode exclusivity): this returns `self` for them.
    pub fn after_translation(
        &self,
        action: &Action,
        fraction: f64,
        cfg: &EndoscopeConfig,
    ) -> Endoscope {
        if action.is_bend() || fraction <= 0.0 {
            return *self;
        }
        let v = Vector3::new(
            f64::from(action.translation[0]),
            f64::from(action.translation[1]),
            f64::from(action.translation[2]),
        );
        let scale = cfg.step_length_m() * fraction;
        let mut next = *self;
        next.tip = self.tip + self.camera_rotation() * (v * scale);
        let bend = Vector3::new(self.theta_rad[0], self.theta_rad[1], 0.0);
        let advance_m = v.z * scale;
        if bend.norm() > ANGLE_EPS && advance_m != 0.0 {
            let turn = bend * (advance_m / cfg.bending_section_length_m);
            next.base_rot = self.base_rot * UnitQuaternion::from_scaled_axis(turn);
        }
        next
    }

    /// The full kinematic step of an action: translation (in the frame the action was chosen
    /// in), then the wire part (a bend, which excludes translation, or an automatic reset).
    pub fn step(&self, action: &Action, cfg: &EndoscopeConfig) -> Endoscope {
        self.after_translation(action, 1.0, cfg)
            .after_bend(action, cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deg(x: f64) -> f64 {
        x.to_radians()
    }

    fn straight() -> Endoscope {
        Endoscope::new(&Isometry3::identity())
    }

    #[test]
    fn validate_rejects_out_of_range_and_non_finite() {
        assert!(Action::translate([1.0, -1.0, 0.5]).validate().is_ok());
        assert_eq!(
            Action::translate([0.0, 1.5, 0.0]).validate(),
            Err(ActionError::OutOfRange {
                axis: 1,
                value: 1.5
            })
        );
        assert!(matches!(
            Action::translate([f32::NAN, 0.0, 0.0]).validate(),
            Err(ActionError::NonFinite { axis: 0, .. })
        ));
        assert!(matches!(
            Action::translate([0.0, 0.0, f32::INFINITY]).validate(),
            Err(ActionError::NonFinite { axis: 2, .. })
        ));
        assert_eq!(Action::bend(5).validate(), Err(ActionError::BadBend(5)));
        assert!(Action::bend(4).validate().is_ok());
    }

    #[test]
    fn unit_translation_moves_one_millimetre() {
        let cfg = EndoscopeConfig::default();
        let e = straight();
        for v in [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]] {
            let n = e.step(&Action::translate(v), &cfg);
            let d = n.tip - e.tip;
            assert!((d.norm() - 0.001).abs() < 1e-12, "{v:?}: {}", d.norm());
            let expected = Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])) * 0.001;
            assert!((d - expected).norm() < 1e-12);
        }
        // Diagonal (1,1,1): |v| = sqrt 3 -> sqrt(3) mm.
        let n = e.step(&Action::translate([1.0, 1.0, 1.0]), &cfg);
        assert!(((n.tip - e.tip).norm() - 0.001 * 3f64.sqrt()).abs() < 1e-12);
        // Half speed, half step.
        let n = e.step(&Action::translate([0.0, 0.0, 0.5]), &cfg);
        assert!(((n.tip - e.tip).norm() - 0.0005).abs() < 1e-12);
    }

    #[test]
    fn translation_is_in_the_camera_frame_and_exactly_one_mm_when_bent() {
        let cfg = EndoscopeConfig::default();
        let mut e = straight();
        for _ in 0..6 {
            e = e.step(&Action::bend(BEND_RIGHT), &cfg); // 30° right
        }
        let before = e.tip;
        let view = e.view_dir();
        assert!((view - Vector3::new(deg(30.0).sin(), 0.0, deg(30.0).cos())).norm() < 1e-12);
        let n = e.step(&Action::translate([0.0, 0.0, 1.0]), &cfg);
        assert!(((n.tip - before) - view * 0.001).norm() < 1e-12);
        // Follow-the-leader: the base turned right by 30° * 1 mm / 10 mm = 3°.
        let base_view = n.base_rot * Vector3::z();
        assert!((base_view.x.atan2(base_view.z) - deg(3.0)).abs() < 1e-9);
        // The bend itself is held.
        assert!((n.theta_rad[1] - deg(30.0)).abs() < 1e-12);
    }

    #[test]
    fn bend_codes_turn_the_view_the_documented_way() {
        let cfg = EndoscopeConfig::default();
        let e = straight();
        let up = e.step(&Action::bend(BEND_FORWARD), &cfg).view_dir();
        assert!(up.y < -0.08 && up.x.abs() < 1e-12, "{up:?}");
        let down = e.step(&Action::bend(BEND_BACKWARD), &cfg).view_dir();
        assert!(down.y > 0.08);
        let left = e.step(&Action::bend(BEND_LEFT), &cfg).view_dir();
        assert!(left.x < -0.08 && left.y.abs() < 1e-12);
        let right = e.step(&Action::bend(BEND_RIGHT), &cfg).view_dir();
        assert!(right.x > 0.08);
        // Each bend is 5° exactly.
        assert!((right.x.atan2(right.z) - deg(5.0)).abs() < 1e-12);
    }

    #[test]
    fn bending_locks_translation() {
        let cfg = EndoscopeConfig::default();
        let e = straight();
        let a = Action {
            translation: [0.0, 0.0, 1.0],
            bend: BEND_LEFT,
        };
        let n = e.step(&a, &cfg);
        assert!((n.theta_rad[1] + deg(5.0)).abs() < 1e-12);
        // The tip only swept along the bending arc: it did not advance 1 mm along the view.
        let sweep = Endoscope::chord(n.theta_rad, 0.01) - Endoscope::chord([0.0; 2], 0.01);
        assert!(((n.tip - e.tip) - sweep).norm() < 1e-12);
        assert!(
            (n.tip - e.tip).z < 0.0,
            "a bend never pushes the tip forward"
        );
        // No bend: translation happens.
        let n = e.step(
            &Action {
                translation: [0.0, 0.0, 1.0],
                bend: BEND_NONE,
            },
            &cfg,
        );
        assert!(((n.tip - e.tip).z - 0.001).abs() < 1e-12);
    }

    #[test]
    fn bend_sweep_follows_the_arc_chord() {
        let cfg = EndoscopeConfig::default();
        let mut e = straight();
        for _ in 0..18 {
            e = e.step(&Action::bend(BEND_RIGHT), &cfg);
        }
        // 90° over a 10 mm arc: the tip is at (L (1-cos)/phi, 0, L sin/phi) from the base.
        let phi = deg(90.0);
        let expect = Vector3::new(0.01 * (1.0 - phi.cos()) / phi, 0.0, 0.01 * phi.sin() / phi);
        let base = Point3::new(0.0, 0.0, -0.01);
        assert!(((e.tip - base) - expect).norm() < 1e-12, "{:?}", e.tip);
    }

    #[test]
    fn limit_then_progressive_reset() {
        let cfg = EndoscopeConfig::default();
        let mut e = straight();
        for i in 1..=18 {
            e = e.step(&Action::bend(BEND_FORWARD), &cfg);
            assert!((e.theta_rad[0] - deg(5.0 * i as f64)).abs() < 1e-9);
            assert!(!e.resetting[0]);
        }
        // The 19th would reach 95°: refused, the reset starts at once (85°).
        e = e.step(&Action::bend(BEND_FORWARD), &cfg);
        assert!((e.theta_rad[0] - deg(85.0)).abs() < 1e-9);
        assert!(e.resetting[0]);
        // It keeps going 5° per step whatever the action, bends on that axis ignored.
        let actions = [
            Action::bend(BEND_FORWARD),
            Action::IDLE,
            Action::bend(BEND_BACKWARD),
        ];
        let mut expected = 85.0;
        let mut steps = 0;
        while e.resetting[0] {
            e = e.step(&actions[steps % 3], &cfg);
            expected -= 5.0;
            steps += 1;
            assert!(
                (e.theta_rad[0] - deg(expected)).abs() < 1e-9,
                "step {steps}"
            );
        }
        assert_eq!(steps, 17);
        assert_eq!(e.theta_rad[0], 0.0);
        // The other axis was free all along and bends normally again on this one.
        e = e.step(&Action::bend(BEND_BACKWARD), &cfg);
        assert!((e.theta_rad[0] + deg(5.0)).abs() < 1e-9);
        // Negative side: the same with the sign flipped.
        let mut e = straight();
        for _ in 0..18 {
            e = e.step(&Action::bend(BEND_LEFT), &cfg);
        }
        assert!((e.theta_rad[1] + deg(90.0)).abs() < 1e-9);
        e = e.step(&Action::bend(BEND_LEFT), &cfg);
        assert!((e.theta_rad[1] + deg(85.0)).abs() < 1e-9 && e.resetting[1]);
    }

    #[test]
    fn reset_axis_leaves_the_other_axis_usable() {
        let cfg = EndoscopeConfig::default();
        let mut e = straight();
        for _ in 0..19 {
            e = e.step(&Action::bend(BEND_RIGHT), &cfg);
        }
        assert!(e.resetting[1]);
        e = e.step(&Action::bend(BEND_FORWARD), &cfg);
        assert!((e.theta_rad[0] - deg(5.0)).abs() < 1e-9);
        assert!((e.theta_rad[1] - deg(80.0)).abs() < 1e-9);
    }

    #[test]
    fn held_bend_drives_a_circle() {
        // Follow-the-leader: 18 steps of 1 mm at a 30° bend turn the base by 18 * 3° = 54°.
        let cfg = EndoscopeConfig::default();
        let mut e = straight();
        for _ in 0..6 {
            e = e.step(&Action::bend(BEND_FORWARD), &cfg);
        }
        for _ in 0..18 {
            e = e.step(&Action::translate([0.0, 0.0, 1.0]), &cfg);
        }
        let b = e.base_rot * Vector3::z();
        assert!(((-b.y).atan2(b.z) - deg(54.0)).abs() < 1e-9);
    }
}
