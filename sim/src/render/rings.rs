//! Choosing which rings of the tube to draw (window of arc length around the camera, level of
//! detail along and around the tube), building their camera-space vertices lazily, and
//! triangulating the strips between consecutive rings.

use nalgebra::{Matrix3, Point3, Vector3};

use super::raster::{Projector, RasterStats, Targets, Vert, triangle};
use crate::colon::{Colon, TEXEL_LENGTH_M, TEXTURE_U};

/// Finest number of sides per ring; coarser levels use every 2nd, 4th, 8th vertex so that rings
/// of different levels share vertex angles (the strip zipper stays crack-free).
pub(crate) const MAX_SIDES: usize = 64;
const SIDE_LEVELS: [usize; 4] = [8, 16, 32, 64];

/// One ring chosen for this frame.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Ring {
    /// Centerline sample index.
    pub j: usize,
    pub sides: usize,
    /// Offset of its `sides + 1` vertices in the vertex buffer, or `u32::MAX` if not built yet.
    pub vbase: u32,
    /// Bit i set: the ring's bounding sphere is entirely outside frustum plane i.
    pub outside: u8,
    /// Camera-space centre and radius.
    pub c: [f32; 3],
    pub r: f32,
}

/// Camera-space transform and LOD parameters of one frame.
pub(crate) struct View {
    /// World to camera rotation (rows are the camera axes in world coordinates).
    pub rot: Matrix3<f64>,
    pub origin: Point3<f64>,
    pub proj: Projector,
    /// Allowed geometric error per metre of distance (lod_error_px / focal_px).
    pub err_per_m: f64,
    /// Sine and cosine of the half field of view (side planes of the frustum).
    pub half_fov_sin: f32,
    pub half_fov_cos: f32,
    /// Texture row offset (texels) subtracted from the along coordinate to keep f32 small.
    pub v_base: f64,
    /// `sag_per_radius()`, computed once per renderer.
    pub sag_per_radius: [f64; SIDE_LEVELS.len()],
}

/// Sag of an N-gon inscribed in a unit circle, 1 - cos(pi / N), per entry of `SIDE_LEVELS`
/// (the level of detail chooses among them for every ring of every frame).
pub(crate) fn sag_per_radius() -> [f64; SIDE_LEVELS.len()] {
    SIDE_LEVELS.map(|n| 1.0 - (std::f64::consts::PI / n as f64).cos())
}

/// Scratch buffers reused every frame.
#[derive(Debug, Clone)]
pub(crate) struct RingScratch {
    pub verts: Vec<Vert>,
    cos: [f32; MAX_SIDES + 1],
    sin: [f32; MAX_SIDES + 1],
}

impl RingScratch {
    pub fn new(max_rings: usize) -> RingScratch {
        let mut cos = [0.0; MAX_SIDES + 1];
        let mut sin = [0.0; MAX_SIDES + 1];
        for k in 0..=MAX_SIDES {
            let th = std::f64::consts::TAU * k as f64 / MAX_SIDES as f64;
            cos[k] = th.cos() as f32;
            sin[k] = th.sin() as f32;
        }
        RingScratch {
            verts: Vec::with_capacity(max_rings * (MAX_SIDES + 1)),
            cos,
            sin,
        }
    }
}

#[inline]
fn to_cam(view: &View, v: &Vector3<f64>) -> [f32; 3] {
    let r = view.rot * v;
    [r.x as f32, r.y as f32, r.z as f32]
}

/// Make a ring record: camera-space bounding sphere, frustum outcodes, sides from LOD.
fn make_ring(colon: &Colon, view: &View, j: usize) -> (Ring, f64) {
    let s = &colon.centerline()[j];
    let c = view.rot * (s.position - view.origin);
    let r = s.radius_m;
    // Exact distance from the camera to the ring circle: axial offset a and radial offset rho
    // of the camera relative to the ring give sqrt(a^2 + (r - rho)^2).
    let q = view.origin - s.position;
    let a = q.dot(&s.tangent);
    let rho = (q - s.tangent * a).norm();
    let dist = (a * a + (r - rho) * (r - rho)).sqrt().max(5e-4);
    let allowed = view.err_per_m * dist;
    // Sag of an N-gon inscribed in a circle: r (1 - cos(pi / N)).
    let mut sides = MAX_SIDES;
    for (&n, &unit_sag) in SIDE_LEVELS.iter().zip(&view.sag_per_radius) {
        let sag = r * unit_sag;
        if sag <= allowed {
            sides = n;
            break;
        }
    }
    let (cx, cy, cz, rf) = (c.x as f32, c.y as f32, c.z as f32, r as f32);
    let (sn, cs) = (view.half_fov_sin, view.half_fov_cos);
    let mut outside = 0u8;
    if cz + rf < view.proj.near_m {
        outside |= 1;
    }
    if cx * cs - cz * sn > rf {
        outside |= 2;
    }
    if -cx * cs - cz * sn > rf {
        outside |= 4;
    }
    if cy * cs - cz * sn > rf {
        outside |= 8;
    }
    if -cy * cs - cz * sn > rf {
        outside |= 16;
    }
    (
        Ring {
            j,
            sides,
            vbase: u32::MAX,
            outside,
            c: [cx, cy, cz],
            r: rf,
        },
        allowed,
    )
}

