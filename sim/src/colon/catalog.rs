//! The colons a user can name: the three presets and every bundled real colon.
//!
//! A name is what `--colon` and a run config's `[sim.colon] kind = "bundled", name = ...` take,
//! in training and in evaluation alike. The real colons live in `sim/data/colons/<dir>/`, each
//! with its attribution (`SOURCE.md`).

use std::path::PathBuf;

/// A real colon shipped with the simulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BundledColon {
    /// Short name for `--colon` and configs.
    pub name: &'static str,
    /// Folder under `sim/data/colons/`.
    pub dir: &'static str,
    /// One line for `hippo-sim colons`.
    pub about: &'static str,
}

/// Every bundled real colon.
pub const BUNDLED_COLONS: [BundledColon; 3] = [
    BundledColon {
        name: "vhm",
        dir: "hubmap-vhm",
        about: "HuBMAP visible human male (GCA HuBMAPVHM_3D_00070): one surface of 18 open parts, mm",
    },
    BundledColon {
        name: "gca20",
        dir: "EdinGCA_3D_00020",
        about: "Edinburgh GCA 00020, CT of an inflated colon: 10 segment surfaces, CT voxels",
    },
    BundledColon {
        name: "gca60",
        dir: "EdinGCA_3D_00060",
        about: "Edinburgh GCA 00060, CT of a non-inflated colon: 10 segment surfaces, CT voxels",
    },
];

/// One line per name a user can type, the name first: the presets, then the bundled colons.
pub fn colon_names() -> Vec<(String, String)> {
    let mut v = vec![
        (
            "1".to_string(),
            "preset No.1: procedural, simple (training)".to_string(),
        ),
        (
            "2".to_string(),
            "preset No.2: procedural, complex (training)".to_string(),
        ),
        (
            "3".to_string(),
            "preset No.3: procedural, complex (test only)".to_string(),
        ),
    ];
    v.extend(
        BUNDLED_COLONS
            .iter()
            .map(|b| (b.name.to_string(), format!("real: {}", b.about))),
    );
    v
}

/// What a name a user types stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColonName {
    /// Preset 1, 2 or 3.
    Preset(u8),
    /// A bundled real colon.
    Bundled(&'static BundledColon),
}

/// Parses a name from `colon_names`: `1`, `2`, `3` or a bundled real colon's.
pub fn parse_name(name: &str) -> Result<ColonName, super::ColonError> {
    match name {
        "1" => Ok(ColonName::Preset(1)),
        "2" => Ok(ColonName::Preset(2)),
        "3" => Ok(ColonName::Preset(3)),
        n => bundled(n)
            .map(ColonName::Bundled)
            .ok_or_else(|| super::ColonError::UnknownColon(n.to_string())),
    }
}

/// The bundled colon of a name.
pub fn bundled(name: &str) -> Option<&'static BundledColon> {
    BUNDLED_COLONS.iter().find(|b| b.name == name)
}

/// Folder of the bundled colons.
pub fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/colons")
}
