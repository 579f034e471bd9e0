//! Surface mesh loading: legacy VTK POLYDATA (ASCII), Wavefront OBJ, STL (ASCII and binary).
//!
//! Files are in millimetres (as CT-derived anatomy models are); vertices are converted to metres.
//! A file is refused (a typed `ColonError`, never a panic) when it cannot be read as written:
//! bad syntax, a count it declares but does not hold (refused before anything is allocated for
//! it), coordinates that are not finite numbers, indices out of range, no triangles. Open ends,
//! several pieces, duplicate vertices and degenerate triangles are how published anatomy
//! surfaces look: they are accepted here and handled by `surface::repair`.

use std::collections::HashMap;
use std::path::Path;

use super::ColonError;

/// Millimetres (file units) to metres.
pub const MM_TO_M: f64 = 1e-3;

/// Largest anatomy file read, bytes (512 MiB: a 10-million-triangle ASCII surface; the bundled
/// ones are 1-3 MB). A larger file is refused before it is read.
pub const MAX_FILE_BYTES: u64 = 512 << 20;

/// Reads a whole file, refusing one larger than [`MAX_FILE_BYTES`] before reading it.
pub(crate) fn read_capped(path: &Path) -> Result<Vec<u8>, ColonError> {
    let io = |source| ColonError::Io {
        path: path.to_path_buf(),
        source,
    };
    let len = std::fs::metadata(path).map_err(io)?.len();
    if len > MAX_FILE_BYTES {
        return Err(ColonError::TooLarge {
            path: path.to_path_buf(),
            bytes: len,
            max: MAX_FILE_BYTES,
        });
    }
    std::fs::read(path).map_err(io)
}

/// As [`read_capped`], as UTF-8 text.
pub(crate) fn read_capped_text(path: &Path) -> Result<String, ColonError> {
    text(path, &read_capped(path)?).map(str::to_owned)
}

/// A triangle surface mesh, metres (open, in pieces or closed).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SurfaceMesh {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

/// Load a mesh (.vtk legacy POLYDATA ASCII, .obj, .stl), converting mm to m.
pub fn load_mesh(path: &Path) -> Result<SurfaceMesh, ColonError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let bytes = read_capped(path)?;
    parse_mesh(path, &ext, &bytes)
}

/// A mesh file's bytes (read and capped by the caller) in the format `ext` names (lower case,
/// `vtk`, `obj` or `stl`), checked as [`load_mesh`] checks it; `path` only names the source in
/// errors. Also the mesh loaders' fuzz entry (`hippo_sim::fuzz`).
pub fn parse_mesh(path: &Path, ext: &str, bytes: &[u8]) -> Result<SurfaceMesh, ColonError> {
    let mesh = match ext {
        "vtk" => parse_vtk(path, text(path, bytes)?)?,
        "obj" => parse_obj(path, text(path, bytes)?)?,
        "stl" => parse_stl(path, bytes)?,
        _ => {
            return Err(ColonError::UnsupportedFormat {
                path: path.to_path_buf(),
            });
        }
    };
    validate(&mesh, path)?;
    Ok(mesh)
}

fn text<'a>(path: &Path, bytes: &'a [u8]) -> Result<&'a str, ColonError> {
    std::str::from_utf8(bytes).map_err(|e| ColonError::Parse {
        path: path.to_path_buf(),
        line: 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count(),
        message: "not UTF-8 text".into(),
    })
}

/// Whitespace tokens with their line numbers.
struct Tokens<'a> {
    path: &'a Path,
    toks: Vec<(&'a str, usize)>,
    pos: usize,
}

