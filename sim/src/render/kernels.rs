//! Row kernels of the rasterizer: the rows of one triangle into the attribute targets, eight
//! pixels at a time where the CPU has AVX2, one at a time elsewhere.
//!
//! The tube is drawn as many small triangles (about 1,500 reach pixel setup per frame, a dozen
//! pixels each, two or three per row), so the cost of a row matters more than the cost of a
//! pixel: the vector kernel takes a whole triangle per call, keeps its constants in registers,
//! and does a row of up to eight pixels in one step with no branch per pixel.
//!
//! Both kernels compute every pixel the same way, so a frame is bit for bit the same on every
//! CPU (tested): coverage by exact integer edge functions; a row's attributes from the planes
//! in f64 at its left pixel, `(a0 + ax * x) + ay * y`, then `a + d * k` in f32 for the pixel k to
//! its right (a multiply then an add, never fused); the z-test `z > stored 1/z`.

use super::IMG_W;
use super::raster::Targets;

/// Pixels per vector step; the targets carry this many padding entries so a step that starts
/// on the last pixel of the image stays inside them.
pub(crate) const LANES: usize = 8;

/// One triangle's rows: the bounding box, the attribute planes and the edge functions.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rows {
    /// Left column and first and last rows of the box, px (inside the image).
    pub x0: u32,
    pub y0: u32,
    pub y1: u32,
    /// Last column offset from `x0`.
    pub width: u32,
    /// Planes of 1/z, u/z, v/z, l/z: value at (x, y) = `(c + dx * x) + dy * y`, x and y at
    /// pixel centres.
    pub planes: [(f64, f64, f64); 4],
    pub cover: Cover,
}

/// Which pixels of each row the triangle covers.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Cover {
    /// Edge functions at the box's top-left pixel and their steps per pixel along x and y: a
    /// pixel is covered where all three are >= 0. The caller guarantees they fit in i32 over
    /// the whole box plus LANES pixels.
    Edges {
        e: [i32; 3],
        step_x: [i32; 3],
        step_y: [i32; 3],
    },
    /// One row (`y0 == y1`) whose exact span `k0..=k1` (offsets from `x0`) the caller solved.
    Span { k0: u32, k1: u32 },
}

/// The kernel a renderer uses, chosen once from the CPU's features.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kernel {
    Scalar,
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub fn detect() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            return Kernel::Avx2;
        }
        Kernel::Scalar
    }

    pub fn name(self) -> &'static str {
        match self {
            Kernel::Scalar => "scalar",
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => "avx2",
        }
    }
}

