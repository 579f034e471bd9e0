//! The preallocated transition store: a ring of slots, the priority tree over them and the index
//! that finds data by policy version for lag eviction.
//!
//! Invariants:
//! - Write number g (the *generation*, counting every transition ever written, from 0) goes to slot
//!   g mod capacity, so ring order is age order. A key (slot, generation) names one write; once
//!   the slot is overwritten or evicted the key is stale forever.
//! - A slot is live iff its tree leaf is non-zero; `len()` is the number of live slots.
//! - Writing into a live slot evicts the oldest transition in the store (FIFO eviction). Slots
//!   emptied by lag eviction are reused in ring order without counting.
//! - Leaf mass is rho^alpha with PER on, 1 with PER off (uniform sampling, weights 1); the raw rho
//!   is kept per slot so snapshots and metrics do not depend on alpha.

use std::collections::{BTreeMap, VecDeque};

use hippo_proto::{ChunkHeader, SampledTransition, StepRecord, TransitionKey};
use rand::Rng;
use thiserror::Error;

use crate::pod::zeroed_vec;
use crate::targets::StepTargets;
use crate::tree::SumTree;

/// The store could not be built.
#[derive(Debug, Error)]
pub enum StoreError {
    #[error("cannot allocate {bytes} bytes for {capacity} transitions: {source}")]
    Alloc {
        capacity: usize,
        bytes: usize,
        source: std::collections::TryReserveError,
    },
}

/// Everything about a slot except the step itself.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SlotMeta {
    /// Write number of the current contents.
    pub generation: u64,
    /// Policy version that acted.
    pub policy_version: u64,
    pub actor_id: u32,
    pub env_id: u32,
    pub incarnation: u64,
    /// The chunk's per-actor sequence number.
    pub seq: u64,
    pub episode_id: u64,
    /// Index of this step within its episode.
    pub step_in_episode: u64,
    /// rho (before alpha).
    pub priority: f32,
    pub targets: StepTargets,
    pub live: bool,
}

/// A run of consecutive writes of one chunk: generations `start..start + len`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Span {
    start: u64,
    len: u32,
}

/// What one chunk insert did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct InsertReport {
    /// Live transitions overwritten (FIFO evictions).
    pub fifo_evicted: usize,
    /// Key of the first transition written.
    pub first_key: TransitionKey,
}

/// What a priority update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateVerdict {
    Applied,
    /// The key's slot was overwritten or evicted since it was sampled (or never existed).
    Stale,
}

/// Per-transition figures of a sampled minibatch, for metrics.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SampledInfo {
    pub slot: usize,
    pub policy_version: u64,
}

pub struct Store {
    capacity: usize,
    steps: Vec<StepRecord>,
    meta: Vec<SlotMeta>,
    tree: SumTree,
    /// Next generation to write.
    write_counter: u64,
    live: usize,
    /// policy version -> spans written with it, oldest first (may hold stale spans; pruned).
    by_version: BTreeMap<u64, VecDeque<Span>>,
    writes_since_prune: usize,
    per: bool,
    alpha: f64,
    initial_priority: f32,
}

impl Store {
    /// Bytes the store of `capacity` transitions holds (steps, metadata, tree).
    pub fn bytes_for(capacity: usize) -> usize {
        capacity * (std::mem::size_of::<StepRecord>() + std::mem::size_of::<SlotMeta>())
            + SumTree::bytes_for(capacity)
    }

