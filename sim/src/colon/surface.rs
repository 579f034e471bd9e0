//! Published surfaces as they come: one general repair for open ends, several pieces, boundary
//! loops, duplicate vertices and degenerate or repeated triangles, and the spatial queries the
//! insufflation needs (distance to the wall, inside or outside).
//!
//! Anatomy surfaces are segmentation output, not CAD: the GCA models publish the large intestine
//! as ten open pieces that share their boundary loops vertex for vertex, the HuBMAP model as 18
//! open per-part tubes, and a few edges are shared by three triangles where a piece folds onto
//! itself. None of that stops a surface from bounding a lumen, so none of it is an error here;
//! it is counted in a [`SurfaceReport`]. What does stop it (no triangles left, coordinates that
//! are not numbers, indices out of range) is refused by the parsers and by [`repair`].

use std::collections::{HashMap, HashSet};

use nalgebra::{Point3, Vector3};
use rapier3d::parry::query::{PointQuery, Ray, RayCast};
use rapier3d::parry::shape::TriMesh;
use serde::{Deserialize, Serialize};

use super::ColonError;
use super::mesh_io::SurfaceMesh;

/// Vertices closer than this are one vertex, m (1 µm: far below CT resolution, far above the
/// rounding of coordinates written with six digits).
pub const WELD_TOLERANCE_M: f64 = 1e-6;

/// What the repair found and did.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SurfaceReport {
    /// Pieces joined (files or parts).
    pub pieces: usize,
    /// Vertices and triangles as read.
    pub input_vertices: usize,
    pub input_triangles: usize,
    /// Vertices merged into another within [`WELD_TOLERANCE_M`].
    pub welded_vertices: usize,
    /// Triangles dropped: a repeated corner (after welding) or no area.
    pub degenerate_triangles: usize,
    /// Triangles dropped because the same three corners already formed one.
    pub duplicate_triangles: usize,
    /// Vertices and triangles kept.
    pub vertices: usize,
    pub triangles: usize,
    /// Edges with one triangle (open ends, holes).
    pub boundary_edges: usize,
    /// Closed chains of boundary edges.
    pub boundary_loops: usize,
    /// Edges with more than two triangles.
    pub non_manifold_edges: usize,
    /// Connected pieces after welding.
    pub components: usize,
}

