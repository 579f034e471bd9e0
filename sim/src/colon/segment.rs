//! The six anatomical segments of the large intestine and their adult size ranges.

use serde::{Deserialize, Serialize};

/// Segments in anatomical order from the anus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Segment {
    Rectum,
    Sigmoid,
    Descending,
    Transverse,
    Ascending,
    Cecum,
}

impl Segment {
    /// All segments in anatomical order from the anus.
    pub const ALL: [Segment; 6] = [
        Segment::Rectum,
        Segment::Sigmoid,
        Segment::Descending,
        Segment::Transverse,
        Segment::Ascending,
        Segment::Cecum,
    ];

    /// Position in `ALL`.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Lower-case name for reports and CSV.
    pub fn name(self) -> &'static str {
        match self {
            Segment::Rectum => "rectum",
            Segment::Sigmoid => "sigmoid",
            Segment::Descending => "descending",
            Segment::Transverse => "transverse",
            Segment::Ascending => "ascending",
            Segment::Cecum => "cecum",
        }
    }
}

impl std::fmt::Display for Segment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Adult size range of a segment, as used by the procedural generator (and checked by tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentSpec {
    pub segment: Segment,
    /// Arc length range, m.
    pub length_m: (f64, f64),
    /// Lumen diameter range between folds, m.
    pub diameter_m: (f64, f64),
}

/// Ranges from the issue (adult anatomy): rectum 12-15 cm, sigmoid 35-45 cm, descending 20-25 cm,
/// transverse 40-50 cm, ascending 15-20 cm, cecum 6-8 cm; diameter about 25 mm in the sigmoid up
/// to 50-70 mm in the cecum. The rectum, descending, transverse and ascending diameters are our
/// interpolation between those (rectal ampulla 30-40 mm).
pub const SEGMENT_SPECS: [SegmentSpec; 6] = [
    SegmentSpec {
        segment: Segment::Rectum,
        length_m: (0.12, 0.15),
        diameter_m: (0.030, 0.040),
    },
    SegmentSpec {
        segment: Segment::Sigmoid,
        length_m: (0.35, 0.45),
        diameter_m: (0.023, 0.028),
    },
    SegmentSpec {
        segment: Segment::Descending,
        length_m: (0.20, 0.25),
        diameter_m: (0.028, 0.034),
    },
    SegmentSpec {
        segment: Segment::Transverse,
        length_m: (0.40, 0.50),
        diameter_m: (0.035, 0.045),
    },
    SegmentSpec {
        segment: Segment::Ascending,
        length_m: (0.15, 0.20),
        diameter_m: (0.042, 0.052),
    },
    SegmentSpec {
        segment: Segment::Cecum,
        length_m: (0.06, 0.08),
        diameter_m: (0.050, 0.070),
    },
];

/// Segment at arc length `s_m` given the segment starts (and total length last).
pub(crate) fn segment_at(bounds_m: &[f64; 7], s_m: f64) -> Segment {
    let mut seg = Segment::Rectum;
    for (i, &b) in bounds_m[1..6].iter().enumerate() {
        if s_m >= b {
            seg = Segment::ALL[i + 1];
        }
    }
    seg
}
