//! Triangle rasterizer writing per-pixel attributes (1/z and attribute/z) with a z-test.
//!
//! Exact, crack-free coverage: vertices are snapped to 1/16 pixel and edge functions are
//! evaluated in i64 with a top-left fill rule, so two triangles sharing an edge never both
//! cover, nor both miss, a pixel centre. Screen coordinates are clamped to +-2^22 px (after
//! near-plane clipping a vertex can project far off screen); with 4 subpixel bits the edge
//! products stay below 2^55.

use super::kernels::{self, Cover, Kernel, LANES, Rows};
use super::{IMG_H, IMG_W};

/// Subpixel resolution of snapped vertex coordinates.
const SUB: f64 = 16.0;
/// Bounding boxes narrower than this test every pixel instead of solving for the span.
const SPAN_MIN_WIDTH: i64 = 8;
/// Clamp of projected coordinates, px.
const CLAMP_PX: f32 = 4_194_304.0;
/// Triangles whose snapped vertices all lie within this many subpixels of the image origin
/// (512 px) have edge functions below 2^30 over the whole image, so their rows go to the
/// kernels as i32 edge functions; others (vertices far off screen after near-plane clipping)
/// solve each row's span exactly in i64 first.
const SMALL_COORD: i64 = 1 << 13;

/// A vertex in camera space with its attributes and (when in front of the near plane) its
/// projection.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Vert {
    /// Camera-space position, m.
    pub x: f32,
    pub y: f32,
    pub z: f32,
    /// Texture coordinates in texels (around, along) and the Lambert factor.
    pub u: f32,
    pub v: f32,
    pub l: f32,
    /// Projection: screen position (px, pixel centres at i + 0.5) and 1/z.
    pub sx: f32,
    pub sy: f32,
    pub iz: f32,
    /// Snapped screen position (1/16 px units) and the samples of the attribute planes (1/z,
    /// u/z, v/z, l/z in f64): set with the projection, once per vertex rather than once per
    /// triangle using it (about six).
    pub px: i32,
    pub py: i32,
    pub w: [f64; 4],
    /// Frustum outcode: bit 0 behind the near plane, bits 1-4 outside the right, left, bottom,
    /// top planes. A triangle whose three outcodes share a bit is entirely outside.
    pub out: u8,
}

/// Projection parameters.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projector {
    pub focal_px: f32,
    pub cx: f32,
    pub cy: f32,
    pub near_m: f32,
    /// tan of the half field of view (the image edges).
    pub tan_half_fov: f32,
}

impl Projector {
    #[inline]
    pub fn outcode(&self, v: &Vert) -> u8 {
        let e = v.z * self.tan_half_fov;
        (v.z < self.near_m) as u8
            | ((v.x > e) as u8) << 1
            | ((v.x < -e) as u8) << 2
            | ((v.y > e) as u8) << 3
            | ((v.y < -e) as u8) << 4
    }

    #[inline]
    pub fn project(&self, v: &mut Vert) {
        let iz = 1.0 / v.z;
        v.iz = iz;
        v.sx = (self.cx + self.focal_px * v.x * iz).clamp(-CLAMP_PX, CLAMP_PX);
        v.sy = (self.cy + self.focal_px * v.y * iz).clamp(-CLAMP_PX, CLAMP_PX);
        // |sx|, |sy| <= 2^22 px: snapped, within i32.
        v.px = snap(v.sx) as i32;
        v.py = snap(v.sy) as i32;
        let izf = iz as f64;
        v.w = [izf, v.u as f64 * izf, v.v as f64 * izf, v.l as f64 * izf];
    }
}

/// Per-pixel attribute buffers (structure of arrays, so the shading pass vectorises). The four
/// attribute buffers hold `LANES` padding entries past the image for the vector row kernel.
#[derive(Debug, Clone)]
pub(crate) struct Targets {
    /// The row kernel (AVX2 where the CPU has it).
    pub kernel: Kernel,
    /// 1/z; 0 where nothing was drawn.
    pub inv_z: Vec<f32>,
    pub u_z: Vec<f32>,
    pub v_z: Vec<f32>,
    pub l_z: Vec<f32>,
    /// Shading scratch: light gain, texel storage index and texel RGB per pixel.
    pub gain: Vec<f32>,
    pub addr: Vec<u32>,
    pub texel: Vec<u32>,
}

impl Targets {
    pub fn new() -> Targets {
        let n = IMG_W * IMG_H;
        let padded = n + LANES;
        Targets {
            kernel: Kernel::detect(),
            inv_z: vec![0.0; padded],
            u_z: vec![0.0; padded],
            v_z: vec![0.0; padded],
            l_z: vec![0.0; padded],
            gain: vec![0.0; n],
            addr: vec![0; n],
            texel: vec![0; n],
        }
    }

    pub fn clear(&mut self) {
        self.inv_z.fill(0.0);
    }
}

/// Counters for one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RasterStats {
    /// Triangles submitted.
    pub triangles: u32,
    /// Triangles that reached pixel setup (front-facing, in front, touching a pixel centre).
    pub rasterized: u32,
    /// Triangles clipped by the near plane.
    pub clipped: u32,
    /// Pixels inside rasterized triangles (overdraw included).
    pub pixels: u32,
    /// Rows of bounding boxes visited.
    pub rows: u32,
}

