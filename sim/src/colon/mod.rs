//! Colon geometry: a tube around a dense centerline, from the anus (arc length s = 0) to the
//! closed end of the cecum.
//!
//! Every colon, procedural or real, is reduced to the same representation: a centerline sampled
//! uniformly in arc length (about 1 mm apart) with a rotation-minimising frame, a lumen radius per
//! sample (haustral folds included) and a segment label. The camera, the physics wall mesh and the
//! metrics all read this one description, so they can never disagree about where the wall is.
//! The last `dome_radius_m` of the cecum closes as a hemisphere (the radius goes to zero), so the
//! tube is blind at the cecum end and open at the anus.

mod build;
mod catalog;
mod error;
mod family;
mod gca;
mod inflate;
mod lod;
mod mesh_io;
mod path_io;
mod procedural;
mod query;
mod segment;
mod skeleton;
mod surface;
mod texture;
mod validate;
mod wall_mesh;

use std::path::Path;
use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Rotation3, UnitQuaternion, Vector3};

pub use catalog::{BUNDLED_COLONS, BundledColon, ColonName, bundled, colon_names, parse_name};
pub use error::ColonError;
pub use family::{
    FAMILY_DRAWS, FamilyComplexity, FamilyMember, HELD_OUT_TEXTURE_VARIANTS, family_member,
    is_held_out_seed,
};
pub use gca::{RealColonData, load_gca_dir, load_mesh_files};
pub use inflate::{InsufflationConfig, InsufflationReport, insufflate};
pub use lod::{LOD_LEVELS, LodTables};
pub use mesh_io::{
    MAX_FILE_BYTES, MM_TO_M, SurfaceMesh, load_mesh, parse_mesh, parse_obj, parse_stl, parse_vtk,
};
pub use path_io::{Landmarks, MidlinePath, load_landmarks, load_midline_path};
pub use procedural::Complexity;
pub use segment::{SEGMENT_SPECS, Segment, SegmentSpec};
pub use skeleton::{SkeletonReport, midline_from_surface};
pub use surface::{SurfaceIndex, SurfaceReport, WELD_TOLERANCE_M, join, repair};
pub use texture::{
    MIP_LEVELS, TEXEL_LENGTH_M, TEXTURE_ROWS, TEXTURE_U, TEXTURE_VARIANTS, Texture, mix64,
    texel_index, texture_variant,
};
pub use validate::{GeometryReport, geometry_report};

/// One point of the dense centerline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CenterlineSample {
    /// Arc length from the anus, m.
    pub s_m: f64,
    /// Position on the axis, m.
    pub position: Point3<f64>,
    /// Unit tangent, pointing towards the cecum.
    pub tangent: Vector3<f64>,
    /// Unit normal of a rotation-minimising (parallel transport) frame; `tangent x normal` is the
    /// binormal. Not the Frenet normal: it does not flip on straight parts.
    pub normal: Vector3<f64>,
    /// Lumen radius here (haustral folds included), m.
    pub radius_m: f64,
    /// Anatomical segment this sample belongs to.
    pub segment: Segment,
}

impl CenterlineSample {
    /// `tangent x normal`.
    pub fn binormal(&self) -> Vector3<f64> {
        self.tangent.cross(&self.normal)
    }
}

/// The nearest centerline point of a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length of the nearest centerline point, m (clamped to `[0, length]`).
    pub s_m: f64,
    /// Distance from the query point to the centerline, m.
    pub distance_m: f64,
    /// Lumen radius at `s_m`, m.
    pub radius_m: f64,
    /// Segment at `s_m`.
    pub segment: Segment,
}

/// Where a colon came from (reports and file names).
#[derive(Debug, Clone, PartialEq)]
pub enum ColonSource {
    /// Procedural, from a seed.
    Procedural { seed: u64, complexity: Complexity },
    /// A preset id (1, 2, 3), itself procedural.
    Preset {
        id: u8,
        seed: u64,
        complexity: Complexity,
    },
    /// A real surface, rebuilt as an insufflated tube.
    Mesh {
        name: String,
        insufflation: Box<InsufflationReport>,
    },
}

