//! Level-of-detail tables for the renderer: how far the tube deviates from straight chords when
//! rings are skipped.

use super::CenterlineSample;

/// Number of ring-skipping levels: level L joins samples 2^L apart.
pub const LOD_LEVELS: usize = 5;

/// Per level, per sample index `j` (a multiple of 2^L): the largest deviation (m) of the true
/// tube (radius profile and axis) from the straight interpolation between rings `j` and `j+2^L`.
#[derive(Debug, Clone)]
pub struct LodTables {
    err_m: [Vec<f32>; LOD_LEVELS],
}

impl LodTables {
    pub(crate) fn build(samples: &[CenterlineSample]) -> LodTables {
        let n = samples.len();
        let err_m = std::array::from_fn(|level| {
            let step = 1usize << level;
            let mut v = vec![0.0f32; n];
            let mut j = 0;
            while j < n {
                let k_end = (j + step).min(n - 1);
                let (a, b) = (&samples[j], &samples[k_end]);
                let mut worst = 0.0f64;
                for (k, sk) in samples.iter().enumerate().take(k_end).skip(j + 1) {
                    let t = (k - j) as f64 / (k_end - j) as f64;
                    let r_lin = a.radius_m + (b.radius_m - a.radius_m) * t;
                    let p_lin = a.position + (b.position - a.position) * t;
                    let dev = (sk.radius_m - r_lin).abs() + (sk.position - p_lin).norm();
                    worst = worst.max(dev);
                }
                v[j] = worst as f32;
                j += step;
            }
            v
        });
        LodTables { err_m }
    }

    /// Deviation (m) of the chord piece of `level` starting at sample `j` (a multiple of 2^level).
    #[inline]
    pub fn error_m(&self, level: usize, j: usize) -> f32 {
        self.err_m[level][j]
    }
}