/// Interpolate a vertex on the segment a-b at the near plane.
#[inline]
fn clip_edge(a: &Vert, b: &Vert, near: f32, proj: &Projector) -> Vert {
    let t = (near - a.z) / (b.z - a.z);
    let mut v = Vert {
        x: a.x + (b.x - a.x) * t,
        y: a.y + (b.y - a.y) * t,
        z: near,
        u: a.u + (b.u - a.u) * t,
        v: a.v + (b.v - a.v) * t,
        l: a.l + (b.l - a.l) * t,
        ..Vert::default()
    };
    proj.project(&mut v);
    v.out = proj.outcode(&v);
    v
}

/// Submit one triangle (camera-space vertices, projected where `z >= near`).
/// `cull`: drop triangles facing away from the camera.
#[inline]
pub(crate) fn triangle(
    t: &mut Targets,
    stats: &mut RasterStats,
    proj: &Projector,
    cull: bool,
    a: &Vert,
    b: &Vert,
    c: &Vert,
) {
    stats.triangles += 1;
    if a.out & b.out & c.out != 0 {
        return;
    }
    let near = proj.near_m;
    let ina = a.z >= near;
    let inb = b.z >= near;
    let inc = c.z >= near;
    if ina && inb && inc {
        setup(t, stats, cull, a, b, c);
        return;
    }
    if !ina && !inb && !inc {
        return;
    }
    stats.clipped += 1;
    // Sutherland-Hodgman against z = near: at most 4 output vertices, kept in order.
    let src = [a, b, c];
    let mut out = [Vert::default(); 4];
    let mut n = 0;
    for i in 0..3 {
        let p = src[i];
        let q = src[(i + 1) % 3];
        let pin = p.z >= near;
        let qin = q.z >= near;
        if pin {
            out[n] = *p;
            n += 1;
        }
        if pin != qin {
            out[n] = clip_edge(p, q, near, proj);
            n += 1;
        }
    }
    if n >= 3 {
        setup(t, stats, cull, &out[0], &out[1], &out[2]);
    }
    if n == 4 {
        setup(t, stats, cull, &out[0], &out[2], &out[3]);
    }
}

/// Nearest subpixel (ties up), without a libm call (`f64::round` is one on baseline x86-64).
#[inline]
fn snap(v: f32) -> i64 {
    let t = v as f64 * SUB + 0.5;
    let i = t as i64;
    if (i as f64) > t { i - 1 } else { i }
}

/// The four attribute planes a(x, y) = a0 + dx * x + dy * y over the triangle (screen space,
/// px), from the vertices' samples `w`. Written attribute-parallel so the four are one vector
/// operation each where the CPU has the width (the same IEEE operations either way).
#[inline(always)]
fn planes(x: [f64; 3], y: [f64; 3], w: [&[f64; 4]; 3], inv_area: f64) -> [(f64, f64, f64); 4] {
    let (e1x, e1y, e2x, e2y) = (x[1] - x[0], y[1] - y[0], x[2] - x[0], y[2] - y[0]);
    let mut c = [0.0; 4];
    let mut dx = [0.0; 4];
    let mut dy = [0.0; 4];
    for p in 0..4 {
        let (d1, d2) = (w[1][p] - w[0][p], w[2][p] - w[0][p]);
        dx[p] = (d1 * e2y - d2 * e1y) * inv_area;
        dy[p] = (d2 * e1x - d1 * e2x) * inv_area;
        c[p] = w[0][p] - dx[p] * x[0] - dy[p] * y[0];
    }
    [0, 1, 2, 3].map(|p| (c[p], dx[p], dy[p]))
}

