//! The VTK, OBJ and STL loaders over arbitrary bytes, over files with valid headers and random
//! counts and tokens, and over valid files with edits (hippo_sim::fuzz; the cargo-fuzz target
//! `mesh` runs the same entry): a file is accepted or refused with an error, never a panic or an
//! allocation the file cannot back.

use hippo_sim::fuzz::mesh;
use hippo_testkit::fuzz::fuzz;
use proptest::prelude::*;

fn input(format: u8, body: &[u8]) -> Vec<u8> {
    let mut v = vec![format];
    v.extend_from_slice(body);
    v
}

/// Counts as a file may declare them: small, matching, or absurd.
fn count() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (0u64..12).prop_map(|n| n.to_string()),
        1 => Just("100000000000000".to_string()),
        1 => Just("18446744073709551615".to_string()),
        1 => Just("-3".to_string()),
        1 => any::<u64>().prop_map(|n| n.to_string()),
    ]
}

/// Number tokens: small indices, coordinates, edge values.
fn token() -> impl Strategy<Value = String> {
    prop_oneof![
        6 => (-2i64..10).prop_map(|n| n.to_string()),
        3 => (-50.0f64..50.0).prop_map(|x| format!("{x:.3}")),
        1 => prop::sample::select(vec![
            "nan", "inf", "-inf", "1e308", "-9223372036854775808", "9223372036854775807", "0.0",
            "OFFSETS", "CONNECTIVITY", "vtktypeint64", "POINT_DATA", "LINES",
        ])
        .prop_map(str::to_string),
    ]
}

fn tokens(max: usize) -> impl Strategy<Value = String> {
    prop::collection::vec(token(), 0..max).prop_map(|t| t.join(" "))
}

fn vtk() -> impl Strategy<Value = Vec<u8>> {
    let section = prop::sample::select(vec!["POLYGONS", "TRIANGLE_STRIPS", "VERTICES", "LINES"]);
    (count(), tokens(40), section, count(), count(), tokens(40)).prop_map(
        |(n, pts, sec, cells, size, cell_toks)| {
            input(
                0,
                format!(
                    "# vtk DataFile Version 3.0\nfuzz\nASCII\nDATASET POLYDATA\nPOINTS {n} float\n\
                     {pts}\n{sec} {cells} {size}\n{cell_toks}\n"
                )
                .as_bytes(),
            )
        },
    )
}

fn obj() -> impl Strategy<Value = Vec<u8>> {
    let line = prop_oneof![
        (token(), token(), token()).prop_map(|(a, b, c)| format!("v {a} {b} {c}")),
        tokens(6).prop_map(|t| format!("f {t}")),
        (token(), token(), token()).prop_map(|(a, b, c)| format!("f {a}/1/2 {b}//3 {c}")),
    ];
    prop::collection::vec(line, 0..20).prop_map(|l| input(1, l.join("\n").as_bytes()))
}

fn stl() -> impl Strategy<Value = Vec<u8>> {
    let binary = (
        prop_oneof![(0u32..6), any::<u32>()],
        prop::collection::vec(any::<u8>(), 0..400),
        any::<bool>(),
    )
        .prop_map(|(n, tail, matching)| {
            let mut b = vec![0u8; 80];
            let n = if matching {
                (tail.len() / 50) as u32
            } else {
                n
            };
            b.extend_from_slice(&n.to_le_bytes());
            let keep = if matching {
                50 * n as usize
            } else {
                tail.len()
            };
            b.extend_from_slice(&tail[..keep]);
            input(2, &b)
        });
    let facet = (
        token(),
        token(),
        token(),
        prop::collection::vec(tokens(4), 0..5),
    )
        .prop_map(|(a, b, c, verts)| {
            let v: String = verts.iter().map(|v| format!("vertex {v}\n")).collect();
            format!("facet normal {a} {b} {c}\nouter loop\n{v}endloop\nendfacet\n")
        });
    let ascii = (prop::collection::vec(facet, 0..6), any::<bool>()).prop_map(|(f, end)| {
        let end = if end { "endsolid fuzz\n" } else { "" };
        input(2, format!("solid fuzz\n{}{end}", f.concat()).as_bytes())
    });
    prop_oneof![binary, ascii]
}

