//! The camera: accuracy against an independent analytic reference (sphere tracing of the
//! tube's implicit surface, no rasterization), determinism, no holes, robustness.

use hippo_sim::colon::Colon;
use hippo_sim::render::{
    CameraConfig, Frame, IMG_H, IMG_W, Renderer, centerline_poses, perturbed_poses,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// Reference depth along the view axis for pixel (x, y): march the ray on the wall distance,
/// then bisect the sign change. `None`: no wall within `max_t` or the ray leaves the window
/// the renderer draws.
fn reference_depth(
    c: &Colon,
    pose: &Isometry3<f64>,
    focal: f64,
    x: usize,
    y: usize,
    s_cam: f64,
    window: f64,
) -> Option<f64> {
    let dir_cam = Vector3::new(
        (x as f64 + 0.5 - 64.0) / focal,
        (y as f64 + 0.5 - 64.0) / focal,
        1.0,
    );
    let dir = (pose.rotation * dir_cam).normalize();
    let o = Point3::from(pose.translation.vector);
    let inside = |t: f64, hint: &mut f64| {
        let p = o + dir * t;
        let pr = c.project(&p, Some(*hint));
        *hint = pr.s_m;
        (c.wall_distance_m(&p, Some(pr.s_m)), pr.s_m)
    };
    let mut hint = s_cam;
    let (mut t, max_t) = (0.0, 0.5);
    let (mut d, _) = inside(0.0, &mut hint);
    if d <= 0.0 {
        return None;
    }
    loop {
        // Half the wall distance: it is an approximation of the Euclidean distance near bends.
        let step = (0.5 * d).max(2e-5);
        let (d1, s1) = inside(t + step, &mut hint);
        if (s1 - s_cam).abs() > window - 0.005 {
            return None;
        }
        if d1 <= 0.0 {
            let (mut a, mut b) = (t, t + step);
            for _ in 0..26 {
                let m = 0.5 * (a + b);
                let mut h = hint;
                if inside(m, &mut h).0 > 0.0 {
                    a = m;
                } else {
                    b = m;
                }
            }
            return Some(0.5 * (a + b) * dir.dot(&(pose.rotation * Vector3::z())));
        }
        t += step;
        d = d1;
        if t > max_t {
            return None;
        }
    }
}

#[test]
fn depth_matches_analytic_reference() {
    let cfg = CameraConfig::default();
    let mut errs = Vec::new();
    let (mut missing, mut extra, mut compared) = (0usize, 0usize, 0usize);
    for id in [1u8, 2] {
        let c = Colon::preset(id).unwrap();
        let mut r = Renderer::new(&cfg);
        let focal = r.focal_px();
        let mut f = Frame::new();
        let mut poses = perturbed_poses(&c, 8, 99);
        poses.extend(centerline_poses(&c, 0.4));
        for pose in &poses {
            r.render(&c, pose, &mut f);
            let s_cam = c.project(&Point3::from(pose.translation.vector), None).s_m;
            for y in (1..IMG_H).step_by(7) {
                for x in (2..IMG_W).step_by(7) {
                    let got = f.depth_m[y * IMG_W + x] as f64;
                    let want = reference_depth(&c, pose, focal, x, y, s_cam, cfg.window_m);
                    match want {
                        Some(w) if got.is_finite() => {
                            errs.push((got - w).abs());
                        }
                        Some(w) if w < 0.3 => missing += 1,
                        Some(_) => {}
                        None if got.is_finite() && got < 0.3 => extra += 1,
                        None => {}
                    }
                    compared += 1;
                }
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    let p95 = errs[errs.len() * 95 / 100];
    let over_1mm = errs.iter().filter(|&&e| e > 1e-3).count() as f64 / errs.len() as f64;
    println!(
        "render vs reference over {compared} rays ({} hits): depth error median {:.4} mm, p95 {:.4} mm, \
         {:.2} % > 1 mm, {missing} missing, {extra} extra",
        errs.len(),
        median * 1e3,
        p95 * 1e3,
        over_1mm * 100.0
    );
    assert!(median < 1e-4, "median depth error {median}");
    assert!(p95 < 1e-3, "p95 depth error {p95}");
    assert!(over_1mm < 0.02);
    assert!(
        (missing as f64) < 0.002 * compared as f64,
        "missing {missing}"
    );
    assert!((extra as f64) < 0.002 * compared as f64, "extra {extra}");
}

#[test]
fn deterministic_frames_independent_of_history() {
    let c = Colon::preset(3).unwrap();
    let cfg = CameraConfig::default();
    let poses = perturbed_poses(&c, 5, 3);
    let mut a = Renderer::new(&cfg);
    let mut fa = Frame::new();
    a.render(&c, &poses[2], &mut fa);
    // Another renderer that first rendered elsewhere (its ring hint points elsewhere).
    let mut b = Renderer::new(&cfg);
    let mut fb = Frame::new();
    b.render(&c, &poses[4], &mut fb);
    b.render(&c, &poses[0], &mut fb);
    b.render(&c, &poses[2], &mut fb);
    assert_eq!(fa, fb);
    // Depth noise: seeded, reproducible after reseed, different from exact depth.
    let noisy = CameraConfig {
        depth_noise_rel: 0.05,
        depth_noise_seed: 9,
        ..cfg.clone()
    };
    let mut n1 = Renderer::new(&noisy);
    let mut g1 = Frame::new();
    n1.render(&c, &poses[2], &mut g1);
    let mut n2 = Renderer::new(&noisy);
    let mut g2 = Frame::new();
    n2.render(&c, &poses[1], &mut g2);
    n2.reseed(9);
    n2.render(&c, &poses[2], &mut g2);
    assert_eq!(g1.depth_m, g2.depth_m);
    assert_eq!(g1.rgb, fa.rgb);
    let rel: Vec<f64> = fa
        .depth_m
        .iter()
        .zip(&g1.depth_m)
        .filter(|(a, _)| a.is_finite())
        .map(|(a, b)| (*b as f64 / *a as f64) - 1.0)
        .collect();
    let mean = rel.iter().sum::<f64>() / rel.len() as f64;
    let sd = (rel.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / rel.len() as f64).sqrt();
    assert!(
        mean.abs() < 0.003 && (sd - 0.05).abs() < 0.005,
        "noise mean {mean} sd {sd}"
    );
}

/// Count pixels with no depth whose four neighbours all have depth (rasterization holes).
fn holes(f: &Frame) -> usize {
    let mut n = 0;
    for y in 1..IMG_H - 1 {
        for x in 1..IMG_W - 1 {
            let i = y * IMG_W + x;
            if !f.depth_m[i].is_finite()
                && [i - 1, i + 1, i - IMG_W, i + IMG_W]
                    .iter()
                    .all(|&j| f.depth_m[j].is_finite())
            {
                n += 1;
            }
        }
    }
    n
}

#[test]
fn no_holes_near_the_wall_and_lumen_is_dark() {
    let c = Colon::preset(2).unwrap();
    let mut r = Renderer::new(&CameraConfig::default());
    let mut f = Frame::new();
    let mut total = 0;
    for k in 0..30 {
        let s = 0.05 + k as f64 * 0.045;
        let cs = c.sample_at(s);
        for gap in [0.0003, 0.002] {
            // Camera `gap` from the wall, looking along the tube, and tilted towards the wall.
            let p = cs.position + cs.normal * (c.radius_at(s) - gap).min(0.9 * cs.radius_m);
            let base = c.pose_at(s).rotation;
            for tilt in [0.0, 0.5] {
                let rot = base * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt);
                r.render(
                    &c,
                    &Isometry3::from_parts(Translation3::from(p.coords), rot),
                    &mut f,
                );
                total += holes(&f);
            }
        }
    }
    assert_eq!(total, 0, "hole pixels");
    // On the axis looking down the lumen: the centre is far and dark, the border near and lit.
    r.render(&c, &c.pose_at(0.5), &mut f);
    let centre = f.depth_m[64 * IMG_W + 64];
    let border = f.depth_m[64 * IMG_W + 1];
    assert!(
        centre > 0.03 && border < 0.03,
        "centre {centre} border {border}"
    );
    let lum = |i: usize| f.rgb[3 * i] as u32 + f.rgb[3 * i + 1] as u32 + f.rgb[3 * i + 2] as u32;
    assert!(lum(64 * IMG_W + 64) < lum(64 * IMG_W + 1));
}

#[test]
fn camera_outside_or_far_away_does_not_panic() {
    let c = Colon::preset(1).unwrap();
    let mut r = Renderer::new(&CameraConfig::default());
    let mut f = Frame::new();
    let cs = c.sample_at(0.4);
    // Pushed through the wall by 3 mm: walls are drawn from both sides (something is seen).
    let out = cs.position + cs.normal * (cs.radius_m + 0.003);
    r.render(
        &c,
        &Isometry3::from_parts(Translation3::from(out.coords), c.pose_at(0.4).rotation),
        &mut f,
    );
    assert!(f.depth_m.iter().any(|d| d.is_finite()));
    // Far outside the colon, and then a jump back inside: the ring search recovers.
    r.render(&c, &Isometry3::translation(5.0, 5.0, 5.0), &mut f);
    r.render(&c, &c.pose_at(0.9), &mut f);
    let mut fresh = Frame::new();
    Renderer::new(&CameraConfig::default()).render(&c, &c.pose_at(0.9), &mut fresh);
    assert_eq!(f, fresh);
    // A wrongly sized frame is replaced, not indexed out of bounds.
    let mut small = Frame {
        rgb: vec![0; 3],
        depth_m: vec![0.0; 1],
    };
    r.render(&c, &c.pose_at(0.9), &mut small);
    assert_eq!(small.depth_m.len(), IMG_W * IMG_H);
}

#[test]
fn lumen_visible_from_the_axis_along_every_colon() {
    use hippo_sim::target::{Detector, TargetConfig};
    let mut colons: Vec<Colon> = (1..=3).map(|id| Colon::preset(id).unwrap()).collect();
    colons.push(Colon::named("vhm", &Default::default()).unwrap());
    let mut r = Renderer::new(&CameraConfig::default());
    let mut det = Detector::new(&TargetConfig::default());
    let mut f = Frame::new();
    for c in &colons {
        let (mut lost, mut n) = (0, 0);
        let mut s = 0.01;
        // Up to 4 cm before the cecum tip (the far part vanishes as the blind end nears).
        while s < c.length_m() - 0.04 {
            r.render(c, &c.pose_at(s), &mut f);
            let t = det.detect(&f.depth_m);
            if !t.visible {
                lost += 1;
                println!(
                    "{}: lost on the axis at s = {:.0} mm (largest far region {} px)",
                    c.name(),
                    s * 1e3,
                    t.largest_area_px
                );
            } else {
                // Looking straight down the lumen the target is near the centre.
                let off = ((t.p_px[0] - 64.0).powi(2) + (t.p_px[1] - 64.0).powi(2)).sqrt();
                assert!(off < 48.0, "{} s {s}: target {:?}", c.name(), t.p_px);
            }
            n += 1;
            s += 0.01;
        }
        println!(
            "{}: target visible from the axis at {} of {n} stations",
            c.name(),
            n - lost
        );
        assert_eq!(lost, 0, "{}", c.name());
    }
}