/// Rasterize a triangle whose vertices are all in front of the near plane.
#[inline]
fn setup(t: &mut Targets, stats: &mut RasterStats, cull: bool, a: &Vert, b: &Vert, c: &Vert) {
    match t.kernel {
        Kernel::Scalar => setup_with(Kernel::Scalar, t, stats, cull, a, b, c),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx2` is only chosen where the CPU has its features (`detect`).
        Kernel::Avx2 => unsafe { setup_avx2(t, stats, cull, a, b, c) },
    }
}

/// The setup compiled for the AVX2 kernel's CPUs, with the kernel inlined: the triangle's
/// constants stay in registers, and the four planes are one 4-wide f64 operation each (the
/// same IEEE operations as the portable build, so the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
fn setup_avx2(t: &mut Targets, stats: &mut RasterStats, cull: bool, a: &Vert, b: &Vert, c: &Vert) {
    setup_with(Kernel::Avx2, t, stats, cull, a, b, c)
}

#[inline(always)]
fn setup_with(
    kernel: Kernel,
    t: &mut Targets,
    stats: &mut RasterStats,
    cull: bool,
    a: &Vert,
    b: &Vert,
    c: &Vert,
) {
    let mut v = [a, b, c];
    let mut px = [a.px as i64, b.px as i64, c.px as i64];
    let mut py = [a.py as i64, b.py as i64, c.py as i64];
    // Quick reject: no pixel centre (i * SUB + SUB / 2 in snapped units) inside the bounding
    // box of the snapped vertices.
    let sub = SUB as i64;
    let half = sub / 2;
    let x0 = (px[0].min(px[1]).min(px[2]) - half + sub - 1)
        .div_euclid(sub)
        .max(0);
    let x1 = (px[0].max(px[1]).max(px[2]) - half)
        .div_euclid(sub)
        .min(IMG_W as i64 - 1);
    let y0 = (py[0].min(py[1]).min(py[2]) - half + sub - 1)
        .div_euclid(sub)
        .max(0);
    let y1 = (py[0].max(py[1]).max(py[2]) - half)
        .div_euclid(sub)
        .min(IMG_H as i64 - 1);
    if x0 > x1 || y0 > y1 {
        return;
    }
    let mut area = (px[1] - px[0]) * (py[2] - py[0]) - (py[1] - py[0]) * (px[2] - px[0]);
    if area == 0 {
        return;
    }
    // Positive area in this convention (y down) is a triangle whose normal points away from
    // the camera: a back face.
    if area > 0 {
        if cull {
            return;
        }
    } else {
        v.swap(1, 2);
        px.swap(1, 2);
        py.swap(1, 2);
        area = -area;
    }
    stats.rasterized += 1;

    // Edge i runs from vertex i to vertex i+1; inside where all E >= bias.
    let mut e_row = [0i64; 3];
    let mut step_x = [0i64; 3];
    let mut step_y = [0i64; 3];
    let sx0 = x0 * sub + half;
    let sy0 = y0 * sub + half;
    for i in 0..3 {
        let j = (i + 1) % 3;
        let (dx, dy) = (px[j] - px[i], py[j] - py[i]);
        let top_left = dy < 0 || (dy == 0 && dx > 0);
        let bias = if top_left { 0 } else { 1 };
        e_row[i] = dx * (sy0 - py[i]) - dy * (sx0 - px[i]) - bias;
        step_x[i] = -dy * sub;
        step_y[i] = dx * sub;
    }

    let fx = [px[0] as f64 / SUB, px[1] as f64 / SUB, px[2] as f64 / SUB];
    let fy = [py[0] as f64 / SUB, py[1] as f64 / SUB, py[2] as f64 / SUB];
    let inv_area = (SUB * SUB) / area as f64;
    // u, v and light are interpolated perspective-correct: as attribute / z, like 1 / z itself.
    let planes = planes(fx, fy, [&v[0].w, &v[1].w, &v[2].w], inv_area);
    let width = x1 - x0;
    stats.rows += (y1 - y0 + 1) as u32;
    let mut rows = Rows {
        x0: x0 as u32,
        y0: y0 as u32,
        y1: y1 as u32,
        width: width as u32,
        planes,
        cover: Cover::Span { k0: 0, k1: 0 },
    };
    let small = px.iter().chain(py.iter()).all(|c| c.abs() <= SMALL_COORD);
    if small {
        // |E| < 2^30 anywhere in the image (see SMALL_COORD): exact in i32.
        rows.cover = Cover::Edges {
            e: e_row.map(|v| v as i32),
            step_x: step_x.map(|v| v as i32),
            step_y: step_y.map(|v| v as i32),
        };
        stats.pixels += kernels::draw(kernel, t, &rows);
        return;
    }
    for y in y0..=y1 {
        // Exact span of this row where all three edge functions are >= 0:
        // E(k) = e + step * k for pixel x0 + k. Narrow boxes: test every pixel (cheaper than
        // three integer divisions).
        let mut k0 = 0i64;
        let mut k1 = width;
        if width < SPAN_MIN_WIDTH {
            let mut e = e_row;
            let mut first = -1i64;
            let mut last = -2i64;
            for k in 0..=width {
                if (e[0] | e[1] | e[2]) >= 0 {
                    if first < 0 {
                        first = k;
                    }
                    last = k;
                }
                e[0] += step_x[0];
                e[1] += step_x[1];
                e[2] += step_x[2];
            }
            // A row of a triangle is one contiguous span (convexity).
            k0 = first.max(0);
            k1 = last;
        } else {
            for i in 0..3 {
                let (e, st) = (e_row[i], step_x[i]);
                if st > 0 {
                    // k >= ceil(-e / st)
                    k0 = k0.max((-e).div_euclid(st) + ((-e).rem_euclid(st) != 0) as i64);
                } else if st < 0 {
                    // k <= floor(e / -st)
                    k1 = k1.min(e.div_euclid(-st));
                } else if e < 0 {
                    k1 = -1;
                }
            }
        }
        e_row[0] += step_y[0];
        e_row[1] += step_y[1];
        e_row[2] += step_y[2];
        if k0 > k1 {
            continue;
        }
        rows.y0 = y as u32;
        rows.y1 = y as u32;
        rows.cover = Cover::Span {
            k0: k0 as u32,
            k1: k1 as u32,
        };
        stats.pixels += kernels::draw(kernel, t, &rows);
    }
}
