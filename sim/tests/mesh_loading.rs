//! Mesh, mid-line and landmark loading: good files in every format, bad files each with the
//! right typed error (never a panic), and the inflation of real anatomy.

use std::path::{Path, PathBuf};

use hippo_sim::colon::{
    Colon, ColonError, InflationConfig, Segment, geometry_report, load_landmarks, load_mesh,
    load_mesh_with, load_midline_path,
};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hippo-sim-mesh-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write(d: &Path, file: &str, text: &str) -> PathBuf {
    let p = d.join(file);
    std::fs::write(&p, text).unwrap();
    p
}

/// A closed tetrahedron (mm).
const TET_POINTS: &str = "0 0 0\n10 0 0\n0 10 0\n0 0 10\n";
const TET_TRIS: [[u32; 3]; 4] = [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]];

fn tet_vtk(points: &str, polys: &str) -> String {
    format!(
        "# vtk DataFile Version 3.0\ntest\nASCII\nDATASET POLYDATA\nPOINTS 4 float\n{points}POLYGONS 4 16\n{polys}"
    )
}

fn tet_polys() -> String {
    TET_TRIS
        .iter()
        .map(|t| format!("3 {} {} {}\n", t[0], t[1], t[2]))
        .collect()
}

#[test]
fn good_files_in_every_format() {
    let d = dir("good");
    let vtk = write(&d, "tet.vtk", &tet_vtk(TET_POINTS, &tet_polys()));
    let m = load_mesh(&vtk).unwrap();
    assert_eq!(m.vertices.len(), 4);
    assert_eq!(m.triangles, TET_TRIS.to_vec());
    // mm -> m.
    assert_eq!(m.vertices[1], [0.01, 0.0, 0.0]);

    let obj = "# tet\nv 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\nvn 0 0 1\nf 1/1/1 3/1/1 2/1/1\nf 1 2 4\nf -3 -2 -1\nf 1 4 3\n";
    let m = load_mesh(&write(&d, "tet.obj", obj)).unwrap();
    assert_eq!(m.triangles, TET_TRIS.to_vec());

    let v = [
        [0.0, 0.0, 0.0],
        [10.0, 0.0, 0.0],
        [0.0, 10.0, 0.0],
        [0.0, 0.0, 10.0],
    ];
    let mut stl = String::from("solid tet\n");
    for t in TET_TRIS {
        stl += "facet normal 0 0 0\nouter loop\n";
        for i in t {
            let p = v[i as usize];
            stl += &format!("vertex {} {} {}\n", p[0], p[1], p[2]);
        }
        stl += "endloop\nendfacet\n";
    }
    stl += "endsolid tet\n";
    let m = load_mesh(&write(&d, "tet.stl", &stl)).unwrap();
    assert_eq!((m.vertices.len(), m.triangles.len()), (4, 4));

    // Binary STL of the same tetrahedron.
    let mut bin = vec![0u8; 80];
    bin.extend_from_slice(&4u32.to_le_bytes());
    for t in TET_TRIS {
        bin.extend_from_slice(&[0u8; 12]);
        for i in t {
            for c in v[i as usize] {
                bin.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        bin.extend_from_slice(&[0u8; 2]);
    }
    let p = d.join("tet_bin.stl");
    std::fs::write(&p, &bin).unwrap();
    let m = load_mesh(&p).unwrap();
    assert_eq!((m.vertices.len(), m.triangles.len()), (4, 4));
}

#[test]
fn bad_files_give_the_right_error() {
    let d = dir("bad");
    let full = tet_vtk(TET_POINTS, &tet_polys());
    // Truncated in the middle of the polygons.
    let truncated = &full[..full.len() - 10];
    match load_mesh(&write(&d, "trunc.vtk", truncated)) {
        Err(ColonError::Parse { line, message, .. }) => {
            assert!(line >= 9, "line {line}");
            assert!(message.contains("end of file"), "{message}");
        }
        other => panic!("truncated: {other:?}"),
    }
    // Truncated in the points.
    assert!(matches!(
        load_mesh(&write(&d, "trunc2.vtk", &full[..80])),
        Err(ColonError::Parse { .. })
    ));
    // NaN coordinate.
    let nan = tet_vtk("0 0 0\n10 nan 0\n0 10 0\n0 0 10\n", &tet_polys());
    assert!(matches!(
        load_mesh(&write(&d, "nan.vtk", &nan)),
        Err(ColonError::NonFinite { .. })
    ));
    // Index out of range.
    let bad = tet_vtk(TET_POINTS, "3 0 2 1\n3 0 1 3\n3 1 2 4\n3 0 3 2\n");
    match load_mesh(&write(&d, "index.vtk", &bad)) {
        Err(ColonError::IndexOutOfRange { index, count, .. }) => assert_eq!((index, count), (4, 4)),
        other => panic!("index: {other:?}"),
    }
    let neg = tet_vtk(TET_POINTS, "3 0 2 1\n3 0 1 -1\n3 1 2 3\n3 0 3 2\n");
    assert!(matches!(
        load_mesh(&write(&d, "neg.vtk", &neg)),
        Err(ColonError::IndexOutOfRange { .. })
    ));
    // Open: one face missing (declared 3 polygons).
    let open = format!(
        "# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 4 float\n{TET_POINTS}POLYGONS 3 12\n3 0 2 1\n3 0 1 3\n3 1 2 3\n"
    );
    match load_mesh(&write(&d, "open.vtk", &open)) {
        Err(ColonError::OpenMesh { count, .. }) => assert_eq!(count, 1),
        other => panic!("open: {other:?}"),
    }
    // Non-manifold: a face repeated (edges in 3 triangles) is refused even with boundary loops.
    let dup = format!(
        "# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 4 float\n{TET_POINTS}POLYGONS 5 20\n{}3 0 2 1\n",
        tet_polys()
    );
    assert!(matches!(
        load_mesh_with(&write(&d, "dup.vtk", &dup), true),
        Err(ColonError::OpenMesh { count: 3, .. })
    ));
    // Declared cell list size does not match.
    let size = tet_vtk(TET_POINTS, &tet_polys()).replace("POLYGONS 4 16", "POLYGONS 4 15");
    assert!(matches!(
        load_mesh(&write(&d, "size.vtk", &size)),
        Err(ColonError::Parse { .. })
    ));
    // Not a VTK file / binary / unsupported extension / missing file.
    assert!(matches!(
        load_mesh(&write(&d, "junk.vtk", "hello\n")),
        Err(ColonError::Parse { line: 1, .. })
    ));
    let binary = full.replace("ASCII", "BINARY");
    assert!(matches!(
        load_mesh(&write(&d, "bin.vtk", &binary)),
        Err(ColonError::Parse { .. })
    ));
    assert!(matches!(
        load_mesh(&write(&d, "x.ply", "ply\n")),
        Err(ColonError::UnsupportedFormat { .. })
    ));
    assert!(matches!(
        load_mesh(&d.join("missing.vtk")),
        Err(ColonError::Io { .. })
    ));
    // OBJ and STL failures.
    assert!(matches!(
        load_mesh(&write(&d, "bad.obj", "v 0 0 0\nv 1 0 0\nf 1 2 3\n")),
        Err(ColonError::IndexOutOfRange { .. })
    ));
    assert!(matches!(
        load_mesh(&write(
            &d,
            "bad.stl",
            "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n"
        )),
        Err(ColonError::Parse { .. })
    ));
    let mut short = vec![0u8; 80];
    short.extend_from_slice(&2u32.to_le_bytes());
    let p = d.join("short.stl");
    std::fs::write(&p, &short).unwrap();
    assert!(matches!(load_mesh(&p), Err(ColonError::Parse { .. })));
    // Repeated vertex in a triangle.
    let degenerate = tet_vtk(TET_POINTS, "3 0 0 1\n3 0 1 3\n3 1 2 3\n3 0 3 2\n");
    assert!(matches!(
        load_mesh(&write(&d, "deg.vtk", &degenerate)),
        Err(ColonError::DegenerateTriangle { .. })
    ));
}

#[test]
fn bundled_model_is_open_tubes_and_paths_validate() {
    let vhm = Colon::vhm_dir();
    let mesh = vhm.join("large-intestine.vtk");
    // The real model is 18 open tubes: the strict loader refuses it...
    assert!(matches!(
        load_mesh(&mesh),
        Err(ColonError::OpenMesh { count: 1, .. })
    ));
    // ...and accepts it when boundary loops are allowed.
    let m = load_mesh_with(&mesh, true).unwrap();
    assert_eq!((m.vertices.len(), m.triangles.len()), (15_406, 30_078));
    let p = load_midline_path(&vhm.join("large_intestine_path.jsn")).unwrap();
    assert_eq!(p.points.len(), 1464);
    let l = load_landmarks(&vhm.join("landmarks.json")).unwrap();
    assert_eq!(l.get("dsj"), Some(423));
    assert_eq!(l.get("AO"), Some(1403));

    let d = dir("json");
    let bad_n = write(&d, "p.jsn", r#"{"n": 3, "points": [[0,0,0],[1,0,0]]}"#);
    assert!(matches!(
        load_midline_path(&bad_n),
        Err(ColonError::BadPath { .. })
    ));
    let nan = write(&d, "q.jsn", r#"{"points": [[0,0,0],[1,0,1e999]]}"#);
    assert!(matches!(
        load_midline_path(&nan),
        Err(ColonError::Json { .. }) | Err(ColonError::NonFinite { .. })
    ));
    let junk = write(&d, "r.jsn", "{");
    assert!(matches!(
        load_midline_path(&junk),
        Err(ColonError::Json { .. })
    ));
    let neg = write(
        &d,
        "l.json",
        r#"{"landmarks": [{"abbrev": "DSJ", "index": -1}]}"#,
    );
    assert!(matches!(
        load_landmarks(&neg),
        Err(ColonError::BadLandmarks { .. })
    ));
    // Landmarks out of range or order are refused when building.
    let lm = write(
        &d,
        "order.json",
        r#"{"landmarks": [{"abbrev":"DSJ","index":700},{"abbrev":"SF","index":600},{"abbrev":"HF","index":1100},{"abbrev":"ICVc","index":1300}]}"#,
    );
    let cfg = InflationConfig {
        allow_boundary_loops: true,
        ..InflationConfig::default()
    };
    let r = Colon::from_mesh_files_with(&mesh, &vhm.join("large_intestine_path.jsn"), &lm, &cfg);
    assert!(matches!(r, Err(ColonError::BadLandmarks { .. })), "{r:?}");
    let lm = write(
        &d,
        "range.json",
        r#"{"landmarks": [{"abbrev":"DSJ","index":400},{"abbrev":"SF","index":600},{"abbrev":"HF","index":1100},{"abbrev":"ICVc","index":9999}]}"#,
    );
    let r = Colon::from_mesh_files_with(&mesh, &vhm.join("large_intestine_path.jsn"), &lm, &cfg);
    assert!(matches!(r, Err(ColonError::BadLandmarks { .. })), "{r:?}");
}

#[test]
fn real_colon_inflation() {
    for min_r in [0.015, 0.02] {
        let c = Colon::real_vhm(min_r).unwrap();
        let hippo_sim::colon::ColonSource::Mesh { inflation, .. } = c.source().clone() else {
            panic!("not a mesh colon")
        };
        let g = geometry_report(&c);
        println!(
            "real colon, min radius {:.0} mm: measured median radius {:.2} mm (min {:.2}, max {:.2}), \
             {:.0} % inflated, length {:.3} m (mid-line {:.3} m), max shift {:.1} mm, \
             curvature x radius {:.3}, clearance {:.1} mm",
            min_r * 1e3,
            inflation.measured_median_radius_m * 1e3,
            inflation.measured_min_radius_m * 1e3,
            inflation.measured_max_radius_m * 1e3,
            inflation.fraction_inflated * 100.0,
            c.length_m(),
            inflation.path_length_m,
            inflation.max_smoothing_shift_m * 1e3,
            g.max_kappa_r,
            g.min_clearance_m * 1e3
        );
        // The CT colon is collapsed: median about 12 mm, below 1 mm in places.
        assert!((0.010..0.014).contains(&inflation.measured_median_radius_m));
        assert!(inflation.measured_min_radius_m < 0.001);
        // Inflated: never below the minimum outside the cecum cap.
        let cap = c.length_m() - c.dome_radius_m();
        for s in c.centerline().iter().filter(|s| s.s_m < cap) {
            assert!(
                s.radius_m >= min_r - 1e-9,
                "radius {} at {}",
                s.radius_m,
                s.s_m
            );
        }
        assert!(g.max_kappa_r <= 0.7 && g.min_clearance_m > 0.0, "{g:?}");
        // Length kept within 10 % of the real mid-line (anus to appendix orifice).
        assert!((c.length_m() / inflation.path_length_m - 1.0).abs() < 0.1);
        let (r0, r1) = c.segment_range_m(Segment::Rectum);
        assert!(r0 == 0.0 && (r1 - 0.13).abs() < 0.01, "rectum ends at {r1}");
        for w in Segment::ALL.windows(2) {
            let (a, b) = (c.segment_range_m(w[0]), c.segment_range_m(w[1]));
            assert!(a.1 == b.0 && b.1 > b.0, "{} {:?} {} {:?}", w[0], a, w[1], b);
        }
    }
}

#[test]
fn wide_mesh_keeps_its_radius_and_narrow_mesh_is_inflated() {
    // A closed straight tube of radius 20 mm, 600 mm long, along +z, with its path and landmarks.
    let d = dir("tube");
    let (rings, sides, len_mm, r_mm) = (121usize, 32usize, 600.0f64, 20.0f64);
    let mut vtk = String::new();
    let nv = rings * sides + 2;
    vtk +=
        &format!("# vtk DataFile Version 3.0\ntube\nASCII\nDATASET POLYDATA\nPOINTS {nv} float\n");
    for i in 0..rings {
        let z = len_mm * i as f64 / (rings - 1) as f64;
        for k in 0..sides {
            let th = std::f64::consts::TAU * k as f64 / sides as f64;
            vtk += &format!("{} {} {}\n", r_mm * th.cos(), r_mm * th.sin(), z);
        }
    }
    vtk += &format!("0 0 -5\n0 0 {}\n", len_mm + 5.0);
    let mut tris = Vec::new();
    for i in 0..rings - 1 {
        for k in 0..sides {
            let a = i * sides + k;
            let b = i * sides + (k + 1) % sides;
            tris.push([a, b, a + sides]);
            tris.push([b, b + sides, a + sides]);
        }
    }
    for k in 0..sides {
        tris.push([nv - 2, (k + 1) % sides, k]);
        let base = (rings - 1) * sides;
        tris.push([nv - 1, base + k, base + (k + 1) % sides]);
    }
    vtk += &format!("POLYGONS {} {}\n", tris.len(), tris.len() * 4);
    for t in &tris {
        vtk += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    let mesh = write(&d, "tube.vtk", &vtk);
    let pts: Vec<String> = (0..=600).map(|z| format!("[0, 0, {z}]")).collect();
    let path = write(
        &d,
        "path.jsn",
        &format!("{{\"points\": [{}]}}", pts.join(",")),
    );
    let lm = write(
        &d,
        "lm.json",
        r#"{"landmarks": [{"abbrev":"anus","index":0},{"abbrev":"DSJ","index":200},{"abbrev":"SF","index":300},{"abbrev":"HF","index":420},{"abbrev":"ICVc","index":520}]}"#,
    );
    // Minimum 15 mm < 20 mm: the mesh radius is kept (nearest vertex 20 mm on ring planes).
    let c = Colon::from_mesh_files(&mesh, &path, &lm, 0.015).unwrap();
    let mid = c.radius_at(0.3);
    assert!((mid - 0.02).abs() < 0.0005, "kept radius {mid}");
    assert!(
        (c.length_m() - 0.6).abs() < 0.005,
        "length {}",
        c.length_m()
    );
    let (a, b) = c.segment_range_m(Segment::Descending);
    assert!(
        (a - 0.2).abs() < 0.003 && (b - 0.3).abs() < 0.003,
        "{a} {b}"
    );
    // Minimum 25 mm > 20 mm: inflated everywhere outside the cap.
    let c = Colon::from_mesh_files(&mesh, &path, &lm, 0.025).unwrap();
    assert!((c.radius_at(0.3) - 0.025).abs() < 1e-9);
}
