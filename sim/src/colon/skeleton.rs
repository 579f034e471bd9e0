//! Mid-line (centre line) of a tubular colon surface, from the surface alone.
//!
//! The published GCA / HuBMAP models come with a mid-line; a surface without one (or one whose
//! path is suspect) needs its own. The method, in order:
//!
//! 1. **Pieces.** Triangles that repeat a vertex are dropped; connected pieces smaller than
//!    `DEBRIS_AREA_FRACTION` of the surface (and any beyond the `MAX_PIECES` largest) are dropped
//!    as debris. The rest are joined by a minimum spanning tree over the pieces (Prim: the piece
//!    nearest to the growing main one is joined next), distances taken between boundary vertices
//!    where both pieces have a boundary, because segment surfaces meet at their open ends while
//!    their walls may lie against a neighbouring loop. Per-piece k-d trees keep this far from
//!    O(n²). A join is not one edge: every boundary vertex near the closest pair is zipped to its
//!    nearest partner within the gap plus a tolerance, so that the geodesic front crosses the
//!    junction as a ring, not through one point (a point source pulls the band centroids
//!    towards the wall for about π r). Open pieces whose rims come within `EXTRA_JOIN_GAP_M` are
//!    joined even when the tree does not need it: the HuBMAP colon is double-walled (inner and
//!    outer wall, each a chain of pieces, meeting only at the caecum), and a tree alone makes it
//!    one U-shaped tube twice as long.
//! 2. **Geodesic distance** over the vertex graph: Dijkstra order, but a vertex is also reached
//!    across a triangle by the straight-front (unfolding) update of fast marching. Plain edge
//!    paths zigzag; on a regularly triangulated tube they make the level sets lean by tens of
//!    millimetres. Double sweep: a is farthest from an arbitrary vertex, b farthest from a.
//! 3. **Open ends.** An end is open when a boundary loop that is not a zipped junction comes
//!    within `OPEN_END_REACH_M` (geodesic) of it, with at least `MIN_OPEN_LOOP_VERTICES` vertices
//!    and a perimeter of at least `MIN_OPEN_LOOP_PERIMETER_M` (the CT surfaces have dozens of
//!    3-7 vertex defect holes). The front then starts from the whole loop, so the bands are
//!    parallel to the rim from the start, and the line starts at the rim's centroid.
//! 4. **Bands as a Reeb graph.** The surface is cut into bands of geodesic distance
//!    (`BIN_WIDTH_M`). Every triangle spanning more than half a band is split into similar
//!    sub-triangles, so a band's area centroid does not depend on the meshing. Each band splits
//!    into its connected pieces (rings, joined through shared vertices and bridges); rings of
//!    neighbouring bands that touch are linked. The mid-line is the shortest chain of ring
//!    centroids from the start ring to the far end's ring: side branches (the caecal pouch beside
//!    the appendix, islands behind haustral folds, the second wall of a double-walled model) are
//!    left out because they are not on the way.
//! 5. **Blind ends.** Near the farthest point of a blind end the rings are caps around that
//!    point, which in a bent tube lies off the axis, on the outer side. Rings are trimmed from a
//!    blind end while their rms radius is at least `CAP_RADIUS_RATIO` of their geodesic distance
//!    from the tip (true on a hemisphere, false along a tube or in a funnel-shaped tip such as
//!    the anal canal or the appendix).
//! 6. **Re-centring.** The chain is smoothed; then, `RECENTRE_ITERATIONS` times, 16 rays in the
//!    plane perpendicular to the local tangent are cast against the surface (uniform grid, 3D
//!    DDA) and each point moves to the mean of the midpoints of opposite hits, by at most 0.8 of
//!    the nearest hit, so it cannot leave the lumen through a wall. Points where fewer than
//!    `MIN_RAY_HITS` rays hit (outside the tube, at an open end) stay. A blind end is then
//!    continued along its tangent (second order in arc length) to the wall ahead; the points of
//!    that continuation are re-centred too and the tip cast again.
//! 7. **Orientation.** The open end is the anus. When both or neither end is open (all three
//!    bundled real colons are closed at the anus), a last-resort anatomical rule decides: the
//!    anus is the lowest point of the large intestine, and medical image frames (DICOM patient
//!    axes, RAS, the GCA voxel grids) put +z towards the head, so the end with the smaller z is
//!    the anus when the ends differ by more than `LOWER_END_MIN_DZ_M`; otherwise a -> b is kept.
//!    `SkeletonReport::orientation` says which rule decided.
//! 8. Resampled to `OUTPUT_SPACING_M`.
//!
//! Measured against the published mid-lines (sim/data/colons, see the tests): mean distance
//! 2.5-3.5 mm in both directions, Hausdorff 11-14 mm (at the ends: a lobe of the HuBMAP anal
//! piece, appendix tip against caecal pouch), 0.1-0.4 s in release for 30k-190k triangles.

use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::time::Instant;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use super::ColonError;
use super::mesh_io::SurfaceMesh;

/// Width of a geodesic distance band, m (3-5 mm: finer bands see the mesh, coarser blur bends).
const BIN_WIDTH_M: f64 = 0.004;
/// Spacing of the returned mid-line, m.
const OUTPUT_SPACING_M: f64 = 0.001;
/// Longer lines (more than 100 m at 1 mm) are returned with a wider spacing.
const MAX_OUTPUT_POINTS: usize = 100_000;
/// A boundary loop this close (geodesic) to an end point opens that end, m.
const OPEN_END_REACH_M: f64 = 0.03;
/// Defect holes in CT surfaces have 3-7 vertices; a tube's open end is a whole ring.
const MIN_OPEN_LOOP_VERTICES: usize = 8;
/// Perimeter of a collapsed 1 mm lumen, m.
const MIN_OPEN_LOOP_PERIMETER_M: f64 = 0.006;
/// A loop with this fraction of its vertices zipped to another piece is a junction.
const JUNCTION_ZIPPED_FRACTION: f64 = 0.3;
/// Pieces below this fraction of the total area are debris.
const DEBRIS_AREA_FRACTION: f64 = 2e-4;
/// More pieces than this are not a colon: the smallest are dropped as debris.
const MAX_PIECES: usize = 256;
/// Boundary vertices within this distance of a join's closest pair are zipped, m.
const ZIP_REACH_M: f64 = 0.06;
/// Open pieces whose rims are this close are joined even when the tree does not need it, m.
const EXTRA_JOIN_GAP_M: f64 = 0.005;
/// Zipping tolerance above the closest gap, m (at least half the gap).
const ZIP_TOLERANCE_M: f64 = 0.002;
/// Rays per re-centring step.
const RAY_DIRECTIONS: usize = 16;
/// Fewer hits than this: the point is not inside a tube cross-section and stays.
const MIN_RAY_HITS: usize = 12;
const RECENTRE_ITERATIONS: usize = 4;
/// Spacing of the re-centred points that continue a blind end towards its tip, m.
const EXTENSION_STEP_M: f64 = 0.002;
/// Spacing of the points that give a blind end's tangent, m.
const TANGENT_STEP_M: f64 = 0.010;
/// Ends whose heights differ by less than this do not decide the orientation, m.
const LOWER_END_MIN_DZ_M: f64 = 0.03;
/// A ring belongs to a blind end's cap while its rms radius is at least this fraction of its
/// geodesic distance from the tip: on a hemisphere the two grow together (the ratio falls to
/// 2/pi at the equator, 0.7 is reached about 12 degrees before it), along the tube the radius
/// levels off. Funnel-shaped tips (anal canal, appendix) have smaller ratios and are kept.
const CAP_RADIUS_RATIO: f64 = 0.7;
/// At most this many cap rings are trimmed.
const CAP_MAX_TRIM: usize = 15;
/// Upper bound on bands, so that a mesh in the wrong units cannot exhaust memory.
const MAX_BINS: f64 = 4000.0;

/// What `midline_from_surface` found and decided.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SkeletonReport {
    /// Connected pieces of the input (triangles sharing vertices).
    pub components: usize,
    /// Pieces joined to the main one by bridges.
    pub components_bridged: usize,
    /// Pieces dropped as debris (tiny area, or beyond the largest `MAX_PIECES`).
    pub components_dropped: usize,
    /// Joins beyond the spanning tree (open pieces whose rims nearly touch).
    pub extra_joins: usize,
    /// Bridge edges added (a join zips several boundary vertices).
    pub bridge_edges: usize,
    /// Largest gap closed by a join (closest vertex pair of the two pieces), m.
    pub max_bridge_m: f64,
    /// Non-manifold edges (in more than two triangles).
    pub non_manifold_edges: usize,
    /// Boundary loops of the surface.
    pub boundary_loops: usize,
    /// Width of the geodesic distance bands, m.
    pub bin_width_m: f64,
    /// Rings (band pieces) in the whole Reeb graph.
    pub rings: usize,
    /// Rings on the chosen chain, start to end (bins used).
    pub bins_used: usize,
    /// Which rule decided the orientation.
    pub orientation: String,
    /// Whether the start (anus) and the far end were found open.
    pub start_open: bool,
    pub end_open: bool,
    /// Geodesic distance between the two ends of the double sweep, m.
    pub geodesic_length_m: f64,
    /// Length of the returned mid-line, m.
    pub length_m: f64,
    /// Points returned, and their spacing, m (1 mm unless the line is longer than 100 m).
    pub points: usize,
    pub spacing_m: f64,
    /// Mean and largest re-centring move (sum over iterations) of a chain point, m.
    pub mean_recentre_shift_m: f64,
    pub max_recentre_shift_m: f64,
    /// Chain points that never had enough ray hits to be re-centred.
    pub points_not_recentred: usize,
    /// Wall-clock time, s.
    pub seconds: f64,
}

