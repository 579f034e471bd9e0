//! Triangle mesh of the wall (for the physics collider): rings of the tube, triangles facing into
//! the lumen, open at the anus, closed by a fan at the cecum cap tip.

use super::Colon;

pub(crate) fn build(
    colon: &Colon,
    ring_step_m: f64,
    sides: usize,
) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let sides = sides.max(3);
    let n = colon.samples.len();
    let step = ((ring_step_m / colon.ds_m).round() as usize).max(1);
    let mut rings: Vec<usize> = (0..n - 1).step_by(step).collect();
    rings.push(n - 1);
    let mut verts = Vec::with_capacity(rings.len() * sides);
    let mut tris = Vec::with_capacity(rings.len() * sides * 2);
    let tip_radius_eps = colon.ds_m * 1e-3;
    let last_is_point = colon.samples[n - 1].radius_m <= tip_radius_eps;
    let ring_count = if last_is_point {
        rings.len() - 1
    } else {
        rings.len()
    };
    for &ri in &rings[..ring_count] {
        let c = &colon.samples[ri];
        let b = c.binormal();
        for k in 0..sides {
            let th = std::f64::consts::TAU * k as f64 / sides as f64;
            let p = c.position + (c.normal * th.cos() + b * th.sin()) * c.radius_m;
            verts.push([p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    let idx = |ring: usize, k: usize| (ring * sides + (k % sides)) as u32;
    for r in 0..ring_count.saturating_sub(1) {
        for k in 0..sides {
            // Ring r is nearer the anus. (A_k, B_k, A_k+1) has normal t x e_theta = -e_radial.
            tris.push([idx(r, k), idx(r + 1, k), idx(r, k + 1)]);
            tris.push([idx(r, k + 1), idx(r + 1, k), idx(r + 1, k + 1)]);
        }
    }
    if last_is_point {
        let tip = colon.samples[n - 1].position;
        let apex = verts.len() as u32;
        verts.push([tip.x as f32, tip.y as f32, tip.z as f32]);
        let r = ring_count - 1;
        for k in 0..sides {
            tris.push([idx(r, k), apex, idx(r, k + 1)]);
        }
    }
    (verts, tris)
}