    /// Allocates and zero-fills (commits) the whole store now.
    pub fn new(
        capacity: usize,
        per: bool,
        alpha: f32,
        initial_priority: f32,
    ) -> Result<Store, StoreError> {
        let capacity = capacity.max(1);
        let bytes = Self::bytes_for(capacity);
        let alloc = |source| StoreError::Alloc {
            capacity,
            bytes,
            source,
        };
        let steps = zeroed_vec::<StepRecord>(capacity).map_err(alloc)?;
        let mut meta = Vec::new();
        meta.try_reserve_exact(capacity).map_err(alloc)?;
        meta.resize(capacity, SlotMeta::default());
        Ok(Store {
            capacity,
            steps,
            meta,
            tree: SumTree::new(capacity),
            write_counter: 0,
            live: 0,
            by_version: BTreeMap::new(),
            writes_since_prune: 0,
            per,
            alpha: alpha as f64,
            initial_priority,
        })
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Live transitions.
    pub fn len(&self) -> usize {
        self.live
    }

    pub fn is_empty(&self) -> bool {
        self.live == 0
    }

    pub fn tree(&self) -> &SumTree {
        &self.tree
    }

    /// Generations written so far.
    pub fn write_counter(&self) -> u64 {
        self.write_counter
    }

    /// The newest policy version indexed (a chunk's oldest step's), if any; may name data
    /// already overwritten, until the index is next pruned.
    pub fn newest_version(&self) -> Option<u64> {
        self.by_version.last_key_value().map(|(v, _)| *v)
    }

    /// Sampling mass of priority `rho`.
    pub fn mass(&self, rho: f32) -> f64 {
        if self.per {
            (rho as f64).powf(self.alpha)
        } else {
            1.0
        }
    }

    /// The (rho, mass) new data enters at: the current maximum, or the initial priority when the
    /// store is empty. With alpha = 0 or PER off every mass is 1 and rho is the initial priority.
    fn entry_priority(&self) -> (f32, f64) {
        let max = self.tree.max();
        if max <= 0.0 || !self.per || self.alpha == 0.0 {
            let rho = self.initial_priority;
            return (rho, self.mass(rho));
        }
        ((max.powf(1.0 / self.alpha)) as f32, max)
    }

    fn remove_slot(&mut self, slot: usize) {
        if self.meta[slot].live {
            self.meta[slot].live = false;
            self.tree.set(slot, 0.0);
            self.live -= 1;
        }
    }

    /// Writes the steps of one chunk with their targets, each at the entry priority (or at `rho`
    /// when given, as snapshot loading does).
    pub fn insert(
        &mut self,
        header: &ChunkHeader,
        steps: &[StepRecord],
        targets: &[StepTargets],
        rho: Option<f32>,
    ) -> InsertReport {
        let n = steps.len().min(targets.len());
        let (entry_rho, entry_mass) = match rho {
            Some(r) => (r, self.mass(r)),
            None => self.entry_priority(),
        };
        let first = self.write_counter;
        let mut report = InsertReport {
            fifo_evicted: 0,
            first_key: TransitionKey {
                slot: first % self.capacity as u64,
                generation: first,
            },
        };
        for i in 0..n {
            let g = self.write_counter;
            let slot = (g % self.capacity as u64) as usize;
            if self.meta[slot].live {
                report.fifo_evicted += 1;
                self.remove_slot(slot);
            }
            self.steps[slot] = steps[i];
            self.meta[slot] = SlotMeta {
                generation: g,
                // Each step knows the policy that sampled it (chunks span versions).
                policy_version: steps[i].policy_version.max(header.policy_version),
                actor_id: header.actor_id,
                env_id: header.env_id,
                incarnation: header.incarnation,
                seq: header.seq,
                episode_id: header.episode_id,
                // `first_step` comes from another process (or a snapshot); `validate` bounds it
                // far below overflow, and saturation keeps any other caller from wrapping.
                step_in_episode: header.first_step.saturating_add(i as u64),
                priority: entry_rho,
                targets: targets[i],
                live: true,
            };
            self.tree.set(slot, entry_mass);
            self.live += 1;
            self.write_counter += 1;
        }
        if n > 0 {
            self.index_span(
                header.policy_version,
                Span {
                    start: first,
                    len: n as u32,
                },
            );
        }
        report
    }

    /// Oldest generation that may still be live.
    fn oldest_possible(&self) -> u64 {
        self.write_counter.saturating_sub(self.capacity as u64)
    }

    fn index_span(&mut self, version: u64, span: Span) {
        let oldest = self.oldest_possible();
        let spans = self.by_version.entry(version).or_default();
        while spans
            .front()
            .is_some_and(|s| s.start + s.len as u64 <= oldest)
        {
            spans.pop_front();
        }
        spans.push_back(span);
        self.writes_since_prune += span.len as usize;
        if self.writes_since_prune >= self.capacity {
            self.prune_index();
        }
    }

    /// Drops index spans whose writes were all overwritten, and versions left without spans.
    fn prune_index(&mut self) {
        self.writes_since_prune = 0;
        let oldest = self.oldest_possible();
        self.by_version.retain(|_, spans| {
            while spans
                .front()
                .is_some_and(|s| s.start + s.len as u64 <= oldest)
            {
                spans.pop_front();
            }
            !spans.is_empty()
        });
    }

    /// Evicts every live transition acted by a policy version below `threshold`; returns how many.
    pub fn evict_versions_below(&mut self, threshold: u64) -> usize {
        let mut evicted = 0;
        while let Some(entry) = self.by_version.first_entry() {
            if *entry.key() >= threshold {
                break;
            }
            let spans = entry.remove();
            for span in spans {
                for g in span.start..span.start + span.len as u64 {
                    let slot = (g % self.capacity as u64) as usize;
                    if self.meta[slot].live && self.meta[slot].generation == g {
                        self.remove_slot(slot);
                        evicted += 1;
                    }
                }
            }
        }
        evicted
    }

    /// The slot `key` names, if it still holds that write.
    pub fn resolve(&self, key: TransitionKey) -> Option<usize> {
        let slot = usize::try_from(key.slot).ok()?;
        let m = self.meta.get(slot)?;
        (m.live && m.generation == key.generation).then_some(slot)
    }

    /// Sets the priority of the transition `key` names (rho > 0, validated by the caller).
    pub fn update_priority(&mut self, key: TransitionKey, rho: f32) -> UpdateVerdict {
        match self.resolve(key) {
            Some(slot) => {
                self.meta[slot].priority = rho;
                self.tree.set(slot, self.mass(rho));
                UpdateVerdict::Applied
            }
            None => UpdateVerdict::Stale,
        }
    }

    /// Draws `out.len()` transitions by stratified prioritized sampling (the total mass split
    /// into equal strata, one uniform draw in each) and writes them with their importance weights
    /// w_i = (N P(i))^-beta / max_j w_j = (p_i / p_min)^-beta (p_min from the min tree over the
    /// whole store). `info[i]` gets the slot and version of `out[i]`. Returns false (nothing
    /// written) when the store is empty.
    pub fn sample(
        &self,
        rng: &mut impl Rng,
        beta: f32,
        out: &mut [SampledTransition],
        info: &mut [SampledInfo],
    ) -> bool {
        let b = out.len().min(info.len()).min(hippo_proto::MAX_BATCH);
        let total = self.tree.total();
        if b == 0 || total <= 0.0 {
            return false;
        }
        let mut us = [0.0f64; hippo_proto::MAX_BATCH];
        let mut slots = [0usize; hippo_proto::MAX_BATCH];
        let stratum = total / b as f64;
        for (k, u) in us[..b].iter_mut().enumerate() {
            *u = (k as f64 + rng.random::<f64>()) * stratum;
        }
        if !self.tree.find_many(&mut us[..b], &mut slots[..b]) {
            return false;
        }
        let p_min = self.tree.min();
        for i in 0..b {
            let slot = slots[i];
            let m = &self.meta[slot];
            let w = if self.per {
                importance_weight(self.tree.get(slot), p_min, beta)
            } else {
                1.0
            };
            let t = &mut out[i];
            t.key = TransitionKey {
                slot: slot as u64,
                generation: m.generation,
            };
            t.step = self.steps[slot];
            t.policy_version = m.policy_version;
            t.adv_rl = m.targets.adv_rl;
            t.adv_h = m.targets.adv_h;
            t.v_target = m.targets.v_target;
            t.ret = m.targets.ret;
            t.reward_rpa = m.targets.reward_rpa;
            t.is_weight = w;
            info[i] = SampledInfo {
                slot,
                policy_version: m.policy_version,
            };
        }
        true
    }

    /// Live slots, oldest first, with their steps.
    pub fn iter_oldest_first(&self) -> impl Iterator<Item = (&SlotMeta, &StepRecord)> {
        (self.oldest_possible()..self.write_counter).filter_map(move |g| {
            let slot = (g % self.capacity as u64) as usize;
            let m = &self.meta[slot];
            (m.live && m.generation == g).then(|| (m, &self.steps[slot]))
        })
    }

    /// Continues generation numbering at `g` (snapshot loading: keys from before a restart must
    /// never match new writes). Only moves forward.
    pub fn advance_write_counter(&mut self, g: u64) {
        if g > self.write_counter && self.live == 0 {
            self.write_counter = g;
        }
    }

    /// Empties the store (no eviction counted) and restarts generation numbering at 0.
    pub fn clear(&mut self) {
        for slot in 0..self.capacity {
            self.remove_slot(slot);
        }
        self.by_version.clear();
        self.write_counter = 0;
        self.writes_since_prune = 0;
    }
}

/// w = (p / p_min)^-beta, in (0, 1]: the normalised importance weight of a leaf of mass `p` when
/// the smallest live mass is `p_min` (N and the total cancel).
pub fn importance_weight(p: f64, p_min: f64, beta: f32) -> f32 {
    if !(p > 0.0 && p_min > 0.0 && p_min.is_finite()) {
        return 1.0;
    }
    let ratio = (p / p_min).max(1.0);
    (ratio.powf(-(beta as f64)) as f32).clamp(f32::MIN_POSITIVE, 1.0)
}