/// Mid-line of a tubular surface (metres) from one end to the other, the anus first (the open
/// end, else the lower one; see the module documentation), points `OUTPUT_SPACING_M` apart.
///
/// Errors (never panics): fewer than 3 vertices or 4 usable triangles, an index out of range
/// or a non-finite coordinate (`ColonError::Config`); a surface that is not a tube or whose
/// ends cannot be joined by rings (`ColonError::Generation`).
pub fn midline_from_surface(
    mesh: &SurfaceMesh,
) -> Result<(Vec<Point3<f64>>, SkeletonReport), ColonError> {
    let t0 = Instant::now();
    let mut report = SkeletonReport {
        bin_width_m: BIN_WIDTH_M,
        ..SkeletonReport::default()
    };
    let verts = checked_vertices(mesh)?;
    let tris = checked_triangles(mesh)?;
    let areas: Vec<f64> = tris.iter().map(|t| tri_area(&verts, t)).collect();
    let total_area: f64 = areas.iter().sum();
    if !total_area.is_finite() || total_area <= 0.0 {
        return Err(fail("the surface has no area"));
    }
    let edges = EdgeTable::new(&tris);
    report.non_manifold_edges = edges.counts.iter().filter(|&&c| c > 2).count();

    // Pieces.
    let nv = verts.len();
    let mut uf = UnionFind::new(nv);
    for &(a, b) in &edges.edges {
        uf.union(a as usize, b as usize);
    }
    let pieces = Pieces::new(&mut uf, &tris, &areas, total_area);
    report.components = pieces.count_all;
    report.components_dropped = pieces.count_all - pieces.members.len();
    let alive_tri: Vec<bool> = tris
        .iter()
        .map(|t| pieces.piece_of[t[0] as usize] != u32::MAX)
        .collect();
    let on_boundary = edges.boundary_vertices(nv);
    let bridges = join_pieces(&verts, &pieces, &on_boundary, &mut report);
    report.components_bridged = pieces.members.len().saturating_sub(1);
    let mut zipped = vec![false; nv];
    for &(a, b) in &bridges {
        zipped[a as usize] = true;
        zipped[b as usize] = true;
    }

    // Graph and the double sweep.
    let graph = Graph::new(&verts, &tris, &edges, &bridges, &pieces.piece_of);
    let seed = (0..nv)
        .find(|&v| pieces.piece_of[v] != u32::MAX)
        .ok_or_else(|| fail("no vertex left after dropping debris"))?;
    let d0 = graph.dijkstra(&[seed as u32]);
    let a = argmax_finite(&d0).ok_or_else(|| fail("distance sweep found nothing"))?;
    let d_a = graph.dijkstra(&[a as u32]);
    let b = argmax_finite(&d_a).ok_or_else(|| fail("distance sweep found nothing"))?;
    report.geodesic_length_m = d_a[b];
    if d_a[b] <= 2.0 * BIN_WIDTH_M {
        return Err(fail(&format!(
            "the surface is not a tube: its ends are only {:.4} m apart",
            d_a[b]
        )));
    }
    let d_b = graph.dijkstra(&[b as u32]);

    // Orientation.
    let loops = boundary_loops(&verts, &edges, &pieces.piece_of);
    report.boundary_loops = loops.len();
    let open_a = find_open_loop(&loops, &zipped, &d_a);
    let open_b = find_open_loop(&loops, &zipped, &d_b);
    report.start_open = open_a.is_some() || open_b.is_some();
    report.end_open = open_a.is_some() && open_b.is_some();
    // (start loop, end loop); without a start loop the front starts at a.
    let (start_loop, end_loop) = match (open_a, open_b) {
        (Some(i), None) => {
            report.orientation = "open end at the first sweep end: anus there".into();
            (Some(i), None)
        }
        (None, Some(i)) => {
            report.orientation = "open end at the second sweep end: anus there".into();
            (Some(i), None)
        }
        (Some(i), Some(j)) => (Some(i), Some(j)),
        (None, None) => (None, None),
    };
    let field = match start_loop {
        Some(i) => graph.dijkstra(&loops[i].vertices),
        None => d_a,
    };
    let sources: Vec<u32> = match start_loop {
        Some(i) => loops[i].vertices.clone(),
        None => vec![a as u32],
    };
    let goals: Vec<u32> = match end_loop {
        Some(j) => loops[j].vertices.clone(),
        None => vec![argmax_finite(&field).ok_or_else(|| fail("distance field is empty"))? as u32],
    };

    // Level sets.
    let mut chain = ring_chain(
        &verts,
        &tris,
        &areas,
        &alive_tri,
        &bridges,
        &field,
        &sources,
        &goals,
        &mut report,
    )?;
    let (start_blind, end_blind) = (start_loop.is_none(), end_loop.is_none());
    if end_blind {
        trim_cap(&mut chain);
    }
    if start_blind {
        chain.reverse();
        trim_cap(&mut chain);
        chain.reverse();
    }
    let mut pts: Vec<Vector3<f64>> = chain.iter().map(|r| r.pos).collect();
    let mut radii: Vec<f64> = chain.iter().map(|r| r.rms).collect();
    // An open end's rim is an end point: the first band's centroid is half a band inside.
    if let Some(i) = start_loop {
        pts.insert(0, loops[i].centroid);
        radii.insert(0, loops[i].mean_radius);
    }
    if let Some(j) = end_loop {
        pts.push(loops[j].centroid);
        radii.push(loops[j].mean_radius);
    }
    if pts.len() < 2 {
        return Err(fail("the mid-line has fewer than two points"));
    }

    // Re-centring, then blind ends reach the wall straight ahead.
    smooth(&mut pts, 2);
    match TriGrid::new(&verts, &tris, &alive_tri) {
        Some(grid) => {
            recentre(&grid, &mut pts, &radii, &mut report);
            if end_blind {
                extend_to_wall(&grid, &mut pts, &radii);
            }
            if start_blind {
                pts.reverse();
                radii.reverse();
                extend_to_wall(&grid, &mut pts, &radii);
                pts.reverse();
            }
        }
        None => report.points_not_recentred = pts.len(),
    }

    // A surface in the wrong units (mm read as m) must not produce millions of points.
    let spacing = OUTPUT_SPACING_M.max(polyline_length(&pts) / MAX_OUTPUT_POINTS as f64);
    report.spacing_m = spacing;
    let mut out = resample(&pts, spacing);
    if out.len() < 2 {
        return Err(fail("the mid-line is degenerate"));
    }
    if start_loop.is_none() || end_loop.is_some() {
        let what = if end_loop.is_some() {
            "both ends open"
        } else {
            "neither end open"
        };
        // Last resort, an anatomical prior: the anus is the lowest point of the large intestine
        // and medical image frames (DICOM patient axes, RAS, the GCA voxel grids) put +z towards
        // the head. Only a clear difference counts.
        let (z0, z1) = (out[0].z, out[out.len() - 1].z);
        report.orientation = if z0 - z1 > LOWER_END_MIN_DZ_M {
            out.reverse();
            format!("{what}: the lower end (smaller z) is the anus (reversed a -> b)")
        } else if z1 - z0 > LOWER_END_MIN_DZ_M {
            format!("{what}: the lower end (smaller z) is the anus (kept a -> b)")
        } else {
            format!("{what}: ends at a similar height, kept a -> b")
        };
    }
    report.length_m = polyline_length(&out);
    report.points = out.len();
    report.seconds = t0.elapsed().as_secs_f64();
    Ok((out.into_iter().map(Point3::from).collect(), report))
}

fn fail(message: &str) -> ColonError {
    ColonError::Generation {
        seed: 0,
        message: format!("mid-line from surface: {message}"),
    }
}

fn checked_vertices(mesh: &SurfaceMesh) -> Result<Vec<Vector3<f64>>, ColonError> {
    if mesh.vertices.len() < 3 || mesh.triangles.len() < 2 {
        return Err(ColonError::Config(format!(
            "mid-line from surface: mesh too small ({} vertices, {} triangles)",
            mesh.vertices.len(),
            mesh.triangles.len()
        )));
    }
    if mesh.vertices.len() > u32::MAX as usize / 2 {
        return Err(ColonError::Config(
            "mid-line from surface: too many vertices".into(),
        ));
    }
    let mut out = Vec::with_capacity(mesh.vertices.len());
    for (i, v) in mesh.vertices.iter().enumerate() {
        if !v.iter().all(|c| c.is_finite()) {
            return Err(ColonError::Config(format!(
                "mid-line from surface: vertex {i} is not finite"
            )));
        }
        out.push(Vector3::new(v[0], v[1], v[2]));
    }
    Ok(out)
}

fn checked_triangles(mesh: &SurfaceMesh) -> Result<Vec<[u32; 3]>, ColonError> {
    let nv = mesh.vertices.len();
    let mut out = Vec::with_capacity(mesh.triangles.len());
    for (i, t) in mesh.triangles.iter().enumerate() {
        if t.iter().any(|&k| k as usize >= nv) {
            return Err(ColonError::Config(format!(
                "mid-line from surface: triangle {i} has a vertex index out of range ({nv} vertices)"
            )));
        }
        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
            out.push(*t);
        }
    }
    if out.len() < 4 {
        return Err(ColonError::Config(format!(
            "mid-line from surface: only {} usable triangles",
            out.len()
        )));
    }
    Ok(out)
}

fn tri_area(v: &[Vector3<f64>], t: &[u32; 3]) -> f64 {
    let (p0, p1, p2) = (v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
    0.5 * (p1 - p0).cross(&(p2 - p0)).norm()
}

fn argmax_finite(d: &[f64]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, &x) in d.iter().enumerate() {
        if x.is_finite() && best.is_none_or(|(_, bx)| x > bx) {
            best = Some((i, x));
        }
    }
    best.map(|b| b.0)
}

struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    fn new(n: usize) -> UnionFind {
        UnionFind {
            parent: (0..n as u32).collect(),
        }
    }

    fn find(&mut self, mut x: usize) -> usize {
        let mut root = x;
        while self.parent[root] as usize != root {
            root = self.parent[root] as usize;
        }
        while self.parent[x] as usize != root {
            let next = self.parent[x] as usize;
            self.parent[x] = root as u32;
            x = next;
        }
        root
    }

    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            // Smaller index wins: deterministic roots.
            let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
            self.parent[hi] = lo as u32;
        }
    }
}

/// Unique undirected edges and how many triangles use each.
struct EdgeTable {
    edges: Vec<(u32, u32)>,
    counts: Vec<u32>,
}

impl EdgeTable {
    fn new(tris: &[[u32; 3]]) -> EdgeTable {
        let mut all: Vec<(u32, u32)> = Vec::with_capacity(tris.len() * 3);
        for t in tris {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                all.push((a.min(b), a.max(b)));
            }
        }
        all.sort_unstable();
        let mut edges = Vec::with_capacity(all.len() / 2 + 1);
        let mut counts: Vec<u32> = Vec::with_capacity(all.len() / 2 + 1);
        for e in all {
            match (edges.last(), counts.last_mut()) {
                (Some(&last), Some(c)) if last == e => *c += 1,
                _ => {
                    edges.push(e);
                    counts.push(1);
                }
            }
        }
        EdgeTable { edges, counts }
    }

    fn boundary_vertices(&self, nv: usize) -> Vec<bool> {
        let mut on = vec![false; nv];
        for (&(a, b), &c) in self.edges.iter().zip(&self.counts) {
            if c == 1 {
                on[a as usize] = true;
                on[b as usize] = true;
            }
        }
        on
    }
}

/// The kept connected pieces.
struct Pieces {
    /// Piece index per vertex, `u32::MAX` for dropped or unused vertices.
    piece_of: Vec<u32>,
    /// Vertices of each kept piece, largest area first.
    members: Vec<Vec<u32>>,
    count_all: usize,
}

impl Pieces {
    fn new(uf: &mut UnionFind, tris: &[[u32; 3]], areas: &[f64], total: f64) -> Pieces {
        let nv = uf.parent.len();
        let mut used = vec![false; nv];
        for t in tris {
            for &k in t {
                used[k as usize] = true;
            }
        }
        let mut root_area = vec![0.0; nv];
        for (t, &a) in tris.iter().zip(areas) {
            let r = uf.find(t[0] as usize);
            root_area[r] += a;
        }
        let mut roots: Vec<usize> = (0..nv).filter(|&v| used[v] && uf.find(v) == v).collect();
        let count_all = roots.len();
        roots.sort_by(|&x, &y| root_area[y].total_cmp(&root_area[x]).then(x.cmp(&y)));
        let mut keep: Vec<usize> = roots
            .iter()
            .copied()
            .enumerate()
            .filter(|&(i, r)| i == 0 || root_area[r] >= DEBRIS_AREA_FRACTION * total)
            .map(|(_, r)| r)
            .collect();
        keep.truncate(MAX_PIECES);
        let mut index_of_root = vec![u32::MAX; nv];
        for (i, &r) in keep.iter().enumerate() {
            index_of_root[r] = i as u32;
        }
        let mut piece_of = vec![u32::MAX; nv];
        let mut members = vec![Vec::new(); keep.len()];
        for v in 0..nv {
            if used[v] {
                let p = index_of_root[uf.find(v)];
                if p != u32::MAX {
                    piece_of[v] = p;
                    members[p as usize].push(v as u32);
                }
            }
        }
        Pieces {
            piece_of,
            members,
            count_all,
        }
    }
}

