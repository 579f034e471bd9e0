//! Mesh, mid-line and landmark loading: good files in every format, bad files each with the
//! right typed error (never a panic), published surfaces as they come (open, in pieces, with
//! duplicates and degenerate triangles), and the insufflation of real anatomy.

use std::path::{Path, PathBuf};

use hippo_sim::colon::{
    BUNDLED_COLONS, Colon, ColonError, InsufflationConfig, Segment, SurfaceIndex, geometry_report,
    load_gca_dir, load_landmarks, load_mesh, load_midline_path,
};

/// A fresh folder, removed with the returned guard.
fn dir(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("hippo-sim-mesh-{name}-"))
        .tempdir()
        .unwrap()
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
    let d_guard = dir("good");
    let d = d_guard.path();
    let vtk = write(d, "tet.vtk", &tet_vtk(TET_POINTS, &tet_polys()));
    let m = load_mesh(&vtk).unwrap();
    assert_eq!(m.vertices.len(), 4);
    assert_eq!(m.triangles, TET_TRIS.to_vec());
    // mm -> m.
    assert_eq!(m.vertices[1], [0.01, 0.0, 0.0]);

    let obj = "# tet\nv 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\nvn 0 0 1\nf 1/1/1 3/1/1 2/1/1\nf 1 2 4\nf -3 -2 -1\nf 1 4 3\n";
    let m = load_mesh(&write(d, "tet.obj", obj)).unwrap();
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
    let m = load_mesh(&write(d, "tet.stl", &stl)).unwrap();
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
    let d_guard = dir("bad");
    let d = d_guard.path();
    let full = tet_vtk(TET_POINTS, &tet_polys());
    // Truncated in the middle of the polygons.
    let truncated = &full[..full.len() - 10];
    match load_mesh(&write(d, "trunc.vtk", truncated)) {
        Err(ColonError::Parse { line, message, .. }) => {
            assert!(line >= 9, "line {line}");
            assert!(message.contains("holds only"), "{message}");
        }
        other => panic!("truncated: {other:?}"),
    }
    // Truncated in the points.
    assert!(matches!(
        load_mesh(&write(d, "trunc2.vtk", &full[..80])),
        Err(ColonError::Parse { .. })
    ));
    // NaN coordinate.
    let nan = tet_vtk("0 0 0\n10 nan 0\n0 10 0\n0 0 10\n", &tet_polys());
    assert!(matches!(
        load_mesh(&write(d, "nan.vtk", &nan)),
        Err(ColonError::NonFinite { .. })
    ));
    // Index out of range.
    let bad = tet_vtk(TET_POINTS, "3 0 2 1\n3 0 1 3\n3 1 2 4\n3 0 3 2\n");
    match load_mesh(&write(d, "index.vtk", &bad)) {
        Err(ColonError::IndexOutOfRange { index, count, .. }) => assert_eq!((index, count), (4, 4)),
        other => panic!("index: {other:?}"),
    }
    let neg = tet_vtk(TET_POINTS, "3 0 2 1\n3 0 1 -1\n3 1 2 3\n3 0 3 2\n");
    assert!(matches!(
        load_mesh(&write(d, "neg.vtk", &neg)),
        Err(ColonError::IndexOutOfRange { .. })
    ));
    // A declared count far larger than the file holds is refused before anything is
    // allocated for it (a billion points would be 24 GB).
    let huge = full.replace("POINTS 4 float", "POINTS 1000000000 float");
    match load_mesh(&write(d, "huge.vtk", &huge)) {
        Err(ColonError::Parse { message, .. }) => {
            assert!(message.contains("declares 1000000000 points"), "{message}")
        }
        other => panic!("huge: {other:?}"),
    }
    // A file larger than any anatomy surface is refused before it is read (a sparse file: no
    // disk is used).
    let big = d.join("big.vtk");
    let f = std::fs::File::create(&big).unwrap();
    f.set_len(hippo_sim::colon::MAX_FILE_BYTES + 1).unwrap();
    drop(f);
    assert!(matches!(load_mesh(&big), Err(ColonError::TooLarge { .. })));
    std::fs::remove_file(&big).unwrap();
    let huge_cells = full.replace("POLYGONS 4 16", "POLYGONS 4000000000 16000000000");
    assert!(matches!(
        load_mesh(&write(d, "huge_cells.vtk", &huge_cells)),
        Err(ColonError::Parse { .. })
    ));
    // Declared cell list size does not match.
    let size = tet_vtk(TET_POINTS, &tet_polys()).replace("POLYGONS 4 16", "POLYGONS 4 15");
    assert!(matches!(
        load_mesh(&write(d, "size.vtk", &size)),
        Err(ColonError::Parse { .. })
    ));
    // Not a VTK file / binary / unsupported extension / missing file.
    assert!(matches!(
        load_mesh(&write(d, "junk.vtk", "hello\n")),
        Err(ColonError::Parse { line: 1, .. })
    ));
    let binary = full.replace("ASCII", "BINARY");
    assert!(matches!(
        load_mesh(&write(d, "bin.vtk", &binary)),
        Err(ColonError::Parse { .. })
    ));
    assert!(matches!(
        load_mesh(&write(d, "x.ply", "ply\n")),
        Err(ColonError::UnsupportedFormat { .. })
    ));
    assert!(matches!(
        load_mesh(&d.join("missing.vtk")),
        Err(ColonError::Io { .. })
    ));
    // OBJ and STL failures.
    assert!(matches!(
        load_mesh(&write(d, "bad.obj", "v 0 0 0\nv 1 0 0\nf 1 2 3\n")),
        Err(ColonError::IndexOutOfRange { .. })
    ));
    assert!(matches!(
        load_mesh(&write(
            d,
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
    // Open, repeated and degenerate triangles are published-surface facts, not errors: the
    // parser keeps them, `repair` drops and counts them.
    let open = format!(
        "# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 4 float\n{TET_POINTS}POLYGONS 5 20\n3 0 2 1\n3 0 1 3\n3 1 2 3\n3 0 0 1\n3 1 3 0\n"
    );
    let m = load_mesh(&write(d, "open.vtk", &open)).unwrap();
    let (r, rep) = hippo_sim::colon::repair(&m, 1, d).unwrap();
    assert_eq!((rep.degenerate_triangles, rep.duplicate_triangles), (1, 1));
    assert_eq!(
        (r.triangles.len(), rep.boundary_edges, rep.boundary_loops),
        (3, 3, 1)
    );
}

#[test]
fn every_bundled_colon_loads_through_the_general_path() {
    // Facts of the published files (see sim/data/README.md): one whole surface of open parts
    // with a double wall (HuBMAP), ten segment surfaces sharing their boundary loops (GCA).
    let expect = [
        ("vhm", 1, 15_405, 30_078, 17),
        ("gca20", 10, 46_309, 92_589, 1),
        ("gca60", 10, 95_634, 191_178, 1),
    ];
    for (name, pieces, vertices, triangles, components) in expect {
        let d = load_gca_dir(&Colon::bundled_dir(name).unwrap()).unwrap();
        let s = &d.surface;
        assert_eq!(
            (s.pieces, s.vertices, s.triangles, s.components),
            (pieces, vertices, triangles, components),
            "{name}: {s:?}"
        );
        assert!(s.boundary_loops > 0, "{name}: published surfaces are open");
        let path = d.path.as_ref().unwrap();
        // The path runs from the anus: its first point is at the open end, within a few mm of
        // the surface.
        let idx = SurfaceIndex::new(&d.mesh).unwrap();
        assert!(idx.distance_m(&path[0]) < 0.005, "{name}");
        for lm in ["DSJ", "SF", "HF", "ICVc", "AO"] {
            assert!(d.landmarks.get(lm).is_some(), "{name}: {lm}");
        }
    }
    // GCA models are written in CT voxels: the loader scales by the model's voxel size, so the
    // large intestine has a human length (anus to appendix orifice, mm).
    let d = load_gca_dir(&Colon::bundled_dir("gca20").unwrap()).unwrap();
    assert_eq!(d.voxel_size_mm, [0.808594, 0.808594, 0.7]);
    let p = d.path.unwrap();
    let ao = d.landmarks.get("AO").unwrap();
    let len: f64 = p[..=ao].windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    assert!((2.30..2.40).contains(&len), "gca20 length {len} m");
}

#[test]
fn paths_and_landmarks_validate() {
    let vhm = Colon::bundled_dir("vhm").unwrap();
    let mesh = vhm.join("large-intestine.vtk");
    let p = load_midline_path(&vhm.join("large_intestine_path.jsn")).unwrap();
    assert_eq!(p.points.len(), 1464);
    let l = load_landmarks(&vhm.join("landmarks.json")).unwrap();
    assert_eq!(l.get("dsj"), Some(423));
    assert_eq!(l.get("AO"), Some(1403));

    let d_guard = dir("json");
    let d = d_guard.path();
    let bad_n = write(d, "p.jsn", r#"{"n": 3, "points": [[0,0,0],[1,0,0]]}"#);
    assert!(matches!(
        load_midline_path(&bad_n),
        Err(ColonError::BadPath { .. })
    ));
    let nan = write(d, "q.jsn", r#"{"points": [[0,0,0],[1,0,1e999]]}"#);
    assert!(matches!(
        load_midline_path(&nan),
        Err(ColonError::Json { .. }) | Err(ColonError::NonFinite { .. })
    ));
    let junk = write(d, "r.jsn", "{");
    assert!(matches!(
        load_midline_path(&junk),
        Err(ColonError::Json { .. })
    ));
    let neg = write(
        d,
        "l.json",
        r#"{"landmarks": [{"abbrev": "DSJ", "index": -1}]}"#,
    );
    assert!(matches!(
        load_landmarks(&neg),
        Err(ColonError::BadLandmarks { .. })
    ));
    // Landmarks out of range or order are refused when building.
    let lm = write(
        d,
        "order.json",
        r#"{"landmarks": [{"abbrev":"DSJ","index":700},{"abbrev":"SF","index":600},{"abbrev":"HF","index":1100},{"abbrev":"ICVc","index":1300}]}"#,
    );
    let cfg = InsufflationConfig::default();
    let path = vhm.join("large_intestine_path.jsn");
    let r = Colon::from_mesh_files(&mesh, Some(&path), Some(&lm), &cfg);
    assert!(matches!(r, Err(ColonError::BadLandmarks { .. })), "{r:?}");
    let lm = write(
        d,
        "range.json",
        r#"{"landmarks": [{"abbrev":"DSJ","index":400},{"abbrev":"SF","index":600},{"abbrev":"HF","index":1100},{"abbrev":"ICVc","index":9999}]}"#,
    );
    let r = Colon::from_mesh_files(&mesh, Some(&path), Some(&lm), &cfg);
    assert!(matches!(r, Err(ColonError::BadLandmarks { .. })), "{r:?}");
    // A path outside its surface (here moved 20 cm sideways: wrong file or wrong units).
    let text = std::fs::read_to_string(&path).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let moved: Vec<Vec<f64>> = v["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let p: Vec<f64> = p
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            vec![p[0] + 200.0, p[1], p[2]]
        })
        .collect();
    let off = write(
        d,
        "off.jsn",
        &serde_json::json!({ "points": moved }).to_string(),
    );
    let lm = vhm.join("landmarks.json");
    let r = Colon::from_mesh_files(&mesh, Some(&off), Some(&lm), &cfg);
    assert!(
        matches!(r, Err(ColonError::PathOutsideSurface { .. })),
        "{r:?}"
    );
    // Bad insufflation settings are refused with their name.
    let bad = InsufflationConfig {
        min_radius_m: f64::NAN,
        ..InsufflationConfig::default()
    };
    match Colon::named("vhm", &bad) {
        Err(ColonError::Config(m)) => assert!(m.contains("min_radius_m"), "{m}"),
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        Colon::named("gca99", &cfg),
        Err(ColonError::UnknownColon(_))
    ));
    // A folder with no surface, and a surface that bounds no tube (no mid-line can be found).
    let empty_guard = dir("empty-gca");
    let empty = empty_guard.path();
    match Colon::gca(empty, &cfg) {
        Err(ColonError::BadPath { message, .. }) => {
            assert!(message.contains("no large-intestine surface"), "{message}")
        }
        other => panic!("{other:?}"),
    }
    let tet_guard = dir("tet-gca");
    let tet = tet_guard.path();
    write(
        tet,
        "large-intestine.vtk",
        &tet_vtk(TET_POINTS, &tet_polys()),
    );
    let r = Colon::gca(tet, &cfg);
    assert!(
        r.is_err(),
        "a tetrahedron is no colon: {:?}",
        r.map(|c| c.length_m())
    );
}

#[test]
fn every_bundled_colon_is_insufflated_with_its_mid_line_inside() {
    for b in BUNDLED_COLONS {
        let c = Colon::named(b.name, &InsufflationConfig::default()).unwrap();
        let r = c.insufflation().unwrap().clone();
        let g = geometry_report(&c);
        println!(
            "{}: length {:.3} m, kappa r {:.2}, clearance {:.1} mm\n{}",
            b.name,
            c.length_m(),
            g.max_kappa_r,
            g.min_clearance_m * 1e3,
            r.describe(0.006)
        );
        assert_eq!(r.midline, "published", "{}", b.name);
        // CT colons are collapsed in places: the gas widened most of the mid-line.
        assert!(r.measured_min_radius_m < 0.006, "{}", b.name);
        assert!(r.fraction_distended > 0.5, "{}", b.name);
        assert_eq!(r.path_points_outside, 0, "{}", b.name);
        // Every re-traced sample lies inside the distended surface...
        assert_eq!(r.midline_outside_points, 0, "{}", b.name);
        // ...and, checked independently of the report, near the published surface: enclosed by
        // it, or within the distance the wall may have moved.
        let d = load_gca_dir(&Colon::bundled_dir(b.name).unwrap()).unwrap();
        let idx = SurfaceIndex::new(&d.mesh).unwrap();
        for s in c.centerline() {
            let ok =
                idx.enclosed(&s.position, &s.tangent, 0.06) || idx.distance_m(&s.position) < 0.03;
            assert!(
                ok,
                "{}: centreline sample at {:.3} m is outside",
                b.name, s.s_m
            );
        }
        // Rings never fold, limbs never touch.
        assert!(
            g.max_kappa_r <= 0.7 && g.min_clearance_m > 0.0,
            "{}: {g:?}",
            b.name
        );
        // The re-traced mid-line keeps the anatomy's length within 10 %.
        assert!(
            (c.length_m() / r.path_length_m - 1.0).abs() < 0.1,
            "{}: {} vs {}",
            b.name,
            c.length_m(),
            r.path_length_m
        );
        // Segments: from the landmarks, the rectum by the rule (no RSJ in these models).
        assert!(
            r.segment_sources[0].starts_with("rule: rectum"),
            "{:?}",
            r.segment_sources
        );
        for (k, lm) in ["DSJ", "SF", "HF", "ICVc"].iter().enumerate() {
            assert_eq!(r.segment_sources[k + 1], format!("landmark {lm}"));
        }
        assert_eq!(r.cecum_end, "AO");
        let (r0, r1) = c.segment_range_m(Segment::Rectum);
        assert!(
            r0 == 0.0 && (r1 - 0.13).abs() < 0.02,
            "{}: rectum ends at {r1}",
            b.name
        );
        for w in Segment::ALL.windows(2) {
            let (x, y) = (c.segment_range_m(w[0]), c.segment_range_m(w[1]));
            assert!(x.1 == y.0 && y.1 > y.0, "{} {:?} {} {:?}", w[0], x, w[1], y);
        }
    }
}

/// A closed straight tube along +z, 600 mm long, radius `r_mm(z_mm)`, as VTK text.
fn tube_vtk(r_mm: impl Fn(f64) -> f64) -> String {
    let (rings, sides, len_mm) = (601usize, 32usize, 600.0f64);
    let mut vtk = String::new();
    let nv = rings * sides + 2;
    vtk +=
        &format!("# vtk DataFile Version 3.0\ntube\nASCII\nDATASET POLYDATA\nPOINTS {nv} float\n");
    for i in 0..rings {
        let z = len_mm * i as f64 / (rings - 1) as f64;
        for k in 0..sides {
            let th = std::f64::consts::TAU * k as f64 / sides as f64;
            vtk += &format!("{} {} {}\n", r_mm(z) * th.cos(), r_mm(z) * th.sin(), z);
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
    vtk
}

#[test]
fn wide_mesh_keeps_its_radius_and_narrow_mesh_is_inflated() {
    // A closed straight tube of radius 20 mm, 600 mm long, along +z, with its path and landmarks.
    let d_guard = dir("tube");
    let d = d_guard.path();
    let vtk = tube_vtk(|_| 20.0);
    let mesh = write(d, "tube.vtk", &vtk);
    let pts: Vec<String> = (0..=600).map(|z| format!("[0, 0, {z}]")).collect();
    let path = write(
        d,
        "path.jsn",
        &format!("{{\"points\": [{}]}}", pts.join(",")),
    );
    let lm = write(
        d,
        "lm.json",
        r#"{"landmarks": [{"abbrev":"anus","index":0},{"abbrev":"DSJ","index":200},{"abbrev":"SF","index":300},{"abbrev":"HF","index":420},{"abbrev":"ICVc","index":520}]}"#,
    );
    // Targets below 20 mm: the mesh radius is kept (the 32-gon's flat sides are 19.95 mm from
    // the axis).
    let cfg = InsufflationConfig::default();
    let c = Colon::from_mesh_files(&mesh, Some(&path), Some(&lm), &cfg).unwrap();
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
    // Targets of 25 mm > 20 mm: distended everywhere outside the cap, no fold to keep.
    let wide = InsufflationConfig {
        target_radius_m: [0.025; 6],
        ..InsufflationConfig::default()
    };
    let c = Colon::from_mesh_files(&mesh, Some(&path), Some(&lm), &wide).unwrap();
    assert!(
        (c.radius_at(0.3) - 0.025).abs() < 1e-6,
        "{}",
        c.radius_at(0.3)
    );
    // A fold (the wall pinched to 12 mm at z = 300 mm) keeps its shape under distension: the
    // wall moves out by the same 5 mm at the crest and in the trough, up to the deepest fold
    // kept (here half the target: the 8 mm fold is kept whole).
    let folded = write(
        d,
        "fold.vtk",
        &tube_vtk(|z| 20.0 - 8.0 * (-((z - 300.0) / 4.0).powi(2)).exp()),
    );
    let deep = InsufflationConfig {
        max_fold_depth: 0.5,
        ..wide.clone()
    };
    let c = Colon::from_mesh_files(&folded, Some(&path), Some(&lm), &deep).unwrap();
    let crest = c.radius_at(0.25);
    let trough = c.radius_at(0.3);
    assert!((crest - 0.025).abs() < 1e-4, "crest {crest}");
    // 25 - 8 = 17 mm, raised a little by the +-4 mm smoothing of a 4 mm wide fold.
    assert!((0.017..0.0195).contains(&trough), "trough {trough}");
    // With the default cap (a quarter of the target, 6.25 mm) the fold is shallower.
    let c = Colon::from_mesh_files(&folded, Some(&path), Some(&lm), &wide).unwrap();
    let capped = c.radius_at(0.3);
    assert!(
        capped > trough && capped < 0.0205,
        "capped {capped} vs {trough}"
    );
}