/// Concatenates pieces into one mesh (indices shifted); welding happens in [`repair`].
pub fn join(pieces: &[SurfaceMesh]) -> SurfaceMesh {
    let mut out = SurfaceMesh::default();
    for p in pieces {
        let base = out.vertices.len() as u32;
        out.vertices.extend_from_slice(&p.vertices);
        out.triangles.extend(
            p.triangles
                .iter()
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
    }
    out
}

/// Welds duplicate vertices, drops degenerate and repeated triangles and unused vertices, and
/// measures the topology. Errors only when nothing usable is left.
pub fn repair(
    mesh: &SurfaceMesh,
    pieces: usize,
    source: &std::path::Path,
) -> Result<(SurfaceMesh, SurfaceReport), ColonError> {
    let mut report = SurfaceReport {
        pieces,
        input_vertices: mesh.vertices.len(),
        input_triangles: mesh.triangles.len(),
        ..SurfaceReport::default()
    };
    // Weld on a grid of the tolerance: a vertex joins an earlier one in its cell or a
    // neighbouring cell within the tolerance.
    let key = |v: &[f64; 3]| {
        [
            (v[0] / WELD_TOLERANCE_M).floor() as i64,
            (v[1] / WELD_TOLERANCE_M).floor() as i64,
            (v[2] / WELD_TOLERANCE_M).floor() as i64,
        ]
    };
    let mut cells: HashMap<[i64; 3], Vec<u32>> = HashMap::with_capacity(mesh.vertices.len());
    let mut remap = Vec::with_capacity(mesh.vertices.len());
    let mut kept: Vec<[f64; 3]> = Vec::with_capacity(mesh.vertices.len());
    for v in &mesh.vertices {
        if !v.iter().all(|c| c.is_finite()) {
            return Err(ColonError::NonFinite {
                path: source.to_path_buf(),
                what: "vertex coordinates",
            });
        }
        let k = key(v);
        let mut found = None;
        'search: for cell in neighbour_cells(k) {
            if let Some(list) = cells.get(&cell) {
                for &i in list {
                    let w = kept[i as usize];
                    let d2 = (w[0] - v[0]).powi(2) + (w[1] - v[1]).powi(2) + (w[2] - v[2]).powi(2);
                    if d2 <= WELD_TOLERANCE_M * WELD_TOLERANCE_M {
                        found = Some(i);
                        break 'search;
                    }
                }
            }
        }
        let id = match found {
            Some(i) => {
                report.welded_vertices += 1;
                i
            }
            None => {
                let i = kept.len() as u32;
                kept.push(*v);
                cells.entry(k).or_default().push(i);
                i
            }
        };
        remap.push(id);
    }
    let mut seen: HashSet<[u32; 3]> = HashSet::with_capacity(mesh.triangles.len());
    let mut tris = Vec::with_capacity(mesh.triangles.len());
    for t in &mesh.triangles {
        let mut c = [0u32; 3];
        for (k, &i) in t.iter().enumerate() {
            c[k] = *remap
                .get(i as usize)
                .ok_or_else(|| ColonError::IndexOutOfRange {
                    path: source.to_path_buf(),
                    what: "vertex",
                    index: i64::from(i),
                    count: mesh.vertices.len(),
                })?;
        }
        let p = c.map(|i| Vector3::from(kept[i as usize]));
        let area2 = (p[1] - p[0]).cross(&(p[2] - p[0])).norm();
        if c[0] == c[1] || c[1] == c[2] || c[0] == c[2] || area2 <= 1e-18 {
            report.degenerate_triangles += 1;
            continue;
        }
        let mut sorted = c;
        sorted.sort_unstable();
        if !seen.insert(sorted) {
            report.duplicate_triangles += 1;
            continue;
        }
        tris.push(c);
    }
    if tris.is_empty() {
        return Err(ColonError::EmptyMesh {
            path: source.to_path_buf(),
            vertices: kept.len(),
            triangles: 0,
        });
    }
    // Drop vertices no triangle uses (the queries and the report count real surface only).
    let mut used = vec![u32::MAX; kept.len()];
    let mut vertices = Vec::new();
    for t in tris.iter_mut() {
        for i in t.iter_mut() {
            if used[*i as usize] == u32::MAX {
                used[*i as usize] = vertices.len() as u32;
                vertices.push(kept[*i as usize]);
            }
            *i = used[*i as usize];
        }
    }
    let out = SurfaceMesh {
        vertices,
        triangles: tris,
    };
    let topo = topology(&out);
    report.vertices = out.vertices.len();
    report.triangles = out.triangles.len();
    report.boundary_edges = topo.boundary_edges;
    report.boundary_loops = topo.boundary_loops;
    report.non_manifold_edges = topo.non_manifold_edges;
    report.components = topo.components;
    Ok((out, report))
}

struct Topology {
    boundary_edges: usize,
    boundary_loops: usize,
    non_manifold_edges: usize,
    components: usize,
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let g = parent[parent[i as usize] as usize];
        parent[i as usize] = g;
        i = g;
    }
    i
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        parent[ra.max(rb) as usize] = ra.min(rb);
    }
}

fn topology(mesh: &SurfaceMesh) -> Topology {
    let mut edges: HashMap<(u32, u32), u32> = HashMap::with_capacity(mesh.triangles.len() * 2);
    let n = mesh.vertices.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            union(&mut parent, a, b);
        }
    }
    let mut boundary_edges = 0;
    let mut non_manifold_edges = 0;
    let mut bparent: Vec<u32> = (0..n as u32).collect();
    let mut on_boundary = vec![false; n];
    for (&(a, b), &c) in &edges {
        match c {
            1 => {
                boundary_edges += 1;
                union(&mut bparent, a, b);
                on_boundary[a as usize] = true;
                on_boundary[b as usize] = true;
            }
            2 => {}
            _ => non_manifold_edges += 1,
        }
    }
    let mut loops = HashSet::new();
    let mut comps = HashSet::new();
    for v in 0..n as u32 {
        comps.insert(find(&mut parent, v));
        if on_boundary[v as usize] {
            loops.insert(find(&mut bparent, v));
        }
    }
    Topology {
        boundary_edges,
        boundary_loops: loops.len(),
        non_manifold_edges,
        components: comps.len(),
    }
}

/// Ray and distance queries on a surface (a BVH over its triangles).
pub struct SurfaceIndex {
    mesh: TriMesh,
}

/// Directions of the enclosure test: this many rays perpendicular to the local axis.
const INSIDE_RAYS: usize = 8;