/// Static k-d tree over a point subset, for nearest-neighbour queries.
struct KdTree {
    ids: Vec<u32>,
    nodes: Vec<KdNode>,
    lo: Vector3<f64>,
    hi: Vector3<f64>,
}

enum KdNode {
    Leaf {
        start: usize,
        end: usize,
    },
    Split {
        axis: usize,
        value: f64,
        left: usize,
        right: usize,
    },
}

const KD_LEAF: usize = 8;

impl KdTree {
    fn new(pts: &[Vector3<f64>], mut ids: Vec<u32>) -> KdTree {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for &i in &ids {
            lo = lo.inf(&pts[i as usize]);
            hi = hi.sup(&pts[i as usize]);
        }
        let mut nodes = Vec::new();
        let n = ids.len();
        Self::build(pts, &mut ids, 0, n, &mut nodes);
        KdTree { ids, nodes, lo, hi }
    }

    fn build(
        pts: &[Vector3<f64>],
        ids: &mut [u32],
        start: usize,
        end: usize,
        nodes: &mut Vec<KdNode>,
    ) -> usize {
        let me = nodes.len();
        if end - start <= KD_LEAF {
            nodes.push(KdNode::Leaf { start, end });
            return me;
        }
        let slice = &mut ids[start..end];
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for &i in slice.iter() {
            lo = lo.inf(&pts[i as usize]);
            hi = hi.sup(&pts[i as usize]);
        }
        let ext = hi - lo;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let mid = slice.len() / 2;
        slice.select_nth_unstable_by(mid, |&p, &q| {
            pts[p as usize][axis].total_cmp(&pts[q as usize][axis])
        });
        let value = pts[slice[mid] as usize][axis];
        nodes.push(KdNode::Leaf { start, end });
        let left = Self::build(pts, ids, start, start + mid, nodes);
        let right = Self::build(pts, ids, start + mid, end, nodes);
        nodes[me] = KdNode::Split {
            axis,
            value,
            left,
            right,
        };
        me
    }

    /// Nearest point to `q` strictly closer than `sqrt(best_d2)`: (id, squared distance).
    fn nearest(&self, pts: &[Vector3<f64>], q: &Vector3<f64>, best_d2: f64) -> Option<(u32, f64)> {
        let mut best = (u32::MAX, best_d2);
        if !self.nodes.is_empty() {
            self.nearest_in(0, pts, q, &mut best);
        }
        (best.0 != u32::MAX).then_some(best)
    }

    fn nearest_in(
        &self,
        node: usize,
        pts: &[Vector3<f64>],
        q: &Vector3<f64>,
        best: &mut (u32, f64),
    ) {
        match self.nodes[node] {
            KdNode::Leaf { start, end } => {
                for &i in &self.ids[start..end] {
                    let d2 = (pts[i as usize] - q).norm_squared();
                    if d2 < best.1 {
                        *best = (i, d2);
                    }
                }
            }
            KdNode::Split {
                axis,
                value,
                left,
                right,
            } => {
                let diff = q[axis] - value;
                let (near, far) = if diff < 0.0 {
                    (left, right)
                } else {
                    (right, left)
                };
                self.nearest_in(near, pts, q, best);
                if diff * diff < best.1 {
                    self.nearest_in(far, pts, q, best);
                }
            }
        }
    }

    /// Squared distance between the bounding boxes of two trees.
    fn box_gap2(&self, other: &KdTree) -> f64 {
        let mut g = 0.0;
        for k in 0..3 {
            let d = (self.lo[k] - other.hi[k])
                .max(other.lo[k] - self.hi[k])
                .max(0.0);
            g += d * d;
        }
        g
    }
}

/// Closest pair between two pieces' candidate sets, closer than `sqrt(bound2)`:
/// (vertex of `a`, vertex of `b`, squared distance).
fn closest_pair(
    pts: &[Vector3<f64>],
    a: &KdTree,
    b: &KdTree,
    bound2: f64,
) -> Option<(u32, u32, f64)> {
    if a.box_gap2(b) >= bound2 {
        return None;
    }
    let (small, big, swapped) = if a.ids.len() <= b.ids.len() {
        (a, b, false)
    } else {
        (b, a, true)
    };
    let mut best: Option<(u32, u32, f64)> = None;
    let mut bound = bound2;
    for &i in &small.ids {
        if let Some((j, d2)) = big.nearest(pts, &pts[i as usize], bound) {
            bound = d2;
            best = Some(if swapped { (j, i, d2) } else { (i, j, d2) });
        }
    }
    best
}

/// Joins the kept pieces into one (minimum spanning tree, Prim), returns the bridge edges.
fn join_pieces(
    pts: &[Vector3<f64>],
    pieces: &Pieces,
    on_boundary: &[bool],
    report: &mut SkeletonReport,
) -> Vec<(u32, u32)> {
    let k = pieces.members.len();
    if k < 2 {
        return Vec::new();
    }
    // Boundary vertices where a piece has them: segment surfaces meet at their open ends.
    let trees: Vec<KdTree> = pieces
        .members
        .iter()
        .map(|m| {
            let bnd: Vec<u32> = m
                .iter()
                .copied()
                .filter(|&v| on_boundary[v as usize])
                .collect();
            KdTree::new(pts, if bnd.is_empty() { m.clone() } else { bnd })
        })
        .collect();
    let mut in_main = vec![false; k];
    in_main[0] = true;
    // key[c] = closest pair from c to the main piece: (vertex in c, vertex in main, d², main piece).
    let mut key: Vec<Option<(u32, u32, f64, usize)>> = vec![None; k];
    let update = |key: &mut Vec<Option<(u32, u32, f64, usize)>>, in_main: &[bool], m: usize| {
        for c in 0..k {
            if in_main[c] {
                continue;
            }
            let bound = key[c].map_or(f64::INFINITY, |x| x.2);
            if let Some((u, v, d2)) = closest_pair(pts, &trees[c], &trees[m], bound) {
                key[c] = Some((u, v, d2, m));
            }
        }
    };
    update(&mut key, &in_main, 0);
    let mut bridges = Vec::new();
    let mut joined: Vec<(usize, usize)> = Vec::new();
    for _ in 1..k {
        let mut pick: Option<(usize, (u32, u32, f64, usize))> = None;
        for c in 0..k {
            if let (false, Some(kc)) = (in_main[c], key[c])
                && pick.is_none_or(|(_, p)| kc.2 < p.2)
            {
                pick = Some((c, kc));
            }
        }
        let Some((c, (u, v, d2, m))) = pick else {
            break;
        };
        let gap = d2.sqrt();
        report.max_bridge_m = report.max_bridge_m.max(gap);
        bridges.push((u, v));
        zip(pts, &trees[c], &trees[m], u, gap, &mut bridges);
        zip(pts, &trees[m], &trees[c], v, gap, &mut bridges);
        in_main[c] = true;
        joined.push((c.min(m), c.max(m)));
        update(&mut key, &in_main, c);
    }
    // Double-walled models (the HuBMAP colon: inner and outer wall, each a chain of pieces) are
    // two parallel tubes that a tree of joins links at one place only, so that the geodesic runs
    // up one wall and back down the other. Every other pair of open pieces whose rims come
    // within `EXTRA_JOIN_GAP_M` is joined as well.
    let open: Vec<bool> = pieces
        .members
        .iter()
        .map(|m| m.iter().any(|&v| on_boundary[v as usize]))
        .collect();
    for i in 0..k {
        for j in i + 1..k {
            if !open[i] || !open[j] || joined.contains(&(i, j)) {
                continue;
            }
            let bound = EXTRA_JOIN_GAP_M * EXTRA_JOIN_GAP_M;
            if let Some((u, v, d2)) = closest_pair(pts, &trees[i], &trees[j], bound) {
                let gap = d2.sqrt();
                bridges.push((u, v));
                zip(pts, &trees[i], &trees[j], u, gap, &mut bridges);
                zip(pts, &trees[j], &trees[i], v, gap, &mut bridges);
                report.extra_joins += 1;
            }
        }
    }
    for e in &mut bridges {
        *e = (e.0.min(e.1), e.0.max(e.1));
    }
    bridges.sort_unstable();
    bridges.dedup();
    report.bridge_edges = bridges.len();
    bridges
}

/// Links every candidate of `from` near `anchor` to its nearest candidate of `to` when that is
/// within the join's gap plus a tolerance.
fn zip(
    pts: &[Vector3<f64>],
    from: &KdTree,
    to: &KdTree,
    anchor: u32,
    gap: f64,
    out: &mut Vec<(u32, u32)>,
) {
    let limit = gap + (0.5 * gap).max(ZIP_TOLERANCE_M);
    let pa = pts[anchor as usize];
    for &i in &from.ids {
        let p = pts[i as usize];
        if (p - pa).norm() > ZIP_REACH_M {
            continue;
        }
        if let Some((j, _)) = to.nearest(pts, &p, limit * limit) {
            out.push((i, j));
        }
    }
}

/// Vertex adjacency (CSR) with Euclidean edge lengths, and the triangles at each vertex.
struct Graph<'a> {
    /// Vertex positions as plain arrays (the unfolding update is the inner loop).
    xyz: Vec<[f64; 3]>,
    tris: &'a [[u32; 3]],
    offsets: Vec<usize>,
    adj: Vec<(u32, f64)>,
    tri_offsets: Vec<usize>,
    tri_list: Vec<u32>,
}

