//! Scripted expert: drives through the same action space as the agent, with privileged ground
//! truth (the centreline ahead). Deterministic.
//!
//! Steering is pure pursuit on the shaft: the look-ahead point `g` on the centreline
//! `lookahead_m` ahead of the tip, seen from the base frame of the bending section, makes the
//! angle α with the shaft axis; the curvature that reaches it is `κ = 2 sin α / |g|`; a held bend
//! θ turns the shaft at `|θ| / L` per metre of advance (follow-the-leader, see `endoscope`), so
//! the wanted bend is `κ L` about the axis `ẑ × g⊥`. When a wire angle is more than
//! `bend_tolerance_rad` off, the expert bends that axis by one increment (mode exclusivity:
//! that step does not translate); otherwise it advances along the view and translates sideways
//! towards the centreline. If the target is lost (the safety override then freezes translation),
//! it bends to aim the camera at a farther centreline point instead.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::endoscope::{
    Action, BEND_BACKWARD, BEND_FORWARD, BEND_LEFT, BEND_NONE, BEND_RIGHT, Endoscope,
    EndoscopeConfig,
};
use crate::env::{Env, EnvError, Privileged, Step};
use crate::metrics::EpisodeMetrics;

/// Expert gains.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ExpertConfig {
    /// Look-ahead distance along the centreline, m.
    pub lookahead_m: f64,
    /// Look-ahead used to re-aim the camera when the target is lost, m.
    pub aim_lookahead_m: f64,
    /// A wire angle this far from the wanted one triggers a bend, rad. More than half the bend
    /// increment plus the tip sweep of one bend, so that the expert never dithers.
    pub bend_tolerance_rad: f64,
    /// Largest bend the expert asks for, rad.
    pub max_bend_rad: f64,
    /// Forward command (v_z).
    pub forward: f32,
    /// Lateral command per step length (1 mm) of offset from the centreline.
    pub centering_gain: f64,
    /// Largest lateral command.
    pub max_lateral: f32,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            lookahead_m: 0.02,
            aim_lookahead_m: 0.04,
            bend_tolerance_rad: 4f64.to_radians(),
            max_bend_rad: 60f64.to_radians(),
            forward: 1.0,
            centering_gain: 0.3,
            max_lateral: 0.5,
        }
    }
}

/// The scripted expert (stateless apart from its configuration).
#[derive(Clone, Debug, Default)]
pub struct Expert {
    cfg: ExpertConfig,
}

impl Expert {
    /// An expert with the given gains.
    pub fn new(cfg: ExpertConfig) -> Expert {
        Expert { cfg }
    }

    /// The action for the current state.
    pub fn act(&self, p: &Privileged<'_>) -> Action {
        let e = p.endoscope;
        let ecfg = p.endoscope_cfg;
        let wanted = if p.target_visible {
            self.pursuit_bend(p, e, ecfg)
        } else {
            self.aim_bend(p, e)
        };
        if let Some(code) = self.bend_towards(e, wanted) {
            return Action::bend(code);
        }
        // Advance, sliding sideways towards the centreline.
        let c = p.colon.sample_at(p.s_m).position;
        let off = e.camera_rotation().inverse() * (c - e.tip);
        let step = ecfg.step_length_m();
        let lat = |d: f64| {
            ((self.cfg.centering_gain * d / step) as f32)
                .clamp(-self.cfg.max_lateral, self.cfg.max_lateral)
        };
        Action {
            translation: [lat(off.x), lat(off.y), self.cfg.forward],
            bend: BEND_NONE,
        }
    }

    /// Wire angles of pure pursuit on the shaft.
    fn pursuit_bend(&self, p: &Privileged<'_>, e: &Endoscope, ecfg: &EndoscopeConfig) -> [f64; 2] {
        let g = p.colon.sample_at(p.s_m + self.cfg.lookahead_m).position;
        let gb = e.base_rot.inverse() * (g - e.tip);
        let kappa = pursuit_curvature(&gb);
        let theta = kappa * ecfg.bending_section_length_m;
        bend_vector(&gb, theta.min(self.cfg.max_bend_rad))
    }

