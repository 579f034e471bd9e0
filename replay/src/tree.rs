//! Sum tree with min / max over the leaves, laid out for the cache.
//!
//! Why not the textbook binary tree: at 2^20 leaves a binary descent reads 20 levels of a 16 MiB
//! array, most of them a cache miss, and measured 1.2-1.3 M samples/s here (NOTES.md). This tree
//! is 8-ary: the 8 children of a node are one 64-byte-aligned block of f64, i.e. one cache line,
//! so a descent at 1 M leaves reads 7 lines (the top 4-5 levels stay in L1/L2) and an update
//! rewrites one line per level.
//!
//! Drift: a parent is always *recomputed* from its 8 children (never `+= delta`), in a fixed
//! order, so every internal sum is exactly the f64 sum of its children as they are now. No error
//! accumulates however many updates run, and no periodic rebuild is needed; the descent compares
//! against prefix sums formed in the same order, so it never walks into an empty subtree.
//!
//! Leaves hold the sampling mass p_i = rho_i^alpha (0 = empty slot). Alongside the sums, a
//! parallel min / max tree (same shape) gives the smallest non-zero leaf (for the importance-weight
//! normaliser max_j w_j) and the largest leaf (the priority new data enters at).

/// Fan-out: one cache line of f64.
pub const FANOUT: usize = 8;

#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
struct SumBlock([f64; FANOUT]);

impl SumBlock {
    const ZERO: SumBlock = SumBlock([0.0; FANOUT]);

    /// Sum in lane order: the descent's prefix sums use the same order, so they agree bit for bit.
    #[inline(always)]
    fn sum(&self) -> f64 {
        let mut s = 0.0;
        for v in self.0 {
            s += v;
        }
        s
    }
}

/// Min (over non-empty children; +inf when all are empty) and max (0 when all are empty).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
struct MinMaxBlock {
    min: [f64; FANOUT],
    max: [f64; FANOUT],
}

impl MinMaxBlock {
    const EMPTY: MinMaxBlock = MinMaxBlock {
        min: [f64::INFINITY; FANOUT],
        max: [0.0; FANOUT],
    };

    #[inline(always)]
    fn min_max(&self) -> (f64, f64) {
        let mut lo = f64::INFINITY;
        let mut hi = 0.0f64;
        for i in 0..FANOUT {
            lo = lo.min(self.min[i]);
            hi = hi.max(self.max[i]);
        }
        (lo, hi)
    }
}

#[inline(always)]
fn leaf_min_max(b: &SumBlock) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = 0.0f64;
    for v in b.0 {
        if v > 0.0 {
            lo = lo.min(v);
        }
        hi = hi.max(v);
    }
    (lo, hi)
}

/// The tree. `capacity` leaves, indices `0..capacity`.
#[derive(Clone, Debug)]
pub struct SumTree {
    capacity: usize,
    /// `sums[0]` are the leaves; `sums[k][b].0[l]` is node `8b + l` of level k, the sum of block
    /// `8b + l` of level k - 1. The last level has exactly one block.
    sums: Vec<Vec<SumBlock>>,
    /// `minmax[k]` has the shape of `sums[k]` for k >= 1 (`minmax[0]` is unused and empty).
    minmax: Vec<Vec<MinMaxBlock>>,
    total: f64,
    min: f64,
    max: f64,
    nonzero: usize,
}