impl<'a> Tokens<'a> {
    fn new(path: &'a Path, lines: impl Iterator<Item = (usize, &'a str)>) -> Tokens<'a> {
        let mut toks = Vec::new();
        for (ln, l) in lines {
            toks.extend(l.split_whitespace().map(|t| (t, ln)));
        }
        Tokens { path, toks, pos: 0 }
    }

    fn line(&self) -> usize {
        self.toks
            .get(self.pos.min(self.toks.len().saturating_sub(1)))
            .map_or(0, |t| t.1)
    }

    fn err(&self, message: String) -> ColonError {
        ColonError::Parse {
            path: self.path.to_path_buf(),
            line: self.line(),
            message,
        }
    }

    fn next(&mut self, what: &str) -> Result<&'a str, ColonError> {
        match self.toks.get(self.pos) {
            Some(&(t, _)) => {
                self.pos += 1;
                Ok(t)
            }
            None => Err(self.err(format!("unexpected end of file, expected {what}"))),
        }
    }

    /// Tokens not read yet.
    fn remaining(&self) -> usize {
        self.toks.len() - self.pos.min(self.toks.len())
    }

    /// Refuse a declared count the rest of the file cannot hold (`per_item` tokens each) before
    /// anything is allocated for it.
    fn check_declared(&self, what: &str, n: usize, per_item: usize) -> Result<(), ColonError> {
        if n.checked_mul(per_item)
            .is_none_or(|need| need > self.remaining())
        {
            return Err(self.err(format!(
                "declares {n} {what} but the rest of the file holds only {} numbers",
                self.remaining()
            )));
        }
        Ok(())
    }

    fn peek(&self) -> Option<&'a str> {
        self.toks.get(self.pos).map(|t| t.0)
    }

    fn int(&mut self, what: &str) -> Result<i64, ColonError> {
        let t = self.next(what)?;
        t.parse::<i64>().map_err(|_| {
            self.pos -= 1;
            self.err(format!("expected {what} (an integer), found {t:?}"))
        })
    }

    fn count(&mut self, what: &str) -> Result<usize, ColonError> {
        let v = self.int(what)?;
        usize::try_from(v).map_err(|_| self.err(format!("negative {what} {v}")))
    }

    fn float(&mut self, what: &str) -> Result<f64, ColonError> {
        let t = self.next(what)?;
        t.parse::<f64>().map_err(|_| {
            self.pos -= 1;
            self.err(format!("expected {what} (a number), found {t:?}"))
        })
    }
}

fn index(path: &Path, what: &'static str, i: i64, count: usize) -> Result<u32, ColonError> {
    if i < 0 || i as u64 >= count as u64 {
        return Err(ColonError::IndexOutOfRange {
            path: path.to_path_buf(),
            what,
            index: i,
            count,
        });
    }
    Ok(i as u32)
}

/// Fan-triangulate a polygon.
fn push_polygon(out: &mut Vec<[u32; 3]>, poly: &[u32]) {
    for k in 1..poly.len().saturating_sub(1) {
        out.push([poly[0], poly[k], poly[k + 1]]);
    }
}