impl SurfaceIndex {
    pub fn new(mesh: &SurfaceMesh) -> Result<SurfaceIndex, ColonError> {
        let verts = mesh
            .vertices
            .iter()
            .map(|v| rapier3d::math::Vector::new(v[0] as f32, v[1] as f32, v[2] as f32))
            .collect();
        let mesh = TriMesh::new(verts, mesh.triangles.clone())
            .map_err(|e| ColonError::Config(format!("surface rejected by the BVH: {e:?}")))?;
        Ok(SurfaceIndex { mesh })
    }

    /// Distance from `p` to the nearest point of the surface, m.
    pub fn distance_m(&self, p: &Point3<f64>) -> f64 {
        let q = rapier3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32);
        let proj = self.mesh.project_local_point(q, false);
        f64::from((proj.point - q).length())
    }

    /// Number of times the ray from `p` along `dir` crosses the surface within `max_m`.
    pub fn crossings(&self, p: &Point3<f64>, dir: &Vector3<f64>, max_m: f64) -> usize {
        self.hits(p, dir, max_m).len()
    }

    /// Distances along the ray from `p` along `dir` at which it crosses the surface.
    pub fn hits(&self, p: &Point3<f64>, dir: &Vector3<f64>, max_m: f64) -> Vec<f64> {
        let mut out = Vec::new();
        let mut travelled = 0.0f32;
        let d = rapier3d::math::Vector::new(dir.x as f32, dir.y as f32, dir.z as f32);
        let mut origin = rapier3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32);
        let mut left = max_m as f32;
        let mut n = 0;
        // Step past each hit by a hair so the next cast finds the next wall.
        while n < 64 {
            let ray = Ray::new(origin, d);
            match self.mesh.cast_local_ray(&ray, left, false) {
                Some(t) => {
                    n += 1;
                    out.push(f64::from(travelled + t));
                    let step = t + 1e-5;
                    travelled += step;
                    origin += d * step;
                    left -= step;
                    if left <= 0.0 {
                        break;
                    }
                }
                None => break,
            }
        }
        out
    }

    /// Whether `p` is enclosed by the surface: at least 7 of 8 rays in the plane
    /// perpendicular to `axis` (the local mid-line direction) meet the surface within
    /// `reach_m`. Not a parity test: published walls can be double (the HuBMAP model has an
    /// inner and an outer wall 2-6 mm apart) and pieces can overlap, which both break parity;
    /// a point outside the colon sees open space in most directions. One ray may leave through
    /// an opening; rays along the axis are not used because they leave through the tube's ends.
    pub fn enclosed(&self, p: &Point3<f64>, axis: &Vector3<f64>, reach_m: f64) -> bool {
        let t = axis.normalize();
        let u = super::build::any_perpendicular(&t);
        let w = t.cross(&u);
        let q = rapier3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32);
        let hit = (0..INSIDE_RAYS)
            .filter(|k| {
                let th = std::f64::consts::TAU * (*k as f64 + 0.5) / INSIDE_RAYS as f64;
                let d = u * th.cos() + w * th.sin();
                let ray = Ray::new(
                    q,
                    rapier3d::math::Vector::new(d.x as f32, d.y as f32, d.z as f32),
                );
                self.mesh
                    .cast_local_ray(&ray, reach_m as f32, false)
                    .is_some()
            })
            .count();
        hit + 1 >= INSIDE_RAYS
    }
}

