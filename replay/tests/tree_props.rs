//! The sum tree against a naive reference under random insert / update / remove / sample
//! sequences. Leaf values are small dyadic numbers, so every sum is exact in f64 and the tree's
//! answers must equal the reference's exactly.

use hippo_replay::SumTree;
use proptest::prelude::*;

#[derive(Debug, Clone)]
enum Op {
    Set(usize, u32),
    Remove(usize),
    Sample(f64),
    SampleMany(Vec<f64>),
}

fn op(cap: usize) -> impl Strategy<Value = Op> {
    prop_oneof![
        4 => (0..cap, 1u32..2000).prop_map(|(i, v)| Op::Set(i, v)),
        1 => (0..cap).prop_map(Op::Remove),
        2 => (0.0f64..1.0).prop_map(Op::Sample),
        1 => prop::collection::vec(0.0f64..1.0, 1..40).prop_map(Op::SampleMany),
    ]
}

/// The naive reference: a flat array, linear scans.
struct Naive(Vec<f64>);

impl Naive {
    fn total(&self) -> f64 {
        self.0.iter().sum()
    }
    fn find(&self, u: f64) -> Option<usize> {
        let mut acc = 0.0;
        let mut last = None;
        for (i, &v) in self.0.iter().enumerate() {
            if v > 0.0 {
                if u < acc + v {
                    return Some(i);
                }
                last = Some(i);
            }
            acc += v;
        }
        last
    }
    fn min(&self) -> f64 {
        self.0
            .iter()
            .copied()
            .filter(|v| *v > 0.0)
            .fold(f64::INFINITY, f64::min)
    }
    fn max(&self) -> f64 {
        self.0.iter().copied().fold(0.0, f64::max)
    }
}

fn check(cap: usize, ops: Vec<Op>) -> Result<(), TestCaseError> {
    let mut tree = SumTree::new(cap);
    let mut naive = Naive(vec![0.0; cap]);
    for op in ops {
        match op {
            Op::Set(i, v) => {
                // Multiples of 1/8: exact sums.
                let v = v as f64 / 8.0;
                tree.set(i, v);
                naive.0[i] = v;
            }
            Op::Remove(i) => {
                tree.set(i, 0.0);
                naive.0[i] = 0.0;
            }
            Op::Sample(f) => {
                let u = f * naive.total();
                prop_assert_eq!(tree.find(u), naive.find(u), "u = {}", u);
            }
            Op::SampleMany(fs) => {
                let mut us: Vec<f64> = fs.iter().map(|f| f * naive.total()).collect();
                let want: Vec<_> = us.iter().map(|u| naive.find(*u)).collect();
                let mut out = vec![usize::MAX; us.len()];
                let ok = tree.find_many(&mut us, &mut out);
                if naive.total() > 0.0 {
                    prop_assert!(ok);
                    let got: Vec<_> = out.into_iter().map(Some).collect();
                    prop_assert_eq!(got, want);
                } else {
                    prop_assert!(!ok);
                }
            }
        }
        prop_assert_eq!(tree.total(), naive.total());
        prop_assert_eq!(tree.min(), naive.min());
        prop_assert_eq!(tree.max(), naive.max());
        prop_assert_eq!(tree.nonzero(), naive.0.iter().filter(|v| **v > 0.0).count());
    }
    // A full rebuild from the leaves agrees with the incremental state.
    let mut rebuilt = SumTree::new(cap);
    for (i, v) in naive.0.iter().enumerate() {
        rebuilt.set_leaf_unpropagated(i, *v);
    }
    rebuilt.rebuild();
    prop_assert_eq!(rebuilt.total(), tree.total());
    prop_assert_eq!(rebuilt.min(), tree.min());
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn small_trees_match_reference(cap in 1usize..20, ops in prop::collection::vec(op(20), 1..200)) {
        let ops = ops.into_iter().map(|o| match o {
            Op::Set(i, v) => Op::Set(i % cap, v),
            Op::Remove(i) => Op::Remove(i % cap),
            o => o,
        }).collect();
        check(cap, ops)?;
    }

    #[test]
    fn multi_level_trees_match_reference(ops in prop::collection::vec(op(700), 1..400)) {
        // 700 leaves: 88 leaf blocks, 11 level-1 blocks, 2 level-2 blocks, a root block.
        check(700, ops)?;
    }
}

#[test]
fn exhaustive_boundaries_on_a_deep_tree() {
    // Every integer boundary of a 4-level tree with sparse leaves: the leaf whose interval
    // starts at each boundary, and the one just before it.
    let cap = 4100;
    let mut tree = SumTree::new(cap);
    let mut naive = Naive(vec![0.0; cap]);
    for i in (0..cap).step_by(37) {
        let v = (1 + i % 5) as f64;
        tree.set(i, v);
        naive.0[i] = v;
    }
    let total = naive.total() as u64;
    for u in 0..total {
        for x in [u as f64, u as f64 + 0.5] {
            assert_eq!(tree.find(x), naive.find(x), "u = {x}");
        }
    }
}