/// Legacy VTK, DATASET POLYDATA, ASCII. POINTS, then POLYGONS / TRIANGLE_STRIPS (classic
/// "count i j k" lists, or the VTK 5 OFFSETS / CONNECTIVITY arrays); VERTICES and LINES are
/// skipped; attribute sections (POINT_DATA, CELL_DATA, FIELD) end the geometry.
pub fn parse_vtk(path: &Path, text: &str) -> Result<SurfaceMesh, ColonError> {
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let header = |n: usize, msg: &str| ColonError::Parse {
        path: path.to_path_buf(),
        line: n,
        message: msg.into(),
    };
    match lines.next() {
        Some((_, l)) if l.trim_start().starts_with("# vtk DataFile") => {}
        _ => return Err(header(1, "missing '# vtk DataFile Version' header")),
    }
    let _title = lines
        .next()
        .ok_or_else(|| header(2, "missing title line"))?;
    match lines.next() {
        Some((_, l)) if l.trim().eq_ignore_ascii_case("ASCII") => {}
        Some((n, l)) if l.trim().eq_ignore_ascii_case("BINARY") => {
            return Err(header(n, "binary legacy VTK is not supported (ASCII only)"));
        }
        _ => return Err(header(3, "expected ASCII")),
    }
    let mut t = Tokens::new(path, lines);
    let kw = t.next("DATASET")?;
    if !kw.eq_ignore_ascii_case("DATASET") {
        return Err(t.err(format!("expected DATASET, found {kw:?}")));
    }
    let ds = t.next("dataset type")?;
    if !ds.eq_ignore_ascii_case("POLYDATA") {
        return Err(t.err(format!("only DATASET POLYDATA is supported, found {ds:?}")));
    }
    let mut mesh = SurfaceMesh::default();
    let mut have_points = false;
    while let Some(kw) = t.peek() {
        let kw = kw.to_ascii_uppercase();
        t.pos += 1;
        match kw.as_str() {
            "POINTS" => {
                let n = t.count("point count")?;
                let _dtype = t.next("point data type")?;
                t.check_declared("points", n, 3)?;
                mesh.vertices.reserve(n);
                for _ in 0..n {
                    let x = t.float("x")?;
                    let y = t.float("y")?;
                    let z = t.float("z")?;
                    mesh.vertices.push([x * MM_TO_M, y * MM_TO_M, z * MM_TO_M]);
                }
                have_points = true;
            }
            "POLYGONS" | "TRIANGLE_STRIPS" | "VERTICES" | "LINES" => {
                if !have_points {
                    return Err(t.err(format!("{kw} before POINTS")));
                }
                let cells = t.count("cell count")?;
                let size = t.count("cell list size")?;
                let nv = mesh.vertices.len();
                t.check_declared("cells", cells, 1)?;
                let mut lists: Vec<Vec<u32>> = Vec::with_capacity(cells);
                if t.peek().is_some_and(|p| p.eq_ignore_ascii_case("OFFSETS")) {
                    // VTK 5: `cells` is the offsets count (cells + 1), `size` the connectivity size.
                    t.pos += 1;
                    let _ = t.next("offsets type")?;
                    let mut offsets = Vec::with_capacity(cells);
                    for _ in 0..cells {
                        offsets.push(t.count("offset")?);
                    }
                    let kw2 = t.next("CONNECTIVITY")?;
                    if !kw2.eq_ignore_ascii_case("CONNECTIVITY") {
                        return Err(t.err(format!("expected CONNECTIVITY, found {kw2:?}")));
                    }
                    let _ = t.next("connectivity type")?;
                    t.check_declared("connectivity entries", size, 1)?;
                    let mut conn = Vec::with_capacity(size);
                    for _ in 0..size {
                        let i = t.int("vertex index")?;
                        conn.push(index(path, "point", i, nv)?);
                    }
                    for w in offsets.windows(2) {
                        if w[0] > w[1] || w[1] > conn.len() {
                            return Err(t.err(format!("bad offsets {} .. {}", w[0], w[1])));
                        }
                        lists.push(conn[w[0]..w[1]].to_vec());
                    }
                } else {
                    t.check_declared("cell list entries", size, 1)?;
                    let mut used = 0usize;
                    for _ in 0..cells {
                        let k = t.count("cell vertex count")?;
                        used += k + 1;
                        if used > size {
                            return Err(
                                t.err(format!("cell list longer than its declared size {size}"))
                            );
                        }
                        let mut cell = Vec::with_capacity(k);
                        for _ in 0..k {
                            let i = t.int("vertex index")?;
                            cell.push(index(path, "point", i, nv)?);
                        }
                        lists.push(cell);
                    }
                    if used != size {
                        return Err(t.err(format!(
                            "cell list size {used} differs from the declared {size}"
                        )));
                    }
                }
                match kw.as_str() {
                    "POLYGONS" => {
                        for c in &lists {
                            if c.len() < 3 {
                                return Err(t.err(format!("polygon with {} vertices", c.len())));
                            }
                            push_polygon(&mut mesh.triangles, c);
                        }
                    }
                    "TRIANGLE_STRIPS" => {
                        for c in &lists {
                            for k in 0..c.len().saturating_sub(2) {
                                let tri = if k % 2 == 0 {
                                    [c[k], c[k + 1], c[k + 2]]
                                } else {
                                    [c[k + 1], c[k], c[k + 2]]
                                };
                                mesh.triangles.push(tri);
                            }
                        }
                    }
                    _ => {}
                }
            }
            "POINT_DATA" | "CELL_DATA" | "FIELD" | "METADATA" => break,
            other => return Err(t.err(format!("unexpected keyword {other:?}"))),
        }
    }
    if !have_points {
        return Err(t.err("no POINTS section".into()));
    }
    Ok(mesh)
}

/// Wavefront OBJ: `v x y z` and `f a b c ...` (1-based, negative = relative, `a/b/c` forms).
pub fn parse_obj(path: &Path, text: &str) -> Result<SurfaceMesh, ColonError> {
    let mut mesh = SurfaceMesh::default();
    let mut faces: Vec<(usize, Vec<i64>)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        let mut it = line.split_whitespace();
        let err = |message: String| ColonError::Parse {
            path: path.to_path_buf(),
            line: ln,
            message,
        };
        match it.next() {
            Some("v") => {
                let mut c = [0.0; 3];
                for v in c.iter_mut() {
                    let tok = it
                        .next()
                        .ok_or_else(|| err("vertex needs 3 coordinates".into()))?;
                    *v = tok
                        .parse::<f64>()
                        .map_err(|_| err(format!("bad coordinate {tok:?}")))?
                        * MM_TO_M;
                }
                mesh.vertices.push(c);
            }
            Some("f") => {
                let mut idx = Vec::new();
                for tok in it {
                    let first = tok.split('/').next().unwrap_or("");
                    idx.push(
                        first
                            .parse::<i64>()
                            .map_err(|_| err(format!("bad face index {tok:?}")))?,
                    );
                }
                if idx.len() < 3 {
                    return Err(err(format!("face with {} vertices", idx.len())));
                }
                faces.push((mesh.vertices.len(), idx));
            }
            _ => {}
        }
    }
    for (seen, idx) in faces {
        let mut poly = Vec::with_capacity(idx.len());
        for i in idx {
            // 1-based; negative counts back from the vertices defined so far.
            let abs = if i < 0 { seen as i64 + i } else { i - 1 };
            poly.push(index(path, "vertex", abs, mesh.vertices.len())?);
        }
        push_polygon(&mut mesh.triangles, &poly);
    }
    Ok(mesh)
}

