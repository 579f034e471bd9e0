//! Contacts between the endoscope tip and the colon wall (rapier3d 0.36).
//!
//! * The wall is one static triangle mesh from [`Colon::wall_mesh`] (triangles facing into the
//!   lumen). It is built once per colon ([`Wall`], an `Arc` inside) and shared by every env.
//! * The tip is a kinematic ball (radius 6 mm: a 12 mm endoscope) centred on the camera, with
//!   `ActiveCollisionTypes::KINEMATIC_FIXED` so that rapier reports kinematic-fixed contacts.
//!   After each move the ball is teleported (`set_position`) and only rapier's collision
//!   detection runs (`PhysicsWorld::detect_collisions`): the contacts then describe the current
//!   pose (after a full `step()` they would describe the previous one) and nothing is
//!   integrated. `length_unit` = 0.01 matches the metre-unit colon (the default made queries
//!   ~25x slower in our probes).
//! * Rapier's contact impulse on a kinematic body is always 0, so the force comes from a tissue
//!   model: a linear spring on the penetration depth, `F = k · penetration` with
//!   k = 250 N/m (0.25 N per mm of indentation; a chosen soft-tissue order of magnitude,
//!   configurable). Contact = a rapier manifold point with negative distance; the penetration
//!   is the deepest such point.
//! * Wall distance: near the wall (within `near_band_m` = 2 mm of the ball's surface) it is the
//!   exact distance to the mesh. Rapier's collision detection runs only when that distance is
//!   below the ball's radius (+0.1 mm): elsewhere it could only say "no contact". Farther
//!   away it is the colon's analytic distance to its radius profile (`Colon::wall_distance_m`),
//!   which agrees with the mesh to its chord sag (< 0.1 mm): a BVH point query from inside a
//!   tube cannot prune (every box around the lumen contains the point), and measured 45-80 us
//!   at a 20-50 mm range against ~2 us for the profile and ~1 us for the 8 mm mesh query.
//! * The tip may not pass through the wall: the env clamps each move so the penetration stays
//!   below `max_penetration_m` (4 mm, so the camera stays >= 2 mm inside the lumen and the force
//!   below 1 N). It finds the admissible fraction of a move by bisection on the mesh's point
//!   projection (`TriMesh::project_local_point_with_max_dist`), which is cheaper than a contact
//!   query.

use nalgebra::Point3;
use rapier3d::parry::query::PointQuery;
use rapier3d::parry::shape::TriMeshFlags;
use rapier3d::prelude::{
    ActiveCollisionTypes, ColliderBuilder, ColliderHandle, PhysicsWorld, RigidBodyBuilder,
    RigidBodyHandle, SharedShape,
};
use serde::{Deserialize, Serialize};

use crate::colon::Colon;

/// Contact and tissue constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Radius of the tip ball (the endoscope's distal end), m.
    pub tip_radius_m: f64,
    /// Tissue stiffness k of `F = k · penetration`, N/m.
    pub stiffness_n_per_m: f64,
    /// Largest penetration a move may cause, m; chosen so that the force stays ≤ 1 N with the
    /// default stiffness.
    pub max_penetration_m: f64,
    /// Wall distances beyond this are reported as this value, m.
    pub distance_range_m: f64,
    /// Within this of the ball's surface the wall distance comes from the mesh and rapier is asked
    /// for contacts; beyond it, from the colon's analytic profile, m.
    pub near_band_m: f64,
    /// Bisection steps when a move has to be cut.
    pub clamp_iterations: u32,
    /// A move cut short by the wall goes on with its component into the wall removed: the tip
    /// slides along the mucosa instead of stopping dead. Without it a deterministic policy that
    /// presses on the wall is at a fixed point (same frame, same action, no motion) for the rest of
    /// the episode.
    pub slide_along_wall: bool,
    /// rapier's `IntegrationParameters::length_unit`, for a colon in metres.
    pub length_unit: f32,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        PhysicsConfig {
            tip_radius_m: 0.006,
            stiffness_n_per_m: 250.0,
            max_penetration_m: 0.004,
            distance_range_m: 0.05,
            near_band_m: 0.002,
            clamp_iterations: 10,
            slide_along_wall: true,
            length_unit: 0.01,
        }
    }
}

/// Errors building the wall.
#[derive(Debug, thiserror::Error)]
pub enum PhysicsError {
    /// The wall mesh was rejected by rapier/parry.
    #[error("wall mesh rejected: {0}")]
    BadMesh(String),
    /// The wall mesh has no triangle.
    #[error("wall mesh is empty")]
    EmptyMesh,
}