/// A tetrahedron in each format.
fn valid_files() -> Vec<Vec<u8>> {
    let vtk = "# vtk DataFile Version 3.0\ntet\nASCII\nDATASET POLYDATA\nPOINTS 4 float\n\
               0 0 0 10 0 0 0 10 0 0 0 10\nPOLYGONS 4 16\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
    let obj = "v 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n";
    let p = [
        [0.0f32, 0.0, 0.0],
        [10.0, 0.0, 0.0],
        [0.0, 10.0, 0.0],
        [0.0, 0.0, 10.0],
    ];
    let tris = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
    let mut stl = vec![0u8; 80];
    stl.extend_from_slice(&4u32.to_le_bytes());
    for t in tris {
        stl.extend_from_slice(&[0u8; 12]);
        for i in t {
            p[i].iter()
                .for_each(|c| stl.extend_from_slice(&c.to_le_bytes()));
        }
        stl.extend_from_slice(&[0u8; 2]);
    }
    vec![
        input(0, vtk.as_bytes()),
        input(1, obj.as_bytes()),
        input(2, &stl),
    ]
}

#[test]
fn arbitrary_bytes_never_panic_a_loader() {
    fuzz(
        "mesh/bytes",
        2_000,
        prop::collection::vec(any::<u8>(), 0..512),
        |b| mesh(b),
    );
}

#[test]
fn valid_headers_with_random_counts_and_tokens_never_panic() {
    fuzz("mesh/vtk-structured", 10_000, vtk(), |b| mesh(b));
    fuzz("mesh/obj-structured", 10_000, obj(), |b| mesh(b));
    fuzz("mesh/stl-structured", 10_000, stl(), |b| mesh(b));
}

#[test]
fn edited_valid_files_are_accepted_or_refused_never_panic() {
    let files = valid_files();
    assert!(files.iter().all(|f| mesh(f)));
    let edits = prop::collection::vec((any::<usize>(), any::<u8>()), 0..4);
    let run = fuzz(
        "mesh/edited",
        10_000,
        (0..files.len(), edits),
        |(k, edits)| {
            let mut f = files[*k].clone();
            for (p, b) in edits {
                let at = 1 + p % (f.len() - 1);
                f[at] = *b;
            }
            mesh(&f)
        },
    );
    assert!(run.accepted > 0 && run.accepted < run.cases, "{run:?}");
}

/// The 60-byte file that declared 10^14 points and aborted the process in `reserve`:
/// refused by the count check before anything is allocated.
#[test]
fn a_declared_count_beyond_the_file_is_refused() {
    let f =
        "# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 100000000000000 float\n";
    assert!(!mesh(&input(0, f.as_bytes())));
}

/// Regression, found by the cargo-fuzz target `mesh` (kept as `tests/data/fuzz/`): an OBJ whose
/// coordinates are beyond i64::MAX weld tolerances put its vertices in the saturated grid cell,
/// and the weld's neighbour search overflowed `key + 1` (a panic with overflow checks on, as
/// cargo-fuzz and debug builds have them; a silent wrap in release).
#[test]
fn a_coordinate_beyond_the_weld_grid_is_not_an_overflow() {
    let input = std::fs::read(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/fuzz/mesh-weld-cell-overflow.bin"),
    )
    .unwrap();
    mesh(&input);
    let huge = "v 1e300 0 0\nv 1e300 10 0\nv 1e300 0 10\nf 1 2 3\n";
    mesh(&input_of(1, huge));
}

fn input_of(format: u8, text: &str) -> Vec<u8> {
    input(format, text.as_bytes())
}