/// Merge bit-identical vertices (STL stores each triangle's corners separately).
fn weld(tris: &[[[f64; 3]; 3]]) -> SurfaceMesh {
    let mut map: HashMap<[u64; 3], u32> = HashMap::with_capacity(tris.len() * 3 / 2);
    let mut mesh = SurfaceMesh::default();
    for t in tris {
        let mut tri = [0u32; 3];
        for (k, v) in t.iter().enumerate() {
            // +0.0 and -0.0 are the same point.
            let key = [
                (v[0] + 0.0).to_bits(),
                (v[1] + 0.0).to_bits(),
                (v[2] + 0.0).to_bits(),
            ];
            let next = mesh.vertices.len() as u32;
            let id = *map.entry(key).or_insert(next);
            if id == next {
                mesh.vertices.push(*v);
            }
            tri[k] = id;
        }
        mesh.triangles.push(tri);
    }
    mesh
}

/// STL, ASCII (`solid ... facet ... vertex x y z ... endsolid`) or binary.
pub fn parse_stl(path: &Path, bytes: &[u8]) -> Result<SurfaceMesh, ColonError> {
    let looks_ascii =
        bytes.starts_with(b"solid") && bytes.windows(5).take(4096).any(|w| w == b"facet");
    if !looks_ascii {
        if bytes.len() < 84 {
            return Err(ColonError::Parse {
                path: path.to_path_buf(),
                line: 0,
                message: "binary STL shorter than its header".into(),
            });
        }
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        if bytes.len() != 84 + 50 * n {
            return Err(ColonError::Parse {
                path: path.to_path_buf(),
                line: 0,
                message: format!(
                    "binary STL declares {n} triangles but has {} bytes (expected {})",
                    bytes.len(),
                    84 + 50 * n
                ),
            });
        }
        let f = |o: usize| {
            f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]) as f64
                * MM_TO_M
        };
        let tris: Vec<[[f64; 3]; 3]> = (0..n)
            .map(|k| {
                let b = 84 + 50 * k + 12;
                std::array::from_fn(|v| [f(b + 12 * v), f(b + 12 * v + 4), f(b + 12 * v + 8)])
            })
            .collect();
        return Ok(weld(&tris));
    }
    let text = text(path, bytes)?;
    let mut t = Tokens::new(path, text.lines().enumerate().map(|(i, l)| (i + 1, l)));
    let mut tris = Vec::new();
    let mut corner = Vec::with_capacity(3);
    let mut ended = false;
    while let Some(tok) = t.peek() {
        t.pos += 1;
        match tok {
            "vertex" => {
                let x = t.float("x")? * MM_TO_M;
                let y = t.float("y")? * MM_TO_M;
                let z = t.float("z")? * MM_TO_M;
                corner.push([x, y, z]);
            }
            "endloop" => {
                if corner.len() != 3 {
                    return Err(t.err(format!(
                        "facet with {} vertices (only triangles)",
                        corner.len()
                    )));
                }
                tris.push([corner[0], corner[1], corner[2]]);
                corner.clear();
            }
            "endsolid" => {
                ended = true;
                break;
            }
            _ => {}
        }
    }
    if !ended {
        return Err(t.err("unexpected end of file, expected endsolid".into()));
    }
    Ok(weld(&tris))
}

/// Non-empty, finite, indices in range.
fn validate(mesh: &SurfaceMesh, path: &Path) -> Result<(), ColonError> {
    if mesh.vertices.is_empty() || mesh.triangles.is_empty() {
        return Err(ColonError::EmptyMesh {
            path: path.to_path_buf(),
            vertices: mesh.vertices.len(),
            triangles: mesh.triangles.len(),
        });
    }
    if mesh
        .vertices
        .iter()
        .any(|v| !v.iter().all(|c| c.is_finite()))
    {
        return Err(ColonError::NonFinite {
            path: path.to_path_buf(),
            what: "vertex coordinates",
        });
    }
    for t in &mesh.triangles {
        for &i in t {
            index(path, "vertex", i as i64, mesh.vertices.len())?;
        }
    }
    Ok(())
}