/// Draws the rows; returns the covered pixels (before the z-test).
///
/// Panics if the box does not lie inside the image (a caller bug, never input-dependent).
#[inline(always)]
pub(crate) fn draw(kernel: Kernel, t: &mut Targets, r: &Rows) -> u32 {
    // The vector kernel reads and writes LANES entries from the start of each row: the padding
    // makes that in bounds for boxes inside the image, and this check makes it sound for all.
    let last = r.y1 as usize * IMG_W + r.x0 as usize + r.width as usize;
    let len = t
        .inv_z
        .len()
        .min(t.u_z.len())
        .min(t.v_z.len())
        .min(t.l_z.len());
    assert!(
        r.y0 <= r.y1 && r.x0 as usize + r.width as usize <= IMG_W && last + LANES <= len,
        "raster box outside the targets"
    );
    match kernel {
        Kernel::Scalar => draw_scalar(t, r),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx2` is only chosen where the CPU has AVX2 (`detect`), and the
        // assertion above keeps every vector access inside the four targets.
        Kernel::Avx2 => unsafe {
            match r.cover {
                Cover::Edges { e, step_x, step_y } if (r.width as usize) < LANES => {
                    avx2::draw_narrow(t, r, e, step_x, step_y)
                }
                _ => avx2::draw(t, r),
            }
        },
    }
}

/// The attributes at the centre of pixel (x, y) and their steps along x.
#[inline(always)]
fn row_start(planes: &[(f64, f64, f64); 4], x: u32, y: u32) -> ([f32; 4], [f32; 4]) {
    let (cx, cy) = (x as f64 + 0.5, y as f64 + 0.5);
    (
        planes.map(|p| ((p.0 + p.1 * cx) + p.2 * cy) as f32),
        planes.map(|p| p.1 as f32),
    )
}

fn draw_scalar(t: &mut Targets, r: &Rows) -> u32 {
    let mut covered = 0;
    for y in r.y0..=r.y1 {
        let (a, d) = row_start(&r.planes, r.x0, y);
        let idx0 = y as usize * IMG_W + r.x0 as usize;
        // The offsets to visit, and the edge functions at this row's left pixel.
        let (lo, hi, mut e) = match r.cover {
            Cover::Edges { e, step_y, .. } => {
                let yi = (y - r.y0) as i32;
                (0, r.width, [0, 1, 2].map(|i| e[i] + step_y[i] * yi))
            }
            Cover::Span { k0, k1 } => (k0, k1, [0; 3]),
        };
        let mut seen = false;
        for k in lo..=hi {
            if let Cover::Edges { step_x, .. } = r.cover {
                let inside = (e[0] | e[1] | e[2]) >= 0;
                for i in 0..3 {
                    e[i] += step_x[i];
                }
                if !inside {
                    // A row of a triangle is one contiguous span (convexity).
                    if seen {
                        break;
                    }
                    continue;
                }
                seen = true;
            }
            covered += 1;
            let kf = k as f32;
            let z = a[0] + d[0] * kf;
            let i = idx0 + k as usize;
            if z > t.inv_z[i] {
                t.inv_z[i] = z;
                t.u_z[i] = a[1] + d[1] * kf;
                t.v_z[i] = a[2] + d[2] * kf;
                t.l_z[i] = a[3] + d[3] * kf;
            }
        }
    }
    covered
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::asm;
    use std::arch::x86_64::*;

    use super::{Cover, IMG_W, LANES, Rows, Targets};

    /// The AVX2 kernel: per row, the four attributes in one f64 vector; per LANES pixels, the
    /// edge tests and the z-test in i32 and f32 vectors, blended into the targets.
    ///
    /// # Safety
    /// The CPU must have AVX2, and for every row y of the box `y * IMG_W + x0 + width + LANES`
    /// must not exceed the length of any of the four targets.
    #[target_feature(enable = "avx2,popcnt")]
    #[inline]
    pub(super) unsafe fn draw(t: &mut Targets, r: &Rows) -> u32 {
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let lane_f = _mm256_cvtepi32_ps(lane);
        let plane = |f: fn(&(f64, f64, f64)) -> f64| {
            let p = r.planes.map(|p| f(&p));
            _mm256_setr_pd(p[0], p[1], p[2], p[3])
        };
        let (pc, px, py) = (plane(|p| p.0), plane(|p| p.1), plane(|p| p.2));
        let d = r.planes.map(|p| _mm256_set1_ps(p.1 as f32));
        let cx = _mm256_set1_pd(r.x0 as f64 + 0.5);
        let (edges, mut e, sy, sx8, lo, hi) = match r.cover {
            Cover::Edges { e, step_x, step_y } => {
                let v = |i: usize| {
                    _mm256_add_epi32(
                        _mm256_set1_epi32(e[i]),
                        _mm256_mullo_epi32(_mm256_set1_epi32(step_x[i]), lane),
                    )
                };
                (
                    true,
                    [v(0), v(1), v(2)],
                    step_y.map(|s| _mm256_set1_epi32(s)),
                    step_x.map(|s| _mm256_set1_epi32(s * LANES as i32)),
                    0,
                    r.width,
                )
            }
            Cover::Span { k0, k1 } => {
                let z = _mm256_setzero_si256();
                (false, [z; 3], [z; 3], [z; 3], k0, k1)
            }
        };
        let targets = [
            t.inv_z.as_mut_ptr(),
            t.u_z.as_mut_ptr(),
            t.v_z.as_mut_ptr(),
            t.l_z.as_mut_ptr(),
        ];
        let mut covered = 0;
        for y in r.y0..=r.y1 {
            let idx0 = y as usize * IMG_W + r.x0 as usize;
            let mut ec = e;
            let mut c = lo;
            // The row's attributes at its left pixel, computed at its first covered step: the
            // corners of a small triangle's box are often rows it does not touch.
            let mut a = [_mm256_setzero_ps(); 4];
            let mut row_started = false;
            while c <= hi {
                // Lanes past the row's end are never covered.
                let mut inside = _mm256_cmpgt_epi32(_mm256_set1_epi32((hi - c) as i32 + 1), lane);
                if edges {
                    let any_negative = _mm256_or_si256(_mm256_or_si256(ec[0], ec[1]), ec[2]);
                    inside = _mm256_andnot_si256(_mm256_srai_epi32::<31>(any_negative), inside);
                    for i in 0..3 {
                        ec[i] = _mm256_add_epi32(ec[i], sx8[i]);
                    }
                }
                let bits = _mm256_movemask_ps(_mm256_castsi256_ps(inside));
                if bits != 0 {
                    if !row_started {
                        // (c + dx * x) + dy * y for the four planes at once, rounded to f32 as
                        // `as` does.
                        let cy = _mm256_set1_pd(y as f64 + 0.5);
                        let a4 = _mm256_cvtpd_ps(_mm256_add_pd(
                            _mm256_add_pd(pc, _mm256_mul_pd(px, cx)),
                            _mm256_mul_pd(py, cy),
                        ));
                        a = [
                            _mm256_broadcastss_ps(a4),
                            _mm256_broadcastss_ps(_mm_permute_ps::<0b01>(a4)),
                            _mm256_broadcastss_ps(_mm_permute_ps::<0b10>(a4)),
                            _mm256_broadcastss_ps(_mm_permute_ps::<0b11>(a4)),
                        ];
                        row_started = true;
                    }
                    covered += bits.count_ones();
                    let k = _mm256_add_ps(_mm256_set1_ps(c as f32), lane_f);
                    let at = idx0 + c as usize;
                    // SAFETY: at + LANES <= idx0 + width + LANES, within every target (caller).
                    let old = unsafe { _mm256_loadu_ps(targets[0].add(at)) };
                    let z = _mm256_add_ps(a[0], _mm256_mul_ps(d[0], k));
                    let nearer = _mm256_cmp_ps::<_CMP_GT_OQ>(z, old);
                    let m = _mm256_and_ps(_mm256_castsi256_ps(inside), nearer);
                    // Load, blend, store rather than a masked store: masked stores are
                    // microcoded and slow on AMD's Zen cores. Unselected lanes (past the row,
                    // or farther) write back what they read. The empty `asm!` hides the loaded
                    // value's origin (in a register, unlike `black_box`, which goes through
                    // memory) so the compiler cannot fuse the three back into a masked store.
                    let mut old = old;
                    // SAFETY: an empty instruction sequence on a register.
                    unsafe {
                        asm!("/* {0} */", inout(ymm_reg) old, options(pure, nomem, nostack, preserves_flags))
                    };
                    // SAFETY: as the load above.
                    unsafe {
                        _mm256_storeu_ps(targets[0].add(at), _mm256_blendv_ps(old, z, m));
                        for j in 1..4 {
                            let v = _mm256_add_ps(a[j], _mm256_mul_ps(d[j], k));
                            let mut o = _mm256_loadu_ps(targets[j].add(at));
                            asm!("/* {0} */", inout(ymm_reg) o, options(pure, nomem, nostack, preserves_flags));
                            _mm256_storeu_ps(targets[j].add(at), _mm256_blendv_ps(o, v, m));
                        }
                    }
                }
                c += LANES as u32;
            }
            if edges {
                for i in 0..3 {
                    e[i] = _mm256_add_epi32(e[i], sy[i]);
                }
            }
        }
        covered
    }

    /// Boxes narrower than LANES pixels, nearly all of the tube's triangles (2-3 pixels per
    /// row): the row's coverage from one vector edge test, then each covered pixel alone, its
    /// four attributes in one 4-wide vector, read and written with 4-byte accesses. Wide
    /// loads and stores cost more here than the pixels (measured: the row kernels 9 % faster),
    /// likely because the next triangle of a strip reads the pixels beside the ones this one
    /// wrote, and a wide load overlapping an offset pending store waits for it to reach the
    /// cache. Every pixel gets the same operations on the same values as in `draw` and
    /// `draw_scalar`, so the same bits.
    ///
    /// # Safety
    /// As `draw`, with the box narrower than LANES pixels.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    pub(super) unsafe fn draw_narrow(
        t: &mut Targets,
        r: &Rows,
        e: [i32; 3],
        step_x: [i32; 3],
        step_y: [i32; 3],
    ) -> u32 {
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let in_box = _mm256_cmpgt_epi32(_mm256_set1_epi32(r.width as i32 + 1), lane);
        let mut ev = [0, 1, 2].map(|i| {
            _mm256_add_epi32(
                _mm256_set1_epi32(e[i]),
                _mm256_mullo_epi32(_mm256_set1_epi32(step_x[i]), lane),
            )
        });
        let sy = step_y.map(|s| _mm256_set1_epi32(s));
        let plane = |f: fn(&(f64, f64, f64)) -> f64| {
            let p = r.planes.map(|p| f(&p));
            _mm256_setr_pd(p[0], p[1], p[2], p[3])
        };
        let (pc, px, py) = (plane(|p| p.0), plane(|p| p.1), plane(|p| p.2));
        let pcx = _mm256_add_pd(pc, _mm256_mul_pd(px, _mm256_set1_pd(r.x0 as f64 + 0.5)));
        let p1 = r.planes.map(|p| p.1 as f32);
        let d = _mm_setr_ps(p1[0], p1[1], p1[2], p1[3]);
        let (inv_z, u_z, v_z, l_z) = (
            t.inv_z.as_mut_ptr(),
            t.u_z.as_mut_ptr(),
            t.v_z.as_mut_ptr(),
            t.l_z.as_mut_ptr(),
        );
        let mut covered = 0;
        for y in r.y0..=r.y1 {
            let any_negative = _mm256_or_si256(_mm256_or_si256(ev[0], ev[1]), ev[2]);
            let inside = _mm256_andnot_si256(_mm256_srai_epi32::<31>(any_negative), in_box);
            for i in 0..3 {
                ev[i] = _mm256_add_epi32(ev[i], sy[i]);
            }
            let mut bits = _mm256_movemask_ps(_mm256_castsi256_ps(inside)) as u32;
            if bits == 0 {
                continue;
            }
            covered += bits.count_ones();
            // (c + dx * x) + dy * y for the four planes at once, rounded to f32 as `as` does.
            let a = _mm256_cvtpd_ps(_mm256_add_pd(
                pcx,
                _mm256_mul_pd(py, _mm256_set1_pd(y as f64 + 0.5)),
            ));
            let idx0 = y as usize * IMG_W + r.x0 as usize;
            while bits != 0 {
                let k = bits.trailing_zeros();
                bits &= bits - 1;
                let v = _mm_add_ps(a, _mm_mul_ps(d, _mm_set1_ps(k as f32)));
                let mut w = [0f32; 4];
                // SAFETY: a local array of four.
                unsafe { _mm_storeu_ps(w.as_mut_ptr(), v) };
                let i = idx0 + k as usize;
                // SAFETY: pixel i lies in the box, inside the image (caller).
                unsafe {
                    if w[0] > *inv_z.add(i) {
                        *inv_z.add(i) = w[0];
                        *u_z.add(i) = w[1];
                        *v_z.add(i) = w[2];
                        *l_z.add(i) = w[3];
                    }
                }
            }
        }
        covered
    }
}