impl<'a> Graph<'a> {
    fn new(
        pts: &[Vector3<f64>],
        tris: &'a [[u32; 3]],
        edges: &EdgeTable,
        bridges: &[(u32, u32)],
        piece_of: &[u32],
    ) -> Graph<'a> {
        let nv = pts.len();
        let alive = |v: u32| piece_of[v as usize] != u32::MAX;
        let all = edges
            .edges
            .iter()
            .chain(bridges)
            .filter(|e| alive(e.0) && alive(e.1));
        let (offsets, adj) = incidence(
            nv,
            all.flat_map(|&(a, b)| {
                let l = (pts[a as usize] - pts[b as usize]).norm();
                [(a, (b, l)), (b, (a, l))]
            }),
        );
        let (tri_offsets, tri_list) = incidence(
            nv,
            tris.iter()
                .enumerate()
                .filter(|(_, t)| alive(t[0]))
                .flat_map(|(i, t)| t.iter().map(move |&v| (v, i as u32))),
        );
        Graph {
            xyz: pts.iter().map(|p| [p.x, p.y, p.z]).collect(),
            tris,
            offsets,
            adj,
            tri_offsets,
            tri_list,
        }
    }

    /// Geodesic distance from `sources`: Dijkstra whose front also crosses triangles as a
    /// straight line (the unfolding update of fast marching), because plain edge paths zigzag
    /// and, on a regularly triangulated tube, make the level sets lean by tens of millimetres.
    fn dijkstra(&self, sources: &[u32]) -> Vec<f64> {
        let nv = self.offsets.len() - 1;
        let mut d = vec![f64::INFINITY; nv];
        let mut done = vec![false; nv];
        let mut heap = BinaryHeap::new();
        for &s in sources {
            if (s as usize) < nv {
                d[s as usize] = 0.0;
                heap.push(HeapItem { d: 0.0, v: s });
            }
        }
        let relax = |d: &mut Vec<f64>, heap: &mut BinaryHeap<HeapItem>, w: u32, nd: f64| {
            if nd < d[w as usize] {
                d[w as usize] = nd;
                heap.push(HeapItem { d: nd, v: w });
            }
        };
        while let Some(HeapItem { d: du, v }) = heap.pop() {
            let u = v as usize;
            if done[u] || du > d[u] {
                continue;
            }
            done[u] = true;
            for &(w, l) in &self.adj[self.offsets[u]..self.offsets[u + 1]] {
                if !done[w as usize] {
                    relax(&mut d, &mut heap, w, du + l);
                }
            }
            for &ti in &self.tri_list[self.tri_offsets[u]..self.tri_offsets[u + 1]] {
                let t = self.tris[ti as usize];
                let (o1, o2) = if t[0] == v {
                    (t[1], t[2])
                } else if t[1] == v {
                    (t[2], t[0])
                } else {
                    (t[0], t[1])
                };
                for (known, open) in [(o1, o2), (o2, o1)] {
                    if done[known as usize] && !done[open as usize] {
                        let (pa, pb, pc) = (
                            &self.xyz[u],
                            &self.xyz[known as usize],
                            &self.xyz[open as usize],
                        );
                        if let Some(nd) = unfold(pa, du, pb, d[known as usize], pc) {
                            relax(&mut d, &mut heap, open, nd);
                        }
                    }
                }
            }
        }
        d
    }
}

/// Distance at `pc` of a straight front known at `pa` (`da`) and `pb` (`db`): the virtual source
/// is unfolded into the triangle's plane on the far side of `pa pb`; only valid when the ray from
/// it to `pc` crosses that edge.
fn unfold(pa: &[f64; 3], da: f64, pb: &[f64; 3], db: f64, pc: &[f64; 3]) -> Option<f64> {
    let ab = sub3(pb, pa);
    let e = dot3(&ab, &ab).sqrt();
    if e.is_nan() || e <= 0.0 {
        return None;
    }
    let ac = sub3(pc, pa);
    let cx = dot3(&ac, &ab) / e;
    let cy2 = dot3(&ac, &ac) - cx * cx;
    if cy2.is_nan() || cy2 <= 0.0 {
        return None;
    }
    let cy = cy2.sqrt();
    let sx = (da * da - db * db + e * e) / (2.0 * e);
    let sy2 = da * da - sx * sx;
    if sy2.is_nan() || sy2 < 0.0 {
        return None;
    }
    let sy = -sy2.sqrt();
    let t = -sy / (cy - sy);
    let xi = sx + t * (cx - sx);
    if !(0.0..=e).contains(&xi) {
        return None;
    }
    Some(((cx - sx).powi(2) + (cy - sy).powi(2)).sqrt())
}

/// Min-heap entry (BinaryHeap is a max-heap: the order is reversed).
#[derive(Clone, Copy, PartialEq)]
struct HeapItem {
    d: f64,
    v: u32,
}

impl Eq for HeapItem {}

impl Ord for HeapItem {
    fn cmp(&self, other: &Self) -> Ordering {
        other.d.total_cmp(&self.d).then(other.v.cmp(&self.v))
    }
}

impl PartialOrd for HeapItem {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

struct BoundaryLoop {
    vertices: Vec<u32>,
    perimeter: f64,
    centroid: Vector3<f64>,
    mean_radius: f64,
}

/// Boundary edges grouped by connectivity (a non-manifold pinch may merge two loops: harmless).
fn boundary_loops(pts: &[Vector3<f64>], edges: &EdgeTable, piece_of: &[u32]) -> Vec<BoundaryLoop> {
    let nv = pts.len();
    let mut uf = UnionFind::new(nv);
    let mut on = vec![false; nv];
    let bnd: Vec<(u32, u32)> = edges
        .edges
        .iter()
        .zip(&edges.counts)
        .filter(|&(e, &c)| c == 1 && piece_of[e.0 as usize] != u32::MAX)
        .map(|(e, _)| *e)
        .collect();
    for &(a, b) in &bnd {
        uf.union(a as usize, b as usize);
        on[a as usize] = true;
        on[b as usize] = true;
    }
    let mut index = vec![u32::MAX; nv];
    let mut loops: Vec<BoundaryLoop> = Vec::new();
    for (v, _) in on.iter().enumerate().filter(|x| *x.1) {
        let r = uf.find(v);
        if index[r] == u32::MAX {
            index[r] = loops.len() as u32;
            loops.push(BoundaryLoop {
                vertices: Vec::new(),
                perimeter: 0.0,
                centroid: Vector3::zeros(),
                mean_radius: 0.0,
            });
        }
        loops[index[r] as usize].vertices.push(v as u32);
    }
    // Perimeter-weighted centroid: uneven rim meshing does not pull it aside.
    let mut weighted = vec![(Vector3::zeros(), 0.0); loops.len()];
    for &(a, b) in &bnd {
        let i = index[uf.find(a as usize)] as usize;
        let (pa, pb) = (pts[a as usize], pts[b as usize]);
        let l = (pa - pb).norm();
        loops[i].perimeter += l;
        weighted[i].0 += (pa + pb) * (0.5 * l);
        weighted[i].1 += l;
    }
    for (lp, (sum, w)) in loops.iter_mut().zip(weighted) {
        lp.centroid = if w > 0.0 {
            sum / w
        } else {
            lp.vertices
                .iter()
                .map(|&v| pts[v as usize])
                .sum::<Vector3<f64>>()
                / lp.vertices.len().max(1) as f64
        };
        lp.mean_radius = lp
            .vertices
            .iter()
            .map(|&v| (pts[v as usize] - lp.centroid).norm())
            .sum::<f64>()
            / lp.vertices.len().max(1) as f64;
    }
    loops
}

/// The boundary loop that opens the end where `d_near` is zero, if any (largest perimeter wins).
fn find_open_loop(loops: &[BoundaryLoop], zipped: &[bool], d_near: &[f64]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, lp) in loops.iter().enumerate() {
        let n = lp.vertices.len();
        if n < MIN_OPEN_LOOP_VERTICES || lp.perimeter < MIN_OPEN_LOOP_PERIMETER_M {
            continue;
        }
        let zipped_n = lp.vertices.iter().filter(|&&v| zipped[v as usize]).count();
        if zipped_n as f64 >= JUNCTION_ZIPPED_FRACTION * n as f64 {
            continue;
        }
        let near = lp
            .vertices
            .iter()
            .map(|&v| d_near[v as usize])
            .fold(f64::INFINITY, f64::min);
        if near.is_nan() || near > OPEN_END_REACH_M {
            continue;
        }
        if best.is_none_or(|(_, p)| lp.perimeter > p) {
            best = Some((i, lp.perimeter));
        }
    }
    best.map(|b| b.0)
}

/// Area, first and second moments of one piece of a band.
#[derive(Clone, Copy, Default)]
struct Moments {
    area: f64,
    sum: Vector3<f64>,
    sq: f64,
    /// Fallback position for pieces without area (bridges only).
    alt: Vector3<f64>,
    alt_n: f64,
}

impl Moments {
    fn add(&mut self, other: &Moments) {
        self.area += other.area;
        self.sum += other.sum;
        self.sq += other.sq;
        self.alt += other.alt;
        self.alt_n += other.alt_n;
    }

    fn centroid(&self) -> Vector3<f64> {
        if self.area > 0.0 {
            self.sum / self.area
        } else if self.alt_n > 0.0 {
            self.alt / self.alt_n
        } else {
            Vector3::zeros()
        }
    }

    fn rms_radius(&self) -> f64 {
        if self.area > 0.0 {
            let c = self.sum / self.area;
            (self.sq / self.area - c.norm_squared()).max(0.0).sqrt()
        } else {
            0.0
        }
    }
}