/// A colon: dense centerline, radius profile, segments, tissue texture and render LOD tables.
///
/// Cheap to clone (the texture and LOD tables are shared).
#[derive(Debug, Clone)]
pub struct Colon {
    samples: Vec<CenterlineSample>,
    /// d radius / d s per sample (for shading normals).
    dr_ds: Vec<f64>,
    /// Uniform spacing of `samples`, m.
    ds_m: f64,
    /// Start of each segment in `Segment::ALL` order, then the total length, m.
    bounds_m: [f64; 7],
    /// Radius of the hemispherical cap that closes the cecum, m.
    dome_radius_m: f64,
    texture: Arc<Texture>,
    lod: Arc<LodTables>,
    source: ColonSource,
}

/// Seeds of the presets (fixed forever: changing one changes the benchmark colons).
pub const PRESET_SEEDS: [u64; 3] = [0x1001, 0x2002, 0x3003];

impl Colon {
    /// Preset colons: 1 simple (training), 2 complex (training), 3 complex (test only).
    pub fn preset(id: u8) -> Result<Colon, ColonError> {
        let (seed, complexity) = match id {
            1 => (PRESET_SEEDS[0], Complexity::Simple),
            2 => (PRESET_SEEDS[1], Complexity::Complex),
            3 => (PRESET_SEEDS[2], Complexity::Complex),
            _ => return Err(ColonError::UnknownPreset(id)),
        };
        let mut colon = Colon::procedural(seed, complexity)?;
        // Presets get distinct textures; the test colon (3) one no training preset has.
        colon.attach_texture(id as usize - 1);
        colon.source = ColonSource::Preset {
            id,
            seed,
            complexity,
        };
        Ok(colon)
    }

    /// A procedural colon from a seed (deterministic: same seed, same colon).
    pub fn procedural(seed: u64, complexity: Complexity) -> Result<Colon, ColonError> {
        procedural::generate(seed, complexity)
    }

    /// A real colon from a GCA model folder (see `load_gca_dir`), insufflated.
    pub fn gca(dir: &Path, cfg: &InsufflationConfig) -> Result<Colon, ColonError> {
        insufflate(&load_gca_dir(dir)?, cfg)
    }

    /// A real colon from one surface file (VTK/OBJ/STL, mm), with its mid-line (mm) and
    /// landmarks where there are any (without a path the mid-line is computed from the surface,
    /// without landmarks the segments follow the typical lengths), insufflated.
    pub fn from_mesh_files(
        mesh: &Path,
        path: Option<&Path>,
        landmarks: Option<&Path>,
        cfg: &InsufflationConfig,
    ) -> Result<Colon, ColonError> {
        insufflate(&load_mesh_files(mesh, path, landmarks)?, cfg)
    }

    /// A colon by the name a user types: `1`, `2`, `3` (presets) or a bundled real colon's
    /// name (`colon_names` lists them), real ones insufflated with `cfg`.
    pub fn named(name: &str, cfg: &InsufflationConfig) -> Result<Colon, ColonError> {
        match parse_name(name)? {
            ColonName::Preset(id) => Colon::preset(id),
            ColonName::Bundled(b) => {
                let mut c = Colon::gca(&catalog::data_dir().join(b.dir), cfg)?;
                if let ColonSource::Mesh { name, .. } = &mut c.source {
                    *name = b.name.to_string();
                }
                Ok(c)
            }
        }
    }

    /// Folder of a bundled real colon's data.
    pub fn bundled_dir(name: &str) -> Option<std::path::PathBuf> {
        bundled(name).map(|b| catalog::data_dir().join(b.dir))
    }

    /// The insufflation report of a real colon (`None` for procedural ones).
    pub fn insufflation(&self) -> Option<&InsufflationReport> {
        match &self.source {
            ColonSource::Mesh { insufflation, .. } => Some(insufflation),
            _ => None,
        }
    }

    pub(crate) fn set_mesh_report(&mut self, report: InsufflationReport) {
        if let ColonSource::Mesh { insufflation, .. } = &mut self.source {
            **insufflation = report;
        }
    }

    /// Dense centerline, uniform in arc length (about 1 mm apart), from the anus (s = 0) to the
    /// cecum end (s = `length_m`).
    pub fn centerline(&self) -> &[CenterlineSample] {
        &self.samples
    }

