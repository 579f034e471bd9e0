//! A GCA model folder (Comparative-Pathology/GCA-Models) read as published.
//!
//! A folder holds, in the atlas's layout:
//! - the model's configuration `<MODEL>_<version>.json`: its `paths` (the large intestine's is
//!   the one whose anatomy is "large intestine", or the one the anus lies on), its `landmarks`
//!   (an index on a named path each), its `model_objects` (the surface files, and a `MODEL_PROP`
//!   whose `voxel_size` gives millimetres per file unit on each axis: the Edinburgh models are
//!   written in CT voxels);
//! - the surface: one whole `Surfaces/large-intestine.vtk` where the model has one, otherwise the
//!   `ANATOMY_SURFACES` pieces on the large intestine's path (`SegmentedSurfaces/...`), joined;
//! - the mid-line `Paths/large_intestine_path.jsn` (optional: without it one is computed from
//!   the surface, see `skeleton`).
//!
//! A folder extracted by hand may instead hold `large-intestine.vtk`, `large_intestine_path.jsn`
//! and `landmarks.json` (`{"landmarks": [{"abbrev", "index"}]}`) at its top, in millimetres: the
//! bundled HuBMAP model is kept that way.

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use serde::Deserialize;

use super::ColonError;
use super::mesh_io::{SurfaceMesh, load_mesh};
use super::path_io::{Landmarks, load_landmarks, load_midline_path};
use super::surface::{SurfaceReport, join, repair};

/// A real colon's data as read, in metres.
#[derive(Debug, Clone)]
pub struct RealColonData {
    /// Folder name.
    pub name: String,
    /// The surface, joined and repaired.
    pub mesh: SurfaceMesh,
    /// What the repair found.
    pub surface: SurfaceReport,
    /// The published mid-line from the anus, if the model has one.
    pub path: Option<Vec<Point3<f64>>>,
    /// Landmarks by index into `path` (empty without a path).
    pub landmarks: Landmarks,
    /// Millimetres per file unit (x, y, z).
    pub voxel_size_mm: [f64; 3],
    /// Surface files read.
    pub surface_files: Vec<PathBuf>,
}

#[derive(Deserialize, Default)]
#[serde(default)]
struct Model {
    landmarks: Vec<ModelLandmark>,
    paths: Vec<ModelPath>,
    model_objects: Vec<ModelObject>,
}

#[derive(Deserialize, Default)]
#[serde(default)]
struct Anatomy {
    abbreviated_name: String,
}

#[derive(Deserialize, Default)]
#[serde(default)]
struct ModelLandmark {
    anatomy: Vec<Anatomy>,
    paths: Vec<String>,
    position: Vec<i64>,
}

#[derive(Deserialize, Default)]
#[serde(default)]
struct ModelPath {
    id: String,
    anatomy: Anatomy,
    filepath: String,
    spline_filename: String,
}

#[derive(Deserialize, Default)]
#[serde(default)]
struct ModelObject {
    group: String,
    filepath: String,
    filename: String,
    path: String,
    voxel_size: Option<Vec<f64>>,
}

