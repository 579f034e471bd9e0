//! Target detection on hand-made depth maps (exact centroids, the 5 % boundary, two regions).

use hippo_sim::render::{IMG_H, IMG_W};
use hippo_sim::target::{Detector, TargetConfig, detect};

const NEAR: f32 = 0.01;

fn map() -> Vec<f32> {
    vec![NEAR; IMG_W * IMG_H]
}

/// Fill a rectangle [x0, x1) x [y0, y1) with depth `d`.
fn rect(m: &mut [f32], x0: usize, x1: usize, y0: usize, y1: usize, d: f32) {
    for y in y0..y1 {
        for x in x0..x1 {
            m[y * IMG_W + x] = d;
        }
    }
}

#[test]
fn exact_centroid_and_normalisation() {
    let mut m = map();
    // 40 x 30 = 1200 px at 0.1 m: pixel centres x 10.5..49.5, y 60.5..89.5.
    rect(&mut m, 10, 50, 60, 90, 0.1);
    let cfg = TargetConfig::default();
    let t = detect(&m, &cfg);
    assert!(t.visible);
    assert_eq!(t.largest_area_px, 1200);
    assert_eq!(t.target_area_px, 1200);
    assert_eq!(t.regions, 1);
    assert!((t.p_px[0] - 30.0).abs() < 1e-4, "{:?}", t.p_px);
    assert!((t.p_px[1] - 75.0).abs() < 1e-4, "{:?}", t.p_px);
    assert!((t.d_m - 0.1).abs() < 1e-6);
    // x = (30 - 64) / 64, y = (75 - 64) / 64, d = 2 * 0.1 / 0.2 - 1 = 0, L = 1.
    let want = [-34.0 / 64.0, 11.0 / 64.0, 0.0, 1.0];
    for k in 0..4 {
        assert!(
            (t.vector[k] - want[k]).abs() < 1e-5,
            "{:?} vs {want:?}",
            t.vector
        );
    }
}

#[test]
fn visibility_threshold_is_strictly_above_five_percent() {
    // 5 % of 16,384 = 819.2 pixels: 819 is lost, 820 is visible.
    let cfg = TargetConfig::default();
    let mut d = Detector::new(&cfg);
    for (area, visible) in [(819usize, false), (820, true)] {
        let mut m = map();
        // 20 full rows of 40, then the remainder on the next row: one connected region.
        let full = area / 40;
        rect(&mut m, 0, 40, 0, full, 0.08);
        rect(&mut m, 0, area % 40, full, full + 1, 0.08);
        let t = d.detect(&m);
        assert_eq!(t.largest_area_px as usize, area);
        assert_eq!(t.visible, visible, "area {area}");
        assert_eq!(t.vector[3], if visible { 1.0 } else { -1.0 });
    }
}

#[test]
fn two_regions_largest_decides_visibility_farthest_gives_target() {
    let mut m = map();
    // Large but shallower region (1,600 px at 5 cm) and a smaller deeper one (400 px at 15 cm),
    // separated by near pixels.
    rect(&mut m, 0, 40, 0, 40, 0.05);
    rect(&mut m, 100, 120, 100, 120, 0.15);
    let t = detect(&m, &TargetConfig::default());
    assert_eq!(t.regions, 2);
    assert_eq!(t.largest_area_px, 1600);
    assert!(t.visible);
    assert_eq!(t.target_area_px, 400);
    assert!(
        (t.p_px[0] - 110.0).abs() < 1e-4 && (t.p_px[1] - 110.0).abs() < 1e-4,
        "{:?}",
        t.p_px
    );
    assert!((t.d_m - 0.15).abs() < 1e-6);
}

#[test]
fn diagonal_pixels_are_not_connected() {
    // 4-connectivity: a checkerboard of far pixels is all single-pixel regions.
    let mut m = map();
    for y in 0..10 {
        for x in 0..10 {
            if (x + y) % 2 == 0 {
                m[y * IMG_W + x] = 0.1;
            }
        }
    }
    let t = detect(&m, &TargetConfig::default());
    assert_eq!(t.regions, 50);
    assert_eq!(t.largest_area_px, 1);
    assert!(!t.visible);
}

#[test]
fn specks_do_not_steer_and_infinity_is_far_nan_is_not() {
    let mut m = map();
    // Main lumen: nothing hit (infinite depth), 900 px; a 10 px speck deeper than the clamp
    // would otherwise win "farthest".
    rect(&mut m, 50, 80, 50, 80, f32::INFINITY);
    rect(&mut m, 0, 10, 0, 1, 0.19);
    // NaN pixels are never far.
    rect(&mut m, 0, 128, 127, 128, f32::NAN);
    let cfg = TargetConfig::default();
    let t = detect(&m, &cfg);
    assert_eq!(t.regions, 2);
    assert_eq!(t.target_area_px, 900);
    assert!(t.visible);
    // Infinite depths are clamped to max_depth_m: d = 0.2 -> +1.
    assert!((t.d_m - cfg.max_depth_m).abs() < 1e-6);
    assert!((t.vector[2] - 1.0).abs() < 1e-6);
    assert!((t.p_px[0] - 65.0).abs() < 1e-4 && (t.p_px[1] - 65.0).abs() < 1e-4);
}

#[test]
fn nothing_far_and_wrong_size() {
    let t = detect(&map(), &TargetConfig::default());
    assert!(!t.visible);
    assert_eq!(t.regions, 0);
    assert_eq!(t.p_px, [64.0, 64.0]);
    assert_eq!(t.vector, [0.0, 0.0, -1.0, -1.0]);
    let t = detect(&[0.5; 10], &TargetConfig::default());
    assert!(!t.visible);
    assert_eq!(t.regions, 0);
}

#[test]
fn far_threshold_is_strict_and_configurable() {
    let mut m = map();
    rect(&mut m, 0, 128, 0, 10, 0.03);
    assert_eq!(TargetConfig::default().far_depth_m, 0.025);
    let cfg = TargetConfig {
        far_depth_m: 0.03,
        ..TargetConfig::default()
    };
    // Exactly at the threshold is not far.
    assert_eq!(detect(&m, &cfg).regions, 0);
    let lower = TargetConfig {
        far_depth_m: 0.029,
        ..cfg
    };
    let t = detect(&m, &lower);
    assert_eq!(t.largest_area_px, 1280);
    assert!(t.visible);
}