    /// Spacing of the centerline samples, m.
    pub fn spacing_m(&self) -> f64 {
        self.ds_m
    }

    /// Total arc length from the anus to the cecum end, m.
    pub fn length_m(&self) -> f64 {
        self.bounds_m[6]
    }

    /// Arc-length range `[start, end)` of a segment, m.
    pub fn segment_range_m(&self, segment: Segment) -> (f64, f64) {
        let i = segment.index();
        (self.bounds_m[i], self.bounds_m[i + 1])
    }

    /// Segment at arc length `s_m` (clamped to the colon).
    pub fn segment_at(&self, s_m: f64) -> Segment {
        segment::segment_at(&self.bounds_m, s_m)
    }

    /// Radius of the hemispherical cap closing the cecum, m.
    pub fn dome_radius_m(&self) -> f64 {
        self.dome_radius_m
    }

    /// Where this colon came from.
    pub fn source(&self) -> &ColonSource {
        &self.source
    }

    /// Short name for reports: `preset1`, `seed42-complex`, `gca20`.
    pub fn name(&self) -> String {
        match &self.source {
            ColonSource::Preset { id, .. } => format!("preset{id}"),
            ColonSource::Procedural { seed, complexity } => {
                format!("seed{seed}-{}", complexity.name())
            }
            ColonSource::Mesh { name, .. } => name.clone(),
        }
    }

    /// The tissue texture (shared).
    pub fn texture(&self) -> &Texture {
        &self.texture
    }

    /// Render level-of-detail tables (shared).
    pub fn lod(&self) -> &LodTables {
        &self.lod
    }

    /// d radius / d s at every centerline sample.
    pub fn radius_slopes(&self) -> &[f64] {
        &self.dr_ds
    }

    /// The centerline interpolated at arc length `s_m` (clamped to `[0, length]`).
    pub fn sample_at(&self, s_m: f64) -> CenterlineSample {
        query::sample_at(self, s_m)
    }

    /// Lumen radius at arc length `s_m`, m.
    pub fn radius_at(&self, s_m: f64) -> f64 {
        query::radius_at(self, s_m)
    }

    /// Nearest centerline point of `p`. With a hint (last known arc length) only a window around
    /// it is searched, falling back to the whole centerline when `p` is not inside the tube there.
    pub fn project(&self, p: &Point3<f64>, hint_s_m: Option<f64>) -> Projection {
        query::project(self, p, hint_s_m)
    }

    /// Distance from `p` to the wall surface, m: positive inside the lumen, negative outside.
    ///
    /// Computed in the tube's local (arc length, distance from axis) half-plane as the distance to
    /// the radius profile curve, so folds count; the bending of the axis is neglected (it is small
    /// because curvature x radius <= 0.7). The cecum cap counts too.
    pub fn wall_distance_m(&self, p: &Point3<f64>, hint_s_m: Option<f64>) -> f64 {
        query::wall_distance(self, p, hint_s_m)
    }

    /// Wall triangle mesh (metres), triangles facing INTO the lumen (counter-clockwise seen from
    /// inside), rings every 2 mm with 48 sides, open at the anus, closed at the cecum.
    pub fn wall_mesh(&self) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        wall_mesh::build(self, 0.002, 48)
    }

    /// Wall mesh with a chosen ring step (m) and sides per ring.
    pub fn wall_mesh_with(&self, ring_step_m: f64, sides: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        wall_mesh::build(self, ring_step_m, sides)
    }

    /// Tip pose at the anus (1 cm in, on the axis) looking along +tangent: local +Z = tangent,
    /// local +X = centerline normal, local +Y = binormal.
    pub fn start_pose(&self) -> Isometry3<f64> {
        self.pose_at(0.01_f64.min(self.length_m() * 0.5))
    }

    /// On-axis pose at arc length `s_m` looking along the tangent (same axes as `start_pose`).
    pub fn pose_at(&self, s_m: f64) -> Isometry3<f64> {
        let c = self.sample_at(s_m);
        let rot = Rotation3::from_basis_unchecked(&[c.normal, c.binormal(), c.tangent]);
        Isometry3::from_parts(
            c.position.coords.into(),
            UnitQuaternion::from_rotation_matrix(&rot),
        )
    }
}
