//! Mid-line path (JSON, mm) and landmark (JSON, point indices) loading.
//!
//! Path: `{"version", "n", "points": [[x, y, z], ...], "tangents", "normals"}` from the anus;
//! only `points` (and `n`, checked when present) are used. Landmarks:
//! `{"landmarks": [{"abbrev": "DSJ", "index": 423, ...}, ...]}`.

use std::path::Path;

use nalgebra::Point3;
use serde::Deserialize;

use super::ColonError;
use super::mesh_io::MM_TO_M;

/// A mid-line path in metres, from the anus.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MidlinePath {
    pub points: Vec<Point3<f64>>,
}

/// Landmarks: (abbreviation, point index into the path).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Landmarks {
    pub entries: Vec<(String, usize)>,
}

impl Landmarks {
    /// Index of a landmark by abbreviation (case-insensitive).
    pub fn get(&self, abbrev: &str) -> Option<usize> {
        self.entries
            .iter()
            .find(|(a, _)| a.eq_ignore_ascii_case(abbrev))
            .map(|e| e.1)
    }
}

#[derive(Deserialize)]
struct PathFile {
    n: Option<usize>,
    points: Vec<Vec<f64>>,
}

#[derive(Deserialize)]
struct LandmarkEntry {
    abbrev: String,
    index: i64,
}

#[derive(Deserialize)]
struct LandmarkFile {
    landmarks: Vec<LandmarkEntry>,
}

fn read(path: &Path) -> Result<String, ColonError> {
    super::mesh_io::read_capped_text(path)
}

/// Load a mid-line path (mm in the file, metres out).
pub fn load_midline_path(path: &Path) -> Result<MidlinePath, ColonError> {
    let text = read(path)?;
    let f: PathFile = serde_json::from_str(&text).map_err(|source| ColonError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |message: String| ColonError::BadPath {
        path: path.to_path_buf(),
        message,
    };
    if let Some(n) = f.n
        && n != f.points.len()
    {
        return Err(bad(format!(
            "declares n = {n} but has {} points",
            f.points.len()
        )));
    }
    if f.points.len() < 2 {
        return Err(bad(format!(
            "needs at least 2 points, has {}",
            f.points.len()
        )));
    }
    let mut points = Vec::with_capacity(f.points.len());
    for (i, p) in f.points.iter().enumerate() {
        if p.len() != 3 {
            return Err(bad(format!("point {i} has {} coordinates", p.len())));
        }
        if !p.iter().all(|c| c.is_finite()) {
            return Err(ColonError::NonFinite {
                path: path.to_path_buf(),
                what: "path points",
            });
        }
        points.push(Point3::new(p[0] * MM_TO_M, p[1] * MM_TO_M, p[2] * MM_TO_M));
    }
    Ok(MidlinePath { points })
}

/// Load landmarks (indices are checked against the path by the caller).
pub fn load_landmarks(path: &Path) -> Result<Landmarks, ColonError> {
    let text = read(path)?;
    let f: LandmarkFile = serde_json::from_str(&text).map_err(|source| ColonError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    let mut entries = Vec::with_capacity(f.landmarks.len());
    for l in f.landmarks {
        let index = usize::try_from(l.index).map_err(|_| ColonError::BadLandmarks {
            path: path.to_path_buf(),
            message: format!("{} has negative index {}", l.abbrev, l.index),
        })?;
        entries.push((l.abbrev, index));
    }
    Ok(Landmarks { entries })
}
