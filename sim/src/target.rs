//! Target detection on a depth map, after the paper: the "far part" of the depth map is split
//! into 4-connected regions; the lumen is visible (L = 1) when the largest region exceeds 5 % of
//! the 128 x 128 pixels; the navigation target p_target is the centroid of the farthest region.
//!
//! Choices (the paper does not give them):
//! - Far part: pixels with depth > `far_depth_m`, a fixed metric threshold.
//!   Nothing-hit pixels (`INFINITY`, the lumen beyond the render window) are far. A threshold
//!   relative to the largest depth fails both ways: in a straight tube the largest depth is the
//!   window end and the far part shrinks to a few pixels; facing a wall it still finds a "far"
//!   part in the corners. On the axis of a straight tube of radius r the far part is a disc of
//!   radius 64 px x (r / far) / tan(55 deg), i.e. at least 5 % of the image while
//!   far <= 2.77 r: with 2.5 cm that holds down to r = 9 mm (the narrowest procedural fold
//!   ridge is about 10.5 mm; 3 cm lost the target on the axis of preset 2's sigmoid, which
//!   stalled the scripted expert under the safety override). Facing a wall nearer than
//!   `far_depth_m`, nothing is far: lost.
//! - Farthest region: the region with the greatest mean depth (depths clamped to
//!   `max_depth_m`), among regions of at least `min_region_px` pixels (specks through fold gaps
//!   do not steer); if no region is that large, the largest region.
//! - d_target: that mean clamped depth.
//! - Normalisation to [-1, 1]: x = (cx - 64) / 64, y = (cy - 64) / 64 with the centroid in
//!   pixel units (pixel i covers [i, i+1), the image centre is (64, 64) as in the paper's reward);
//!   d = 2 d_target / max_depth_m - 1; L = +1 visible, -1 lost.
//! - No far pixel at all: p = (64, 64), d_target = 0, vector (0, 0, -1, -1).

use serde::{Deserialize, Serialize};

use crate::render::{IMG_H, IMG_W};

/// Entries of the paper's target vector (x, y, d, L).
pub const TARGET_DIM: usize = 4;

/// Target detection settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TargetConfig {
    /// Pixels deeper than this form the "far part" of the depth map, m.
    pub far_depth_m: f32,
    /// Visibility: the largest far region must exceed this fraction of the image (paper: 5 %, i.e.
    /// at least 820 of 16,384 pixels).
    pub visible_fraction: f32,
    /// Depth clamp and the depth that maps to +1 in the target vector, m.
    pub max_depth_m: f32,
    /// Smallest region that can be "the farthest", pixels.
    pub min_region_px: u32,
    /// Append the wall cue (where the room is, from the depth map's borders; see the `wall_cue`
    /// module) to the policy's state vector; false gives the paper's state (the cue's three entries
    /// are 0). Measured: no gain (ARCHITECTURE.md, "The wall cue").
    pub wall_cue: bool,
    /// Depth at which the wall cue's "near" entry reaches -1 (no wall near), m.
    pub wall_cue_range_m: f32,
}

impl Default for TargetConfig {
    fn default() -> Self {
        TargetConfig {
            far_depth_m: 0.025,
            visible_fraction: 0.05,
            max_depth_m: 0.2,
            min_region_px: 32,
            wall_cue: false,
            wall_cue_range_m: 0.02,
        }
    }
}

/// The detected navigation target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// L: the largest far region exceeds `visible_fraction` of the image.
    pub visible: bool,
    /// Centroid of the farthest region, pixels (x right, y down; image centre (64, 64)).
    pub p_px: [f32; 2],
    /// Mean (clamped) depth of the farthest region, m.
    pub d_m: f32,
    /// (x, y, d, L) normalised to [-1, 1] (see the module docs).
    pub vector: [f32; TARGET_DIM],
    /// Area of the largest far region, pixels.
    pub largest_area_px: u32,
    /// Area of the farthest region, pixels.
    pub target_area_px: u32,
    /// Number of far regions.
    pub regions: u32,
}

impl Target {
    fn none() -> Target {
        Target {
            visible: false,
            p_px: [IMG_W as f32 * 0.5, IMG_H as f32 * 0.5],
            d_m: 0.0,
            vector: [0.0, 0.0, -1.0, -1.0],
            largest_area_px: 0,
            target_area_px: 0,
            regions: 0,
        }
    }
}

/// Region statistics.
#[derive(Debug, Clone, Copy, Default)]
struct Region {
    area: u32,
    sum_x: u64,
    sum_y: u64,
    sum_d: f64,
}

/// Detector with preallocated buffers (no allocation per call).
#[derive(Debug, Clone)]
pub struct Detector {
    cfg: TargetConfig,
    visited: Vec<bool>,
    stack: Vec<u32>,
    regions: Vec<Region>,
}