/// The 27 weld-grid cells around `k`, `k` itself included. Saturating: a coordinate beyond
/// i64::MAX tolerances has its cell at the saturated key, and `k + 1` overflowed there (found by
/// fuzzing: a panic with overflow checks, a wrap to the far end of the grid without).
fn neighbour_cells(k: [i64; 3]) -> impl Iterator<Item = [i64; 3]> {
    (-1..=1i64).flat_map(move |dx| {
        (-1..=1i64).flat_map(move |dy| {
            (-1..=1i64).map(move |dz| {
                [
                    k[0].saturating_add(dx),
                    k[1].saturating_add(dy),
                    k[2].saturating_add(dz),
                ]
            })
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbour_cells_at_the_grid_edge_stay_there() {
        let cells: Vec<[i64; 3]> = neighbour_cells([i64::MAX, i64::MIN, 0]).collect();
        assert_eq!(cells.len(), 27);
        for c in &cells {
            assert!(c[0] >= i64::MAX - 1, "{c:?} wrapped");
            assert!(c[1] <= i64::MIN + 1, "{c:?} wrapped");
            assert!((-1..=1).contains(&c[2]));
        }
        // Inside the grid: exactly the 27 distinct neighbours.
        let inner: std::collections::HashSet<[i64; 3]> = neighbour_cells([5, -7, 0]).collect();
        assert_eq!(inner.len(), 27);
        assert!(inner.contains(&[4, -8, -1]) && inner.contains(&[6, -6, 1]));
    }

    fn quad_tube(rings: usize, sides: usize, r: f64, len: f64, z0: f64) -> SurfaceMesh {
        let mut m = SurfaceMesh::default();
        for i in 0..rings {
            let z = z0 + len * i as f64 / (rings - 1) as f64;
            for k in 0..sides {
                let th = std::f64::consts::TAU * k as f64 / sides as f64;
                m.vertices.push([r * th.cos(), r * th.sin(), z]);
            }
        }
        for i in 0..rings - 1 {
            for k in 0..sides {
                let a = (i * sides + k) as u32;
                let b = (i * sides + (k + 1) % sides) as u32;
                let s = sides as u32;
                m.triangles.push([a, b, a + s]);
                m.triangles.push([b, b + s, a + s]);
            }
        }
        m
    }

    #[test]
    fn two_pieces_sharing_a_ring_weld_into_one_open_tube() {
        // Two open tubes meeting at z = 0.1: the shared ring is written twice, as GCA pieces are.
        let a = quad_tube(6, 12, 0.015, 0.1, 0.0);
        let b = quad_tube(6, 12, 0.015, 0.1, 0.1);
        let mut joined = join(&[a, b]);
        // Add a degenerate triangle and a repeated one: both dropped, counted.
        joined.triangles.push([0, 0, 1]);
        joined.triangles.push(joined.triangles[0]);
        let (m, r) = repair(&joined, 2, std::path::Path::new("t")).unwrap();
        assert_eq!(r.welded_vertices, 12);
        assert_eq!(r.degenerate_triangles, 1);
        assert_eq!(r.duplicate_triangles, 1);
        assert_eq!(r.vertices, 11 * 12);
        assert_eq!(r.triangles, 2 * 10 * 12);
        assert_eq!(
            (r.components, r.boundary_loops, r.boundary_edges),
            (1, 2, 24)
        );
        assert_eq!(r.non_manifold_edges, 0);
        assert_eq!(m.triangles.len(), r.triangles);
    }

    #[test]
    fn inside_and_distance_of_an_open_tube() {
        let (m, _) = repair(
            &quad_tube(41, 32, 0.015, 0.2, 0.0),
            1,
            std::path::Path::new("t"),
        )
        .unwrap();
        let idx = SurfaceIndex::new(&m).unwrap();
        let z = Vector3::z();
        assert!(idx.enclosed(&Point3::new(0.0, 0.0, 0.1), &z, 0.06));
        assert!(idx.enclosed(&Point3::new(0.01, 0.0, 0.01), &z, 0.06));
        assert!(!idx.enclosed(&Point3::new(0.03, 0.0, 0.1), &z, 0.06));
        assert!(!idx.enclosed(&Point3::new(0.0, 0.0, 0.3), &z, 0.06));
        // Too far to reach the wall: not enclosed.
        assert!(!idx.enclosed(&Point3::new(0.0, 0.0, 0.1), &z, 0.01));
        // The polygon's flat sides sit at r cos(pi / 32) from the axis.
        let d = idx.distance_m(&Point3::new(0.0, 0.0, 0.1));
        assert!(
            (d - 0.015 * (std::f64::consts::PI / 32.0).cos()).abs() < 1e-5,
            "{d}"
        );
    }

    #[test]
    fn nothing_usable_is_an_error() {
        let m = SurfaceMesh {
            vertices: vec![[0.0; 3], [0.0; 3], [1.0, 0.0, 0.0]],
            triangles: vec![[0, 1, 2]],
        };
        assert!(matches!(
            repair(&m, 1, std::path::Path::new("t")),
            Err(ColonError::EmptyMesh { .. })
        ));
        let nan = SurfaceMesh {
            vertices: vec![[f64::NAN, 0.0, 0.0], [0.0; 3], [1.0, 0.0, 0.0]],
            triangles: vec![[0, 1, 2]],
        };
        assert!(matches!(
            repair(&nan, 1, std::path::Path::new("t")),
            Err(ColonError::NonFinite { .. })
        ));
    }
}