    /// Wire angles that point the camera at a farther centreline point (target lost).
    fn aim_bend(&self, p: &Privileged<'_>, e: &Endoscope) -> [f64; 2] {
        let g: Point3<f64> = p.colon.sample_at(p.s_m + self.cfg.aim_lookahead_m).position;
        // Aim the camera: the bend that rotates the base's +z onto the direction of g.
        let gb = e.base_rot.inverse() * (g - e.tip);
        let alpha = gb.normalize().z.clamp(-1.0, 1.0).acos();
        bend_vector(&gb, alpha.min(self.cfg.max_bend_rad))
    }

    /// One bend increment towards `wanted`, on the axis furthest off, or `None`.
    fn bend_towards(&self, e: &Endoscope, wanted: [f64; 2]) -> Option<u8> {
        let err = [wanted[0] - e.theta_rad[0], wanted[1] - e.theta_rad[1]];
        let mut best: Option<(f64, u8)> = None;
        for (axis, &off) in err.iter().enumerate() {
            if e.resetting[axis] || off.abs() < self.cfg.bend_tolerance_rad {
                continue;
            }
            let code = match (axis, off > 0.0) {
                (0, true) => BEND_FORWARD,
                (0, false) => BEND_BACKWARD,
                (_, true) => BEND_RIGHT,
                (_, false) => BEND_LEFT,
            };
            if best.is_none_or(|(m, _)| off.abs() > m) {
                best = Some((off.abs(), code));
            }
        }
        best.map(|(_, c)| c)
    }
}

/// Runs one expert episode from `env.reset(seed)` to its end, calling `on_step` after each
/// step; returns the episode's metrics.
pub fn run_episode(
    env: &mut Env,
    expert: &Expert,
    seed: u64,
    mut on_step: impl FnMut(&Step),
) -> Result<EpisodeMetrics, EnvError> {
    env.reset(seed);
    loop {
        let action = expert.act(&env.privileged());
        let step = env.step(&action, false)?;
        on_step(step);
        if let Some(m) = step.episode {
            return Ok(m);
        }
    }
}

/// Pure-pursuit curvature towards `g` (base frame, tip at the origin, heading +z), 1/m.
pub fn pursuit_curvature(g: &Vector3<f64>) -> f64 {
    let d = g.norm();
    if d < 1e-9 {
        return 0.0;
    }
    let lateral = (g.x * g.x + g.y * g.y).sqrt();
    // sin α = lateral / d; κ = 2 sin α / d. Behind the tip, turn as hard as asked.
    2.0 * lateral / (d * d)
}

