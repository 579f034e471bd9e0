//! The camera's frames, bit for bit, against hashes recorded before the rasterizer was made
//! faster: a change of a single pixel's colour or depth bits changes the hash. The frames feed the
//! policy, so a change of frames needs a learning bench; a speed-up must not change them.
//!
//! If a change of frames is deliberate, re-record the hashes from the failure message (and say
//! so with the learning bench that measured it).

use hippo_sim::colon::Colon;
use hippo_sim::render::{CameraConfig, Frame, Renderer, centerline_poses, perturbed_poses};
use nalgebra::{Isometry3, Translation3};

/// Per preset colon: the hash of all its frames (see `poses`), recorded with the rasterizer of
/// main at 75c84ae.
const GOLDEN: [(u8, u64); 3] = [
    (1, 0x59a5_f0b9_3b4e_ab7c),
    (2, 0x5072_867b_f2a2_bb3a),
    (3, 0x3142_964b_0e8c_1b75),
];

/// FNV-1a over the RGB bytes and the depth bits of a frame, chained over frames.
fn hash_frame(mut h: u64, f: &Frame) -> u64 {
    const PRIME: u64 = 0x0000_0100_0000_01B3;
    let depth_bytes = f.depth_m.iter().flat_map(|d| d.to_bits().to_le_bytes());
    for b in f.rgb.iter().copied().chain(depth_bytes) {
        h = (h ^ b as u64).wrapping_mul(PRIME);
    }
    h
}

/// Off-axis tilted poses (small and clipped triangles), on the axis along the colon, and cameras
/// at, just inside and pushed through the wall (huge near triangles, no culling).
fn poses(colon: &Colon) -> Vec<Isometry3<f64>> {
    let mut poses = perturbed_poses(colon, 60, 23);
    poses.extend(centerline_poses(colon, colon.length_m() / 12.0));
    for s in [0.05, 0.3, 0.6, 0.9] {
        let c = colon.sample_at(s);
        for frac in [0.9, 0.97, 1.0, 1.3] {
            let off = c.normal * (frac * c.radius_m);
            poses.push(Isometry3::from_parts(
                Translation3::from(c.position.coords + off),
                colon.pose_at(s).rotation,
            ));
        }
    }
    poses
}

fn hash_frames(colon: &Colon, vector_kernels: bool) -> u64 {
    let mut renderer = Renderer::new(&CameraConfig::default());
    renderer.set_vector_kernels(vector_kernels);
    let mut frame = Frame::new();
    let mut h = 0xCBF2_9CE4_8422_2325;
    for p in poses(colon) {
        renderer.render(colon, &p, &mut frame);
        h = hash_frame(h, &frame);
    }
    h
}

#[test]
fn frames_are_the_recorded_ones_with_both_kernels() {
    let mut got = Vec::new();
    for (preset, _) in GOLDEN {
        let colon = Colon::preset(preset).expect("preset colon");
        let vector = hash_frames(&colon, true);
        let portable = hash_frames(&colon, false);
        assert_eq!(
            vector, portable,
            "preset {preset}: vector and portable kernels differ"
        );
        got.push((preset, vector));
    }
    let expected = GOLDEN.to_vec();
    assert_eq!(
        got, expected,
        "frames changed: got {got:#x?}, recorded {expected:#x?}"
    );
}