/// The chain of ring centroids (and rms radii) from the sources' ring to the ring of `end`.
#[allow(clippy::too_many_arguments)]
fn ring_chain(
    pts: &[Vector3<f64>],
    tris: &[[u32; 3]],
    areas: &[f64],
    alive_tri: &[bool],
    bridges: &[(u32, u32)],
    field: &[f64],
    sources: &[u32],
    goals: &[u32],
    report: &mut SkeletonReport,
) -> Result<Vec<Ring>, ColonError> {
    let nv = pts.len();
    // Elements: live triangles, then bridges (no area, but they carry connectivity).
    let mut elems: Vec<([u32; 3], usize, f64)> = Vec::new();
    for ((t, &alive), &area) in tris.iter().zip(alive_tri).zip(areas) {
        if alive && t.iter().all(|&v| field[v as usize].is_finite()) {
            elems.push((*t, 3, area));
        }
    }
    let n_tris = elems.len();
    for &(a, b) in bridges {
        if field[a as usize].is_finite() && field[b as usize].is_finite() {
            elems.push(([a, b, b], 2, 0.0));
        }
    }
    let d_max = field
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max);
    let span = |e: &([u32; 3], usize, f64)| -> (f64, f64) {
        let vs = &e.0[..e.1];
        let lo = vs
            .iter()
            .map(|&v| field[v as usize])
            .fold(f64::INFINITY, f64::min);
        let hi = vs
            .iter()
            .map(|&v| field[v as usize])
            .fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    };
    let mut w = BIN_WIDTH_M.max(d_max / MAX_BINS);
    // Long elements (huge triangles, long bridges) span many bands: keep the entry count bounded.
    let budget = 16 * elems.len() + 1024;
    for _ in 0..32 {
        let entries: usize = elems
            .iter()
            .map(|e| {
                let (lo, hi) = span(e);
                (hi / w) as usize - (lo / w) as usize + 1
            })
            .sum();
        if entries <= budget {
            break;
        }
        w *= 2.0;
    }
    report.bin_width_m = w;
    let bin = |d: f64| (d / w) as usize;

    let mut start = Vec::with_capacity(elems.len() + 1);
    let mut k0s = Vec::with_capacity(elems.len());
    let mut total = 0usize;
    for e in &elems {
        let (lo, hi) = span(e);
        start.push(total);
        k0s.push(bin(lo));
        total += bin(hi) - bin(lo) + 1;
    }
    start.push(total);
    let mut mom = vec![Moments::default(); total];

    // Area of each triangle split among the bands it spans.
    for (ei, e) in elems.iter().enumerate().take(n_tris) {
        let t = e.0;
        let p = [pts[t[0] as usize], pts[t[1] as usize], pts[t[2] as usize]];
        let d = [
            field[t[0] as usize],
            field[t[1] as usize],
            field[t[2] as usize],
        ];
        let (lo, hi) = span(e);
        let n = ((2.0 * (hi - lo) / w).ceil() as usize).clamp(1, 12);
        let a = e.2 / (n * n) as f64;
        let nf = n as f64;
        let mut add = |bi: f64, bj: f64| {
            let bk = 1.0 - bi - bj;
            let x = p[0] * bk + p[1] * bi + p[2] * bj;
            let dd = d[0] * bk + d[1] * bi + d[2] * bj;
            let k = bin(dd).clamp(k0s[ei], k0s[ei] + (start[ei + 1] - start[ei]) - 1);
            let m = &mut mom[start[ei] + k - k0s[ei]];
            m.area += a;
            m.sum += x * a;
            m.sq += x.norm_squared() * a;
        };
        for i in 0..n {
            for j in 0..n - i {
                add((i as f64 + 1.0 / 3.0) / nf, (j as f64 + 1.0 / 3.0) / nf);
                if i + j + 1 < n {
                    add((i as f64 + 2.0 / 3.0) / nf, (j as f64 + 2.0 / 3.0) / nf);
                }
            }
        }
    }
    // A band can touch an element without receiving any of its sample points (a vertex at the
    // band's edge): such a ring still needs a position.
    for (ei, e) in elems.iter().enumerate() {
        let c = e.0[..e.1]
            .iter()
            .map(|&v| pts[v as usize])
            .sum::<Vector3<f64>>()
            / e.1 as f64;
        for m in &mut mom[start[ei]..start[ei + 1]] {
            m.alt += c;
            m.alt_n += 1.0;
        }
    }

    // Elements incident to each vertex.
    let (voff, vel) = incidence(
        nv,
        elems
            .iter()
            .enumerate()
            .flat_map(|(ei, e)| e.0[..e.1].iter().map(move |&v| (v, ei as u32))),
    );

    // Rings: entries of one band joined through shared vertices; links between adjacent bands.
    let mut uf = UnionFind::new(total);
    let mut links: Vec<(u32, u32)> = Vec::new();
    let mut around: Vec<(usize, usize)> = Vec::new();
    for v in 0..nv {
        around.clear();
        for &ei in &vel[voff[v]..voff[v + 1]] {
            let ei = ei as usize;
            for (j, entry) in (start[ei]..start[ei + 1]).enumerate() {
                around.push((k0s[ei] + j, entry));
            }
        }
        around.sort_unstable();
        let mut prev: Option<(usize, usize)> = None;
        let mut run: Option<(usize, usize)> = None;
        for &(k, entry) in &around {
            match run {
                Some((rk, rep)) if rk == k => uf.union(rep, entry),
                _ => {
                    if let Some((rk, rep)) = run {
                        prev = Some((rk, rep));
                    }
                    run = Some((k, entry));
                    if let Some((pk, prep)) = prev
                        && pk + 1 == k
                    {
                        links.push((prep as u32, entry as u32));
                    }
                }
            }
        }
    }

    // Ring nodes.
    let mut node_of_root = vec![u32::MAX; total];
    let mut nodes: Vec<Moments> = Vec::new();
    let mut node_of = vec![0u32; total];
    let mut node_bin: Vec<usize> = Vec::new();
    let mut entry_bin = vec![0usize; total];
    for (ei, &k0) in k0s.iter().enumerate() {
        for (j, b) in entry_bin[start[ei]..start[ei + 1]].iter_mut().enumerate() {
            *b = k0 + j;
        }
    }
    for (i, m) in mom.iter().enumerate() {
        let r = uf.find(i);
        if node_of_root[r] == u32::MAX {
            node_of_root[r] = nodes.len() as u32;
            nodes.push(Moments::default());
            node_bin.push(entry_bin[i]);
        }
        let id = node_of_root[r];
        node_of[i] = id;
        nodes[id as usize].add(m);
    }
    report.rings = nodes.len();
    let pos: Vec<Vector3<f64>> = nodes.iter().map(Moments::centroid).collect();
    let mut nlinks: Vec<(u32, u32)> = links
        .iter()
        .map(|&(x, y)| {
            let (a, b) = (node_of[x as usize], node_of[y as usize]);
            (a.min(b), a.max(b))
        })
        .filter(|&(a, b)| a != b)
        .collect();
    nlinks.sort_unstable();
    nlinks.dedup();
    let nn = nodes.len();
    let (noff, nadj) = incidence(nn, nlinks.iter().flat_map(|&(a, b)| [(a, b), (b, a)]));

    // The first band's rings at the sources, and the ring of the far end.
    let entry_at = |v: usize| -> Option<u32> {
        let k = bin(field[v]);
        vel[voff[v]..voff[v + 1]].iter().find_map(|&ei| {
            let ei = ei as usize;
            (k >= k0s[ei] && k < k0s[ei] + start[ei + 1] - start[ei])
                .then(|| node_of[start[ei] + k - k0s[ei]])
        })
    };
    let mut starts: Vec<u32> = sources
        .iter()
        .filter_map(|&s| entry_at(s as usize))
        .collect();
    starts.sort_unstable();
    starts.dedup();
    let mut is_goal = vec![false; nn];
    for &g in goals {
        if let Some(n) = entry_at(g as usize) {
            is_goal[n as usize] = true;
        }
    }
    if starts.is_empty() || !is_goal.iter().any(|&g| g) {
        return Err(fail("an end has no ring"));
    }

    // Shortest chain of centroids (Dijkstra over rings).
    let mut dist = vec![f64::INFINITY; nn];
    let mut pred = vec![u32::MAX; nn];
    let mut heap = BinaryHeap::new();
    for &s in &starts {
        dist[s as usize] = 0.0;
        heap.push(HeapItem { d: 0.0, v: s });
    }
    let mut goal = None;
    while let Some(HeapItem { d, v }) = heap.pop() {
        let u = v as usize;
        if d > dist[u] {
            continue;
        }
        if is_goal[u] {
            goal = Some(v);
            break;
        }
        for &x in &nadj[noff[u]..noff[u + 1]] {
            let nd = d + (pos[u] - pos[x as usize]).norm();
            if nd < dist[x as usize] {
                dist[x as usize] = nd;
                pred[x as usize] = v;
                heap.push(HeapItem { d: nd, v: x });
            }
        }
    }
    let goal = goal.ok_or_else(|| fail("no chain of rings joins the two ends"))?;
    let mut chain = vec![goal];
    let mut cur = goal;
    while pred[cur as usize] != u32::MAX && chain.len() <= nn {
        cur = pred[cur as usize];
        chain.push(cur);
    }
    chain.reverse();
    let last = chain.len() - 1;
    // Rings without area only connect (bridges, band edges): no position of their own.
    let kept: Vec<Ring> = chain
        .iter()
        .enumerate()
        .filter(|&(k, &i)| k == 0 || k == last || nodes[i as usize].area > 0.0)
        .map(|(_, &i)| Ring {
            pos: pos[i as usize],
            rms: nodes[i as usize].rms_radius(),
            level: (node_bin[i as usize] as f64 + 0.5) * w,
        })
        .collect();
    report.bins_used = kept.len();
    Ok(kept)
}

/// One ring of the chain: area centroid, rms radius about it, and its geodesic level (m).
#[derive(Clone, Copy)]
struct Ring {
    pos: Vector3<f64>,
    rms: f64,
    level: f64,
}

/// Drops the last rings of a blind end that are caps around its farthest point rather than
/// cross-sections: in a bent tube that point lies off the axis, on the outer side of the cap.
fn trim_cap(chain: &mut Vec<Ring>) {
    let Some(tip) = chain.last().map(|r| r.level) else {
        return;
    };
    let w = half_band(chain);
    for k in 0..CAP_MAX_TRIM {
        let n = chain.len();
        if n <= 3 {
            return;
        }
        let r = chain[n - 1];
        let from_tip = (tip - r.level).abs() + w;
        // The tip ring itself is a sliver whatever the shape.
        if k == 0 || r.rms >= CAP_RADIUS_RATIO * from_tip {
            chain.pop();
        } else {
            return;
        }
    }
}

/// Half a band (the tip lies about that far beyond the last ring's level).
fn half_band(chain: &[Ring]) -> f64 {
    match chain {
        [.., a, b] => 0.5 * (b.level - a.level).abs(),
        _ => 0.0,
    }
}

/// Unit tangent at the last point: derivative of the quadratic through the last point and the
/// points about 6 and 12 mm back along the line (a chord would lag behind a bend; the points of
/// a trimmed end are not evenly spaced).
fn end_tangent(line: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    let n = line.len();
    let p0 = *line.last()?;
    let mut s = 0.0;
    let mut back: Vec<(f64, Vector3<f64>)> = Vec::new();
    for i in (0..n - 1).rev() {
        s += (line[i + 1] - line[i]).norm();
        let want = TANGENT_STEP_M * (back.len() + 1) as f64;
        if s >= want {
            back.push((-s, line[i]));
            if back.len() == 2 {
                break;
            }
        }
    }
    let t = match back[..] {
        [(s1, p1), (s2, p2)] => {
            // Lagrange derivative at s = 0 through (0, p0), (s1, p1), (s2, p2).
            p0 * (-1.0 / s1 - 1.0 / s2)
                + p1 * (-s2 / (s1 * (s1 - s2)))
                + p2 * (-s1 / (s2 * (s2 - s1)))
        }
        [(_, p1)] => p0 - p1,
        _ => p0 - line[0],
    };
    t.try_normalize(1e-12)
}

/// Continues the line from its last point to the wall ahead (a blind end's tip).
///
/// The trimmed cap can end a centimetre before the tube does, and the tube may go on bending
/// there: the straight extension is filled with points that are re-centred like the chain, then
/// the tip is cast again from the last of them.
fn extend_to_wall(grid: &TriGrid, line: &mut Vec<Vector3<f64>>, radii: &[f64]) {
    let n = line.len();
    if n < 2 {
        return;
    }
    let r = radii.last().copied().unwrap_or(0.0);
    let reach = (2.0 * r).clamp(0.005, 0.06);
    let cast = |line: &[Vector3<f64>]| -> Option<Vector3<f64>> {
        let t = end_tangent(line)?;
        let p = *line.last()?;
        grid.cast(&p, &t, reach).map(|hit| p + t * hit)
    };
    let Some(tip) = cast(line) else {
        return;
    };
    let p = line[n - 1];
    let k = ((tip - p).norm() / EXTENSION_STEP_M).floor() as usize;
    if k >= 2 {
        for j in 1..k {
            line.push(p + (tip - p) * (j as f64 / k as f64));
        }
        let sub_radii = vec![r; line.len() - (n - 1)];
        let mut scratch = SkeletonReport::default();
        recentre(grid, &mut line[n - 1..], &sub_radii, &mut scratch);
    }
    let end = cast(line).unwrap_or(tip);
    line.push(end);
}