/// The static wall: a triangle mesh shared by all envs of a colon (cheap to clone).
#[derive(Clone)]
pub struct Wall {
    shape: SharedShape,
    triangles: usize,
}

impl std::fmt::Debug for Wall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Wall")
            .field("triangles", &self.triangles)
            .finish()
    }
}

impl Wall {
    /// The wall of a colon.
    pub fn from_colon(colon: &Colon) -> Result<Wall, PhysicsError> {
        let (v, t) = colon.wall_mesh();
        Wall::from_triangles(v, t)
    }

    /// A wall from raw triangles (metres, facing into the lumen).
    pub fn from_triangles(
        vertices: Vec<[f32; 3]>,
        triangles: Vec<[u32; 3]>,
    ) -> Result<Wall, PhysicsError> {
        if triangles.is_empty() {
            return Err(PhysicsError::EmptyMesh);
        }
        let n = triangles.len();
        let verts = vertices
            .into_iter()
            .map(|v| rapier3d::math::Vector::new(v[0], v[1], v[2]))
            .collect();
        // FIX_INTERNAL_EDGES keeps contact normals clean across the tube's triangle edges.
        let shape =
            SharedShape::trimesh_with_flags(verts, triangles, TriMeshFlags::FIX_INTERNAL_EDGES)
                .map_err(|e| PhysicsError::BadMesh(format!("{e:?}")))?;
        Ok(Wall {
            shape,
            triangles: n,
        })
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles
    }

    /// Unsigned distance from `p` to the nearest wall triangle, m, saturated at `max_m`.
    pub fn distance_m(&self, p: &Point3<f64>, max_m: f64) -> f64 {
        let Some(mesh) = self.shape.as_trimesh() else {
            return max_m;
        };
        let q = rapier3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32);
        match mesh.project_local_point_with_max_dist(q, false, max_m as f32) {
            Some(proj) => f64::from((proj.point - q).length()).min(max_m),
            None => max_m,
        }
    }
}

/// Contact state of the tip at its current pose.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Contact {
    /// Distance from the tip centre (camera) to the wall, m (saturated at the query range).
    pub wall_distance_m: f64,
    /// Gap between the tip surface and the wall, m (negative while indenting the tissue).
    pub clearance_m: f64,
    /// Deepest penetration reported by rapier's contact manifold, m (0 without contact).
    pub penetration_m: f64,
    /// Tissue reaction `k · penetration`, N.
    pub force_n: f64,
    /// The ball touches the wall (rapier contact with negative distance).
    pub in_contact: bool,
    /// Contact onset: no contact at the previous placement, contact now (a collision).
    pub onset: bool,
}

/// Rapier is asked for contacts when the mesh is closer than the tip radius plus this, m.
const RAPIER_MARGIN_M: f64 = 1e-4;

/// One env's rapier world: the shared wall and the kinematic tip.
pub struct Physics {
    cfg: PhysicsConfig,
    wall: Wall,
    world: PhysicsWorld,
    tip_body: RigidBodyHandle,
    tip_collider: ColliderHandle,
    wall_collider: ColliderHandle,
    in_contact: bool,
}

impl std::fmt::Debug for Physics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Physics")
            .field("wall", &self.wall)
            .field("in_contact", &self.in_contact)
            .finish()
    }
}