/// The bend vector [θx, θy] of magnitude `theta` that turns +z towards `g`'s lateral direction.
pub fn bend_vector(g: &Vector3<f64>, theta: f64) -> [f64; 2] {
    let lateral = (g.x * g.x + g.y * g.y).sqrt();
    if lateral < 1e-12 {
        return [0.0, 0.0];
    }
    let (ux, uy) = (g.x / lateral, g.y / lateral);
    // Axis ẑ × u = (-u_y, u_x, 0).
    [-uy * theta, ux * theta]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colon::Segment;
    use crate::env::{ColonSpec, EnvConfig};
    use crate::reward::Outcome;

    /// Runs the expert on a colon and checks it reaches the cecum safely and accurately.
    fn reaches_cecum(spec: ColonSpec) -> EpisodeMetrics {
        let mut env = Env::new(EnvConfig {
            colon: spec,
            ..EnvConfig::default()
        })
        .unwrap();
        let name = env.colon().name();
        let mut lost = 0;
        let m = run_episode(&mut env, &Expert::default(), 1, |s| {
            lost += u32::from(!s.info.target_visible);
        })
        .unwrap();
        let t = m.total;
        eprintln!(
            "{name}: {:?} in {} steps, ATE {:.2} mm (std {:.2}), S {:.3}, jerk {:.0} mm/s^3, \
             C {}, f(D) {}, lost {lost}",
            env.last_step().info.outcome,
            m.length_steps,
            t.ate_m * 1e3,
            t.ate_std_m * 1e3,
            t.security,
            t.jerk_m_per_s3 * 1e3,
            t.collisions,
            t.violations
        );
        assert_eq!(
            env.last_step().info.outcome,
            Outcome::ReachedCecum,
            "{name}"
        );
        assert!(m.success && m.progress > 0.95, "{name}");
        assert!(t.ate_m < 0.003, "{name}: ATE {} mm", t.ate_m * 1e3);
        assert!(t.security > 0.85, "{name}: S {}", t.security);
        // Every segment that starts before the goal zone was driven through. (A real colon's
        // cecum can lie inside the zone: GCA 00060's is 35 mm long as published.)
        let goal = env.colon().length_m() - env.config().reward.goal_zone_m;
        for seg in Segment::ALL {
            if env.colon().segment_range_m(seg).0 < goal {
                assert!(m.per_segment[seg.index()].steps > 0, "{name}: {seg}");
            }
        }
        m
    }

    #[test]
    fn expert_reaches_the_cecum_of_preset_1() {
        reaches_cecum(ColonSpec::Preset { id: 1 });
    }

    #[test]
    fn expert_reaches_the_cecum_of_preset_2() {
        reaches_cecum(ColonSpec::Preset { id: 2 });
    }

    #[test]
    fn expert_reaches_the_cecum_of_preset_3() {
        reaches_cecum(ColonSpec::Preset { id: 3 });
    }

    #[test]
    fn expert_reaches_the_cecum_of_every_bundled_real_colon() {
        for b in crate::colon::BUNDLED_COLONS {
            let m = reaches_cecum(ColonSpec::from_name(b.name).unwrap());
            assert!(
                m.total.security >= 0.9,
                "{}: S {}",
                b.name,
                m.total.security
            );
        }
    }

    #[test]
    fn expert_is_deterministic() {
        let cfg = EnvConfig::default();
        let run = || {
            let mut env = Env::new(cfg.clone()).unwrap();
            let mut actions = Vec::new();
            env.reset(5);
            for _ in 0..200 {
                let a = Expert::default().act(&env.privileged());
                actions.push(a);
                env.step(&a, false).unwrap();
            }
            actions
        };
        let a = run();
        assert_eq!(a, run());
        // It both bends and translates.
        assert!(a.iter().any(|x| x.is_bend()));
        assert!(a.iter().filter(|x| !x.is_bend()).count() > 150);
    }

    #[test]
    fn bend_vector_signs_match_the_bend_codes() {
        // Target to the right (+x): rotate about +y (θy > 0, "right").
        let b = bend_vector(&Vector3::new(1.0, 0.0, 1.0), 0.3);
        assert!(b[0].abs() < 1e-12 && (b[1] - 0.3).abs() < 1e-12);
        // Target up (-y): rotate about +x (θx > 0, "forward").
        let b = bend_vector(&Vector3::new(0.0, -1.0, 1.0), 0.3);
        assert!((b[0] - 0.3).abs() < 1e-12 && b[1].abs() < 1e-12);
        // Straight ahead: no bend.
        assert_eq!(bend_vector(&Vector3::new(0.0, 0.0, 1.0), 0.3), [0.0, 0.0]);
    }

    #[test]
    fn pursuit_curvature_on_a_circle() {
        // A point on the circle of radius R through the origin tangent to +z: (R(1-cos φ), 0, R sin φ).
        let r = 0.05;
        let phi: f64 = 0.4;
        let g = Vector3::new(r * (1.0 - phi.cos()), 0.0, r * phi.sin());
        assert!((pursuit_curvature(&g) - 1.0 / r).abs() < 1e-9);
        assert_eq!(pursuit_curvature(&Vector3::new(0.0, 0.0, 0.02)), 0.0);
    }
}