/// Laplacian smoothing with fixed ends.
fn smooth(p: &mut [Vector3<f64>], iterations: usize) {
    let n = p.len();
    if n < 3 {
        return;
    }
    let mut prev = p.to_vec();
    for _ in 0..iterations {
        prev.copy_from_slice(p);
        for i in 1..n - 1 {
            p[i] = prev[i - 1] * 0.25 + prev[i] * 0.5 + prev[i + 1] * 0.25;
        }
    }
}

fn polyline_length(p: &[Vector3<f64>]) -> f64 {
    p.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// Uniform resampling by arc length, both ends kept.
fn resample(p: &[Vector3<f64>], step: f64) -> Vec<Vector3<f64>> {
    let len = polyline_length(p);
    if p.is_empty() || len.is_nan() || len <= 0.0 {
        return p.to_vec();
    }
    let n = ((len / step).round() as usize).max(1);
    let ds = len / n as f64;
    let mut out = Vec::with_capacity(n + 1);
    out.push(p[0]);
    let mut seg = 0;
    let mut seg_start = 0.0;
    for i in 1..n {
        let s = i as f64 * ds;
        while seg + 1 < p.len() - 1 && seg_start + (p[seg + 1] - p[seg]).norm() < s {
            seg_start += (p[seg + 1] - p[seg]).norm();
            seg += 1;
        }
        let l = (p[seg + 1] - p[seg]).norm();
        let f = if l > 0.0 {
            ((s - seg_start) / l).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.push(p[seg] + (p[seg + 1] - p[seg]) * f);
    }
    if let Some(&last) = p.last() {
        out.push(last);
    }
    out
}

/// Triangles binned on a uniform grid, for ray casts.
struct TriGrid {
    origin: Vector3<f64>,
    h: f64,
    dims: [usize; 3],
    offsets: Vec<usize>,
    items: Vec<u32>,
    /// Per triangle: first vertex, both edges from it, largest squared edge (plain arrays: the
    /// ray test is the inner loop, and generic matrix code is slow in unoptimised test builds).
    geo: Vec<[f64; 10]>,
}

const GRID_MIN_CELL_M: f64 = 0.0025;
const GRID_MAX_CELLS: f64 = 2.0e6;

impl TriGrid {
    fn new(pts: &[Vector3<f64>], tris: &[[u32; 3]], alive: &[bool]) -> Option<TriGrid> {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for (t, &ok) in tris.iter().zip(alive) {
            if ok {
                for &v in t {
                    lo = lo.inf(&pts[v as usize]);
                    hi = hi.sup(&pts[v as usize]);
                }
            }
        }
        if lo.x.is_nan() || hi.x.is_nan() || lo.x > hi.x {
            return None;
        }
        let ext = hi - lo;
        let volume = (ext.x.max(1e-6)) * (ext.y.max(1e-6)) * (ext.z.max(1e-6));
        let mut h = GRID_MIN_CELL_M.max((volume / GRID_MAX_CELLS).cbrt());
        let max_items = 12 * tris.len() + 4096;
        let cell_range = |h: f64, t: &[u32; 3]| -> ([usize; 3], [usize; 3]) {
            let mut a = [0usize; 3];
            let mut b = [0usize; 3];
            for k in 0..3 {
                let (mut mn, mut mx) = (f64::INFINITY, f64::NEG_INFINITY);
                for &v in t {
                    mn = mn.min(pts[v as usize][k]);
                    mx = mx.max(pts[v as usize][k]);
                }
                a[k] = ((mn - lo[k]) / h) as usize;
                b[k] = ((mx - lo[k]) / h) as usize;
            }
            (a, b)
        };
        for _ in 0..40 {
            let items: usize = tris
                .iter()
                .zip(alive)
                .filter(|x| *x.1)
                .map(|(t, _)| {
                    let (a, b) = cell_range(h, t);
                    (0..3).map(|k| b[k] - a[k] + 1).product::<usize>()
                })
                .sum();
            if items <= max_items {
                break;
            }
            h *= 1.3;
        }
        let dims = [
            (ext.x / h) as usize + 1,
            (ext.y / h) as usize + 1,
            (ext.z / h) as usize + 1,
        ];
        let ncell = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
        if ncell as f64 > 4.0 * GRID_MAX_CELLS {
            return None;
        }
        let cell = |i: usize, j: usize, k: usize| (k * dims[1] + j) * dims[0] + i;
        // (cell, triangle) for every cell a triangle's box covers.
        let pairs = tris
            .iter()
            .zip(alive)
            .enumerate()
            .filter(|(_, (_, ok))| **ok)
            .flat_map(|(ti, (t, _))| {
                let (a, b) = cell_range(h, t);
                (a[2]..=b[2].min(dims[2] - 1)).flat_map(move |k| {
                    (a[1]..=b[1].min(dims[1] - 1)).flat_map(move |j| {
                        (a[0]..=b[0].min(dims[0] - 1))
                            .map(move |i| (cell(i, j, k) as u32, ti as u32))
                    })
                })
            });
        let (counts, items) = incidence(ncell, pairs);
        let geo = tris
            .iter()
            .map(|t| {
                let p0 = pts[t[0] as usize];
                let e1 = pts[t[1] as usize] - p0;
                let e2 = pts[t[2] as usize] - p0;
                let scale = e1.norm_squared().max(e2.norm_squared());
                [p0.x, p0.y, p0.z, e1.x, e1.y, e1.z, e2.x, e2.y, e2.z, scale]
            })
            .collect();
        Some(TriGrid {
            origin: lo,
            h,
            dims,
            offsets: counts,
            items,
            geo,
        })
    }

    /// Distance to the first triangle hit along the unit direction `dir`, up to `t_max`.
    fn cast(&self, o: &Vector3<f64>, dir: &Vector3<f64>, t_max: f64) -> Option<f64> {
        let (oa, da) = ([o.x, o.y, o.z], [dir.x, dir.y, dir.z]);
        // Clip the ray to the grid box.
        let hi = self.origin
            + Vector3::new(
                self.dims[0] as f64 * self.h,
                self.dims[1] as f64 * self.h,
                self.dims[2] as f64 * self.h,
            );
        let (mut t0, mut t1) = (0.0f64, t_max);
        for k in 0..3 {
            if dir[k].abs() < 1e-300 {
                if o[k] < self.origin[k] || o[k] > hi[k] {
                    return None;
                }
            } else {
                let a = (self.origin[k] - o[k]) / dir[k];
                let b = (hi[k] - o[k]) / dir[k];
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        if t0.is_nan() || t1.is_nan() || t0 > t1 {
            return None;
        }
        let p = o + dir * t0;
        let mut idx = [0usize; 3];
        let mut step = [0isize; 3];
        let mut t_next = [f64::INFINITY; 3];
        let mut t_delta = [f64::INFINITY; 3];
        for k in 0..3 {
            let c = ((p[k] - self.origin[k]) / self.h).floor();
            idx[k] = (c.max(0.0) as usize).min(self.dims[k] - 1);
            if dir[k] > 1e-300 {
                step[k] = 1;
                let edge = self.origin[k] + (idx[k] + 1) as f64 * self.h;
                t_next[k] = t0 + (edge - p[k]) / dir[k];
                t_delta[k] = self.h / dir[k];
            } else if dir[k] < -1e-300 {
                step[k] = -1;
                let edge = self.origin[k] + idx[k] as f64 * self.h;
                t_next[k] = t0 + (edge - p[k]) / dir[k];
                t_delta[k] = -self.h / dir[k];
            }
        }
        let mut best = f64::INFINITY;
        // Each step enters a new cell along one axis: never more steps than the grid is wide.
        for _ in 0..self.dims.iter().sum::<usize>() + 3 {
            let c = (idx[2] * self.dims[1] + idx[1]) * self.dims[0] + idx[0];
            let (s, e) = (self.offsets[c], self.offsets[c + 1]);
            for &ti in &self.items[s..e] {
                if let Some(th) = ray_triangle(&oa, &da, &self.geo[ti as usize])
                    && th < best
                    && th <= t_max
                {
                    best = th;
                }
            }
            let axis = if t_next[0] <= t_next[1] && t_next[0] <= t_next[2] {
                0
            } else if t_next[1] <= t_next[2] {
                1
            } else {
                2
            };
            let t_exit = t_next[axis];
            if best <= t_exit || t_exit.is_nan() || t_exit > t1 || step[axis] == 0 {
                break;
            }
            let ni = idx[axis] as isize + step[axis];
            if ni < 0 || ni as usize >= self.dims[axis] {
                break;
            }
            idx[axis] = ni as usize;
            t_next[axis] += t_delta[axis];
        }
        best.is_finite().then_some(best)
    }
}

fn sub3(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross3(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Möller-Trumbore, both faces: distance along the unit `dir`, if positive. `g` as in
/// `TriGrid::geo`.
fn ray_triangle(o: &[f64; 3], dir: &[f64; 3], g: &[f64; 10]) -> Option<f64> {
    let p0 = [g[0], g[1], g[2]];
    let e1 = [g[3], g[4], g[5]];
    let e2 = [g[6], g[7], g[8]];
    let q = cross3(dir, &e2);
    let det = dot3(&e1, &q);
    if det.is_nan() || det.abs() <= 1e-12 * g[9] {
        return None;
    }
    let inv = 1.0 / det;
    let s = sub3(o, &p0);
    let u = dot3(&s, &q) * inv;
    if !(-1e-9..=1.0 + 1e-9).contains(&u) {
        return None;
    }
    let r = cross3(&s, &e1);
    let v = dot3(dir, &r) * inv;
    if v < -1e-9 || u + v > 1.0 + 1e-9 {
        return None;
    }
    let t = dot3(&e2, &r) * inv;
    (t > 1e-9).then_some(t)
}

/// Moves chain points towards the centre of their cross-section (see the module documentation).
fn recentre(grid: &TriGrid, line: &mut [Vector3<f64>], radii: &[f64], report: &mut SkeletonReport) {
    let n = line.len();
    let mut moved = vec![0.0; n];
    let mut ever = vec![false; n];
    let dirs: Vec<(f64, f64)> = (0..RAY_DIRECTIONS)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / RAY_DIRECTIONS as f64;
            (a.cos(), a.sin())
        })
        .collect();
    let half = RAY_DIRECTIONS / 2;
    for _ in 0..RECENTRE_ITERATIONS {
        let before = line.to_vec();
        for i in 0..n {
            let (lo, hi) = (i.saturating_sub(1), (i + 1).min(n - 1));
            let tangent = before[hi] - before[lo];
            let Some(t) = tangent.try_normalize(1e-12) else {
                continue;
            };
            let helper = if t.x.abs() < 0.6 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            let Some(u) = t.cross(&helper).try_normalize(1e-12) else {
                continue;
            };
            let v = t.cross(&u);
            let r = radii.get(i).copied().unwrap_or(0.0);
            let reach = (3.0 * r).clamp(0.01, 0.15);
            let c = before[i];
            let hits: Vec<Option<f64>> = dirs
                .iter()
                .map(|&(cs, sn)| grid.cast(&c, &(u * cs + v * sn), reach))
                .collect();
            if hits.iter().flatten().count() < MIN_RAY_HITS {
                continue;
            }
            let mut centre = Vector3::zeros();
            let mut pairs = 0.0;
            let mut nearest = f64::INFINITY;
            for k in 0..half {
                if let (Some(p), Some(q)) = (hits[k], hits[k + half]) {
                    let (cs, sn) = dirs[k];
                    centre += (u * cs + v * sn) * (0.5 * (p - q));
                    pairs += 1.0;
                    nearest = nearest.min(p).min(q);
                }
            }
            if pairs < 1.0 {
                continue;
            }
            let mut delta = centre / pairs;
            let limit = 0.8 * nearest;
            if delta.norm() > limit {
                delta *= limit / delta.norm();
            }
            line[i] = c + delta;
            moved[i] += delta.norm();
            ever[i] = true;
        }
        smooth(line, 1);
    }
    report.points_not_recentred = ever.iter().filter(|&&e| !e).count();
    report.mean_recentre_shift_m = moved.iter().sum::<f64>() / n.max(1) as f64;
    report.max_recentre_shift_m = moved.iter().copied().fold(0.0, f64::max);
}

/// Compressed incidence lists: for each of `nv` vertices, the items of the `(vertex, item)`
/// pairs, in their order (`offsets[v]..offsets[v + 1]` indexes `items`).
fn incidence<T: Copy + Default>(
    nv: usize,
    pairs: impl Iterator<Item = (u32, T)> + Clone,
) -> (Vec<usize>, Vec<T>) {
    let mut offsets = vec![0usize; nv + 1];
    for (v, _) in pairs.clone() {
        offsets[v as usize + 1] += 1;
    }
    for v in 0..nv {
        offsets[v + 1] += offsets[v];
    }
    let mut fill = offsets.clone();
    let mut items = vec![T::default(); offsets[nv]];
    for (v, item) in pairs {
        items[fill[v as usize]] = item;
        fill[v as usize] += 1;
    }
    (offsets, items)
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;
    use std::path::{Path, PathBuf};

    use super::*;
    use crate::colon::mesh_io::parse_vtk;
    use crate::colon::path_io::load_midline_path;

    /// Centre, normal, binormal, radius.
    type RingFrame = (Vector3<f64>, Vector3<f64>, Vector3<f64>, f64);

    /// Tube around `axis` (rotation-minimising frames), `sides` vertices per ring, each end
    /// optionally closed by a hemisphere. Returns the mesh and the true axis (caps included).
    fn tube(
        axis: &[Vector3<f64>],
        radius: &dyn Fn(usize) -> f64,
        sides: usize,
        cap_start: bool,
        cap_end: bool,
    ) -> (SurfaceMesh, Vec<Vector3<f64>>) {
        let n = axis.len();
        let tangent = |i: usize| (axis[(i + 1).min(n - 1)] - axis[i.saturating_sub(1)]).normalize();
        let t0 = tangent(0);
        let helper = if t0.x.abs() < 0.6 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        // Parallel transport: project the previous normal onto each new normal plane.
        let mut nrm = t0.cross(&helper).normalize();
        let mut rings: Vec<RingFrame> = Vec::new();
        for (i, &c) in axis.iter().enumerate() {
            let t = tangent(i);
            nrm = (nrm - t * nrm.dot(&t)).normalize();
            rings.push((c, nrm, t.cross(&nrm), radius(i)));
        }
        let mut true_axis: Vec<Vector3<f64>> = axis.to_vec();
        let cap_rings = 8;
        let mut push_cap = |rings: &mut Vec<RingFrame>, at_start: bool| {
            let (c, u, v, r) = if at_start {
                rings[0]
            } else {
                rings[rings.len() - 1]
            };
            let t = if at_start {
                -tangent(0)
            } else {
                tangent(n - 1)
            };
            let mut extra = Vec::new();
            for j in 1..cap_rings {
                let phi = j as f64 / cap_rings as f64 * std::f64::consts::FRAC_PI_2;
                extra.push((c + t * (r * phi.sin()), u, v, r * phi.cos()));
            }
            extra.push((c + t * r, u, v, 0.0));
            if at_start {
                extra.reverse();
                true_axis.insert(0, c + t * r);
                rings.splice(0..0, extra);
            } else {
                true_axis.push(c + t * r);
                rings.extend(extra);
            }
        };
        if cap_start {
            push_cap(&mut rings, true);
        }
        if cap_end {
            push_cap(&mut rings, false);
        }
        let mut mesh = SurfaceMesh::default();
        let mut ring_start = Vec::new();
        for &(c, u, v, r) in &rings {
            ring_start.push(mesh.vertices.len() as u32);
            if r == 0.0 {
                mesh.vertices.push([c.x, c.y, c.z]);
                continue;
            }
            for k in 0..sides {
                let a = std::f64::consts::TAU * k as f64 / sides as f64;
                let p = c + (u * a.cos() + v * a.sin()) * r;
                mesh.vertices.push([p.x, p.y, p.z]);
            }
        }
        for i in 0..rings.len() - 1 {
            let (s0, s1) = (ring_start[i], ring_start[i + 1]);
            let (apex0, apex1) = (rings[i].3 == 0.0, rings[i + 1].3 == 0.0);
            for k in 0..sides as u32 {
                let k1 = (k + 1) % sides as u32;
                match (apex0, apex1) {
                    (true, false) => mesh.triangles.push([s0, s1 + k1, s1 + k]),
                    (false, true) => mesh.triangles.push([s0 + k, s0 + k1, s1]),
                    _ => {
                        mesh.triangles.push([s0 + k, s0 + k1, s1 + k1]);
                        mesh.triangles.push([s0 + k, s1 + k1, s1 + k]);
                    }
                }
            }
        }
        (mesh, true_axis)
    }

    fn seg_dist(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        let ab = b - a;
        let l2 = ab.norm_squared();
        let f = if l2 > 0.0 {
            ((p - a).dot(&ab) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (p - (a + ab * f)).norm()
    }

    fn dist_to_polyline(p: &Vector3<f64>, line: &[Vector3<f64>]) -> f64 {
        if line.len() == 1 {
            return (p - line[0]).norm();
        }
        line.windows(2)
            .map(|w| seg_dist(p, &w[0], &w[1]))
            .fold(f64::INFINITY, f64::min)
    }

    /// (mean, max) distance from the points of `from` to the polyline `to`: the segments next
    /// to the nearest vertex (k-d tree), exact for polylines this dense, and cheap in debug.
    fn one_way(from: &[Vector3<f64>], to: &[Vector3<f64>]) -> (f64, f64) {
        let tree = KdTree::new(to, (0..to.len() as u32).collect());
        let d: Vec<f64> = from
            .iter()
            .map(|p| {
                let Some((j, _)) = tree.nearest(to, p, f64::INFINITY) else {
                    return f64::INFINITY;
                };
                let (lo, hi) = (
                    (j as usize).saturating_sub(3),
                    (j as usize + 4).min(to.len()),
                );
                dist_to_polyline(p, &to[lo..hi])
            })
            .collect();
        (
            d.iter().sum::<f64>() / d.len() as f64,
            d.iter().copied().fold(0.0, f64::max),
        )
    }

    fn coords(p: &[Point3<f64>]) -> Vec<Vector3<f64>> {
        p.iter().map(|q| q.coords).collect()
    }

    /// Helix-like bent tube: 15 mm radius with haustra-like ripples, uneven ring spacing.
    fn helix_axis() -> Vec<Vector3<f64>> {
        let (r, pitch) = (0.1, 0.02);
        let mut out = Vec::new();
        let mut theta: f64 = 0.0;
        while theta < 4.0 {
            out.push(Vector3::new(
                r * theta.cos(),
                r * theta.sin(),
                pitch * theta,
            ));
            // 1-6 mm between rings, changing along the tube.
            let step_m = 0.0035 + 0.0025 * (3.0 * theta).sin();
            theta += step_m / (r * r + pitch * pitch).sqrt();
        }
        out
    }

    /// A coil of two turns whose neighbouring turns lie against each other (0.5 mm between the
    /// walls, not connected), 15 mm radius with haustral folds, collapsed to 1 mm for 30 mm.
    fn coil() -> (Vec<Vector3<f64>>, Vec<f64>) {
        let (big_r, r0, gap) = (0.06, 0.015, 0.0005);
        let c = (2.0 * r0 + gap) / std::f64::consts::TAU;
        let speed = (big_r * big_r + c * c).sqrt();
        let (mut axis, mut radii) = (Vec::new(), Vec::new());
        let (mut theta, mut s): (f64, f64) = (0.0, 0.0);
        while theta < 2.0 * std::f64::consts::TAU {
            axis.push(Vector3::new(
                big_r * theta.cos(),
                big_r * theta.sin(),
                c * theta,
            ));
            // Folds 25 mm apart, 30 % deep; the collapse is reached over 20 mm each side.
            let fold = 1.0 - 0.3 * (std::f64::consts::TAU * s / 0.025).sin().max(0.0).powi(4);
            let collapse = ((s - 0.35).abs() - 0.015).max(0.0) / 0.02;
            let r = if collapse >= 1.0 {
                r0 * fold
            } else {
                0.001 + (r0 * fold - 0.001) * collapse
            };
            radii.push(r);
            // 1-6 mm between rings, changing along the tube: very uneven triangles.
            let step_m = 0.0035 + 0.0025 * (3.0 * theta).sin();
            theta += step_m / speed;
            s += step_m;
        }
        (axis, radii)
    }

    #[test]
    fn touching_coil_axis_and_orientation() {
        let (axis, radii) = coil();
        let (mesh, truth) = tube(&axis, &|i| radii[i], 32, false, true);
        let (line, rep) = midline_from_surface(&mesh).expect("mid-line");
        let pts = coords(&line);
        let (mean, max) = one_way(&pts, &truth);
        eprintln!(
            "coil: {} triangles, {} points, mean {:.3} mm, max {:.3} mm, {rep:?}",
            mesh.triangles.len(),
            pts.len(),
            mean * 1e3,
            max * 1e3
        );
        assert!(mean < 0.001, "mean {mean}");
        assert!(max < 0.003, "max {max}");
        // Inside the collapsed stretch the line stays inside the 1 mm lumen.
        let collapsed: Vec<Vector3<f64>> = axis
            .iter()
            .zip(&radii)
            .filter(|(_, r)| **r < 0.0011)
            .map(|(p, _)| *p)
            .collect();
        assert!(collapsed.len() > 5);
        let inside = pts
            .iter()
            .filter(|p| collapsed.iter().any(|c| (*p - c).norm() < 0.003))
            .map(|p| dist_to_polyline(p, &truth))
            .fold(0.0, f64::max);
        assert!(inside < 0.001, "off axis by {inside} m in the collapse");
        assert!(rep.start_open, "{rep:?}");
        let start = (pts[0] - truth[0]).norm();
        let end = (pts[pts.len() - 1] - truth[truth.len() - 1]).norm();
        assert!(start < 0.003 && end < 0.005, "start {start} end {end}");
        let true_len = polyline_length(&truth);
        assert!(
            (rep.length_m - true_len).abs() < 0.01 * true_len,
            "{} vs {true_len}",
            rep.length_m
        );
        let spacing = rep.length_m / (pts.len() - 1) as f64;
        assert!((spacing - 0.001).abs() < 1e-4, "spacing {spacing}");
    }

    #[test]
    fn reversed_input_still_starts_at_the_open_end() {
        // The same tube with its open end at the far side of the vertex numbering.
        let axis: Vec<Vector3<f64>> = helix_axis().into_iter().rev().collect();
        let (mesh, truth) = tube(&axis, &|_| 0.012, 24, true, false);
        let (line, rep) = midline_from_surface(&mesh).expect("mid-line");
        let pts = coords(&line);
        let open_end = truth[truth.len() - 1];
        assert!((pts[0] - open_end).norm() < 0.005, "{rep:?}");
        assert!(one_way(&pts, &truth).0 < 0.001);
    }

    #[test]
    fn tube_open_at_both_ends() {
        let (mesh, truth) = tube(&helix_axis(), &|_| 0.012, 24, false, false);
        let (line, rep) = midline_from_surface(&mesh).expect("mid-line");
        let pts = coords(&line);
        let (mean, max) = one_way(&pts, &truth);
        assert!(mean < 0.001 && max < 0.003, "mean {mean} max {max}");
        assert!(rep.start_open && rep.end_open, "{rep:?}");
        assert!(rep.orientation.starts_with("both ends open"), "{rep:?}");
        // The helix rises: the lower end is its start.
        assert!((pts[0] - truth[0]).norm() < 0.003, "{rep:?}");
        assert!((pts[pts.len() - 1] - truth[truth.len() - 1]).norm() < 0.003);
    }

    #[test]
    fn two_pieces_with_a_gap_are_bridged() {
        let straight = |z0: f64, z1: f64| -> Vec<Vector3<f64>> {
            let n = ((z1 - z0) / 0.002).round() as usize;
            (0..=n)
                .map(|i| {
                    Vector3::new(
                        0.0,
                        0.01 * (z0 + (z1 - z0) * i as f64 / n as f64).sin(),
                        z0 + (z1 - z0) * i as f64 / n as f64,
                    )
                })
                .collect()
        };
        let (m1, t1) = tube(&straight(0.0, 0.1), &|_| 0.015, 32, false, false);
        let (m2, t2) = tube(&straight(0.1005, 0.2), &|_| 0.015, 32, false, true);
        let mesh = super::super::surface::join(&[m1.clone(), m2.clone()]);
        let (line, rep) = midline_from_surface(&mesh).expect("mid-line");
        eprintln!("two pieces: {rep:?}");
        assert_eq!(rep.components, 2);
        assert_eq!(rep.components_bridged, 1);
        assert!(
            rep.bridge_edges >= 16,
            "the junction is zipped: {}",
            rep.bridge_edges
        );
        assert!(
            (rep.max_bridge_m - 0.0005).abs() < 1e-4,
            "{}",
            rep.max_bridge_m
        );
        let truth: Vec<Vector3<f64>> = t1.into_iter().chain(t2).collect();
        let pts = coords(&line);
        let (mean, max) = one_way(&pts, &truth);
        assert!(mean < 0.001 && max < 0.003, "mean {mean} max {max}");
        assert!(
            (pts[0] - truth[0]).norm() < 0.005,
            "starts at the open end: {rep:?}"
        );
        assert!((rep.length_m - 0.215).abs() < 0.005, "{}", rep.length_m);
    }

    #[test]
    fn bad_meshes_are_errors() {
        assert!(midline_from_surface(&SurfaceMesh::default()).is_err());
        let one = SurfaceMesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            triangles: vec![[0, 1, 2]],
        };
        assert!(midline_from_surface(&one).is_err());
        let (mut m, _) = tube(&helix_axis(), &|_| 0.015, 16, false, true);
        m.triangles.push([0, 1, m.vertices.len() as u32]);
        assert!(midline_from_surface(&m).is_err(), "index out of range");
        let (mut m, _) = tube(&helix_axis(), &|_| 0.015, 16, false, true);
        m.vertices[3][1] = f64::NAN;
        assert!(midline_from_surface(&m).is_err(), "NaN");
        // Degenerate inputs: no panic, whatever the answer.
        let flat = SurfaceMesh {
            vertices: vec![[0.0; 3]; 8],
            triangles: vec![[0, 1, 2], [2, 3, 4], [4, 5, 6], [5, 6, 7], [0, 0, 1]],
        };
        assert!(midline_from_surface(&flat).is_err());
    }

    #[test]
    fn triangle_soup_does_not_panic() {
        // A deterministic pseudo-random soup of unconnected and connected triangles.
        let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for round in 0..12 {
            let nv = 3 + (next() % 300) as usize;
            let vertices: Vec<[f64; 3]> = (0..nv)
                .map(|_| {
                    let mut c = [0.0; 3];
                    for x in &mut c {
                        *x = (next() % 10_000) as f64
                            * 1e-4
                            * if round % 3 == 0 { 1e3 } else { 1.0 };
                    }
                    c
                })
                .collect();
            let triangles: Vec<[u32; 3]> = (0..(next() % 600))
                .map(|_| {
                    [
                        (next() % nv as u64) as u32,
                        (next() % nv as u64) as u32,
                        (next() % nv as u64) as u32,
                    ]
                })
                .collect();
            let _ = midline_from_surface(&SurfaceMesh {
                vertices,
                triangles,
            });
        }
    }

    fn colons_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("data/colons")
    }

    fn find_key<'a>(v: &'a serde_json::Value, key: &str) -> Option<&'a serde_json::Value> {
        match v {
            serde_json::Value::Object(m) => m
                .get(key)
                .or_else(|| m.values().find_map(|x| find_key(x, key))),
            serde_json::Value::Array(a) => a.iter().find_map(|x| find_key(x, key)),
            _ => None,
        }
    }

    /// A real colon: surface and published mid-line, metres. GCA models are in voxels: their
    /// pieces are joined (exactly equal positions welded) and scaled by the voxel size.
    fn load_real(name: &str) -> (SurfaceMesh, Vec<Vector3<f64>>) {
        let dir = colons_dir().join(name);
        if name == "hubmap-vhm" {
            let p = dir.join("large-intestine.vtk");
            let text = std::fs::read_to_string(&p).expect("read vtk");
            let mesh = parse_vtk(&p, &text).expect("parse vtk");
            let path = load_midline_path(&dir.join("large_intestine_path.jsn")).expect("path");
            return (mesh, path.points.iter().map(|q| q.coords).collect());
        }
        let json = std::fs::read_dir(&dir)
            .expect("model dir")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| p.extension().is_some_and(|x| x == "json"))
            .expect("model json");
        let model: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(json).expect("read json")).expect("json");
        let vox: Vec<f64> = find_key(&model, "voxel_size")
            .and_then(|v| v.as_array())
            .expect("voxel_size")
            .iter()
            .filter_map(|x| x.as_f64())
            .collect();
        assert_eq!(vox.len(), 3);
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir.join("SegmentedSurfaces"))
            .expect("surfaces")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "vtk"))
            .collect();
        files.sort();
        let mut mesh = SurfaceMesh::default();
        let mut index: HashMap<[u64; 3], u32> = HashMap::new();
        for f in &files {
            let text = std::fs::read_to_string(f).expect("read vtk");
            let piece = parse_vtk(f, &text).expect("parse vtk");
            let map: Vec<u32> = piece
                .vertices
                .iter()
                .map(|v| {
                    let key = [v[0].to_bits(), v[1].to_bits(), v[2].to_bits()];
                    *index.entry(key).or_insert_with(|| {
                        mesh.vertices
                            .push([v[0] * vox[0], v[1] * vox[1], v[2] * vox[2]]);
                        mesh.vertices.len() as u32 - 1
                    })
                })
                .collect();
            mesh.triangles.extend(
                piece
                    .triangles
                    .iter()
                    .map(|t| [map[t[0] as usize], map[t[1] as usize], map[t[2] as usize]]),
            );
        }
        let path = load_midline_path(&dir.join("Paths/large_intestine_path.jsn")).expect("path");
        let pts = path
            .points
            .iter()
            .map(|q| Vector3::new(q.x * vox[0], q.y * vox[1], q.z * vox[2]))
            .collect();
        (mesh, pts)
    }

    #[test]
    fn real_colons_against_published_paths() {
        for name in ["hubmap-vhm", "EdinGCA_3D_00020", "EdinGCA_3D_00060"] {
            let (mesh, published) = load_real(name);
            let (line, rep) = midline_from_surface(&mesh).expect("mid-line");
            let pts = coords(&line);
            let (m1, x1) = one_way(&pts, &published);
            let (m2, x2) = one_way(&published, &pts);
            let start_to_start = (pts[0] - published[0]).norm();
            let start_to_end = (pts[0] - published[published.len() - 1]).norm();
            let end_to_end = (pts[pts.len() - 1] - published[published.len() - 1]).norm();
            let end_to_start = (pts[pts.len() - 1] - published[0]).norm();
            eprintln!(
                "{name}: {} tris, computed->published mean {:.2} max {:.2} mm; \
                 published->computed mean {:.2} max {:.2} mm; Hausdorff {:.2} mm; \
                 length {:.3} m (published {:.3}); start-anus {:.1} mm, start-cecum {:.1} mm, \
                 end-cecum {:.1} mm, end-anus {:.1} mm; orientation {}; {:.3} s",
                mesh.triangles.len(),
                m1 * 1e3,
                x1 * 1e3,
                m2 * 1e3,
                x2 * 1e3,
                x1.max(x2) * 1e3,
                rep.length_m,
                polyline_length(&published),
                start_to_start * 1e3,
                start_to_end * 1e3,
                end_to_end * 1e3,
                end_to_start * 1e3,
                if start_to_start < start_to_end {
                    "correct"
                } else {
                    "reversed"
                },
                rep.seconds
            );
            eprintln!("  {rep:?}");
            // A third of the median lumen radius (10-16 mm): the published paths are themselves
            // hand-guided, not exactly centred (measured: 2.5-3.5 mm).
            assert!(m1 < 0.005 && m2 < 0.005, "{name}: mean {m1} / {m2}");
            // The ends may differ by a lobe: the published path ends at the appendix tip, the
            // farthest point may be the caecal pouch; the HuBMAP anal piece has a side lobe
            // 29 mm from the published start (measured Hausdorff: 11-14 mm).
            assert!(x1.max(x2) < 0.025, "{name}: Hausdorff {}", x1.max(x2));
            assert!(
                start_to_start < 0.04,
                "{name}: start {start_to_start} from the anus"
            );
            assert!(
                end_to_end < 0.04,
                "{name}: end {end_to_end} from the path end"
            );
            assert!(start_to_start < start_to_end, "{name}: reversed");
            let ratio = rep.length_m / polyline_length(&published);
            assert!((0.88..1.1).contains(&ratio), "{name}: length ratio {ratio}");
            // Per 100k triangles: well under 2 s optimised, 20 s in an unoptimised test build
            // (measured on two shared cores: 0.2-0.4 s and 3-5 s).
            let per_100k = if cfg!(debug_assertions) { 20.0 } else { 2.0 };
            let limit = per_100k * (mesh.triangles.len() as f64 / 1e5).max(1.0);
            assert!(rep.seconds < limit, "{name}: {} s", rep.seconds);
        }
    }
}
