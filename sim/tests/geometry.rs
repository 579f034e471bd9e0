//! Procedural colon geometry: segment order, lengths and diameters within the adult ranges,
//! no self-intersection, curvature bound, queries, wall mesh orientation, determinism.

use hippo_sim::colon::{Colon, ColonError, Complexity, SEGMENT_SPECS, Segment, geometry_report};
use nalgebra::{Point3, Vector3};

fn colons() -> Vec<Colon> {
    let mut v: Vec<Colon> = (1..=3).map(|id| Colon::preset(id).unwrap()).collect();
    for seed in [11u64, 12, 13] {
        v.push(Colon::procedural(seed, Complexity::Simple).unwrap());
        v.push(Colon::procedural(seed, Complexity::Complex).unwrap());
    }
    v
}

#[test]
fn segments_lengths_diameters_clearance_curvature() {
    for c in colons() {
        let g = geometry_report(&c);
        let name = c.name();
        println!(
            "{name}: length {:.3} m, clearance {:.1} mm, max curvature x radius {:.3}",
            c.length_m(),
            g.min_clearance_m * 1e3,
            g.max_kappa_r
        );
        // Order: the samples' segments never go backwards and all six appear.
        let mut last = Segment::Rectum;
        let mut seen = [false; 6];
        for s in c.centerline() {
            assert!(s.segment >= last, "{name}: segment order");
            last = s.segment;
            seen[s.segment.index()] = true;
            assert_eq!(s.segment, c.segment_at(s.s_m));
        }
        assert!(seen.iter().all(|&x| x), "{name}: all segments present");
        for spec in SEGMENT_SPECS {
            let i = spec.segment.index();
            let (lo, hi) = spec.length_m;
            let l = g.segment_length_m[i];
            assert!(
                l >= lo - 1e-3 && l <= hi + 1e-3,
                "{name} {}: length {l}",
                spec.segment
            );
            let (dlo, dhi) = spec.diameter_m;
            let d = g.segment_diameter_p90_m[i];
            assert!(
                d >= dlo && d <= dhi,
                "{name} {}: diameter {d}",
                spec.segment
            );
        }
        assert!(g.min_clearance_m > 0.0, "{name}: self-intersection {g:?}");
        assert!(
            g.max_kappa_r <= 0.7,
            "{name}: curvature x radius {}",
            g.max_kappa_r
        );
        // Total length: the sum of the segment ranges.
        let total: f64 = SEGMENT_SPECS
            .iter()
            .map(|s| g.segment_length_m[s.segment.index()])
            .sum();
        assert!((total - c.length_m()).abs() < 1e-9);
        // Uniform samples about 1 mm apart.
        let ds = c.spacing_m();
        assert!(ds > 0.0009 && ds <= 0.001, "{name}: spacing {ds}");
    }
}

#[test]
fn sigmoid_narrowest_cecum_widest_and_folds_present() {
    for c in colons() {
        let g = geometry_report(&c);
        let d = g.segment_diameter_p90_m;
        assert!(d[Segment::Sigmoid.index()] < d[Segment::Cecum.index()]);
        for seg in [Segment::Sigmoid, Segment::Transverse, Segment::Ascending] {
            let i = seg.index();
            // Haustral folds narrow the lumen by more than 5 %.
            assert!(
                g.segment_diameter_min_m[i] < 0.95 * d[i],
                "{}: no folds in {seg}",
                c.name()
            );
        }
    }
}

#[test]
fn projection_segment_and_wall_distance() {
    let c = Colon::preset(2).unwrap();
    for k in 1..40 {
        let s = c.length_m() * k as f64 / 41.0;
        let cs = c.sample_at(s);
        // A point 40 % of the radius off the axis.
        let off = 0.4 * cs.radius_m;
        let p = cs.position + cs.binormal() * off;
        for hint in [None, Some(s), Some(0.0)] {
            let pr = c.project(&p, hint);
            assert!(
                (pr.s_m - s).abs() < 2e-3,
                "s {s} -> {} (hint {hint:?})",
                pr.s_m
            );
            assert!((pr.distance_m - off).abs() < 2e-4);
            assert_eq!(pr.segment, c.segment_at(pr.s_m));
        }
        let w = c.wall_distance_m(&p, Some(s));
        // Folds make the wall nearer than r - off at most, never farther.
        assert!(
            w <= cs.radius_m - off + 1e-6 && w > 0.0,
            "wall {w} r {}",
            cs.radius_m
        );
        let outside = cs.position + cs.normal * (cs.radius_m * 1.3);
        assert!(c.wall_distance_m(&outside, Some(s)) < 0.0);
    }
    // Beyond the cecum tip: outside.
    let end = c.sample_at(c.length_m());
    let beyond = end.position + end.tangent * 0.01;
    assert!(c.wall_distance_m(&beyond, None) < -0.009);
    // On the axis inside the cecum cap: the nearest wall is the cap.
    let cap = c.sample_at(c.length_m() - 0.005);
    let w = c.wall_distance_m(&cap.position, None);
    assert!((w - 0.005).abs() < 0.0015, "cap distance {w}");
}

#[test]
fn wall_mesh_faces_into_lumen_and_start_pose() {
    let c = Colon::preset(1).unwrap();
    let (v, t) = c.wall_mesh();
    assert!(t.len() > 50_000);
    let mut inward = 0usize;
    for tri in &t {
        let p: Vec<Vector3<f64>> = tri
            .iter()
            .map(|&i| {
                Vector3::new(
                    v[i as usize][0] as f64,
                    v[i as usize][1] as f64,
                    v[i as usize][2] as f64,
                )
            })
            .collect();
        let n = (p[1] - p[0]).cross(&(p[2] - p[0]));
        let centroid = Point3::from((p[0] + p[1] + p[2]) / 3.0);
        let axis = c.sample_at(c.project(&centroid, None).s_m).position;
        if n.dot(&(axis - centroid)) > 0.0 {
            inward += 1;
        }
    }
    assert_eq!(inward, t.len(), "every triangle faces the axis");
    let pose = c.start_pose();
    let p = Point3::from(pose.translation.vector);
    assert!(c.wall_distance_m(&p, None) > 0.01);
    let fwd = pose.rotation * Vector3::z();
    assert!((fwd - c.sample_at(0.01).tangent).norm() < 1e-9);
}

#[test]
fn deterministic_and_seed_dependent() {
    let a = Colon::procedural(77, Complexity::Complex).unwrap();
    let b = Colon::procedural(77, Complexity::Complex).unwrap();
    let c = Colon::procedural(78, Complexity::Complex).unwrap();
    assert_eq!(a.centerline(), b.centerline());
    assert_eq!(a.texture().texels, b.texture().texels);
    assert_ne!(a.centerline().len(), 0);
    assert!(a.centerline().len() != c.centerline().len() || a.centerline() != c.centerline());
    assert!(matches!(
        Colon::preset(4),
        Err(ColonError::UnknownPreset(4))
    ));
    assert!(matches!(
        Colon::preset(0),
        Err(ColonError::UnknownPreset(0))
    ));
}