/// The model configuration in a folder: the one `.json` file with `landmarks` and `paths`.
fn find_model_json(dir: &Path) -> Result<Option<(PathBuf, Model)>, ColonError> {
    let entries = std::fs::read_dir(dir).map_err(|source| ColonError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .filter(|p| p.file_name().is_some_and(|n| n != "landmarks.json"))
        .collect();
    files.sort();
    for f in files {
        let text = super::mesh_io::read_capped_text(&f)?;
        let model: Model = serde_json::from_str(&text).map_err(|source| ColonError::Json {
            path: f.clone(),
            source,
        })?;
        if !model.paths.is_empty() {
            return Ok(Some((f, model)));
        }
    }
    Ok(None)
}

fn scale(mesh: &mut SurfaceMesh, s: [f64; 3]) {
    for v in &mut mesh.vertices {
        for k in 0..3 {
            v[k] *= s[k];
        }
    }
}

/// Reads a GCA model folder (see the module docs).
pub fn load_gca_dir(dir: &Path) -> Result<RealColonData, ColonError> {
    let bad = |message: String| ColonError::BadPath {
        path: dir.to_path_buf(),
        message,
    };
    if !dir.is_dir() {
        return Err(bad("not a folder".into()));
    }
    let model = find_model_json(dir)?;
    let mut voxel = [1.0; 3];
    let mut li_path: Option<&ModelPath> = None;
    if let Some((file, m)) = &model {
        if let Some(vs) = m
            .model_objects
            .iter()
            .filter(|o| o.group == "MODEL_PROP")
            .find_map(|o| o.voxel_size.as_ref())
        {
            if vs.len() != 3 || !vs.iter().all(|x| x.is_finite() && *x > 0.0) {
                return Err(ColonError::BadPath {
                    path: file.clone(),
                    message: format!("voxel_size must be 3 positive numbers, got {vs:?}"),
                });
            }
            voxel = [vs[0], vs[1], vs[2]];
        }
        let anus_path = m
            .landmarks
            .iter()
            .find(|l| l.anatomy.iter().any(|a| a.abbreviated_name == "anus"))
            .and_then(|l| l.paths.first());
        li_path = m
            .paths
            .iter()
            .find(|p| {
                p.anatomy
                    .abbreviated_name
                    .eq_ignore_ascii_case("large intestine")
            })
            .or_else(|| m.paths.iter().find(|p| Some(&p.id) == anus_path));
        if li_path.is_none() {
            return Err(ColonError::BadPath {
                path: file.clone(),
                message: "no large-intestine path (none named so, none with the anus)".into(),
            });
        }
    }

    // The surface: whole where there is one, else the pieces.
    let whole = [
        dir.join("Surfaces/large-intestine.vtk"),
        dir.join("large-intestine.vtk"),
    ]
    .into_iter()
    .find(|p| p.is_file());
    let files: Vec<PathBuf> = match (whole, &model, li_path) {
        (Some(w), _, _) => vec![w],
        (None, Some((_, m)), Some(lp)) => m
            .model_objects
            .iter()
            .filter(|o| o.group == "ANATOMY_SURFACES" && o.path == lp.id)
            .map(|o| dir.join(&o.filepath).join(&o.filename))
            .collect(),
        _ => {
            let seg = dir.join("SegmentedSurfaces");
            let Ok(entries) = std::fs::read_dir(&seg) else {
                return Err(bad(
                    "no large-intestine surface in this folder (no Surfaces/large-intestine.vtk, \
                     large-intestine.vtk or SegmentedSurfaces/)"
                        .into(),
                ));
            };
            let mut v: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("large-intestine-") && n.ends_with(".vtk"))
                })
                .collect();
            v.sort();
            v
        }
    };
    if files.is_empty() {
        return Err(bad("no large-intestine surface in this folder".into()));
    }
    let mut pieces = Vec::with_capacity(files.len());
    for f in &files {
        let mut m = load_mesh(f)?;
        // The parser read millimetres; the file's units are voxels of `voxel` mm.
        scale(&mut m, voxel);
        pieces.push(m);
    }
    let (mesh, surface) = repair(&join(&pieces), files.len(), dir)?;

    // The mid-line and the landmarks on it.
    let path_file = li_path
        .map(|p| dir.join(&p.filepath).join(&p.spline_filename))
        .into_iter()
        .chain([
            dir.join("Paths/large_intestine_path.jsn"),
            dir.join("large_intestine_path.jsn"),
        ])
        .find(|p| p.is_file());
    let (path, landmarks) = match path_file {
        None => (None, Landmarks::default()),
        Some(pf) => {
            let mut pts = load_midline_path(&pf)?.points;
            for p in &mut pts {
                *p = Point3::new(p.x * voxel[0], p.y * voxel[1], p.z * voxel[2]);
            }
            let lm = match (&model, li_path) {
                (Some((_, m)), Some(lp)) => {
                    let mut entries = Vec::new();
                    for l in &m.landmarks {
                        if l.paths.first() != Some(&lp.id) {
                            continue;
                        }
                        let (Some(a), Some(&i)) = (l.anatomy.first(), l.position.first()) else {
                            continue;
                        };
                        let i = usize::try_from(i).map_err(|_| ColonError::BadLandmarks {
                            path: dir.to_path_buf(),
                            message: format!("{} has negative index {i}", a.abbreviated_name),
                        })?;
                        entries.push((a.abbreviated_name.clone(), i));
                    }
                    Landmarks { entries }
                }
                _ => {
                    let lf = dir.join("landmarks.json");
                    if lf.is_file() {
                        load_landmarks(&lf)?
                    } else {
                        Landmarks::default()
                    }
                }
            };
            (Some(pts), lm)
        }
    };
    let name = dir
        .file_name()
        .map(|d| d.to_string_lossy().into_owned())
        .unwrap_or_else(|| "gca".into());
    Ok(RealColonData {
        name,
        mesh,
        surface,
        path,
        landmarks,
        voxel_size_mm: voxel,
        surface_files: files,
    })
}

/// A single mesh file with an optional mid-line and landmarks (mm), as [`RealColonData`].
pub fn load_mesh_files(
    mesh: &Path,
    path: Option<&Path>,
    landmarks: Option<&Path>,
) -> Result<RealColonData, ColonError> {
    let m = load_mesh(mesh)?;
    let (mesh_r, surface) = repair(&m, 1, mesh)?;
    let path = match path {
        Some(p) => Some(load_midline_path(p)?.points),
        None => None,
    };
    let landmarks = match landmarks {
        Some(l) => load_landmarks(l)?,
        None => Landmarks::default(),
    };
    let name = mesh
        .parent()
        .and_then(|d| d.file_name())
        .map(|d| d.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".into());
    Ok(RealColonData {
        name,
        mesh: mesh_r,
        surface,
        path,
        landmarks,
        voxel_size_mm: [1.0; 3],
        surface_files: vec![mesh.to_path_buf()],
    })
}