/// Walk from ring `start` in direction `dir` (+1 towards the cecum, -1 towards the anus) up to
/// `end` (inclusive), choosing the ring step from the LOD tables.
pub(crate) fn walk(
    colon: &Colon,
    view: &View,
    start: usize,
    end: usize,
    dir: isize,
    out: &mut Vec<Ring>,
) {
    out.clear();
    let lod = colon.lod();
    let mut j = start;
    loop {
        let (ring, allowed) = make_ring(colon, view, j);
        out.push(ring);
        if j == end {
            break;
        }
        let remaining = if dir > 0 { end - j } else { j - end };
        let mut level = 0usize;
        for l in (1..crate::colon::LOD_LEVELS).rev() {
            let step = 1usize << l;
            if !j.is_multiple_of(step) || step > remaining {
                continue;
            }
            let piece_start = if dir > 0 { j } else { j - step };
            if (lod.error_m(l, piece_start) as f64) <= allowed {
                level = l;
                break;
            }
        }
        let step = 1usize << level;
        j = if dir > 0 { j + step } else { j - step };
    }
}

/// Build the camera-space vertices of a ring (once per frame).
fn ensure_vertices(colon: &Colon, view: &View, sc: &mut RingScratch, ring: &mut Ring) {
    if ring.vbase != u32::MAX {
        return;
    }
    ring.vbase = sc.verts.len() as u32;
    let s = &colon.centerline()[ring.j];
    let n = to_cam(view, &s.normal);
    let b = to_cam(view, &s.binormal());
    let t = to_cam(view, &s.tangent);
    let dr = colon.radius_slopes()[ring.j] as f32;
    let norm = 1.0 / (1.0 + dr * dr).sqrt();
    let r = ring.r;
    let [cx, cy, cz] = ring.c;
    let v_along = ((ring.j as f64 * colon.spacing_m()) / TEXEL_LENGTH_M - view.v_base) as f32;
    let stride = MAX_SIDES / ring.sides;
    let near = view.proj.near_m;
    for k in 0..=ring.sides {
        let (co, si) = (sc.cos[k * stride], sc.sin[k * stride]);
        let e = [
            co * n[0] + si * b[0],
            co * n[1] + si * b[1],
            co * n[2] + si * b[2],
        ];
        let p = [cx + r * e[0], cy + r * e[1], cz + r * e[2]];
        // Inward normal of the surface of revolution: (-e + r' t) / sqrt(1 + r'^2).
        let nin = [
            (dr * t[0] - e[0]) * norm,
            (dr * t[1] - e[1]) * norm,
            (dr * t[2] - e[2]) * norm,
        ];
        let len = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt().max(1e-9);
        let lambert = (-(nin[0] * p[0] + nin[1] * p[1] + nin[2] * p[2]) / len).max(0.0);
        let mut v = Vert {
            x: p[0],
            y: p[1],
            z: p[2],
            u: (TEXTURE_U * k / ring.sides) as f32,
            v: v_along,
            l: lambert,
            ..Vert::default()
        };
        if v.z >= near {
            view.proj.project(&mut v);
        }
        v.out = view.proj.outcode(&v);
        sc.verts.push(v);
    }
}

/// Triangulate and rasterize the strip between rings `a` (nearer the anus) and `b`.
///
/// Triangles face into the lumen: with two vertices on ring A (angles i < j) and one on B the
/// order is (A_i, B_m, A_j); with two on B and one on A it is (B_i, B_j, A_m). Rings with
/// different side counts are zipped: each coarse edge fans over its fine edges.
#[allow(clippy::too_many_arguments)]
pub(crate) fn strip(
    colon: &Colon,
    view: &View,
    sc: &mut RingScratch,
    targets: &mut Targets,
    stats: &mut RasterStats,
    cull: bool,
    a: &mut Ring,
    b: &mut Ring,
) {
    if a.outside & b.outside != 0 {
        return;
    }
    ensure_vertices(colon, view, sc, a);
    ensure_vertices(colon, view, sc, b);
    let proj = &view.proj;
    let va = a.vbase as usize;
    let vb = b.vbase as usize;
    let verts = &sc.verts;
    let av = |k: usize| &verts[va + k];
    let bv = |k: usize| &verts[vb + k];
    if a.sides == b.sides {
        for k in 0..a.sides {
            triangle(targets, stats, proj, cull, av(k), bv(k), av(k + 1));
            triangle(targets, stats, proj, cull, bv(k), bv(k + 1), av(k + 1));
        }
    } else if a.sides > b.sides {
        let q = a.sides / b.sides;
        for k in 0..b.sides {
            let f0 = k * q;
            for i in f0..f0 + q / 2 {
                triangle(targets, stats, proj, cull, av(i), bv(k), av(i + 1));
            }
            triangle(targets, stats, proj, cull, bv(k), bv(k + 1), av(f0 + q / 2));
            for i in f0 + q / 2..f0 + q {
                triangle(targets, stats, proj, cull, av(i), bv(k + 1), av(i + 1));
            }
        }
    } else {
        let q = b.sides / a.sides;
        for k in 0..a.sides {
            let f0 = k * q;
            for i in f0..f0 + q / 2 {
                triangle(targets, stats, proj, cull, bv(i), bv(i + 1), av(k));
            }
            triangle(targets, stats, proj, cull, av(k), bv(f0 + q / 2), av(k + 1));
            for i in f0 + q / 2..f0 + q {
                triangle(targets, stats, proj, cull, bv(i), bv(i + 1), av(k + 1));
            }
        }
    }
}