impl SumTree {
    /// An empty tree (all leaves 0). `capacity` is clamped to at least 1.
    pub fn new(capacity: usize) -> SumTree {
        let capacity = capacity.max(1);
        let mut sums = Vec::new();
        let mut minmax = Vec::new();
        let mut nodes = capacity;
        loop {
            let blocks = nodes.div_ceil(FANOUT);
            sums.push(vec![SumBlock::ZERO; blocks]);
            minmax.push(if sums.len() == 1 {
                Vec::new()
            } else {
                vec![MinMaxBlock::EMPTY; blocks]
            });
            if blocks == 1 {
                break;
            }
            nodes = blocks;
        }
        SumTree {
            capacity,
            sums,
            minmax,
            total: 0.0,
            min: f64::INFINITY,
            max: 0.0,
            nonzero: 0,
        }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Sum of all leaves.
    pub fn total(&self) -> f64 {
        self.total
    }

    /// Smallest non-zero leaf; +inf when the tree is empty.
    pub fn min(&self) -> f64 {
        self.min
    }

    /// Largest leaf; 0 when the tree is empty.
    pub fn max(&self) -> f64 {
        self.max
    }

    /// Leaves with a non-zero value.
    pub fn nonzero(&self) -> usize {
        self.nonzero
    }

    /// Bytes of memory the tree holds for `capacity` leaves.
    pub fn bytes_for(capacity: usize) -> usize {
        let mut bytes = 0;
        let mut nodes = capacity.max(1);
        let mut level = 0;
        loop {
            let blocks = nodes.div_ceil(FANOUT);
            bytes += blocks * std::mem::size_of::<SumBlock>();
            if level > 0 {
                bytes += blocks * std::mem::size_of::<MinMaxBlock>();
            }
            if blocks == 1 {
                return bytes;
            }
            nodes = blocks;
            level += 1;
        }
    }

    /// Leaf `i`'s value (0 when empty or out of range).
    #[inline]
    pub fn get(&self, i: usize) -> f64 {
        if i >= self.capacity {
            return 0.0;
        }
        self.sums[0][i / FANOUT].0[i % FANOUT]
    }

    /// Sets leaf `i` to `value` (0 empties it). Negative or non-finite values are stored as 0:
    /// they have no meaning as a sampling mass, and the caller validates priorities anyway.
    /// Out-of-range `i` is ignored (returns false).
    #[inline]
    pub fn set(&mut self, i: usize, value: f64) -> bool {
        if i >= self.capacity {
            return false;
        }
        let value = if value.is_finite() && value > 0.0 {
            value
        } else {
            0.0
        };
        let leaf = &mut self.sums[0][i / FANOUT].0[i % FANOUT];
        match (*leaf > 0.0, value > 0.0) {
            (false, true) => self.nonzero += 1,
            (true, false) => self.nonzero -= 1,
            _ => {}
        }
        *leaf = value;
        self.propagate(i / FANOUT);
        true
    }

    /// Recomputes the ancestors of leaf block `block` and the root figures.
    #[inline(always)]
    fn propagate(&mut self, mut block: usize) {
        for k in 1..self.sums.len() {
            block = self.update_parent(k, block);
        }
        self.refresh_root();
    }

    /// Writes the sum, min and max of block `block` of level `k - 1` into its lane of the
    /// parent at level `k`; returns the parent's block.
    #[inline(always)]
    fn update_parent(&mut self, k: usize, block: usize) -> usize {
        let s = self.sums[k - 1][block].sum();
        let (lo, hi) = if k == 1 {
            leaf_min_max(&self.sums[0][block])
        } else {
            self.minmax[k - 1][block].min_max()
        };
        let (b, l) = (block / FANOUT, block % FANOUT);
        self.sums[k][b].0[l] = s;
        let mm = &mut self.minmax[k][b];
        mm.min[l] = lo;
        mm.max[l] = hi;
        b
    }

    fn refresh_root(&mut self) {
        let top = self.sums.len() - 1;
        self.total = self.sums[top][0].sum();
        let (lo, hi) = if top == 0 {
            leaf_min_max(&self.sums[0][0])
        } else {
            self.minmax[top][0].min_max()
        };
        self.min = lo;
        self.max = hi;
    }

    /// Recomputes every internal node from the leaves (after bulk loading with
    /// [`set_leaf_unpropagated`](Self::set_leaf_unpropagated)).
    pub fn rebuild(&mut self) {
        self.nonzero = self.sums[0]
            .iter()
            .flat_map(|b| b.0)
            .filter(|v| *v > 0.0)
            .count();
        for k in 1..self.sums.len() {
            for block in 0..self.sums[k - 1].len() {
                self.update_parent(k, block);
            }
        }
        self.refresh_root();
    }

    /// Sets a leaf without touching its ancestors; call [`rebuild`](Self::rebuild) afterwards.
    pub fn set_leaf_unpropagated(&mut self, i: usize, value: f64) {
        if i < self.capacity {
            let value = if value.is_finite() && value > 0.0 {
                value
            } else {
                0.0
            };
            self.sums[0][i / FANOUT].0[i % FANOUT] = value;
        }
    }

    /// The leaf whose cumulative interval contains `u`, for `u` in `[0, total)`; values outside
    /// are clamped into it. None when the tree is empty. The result always has a non-zero value.
    #[inline]
    pub fn find(&self, u: f64) -> Option<usize> {
        if self.total <= 0.0 {
            return None;
        }
        let mut u = if u.is_finite() {
            u.clamp(0.0, self.total)
        } else {
            0.0
        };
        let mut idx = 0usize;
        for level in self.sums.iter().rev() {
            let block = &level[idx];
            let (lane, rest) = pick_lane(block, u);
            u = rest;
            idx = idx * FANOUT + lane;
        }
        Some(idx)
    }

    /// [`find`](Self::find) for many targets at once, level by level: the descents are
    /// independent, so the CPU overlaps their cache misses. `us` is consumed (it holds the
    /// remainders afterwards); `out[i]` receives the leaf for `us[i]`. Empty tree: `out` untouched,
    /// returns false.
    pub fn find_many(&self, us: &mut [f64], out: &mut [usize]) -> bool {
        if self.total <= 0.0 {
            return false;
        }
        let n = us.len().min(out.len());
        for i in 0..n {
            let u = us[i];
            us[i] = if u.is_finite() {
                u.clamp(0.0, self.total)
            } else {
                0.0
            };
            out[i] = 0;
        }
        for level in self.sums.iter().rev() {
            for i in 0..n {
                let block = &level[out[i]];
                let (lane, rest) = pick_lane(block, us[i]);
                us[i] = rest;
                out[i] = out[i] * FANOUT + lane;
            }
        }
        true
    }
}

/// The lane whose prefix interval holds `u`, and `u` minus the mass before that lane.
///
/// Counts the inclusive prefixes <= u (prefixes are non-decreasing, so this is the first lane whose
/// prefix exceeds u; empty lanes never qualify). Rounding can leave `u` at or past the block's sum
/// after the parent subtracted its offset; then the last non-empty lane is taken, so a descent
/// only ever enters non-empty subtrees.
#[inline(always)]
fn pick_lane(block: &SumBlock, u: f64) -> (usize, f64) {
    let mut prefix = 0.0;
    let mut before = 0.0;
    let mut lane = FANOUT;
    let mut last_nonzero = 0;
    for (l, &c) in block.0.iter().enumerate() {
        let next = prefix + c;
        if c > 0.0 {
            last_nonzero = l;
        }
        if lane == FANOUT && u < next && c > 0.0 {
            lane = l;
            before = prefix;
        }
        prefix = next;
    }
    if lane == FANOUT {
        lane = last_nonzero;
        before = prefix - block.0[lane];
        return (lane, (u - before).clamp(0.0, block.0[lane]));
    }
    (lane, u - before)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_tree_sums_and_finds() {
        let mut t = SumTree::new(3);
        assert_eq!(t.find(0.0), None);
        t.set(0, 1.0);
        t.set(2, 3.0);
        assert_eq!(t.total(), 4.0);
        assert_eq!(t.min(), 1.0);
        assert_eq!(t.max(), 3.0);
        assert_eq!(t.nonzero(), 2);
        assert_eq!(t.find(0.0), Some(0));
        assert_eq!(t.find(0.999), Some(0));
        assert_eq!(t.find(1.0), Some(2));
        assert_eq!(t.find(3.999), Some(2));
        // Past the end clamps to the last non-empty leaf.
        assert_eq!(t.find(4.0), Some(2));
        assert_eq!(t.find(1e9), Some(2));
        t.set(2, 0.0);
        assert_eq!(t.find(3.5), Some(0));
        assert_eq!(t.min(), 1.0);
        assert_eq!(t.max(), 1.0);
        assert_eq!(t.nonzero(), 1);
    }

    #[test]
    fn deep_tree_leaf_at_far_end() {
        // 8^3 + 1 leaves: four levels, the last leaf alone in its branch.
        let n = 513;
        let mut t = SumTree::new(n);
        t.set(n - 1, 2.0);
        t.set(5, 1.0);
        assert_eq!(t.total(), 3.0);
        assert_eq!(t.find(0.5), Some(5));
        assert_eq!(t.find(1.5), Some(n - 1));
        assert!(!t.set(n, 1.0), "out of range is refused");
        let mut us = [0.5, 1.5, 2.9];
        let mut out = [0; 3];
        assert!(t.find_many(&mut us, &mut out));
        assert_eq!(out, [5, n - 1, n - 1]);
    }

    #[test]
    fn bad_values_store_as_empty() {
        let mut t = SumTree::new(4);
        t.set(1, f64::NAN);
        t.set(2, -1.0);
        t.set(3, f64::INFINITY);
        assert_eq!(t.total(), 0.0);
        assert_eq!(t.nonzero(), 0);
    }

    #[test]
    fn rebuild_matches_incremental() {
        let mut a = SumTree::new(1000);
        let mut b = SumTree::new(1000);
        for i in (0..1000).step_by(7) {
            let v = (i % 13) as f64 + 0.5;
            a.set(i, v);
            b.set_leaf_unpropagated(i, v);
        }
        b.rebuild();
        assert_eq!(a.total(), b.total());
        assert_eq!(a.min(), b.min());
        assert_eq!(a.max(), b.max());
        assert_eq!(a.nonzero(), b.nonzero());
        for u in [0.0, 10.0, 100.5, 999.0] {
            assert_eq!(a.find(u), b.find(u));
        }
    }

    #[test]
    fn blocks_are_one_cache_line() {
        assert_eq!(std::mem::size_of::<SumBlock>(), 64);
        assert_eq!(std::mem::align_of::<SumBlock>(), 64);
        assert_eq!(std::mem::size_of::<MinMaxBlock>(), 128);
    }
}