impl Detector {
    pub fn new(cfg: &TargetConfig) -> Detector {
        Detector {
            cfg: cfg.clone(),
            visited: vec![false; IMG_W * IMG_H],
            stack: Vec::with_capacity(IMG_W * IMG_H),
            regions: Vec::with_capacity(IMG_W * IMG_H / 2 + 1),
        }
    }

    pub fn config(&self) -> &TargetConfig {
        &self.cfg
    }

    /// Detect the target in an `IMG_W * IMG_H` depth map (m, `INFINITY` where nothing). A map
    /// of another size is treated as showing nothing far.
    pub fn detect(&mut self, depth_m: &[f32]) -> Target {
        if depth_m.len() != IMG_W * IMG_H {
            return Target::none();
        }
        let far = self.cfg.far_depth_m;
        let clamp = self.cfg.max_depth_m;
        // NaN compares false: never far.
        for (v, &d) in self.visited.iter_mut().zip(depth_m) {
            *v = d.is_nan() || d <= far;
        }
        self.regions.clear();
        for start in 0..IMG_W * IMG_H {
            if self.visited[start] {
                continue;
            }
            let mut r = Region::default();
            self.visited[start] = true;
            self.stack.push(start as u32);
            while let Some(i) = self.stack.pop() {
                let i = i as usize;
                let (x, y) = (i % IMG_W, i / IMG_W);
                r.area += 1;
                r.sum_x += x as u64;
                r.sum_y += y as u64;
                r.sum_d += depth_m[i].min(clamp) as f64;
                if x > 0 && !self.visited[i - 1] {
                    self.visited[i - 1] = true;
                    self.stack.push((i - 1) as u32);
                }
                if x + 1 < IMG_W && !self.visited[i + 1] {
                    self.visited[i + 1] = true;
                    self.stack.push((i + 1) as u32);
                }
                if y > 0 && !self.visited[i - IMG_W] {
                    self.visited[i - IMG_W] = true;
                    self.stack.push((i - IMG_W) as u32);
                }
                if y + 1 < IMG_H && !self.visited[i + IMG_W] {
                    self.visited[i + IMG_W] = true;
                    self.stack.push((i + IMG_W) as u32);
                }
            }
            self.regions.push(r);
        }
        if self.regions.is_empty() {
            return Target::none();
        }
        let mut largest = 0usize;
        for (k, r) in self.regions.iter().enumerate() {
            if r.area > self.regions[largest].area {
                largest = k;
            }
        }
        let mut farthest: Option<usize> = None;
        for (k, r) in self.regions.iter().enumerate() {
            if r.area < self.cfg.min_region_px {
                continue;
            }
            let mean = r.sum_d / r.area as f64;
            let better = match farthest {
                None => true,
                Some(f) => {
                    let fr = &self.regions[f];
                    let fm = fr.sum_d / fr.area as f64;
                    mean > fm || (mean == fm && r.area > fr.area)
                }
            };
            if better {
                farthest = Some(k);
            }
        }
        let t = &self.regions[farthest.unwrap_or(largest)];
        let largest_area = self.regions[largest].area;
        let visible = largest_area as f32 > self.cfg.visible_fraction * (IMG_W * IMG_H) as f32;
        // Centroid of pixel centres.
        let cx = (t.sum_x as f64 / t.area as f64 + 0.5) as f32;
        let cy = (t.sum_y as f64 / t.area as f64 + 0.5) as f32;
        let d = (t.sum_d / t.area as f64) as f32;
        let (hw, hh) = (IMG_W as f32 * 0.5, IMG_H as f32 * 0.5);
        Target {
            visible,
            p_px: [cx, cy],
            d_m: d,
            vector: [
                ((cx - hw) / hw).clamp(-1.0, 1.0),
                ((cy - hh) / hh).clamp(-1.0, 1.0),
                (2.0 * d / clamp - 1.0).clamp(-1.0, 1.0),
                if visible { 1.0 } else { -1.0 },
            ],
            largest_area_px: largest_area,
            target_area_px: t.area,
            regions: self.regions.len() as u32,
        }
    }
}

thread_local! {
    static DETECTOR: std::cell::RefCell<Option<Detector>> = const { std::cell::RefCell::new(None) };
}

/// Detect the target in an `IMG_W * IMG_H` depth map (m, `INFINITY` where nothing). Uses a
/// per-thread `Detector` (no allocation after the first call on a thread); prefer owning a
/// `Detector` in hot loops.
pub fn detect(depth_m: &[f32], cfg: &TargetConfig) -> Target {
    DETECTOR.with(|cell| {
        let mut slot = cell.borrow_mut();
        match slot.as_mut() {
            Some(d) if d.cfg == *cfg => d.detect(depth_m),
            _ => {
                let mut d = Detector::new(cfg);
                let t = d.detect(depth_m);
                *slot = Some(d);
                t
            }
        }
    })
}