impl Physics {
    /// A world with the wall and the tip at the origin; steps once (before its first step
    /// rapier's queries see nothing).
    pub fn new(wall: Wall, cfg: PhysicsConfig) -> Physics {
        let mut world = PhysicsWorld::new();
        world.gravity = rapier3d::math::Vector::ZERO;
        world.integration_parameters.length_unit = cfg.length_unit;
        let wall_collider = world
            .colliders
            .insert(ColliderBuilder::new(wall.shape.clone()).build());
        let tip = ColliderBuilder::ball(cfg.tip_radius_m as f32)
            .active_collision_types(
                ActiveCollisionTypes::default() | ActiveCollisionTypes::KINEMATIC_FIXED,
            )
            .build();
        let (tip_body, tip_collider) =
            world.insert(RigidBodyBuilder::kinematic_position_based().build(), tip);
        world.step();
        Physics {
            cfg,
            wall,
            world,
            tip_body,
            tip_collider,
            wall_collider,
            in_contact: false,
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &PhysicsConfig {
        &self.cfg
    }

    /// The wall.
    pub fn wall(&self) -> &Wall {
        &self.wall
    }

    /// Distance from `p` to the wall (saturated at the configured range), m.
    pub fn wall_distance_m(&self, p: &Point3<f64>) -> f64 {
        self.wall.distance_m(p, self.cfg.distance_range_m)
    }

    /// Penetration the tip ball centred at `p` would have, m (0 when clear).
    pub fn penetration_m(&self, p: &Point3<f64>) -> f64 {
        let r = self.cfg.tip_radius_m;
        (r - self.wall.distance_m(p, r)).max(0.0)
    }

    /// Places the tip at `p` (new episode): no onset is reported for a contact found here.
    ///
    /// The rapier world is rebuilt (the wall shape is shared, so this is cheap): its contact
    /// caches then cannot carry one episode's history into the next, and an episode depends
    /// only on its seed and actions.
    pub fn reset(&mut self, p: &Point3<f64>, far_distance_m: impl FnOnce() -> f64) -> Contact {
        *self = Physics::new(self.wall.clone(), self.cfg.clone());
        let mut c = self.place(p, far_distance_m);
        c.onset = false;
        c
    }

    /// Moves the tip to `p`, runs rapier's collision detection and reads the contact.
    ///
    /// `far_distance_m` gives the wall distance when the mesh has no triangle within the near
    /// band (the colon's analytic distance, see the module docs); it is called only then.
    pub fn place(&mut self, p: &Point3<f64>, far_distance_m: impl FnOnce() -> f64) -> Contact {
        let near_m = self.cfg.tip_radius_m + self.cfg.near_band_m;
        let mesh_m = self.wall.distance_m(p, near_m);
        let wall_distance_m = if mesh_m < near_m {
            mesh_m
        } else {
            far_distance_m().clamp(near_m, self.cfg.distance_range_m.max(near_m))
        };
        let mut deepest = 0.0f32;
        let mut touching = false;
        // Rapier can only find a contact (negative distance) where the mesh is closer than the
        // ball's radius; it is asked only there (plus a margin for its f32 arithmetic). Its
        // bookkeeping allocates a few small buffers per call, so this also keeps the free-lumen
        // steps allocation-free.
        if mesh_m < self.cfg.tip_radius_m + RAPIER_MARGIN_M {
            if let Some(body) = self.world.bodies.get_mut(self.tip_body) {
                let pose = rapier3d::math::Pose::from_translation(rapier3d::math::Vector::new(
                    p.x as f32, p.y as f32, p.z as f32,
                ));
                body.set_position(pose, true);
            }
            self.world.detect_collisions(&(), &());
            if let Some(pair) = self
                .world
                .narrow_phase
                .contact_pair(self.tip_collider, self.wall_collider)
            {
                for manifold in pair.manifolds() {
                    for point in &manifold.points {
                        if point.dist < 0.0 {
                            touching = true;
                            deepest = deepest.max(-point.dist);
                        }
                    }
                }
            }
        }
        let penetration_m = f64::from(deepest);
        let onset = touching && !self.in_contact;
        self.in_contact = touching;
        Contact {
            wall_distance_m,
            clearance_m: wall_distance_m - self.cfg.tip_radius_m,
            penetration_m,
            force_n: self.cfg.stiffness_n_per_m * penetration_m,
            in_contact: touching,
            onset,
        }
    }
}

/// Largest fraction `f` in [0, 1] with `feasible(f)`, by bisection (assumes feasibility is
/// monotone along the move and `feasible(0)`); `feasible(1)` is tried first.
pub fn largest_feasible_fraction(iterations: u32, mut feasible: impl FnMut(f64) -> bool) -> f64 {
    if feasible(1.0) {
        return 1.0;
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..iterations {
        let mid = 0.5 * (lo + hi);
        if feasible(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A straight tube along +z of radius `r`, `sides` sides, rings every 2 mm, facing inward.
    pub(crate) fn tube(r: f64, length: f64, sides: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let rings = (length / 0.002).round() as usize + 1;
        let mut v = Vec::new();
        for i in 0..rings {
            for j in 0..sides {
                let a = std::f64::consts::TAU * j as f64 / sides as f64;
                v.push([
                    (r * a.cos()) as f32,
                    (r * a.sin()) as f32,
                    (i as f64 * 0.002) as f32,
                ]);
            }
        }
        let mut t = Vec::new();
        let id = |i: usize, j: usize| (i * sides + j % sides) as u32;
        for i in 0..rings - 1 {
            for j in 0..sides {
                // (i,j), (i+1,j), (i,j+1): normal (+z) x (+tangent) points to the axis.
                t.push([id(i, j), id(i + 1, j), id(i, j + 1)]);
                t.push([id(i, j + 1), id(i + 1, j), id(i + 1, j + 1)]);
            }
        }
        (v, t)
    }

    fn far() -> f64 {
        f64::INFINITY
    }

    fn world(r: f64) -> Physics {
        let (v, t) = tube(r, 0.2, 96);
        Physics::new(
            Wall::from_triangles(v, t).unwrap(),
            PhysicsConfig::default(),
        )
    }

    #[test]
    fn empty_mesh_is_an_error() {
        assert!(matches!(
            Wall::from_triangles(vec![], vec![]),
            Err(PhysicsError::EmptyMesh)
        ));
    }

    #[test]
    fn clear_inside_the_tube() {
        let mut ph = world(0.015);
        let c = ph.reset(&Point3::new(0.0, 0.0, 0.1), || 0.015);
        assert!(!c.in_contact && !c.onset);
        // 96-gon inscribed in r = 15 mm: the wall is between r cos(pi/96) and r from the axis.
        assert!(c.wall_distance_m > 0.015 * (std::f64::consts::PI / 96.0).cos() - 1e-6);
        assert!(c.wall_distance_m <= 0.015 + 1e-6);
        assert!((c.clearance_m - (c.wall_distance_m - 0.006)).abs() < 1e-12);
        assert_eq!(c.force_n, 0.0);
    }

    #[test]
    fn contact_onset_penetration_and_spring_force() {
        let mut ph = world(0.015);
        ph.reset(&Point3::new(0.0, 0.0, 0.1), || 0.015);
        // Off axis by 7 mm towards a vertex (angle 0): wall 8 mm away, still clear.
        let c = ph.place(&Point3::new(0.007, 0.0, 0.1), far);
        assert!(!c.in_contact);
        // 11 mm off axis: wall at 4 mm -> 2 mm penetration, F = 250 * 0.002 = 0.5 N.
        let c = ph.place(&Point3::new(0.011, 0.0, 0.1), far);
        assert!(c.in_contact && c.onset, "{c:?}");
        assert!((c.penetration_m - 0.002).abs() < 2e-5, "{c:?}");
        assert!((c.force_n - 0.5).abs() < 0.005);
        assert!((c.clearance_m + 0.002).abs() < 2e-5);
        // The projection agrees with rapier's manifold.
        assert!((ph.penetration_m(&Point3::new(0.011, 0.0, 0.1)) - c.penetration_m).abs() < 2e-5);
        // Still touching: no new onset.
        let c = ph.place(&Point3::new(0.0105, 0.0, 0.1), far);
        assert!(c.in_contact && !c.onset);
        // Leave, come back: a second onset.
        assert!(!ph.place(&Point3::new(0.0, 0.0, 0.1), far).in_contact);
        assert!(ph.place(&Point3::new(0.0, -0.0105, 0.1), far).onset);
    }

    #[test]
    fn far_distances_come_from_the_profile_near_ones_from_the_mesh() {
        let mut ph = world(0.015);
        // Centre: 15 mm to the wall, beyond the 8 mm band: the provider answers.
        let c = ph.reset(&Point3::new(0.0, 0.0, 0.1), || 0.0149);
        assert_eq!(c.wall_distance_m, 0.0149);
        // Saturation at the range, and never below the band when the mesh says "far".
        let c = ph.place(&Point3::new(0.0, 0.0, 0.1), || 1.0);
        assert_eq!(c.wall_distance_m, 0.05);
        let c = ph.place(&Point3::new(0.0, 0.0, 0.1), || 0.0);
        assert_eq!(c.wall_distance_m, 0.008);
        // 8.5 mm off axis towards a vertex: 6.5 mm from the wall, inside the band: mesh, and the
        // provider is not called.
        let c = ph.place(&Point3::new(0.0085, 0.0, 0.1), || panic!("not needed"));
        assert!((c.wall_distance_m - 0.0065).abs() < 1e-5, "{c:?}");
        assert!((c.clearance_m - 0.0005).abs() < 1e-5);
    }

    #[test]
    fn bisection_finds_the_boundary() {
        let f = largest_feasible_fraction(20, |f| f <= 0.3);
        assert!((f - 0.3).abs() < 1e-5 && f <= 0.3);
        assert_eq!(largest_feasible_fraction(20, |_| true), 1.0);
        assert_eq!(largest_feasible_fraction(20, |f| f == 0.0), 0.0);
    }
}
