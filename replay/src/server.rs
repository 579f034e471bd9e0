//! The replay server core: insert, sample, priority updates, eviction, rate limiting, snapshots.
//! Transport-free and thread-safe: the binary's intake and learner threads (and the tests) call
//! it directly.
//!
//! One mutex guards the store; targets are computed before taking it. Waits for the rate limiter
//! release the mutex (condition variable) and always end: at their timeout, or at `shutdown()`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use hippo_proto::config::AlgoConfig;
use hippo_proto::{
    BatchHeader, BatchStatus, CHUNK_LEN, Chunk, ChunkHeader, LimitCause, MAX_BATCH,
    PROTOCOL_VERSION, PriorityUpdate, SampleRequest, SampledBatch, WireError,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::actors::{ActorTracker, SeqVerdict};
use crate::config::{ReplayConfig, ReplayConfigError};
use crate::limiter::{LimiterState, RateLimiter};
use crate::memory::{MemoryError, check_budget, mem_available_bytes};
use crate::metrics::{Metrics, add};
use crate::normalize::ReturnScaler;
use crate::pod::boxed_zeroed;
use crate::snapshot::{self, SnapshotError, SnapshotReader, SnapshotState};
use crate::store::{SampledInfo, Store, StoreError, UpdateVerdict};
use crate::targets::{StepTargets, TargetError, chunk_targets, rpa_reward};
use crate::versions::{self, ImplausibleVersion};

/// The server could not start.
#[derive(Debug, Error)]
pub enum StartError {
    #[error(transparent)]
    Config(#[from] ReplayConfigError),
    #[error("invalid [algo] section: {0}")]
    Algo(#[from] hippo_proto::config::ConfigError),
    #[error(transparent)]
    Memory(#[from] MemoryError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("metrics: {0}")]
    Metrics(#[from] prometheus::Error),
}

/// Why a chunk was refused (each counted in `hippo_replay_rejected_total{cause}`).
#[derive(Debug, Error, Clone, PartialEq)]
pub enum InsertError {
    #[error("invalid chunk from actor {actor_id}: {source}")]
    Invalid { actor_id: u32, source: WireError },
    #[error("duplicate chunk: actor {actor_id} incarnation {incarnation:#x} seq {seq}")]
    Duplicate {
        actor_id: u32,
        incarnation: u64,
        seq: u64,
    },
    #[error("chunk from actor {actor_id}: {source}")]
    Targets { actor_id: u32, source: TargetError },
    #[error("chunk from actor {actor_id}: {source}")]
    ImplausibleVersion {
        actor_id: u32,
        source: ImplausibleVersion,
    },
}

impl InsertError {
    pub fn cause(&self) -> &'static str {
        match self {
            InsertError::Invalid { source, .. } => source.cause(),
            InsertError::Duplicate { .. } => "duplicate",
            InsertError::Targets { .. } => "targets",
            InsertError::ImplausibleVersion { .. } => ImplausibleVersion::CAUSE,
        }
    }
}

/// A chunk that was not refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inserted {
    /// Stored; `fifo_evicted` older transitions were overwritten; `limiter_timed_out` when it
    /// waited out the insert timeout first.
    Stored {
        transitions: usize,
        fifo_evicted: usize,
        limiter_timed_out: bool,
    },
    /// Acted by a policy already more than `max_policy_lag` versions behind the learner: counted
    /// as `evicted{cause="lag_at_insert"}` and not stored.
    TooOld { transitions: usize },
}

/// The largest store a checkpoint copies in memory before writing (see
/// [`ReplayServer::checkpoint`]): a lag-evicted default store is far below it; a store near the
/// default capacity (1.6 GB) is not doubled in memory.
pub const CHECKPOINT_COPY_BYTES: usize = 512 << 20;

/// Exact counts over the server's incarnations: a restarted server continues its checkpoint's
/// (the final JSON summary).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counts {
    /// Chunks handed to `insert` (the transport drops invalid ones before: see `rejected`).
    pub received_chunks: u64,
    pub stored_chunks: u64,
    pub stored_transitions: u64,
    /// Stored steps whose reward carries the RPA penalty (0 with `algo.rpa` off).
    pub rpa_penalized_steps: u64,
    /// Stored chunks of 16 steps (full length T) and of fewer (an episode's last chunk): with
    /// chunks spanning versions, short ones are at most one per episode.
    pub full_length_chunks: u64,
    pub short_chunks: u64,
    /// Stored chunks whose steps were sampled by more than one policy version.
    pub multi_version_chunks: u64,
    /// Refused messages by cause (chunks, requests and priority updates), including those the
    /// transport refused on receipt.
    pub rejected: BTreeMap<String, u64>,
    pub evicted_fifo: u64,
    pub evicted_lag: u64,
    /// Transitions of chunks already past the lag limit when they arrived (not stored).
    pub evicted_lag_at_insert: u64,
    /// The chunks those came in: received = stored + these + rejected.
    pub too_old_chunks: u64,
    pub sampled_transitions: u64,
    pub batches_ok: u64,
    pub batches_rate_limited: u64,
    pub batches_bad_request: u64,
    pub priority_updates_applied: u64,
    pub priority_updates_stale: u64,
    pub insert_waits: u64,
    pub insert_timeouts: u64,
    pub sample_waits: u64,
    pub sample_timeouts: u64,
    pub snapshot_loaded_transitions: u64,
    pub batch_send_timeouts: u64,
}

/// One actor stream in the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StreamSummary {
    pub actor_id: u32,
    pub incarnation: u64,
    pub accepted: u64,
    pub duplicates: u64,
    pub missing: u64,
    /// Taken by an earlier incarnation after its last checkpoint, and lost with it.
    pub lost_in_restart: u64,
    pub next_seq: u64,
}

/// What the binary prints at shutdown.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub counts: Counts,
    pub size: usize,
    pub capacity: usize,
    pub learner_version: Option<u64>,
    /// Rate limiter counters (transitions inserted and sampled, as the ratio counts them).
    pub limiter: LimiterState,
    /// This server's incarnation in its run folder (0: the first start; see `incarnation`).
    pub incarnation: u64,
    /// Chunks earlier incarnations took after their last checkpoint and lost, over every stream
    /// (the streams' `lost_in_restart`, forgotten streams included).
    pub lost_in_restart_chunks: u64,
    pub checkpoints_written: u64,
    pub streams: Vec<StreamSummary>,
}

/// A snapshot loaded at start ([`ReplayServer::restore_snapshot`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Restored {
    /// Transitions loaded (after any FIFO eviction into a smaller store).
    pub transitions: usize,
    /// Where the consumed snapshot now is.
    pub moved_to: PathBuf,
}

/// The result of one priority-update message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct UpdateReport {
    pub applied: usize,
    pub stale: usize,
}

struct Inner {
    store: Store,
    tracker: ActorTracker,
    limit: LimiterState,
    learner_version: Option<u64>,
    rng: ChaCha8Rng,
    counts: Counts,
    info: Box<[SampledInfo; MAX_BATCH]>,
    /// `counts.too_old_chunks` and `counts.evicted_lag` when the last batch was served: what
    /// grew since says why the store cannot serve now ([`LimitCause`]).
    at_last_batch: (u64, u64),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Waited {
    No,
    Yes,
    TimedOut,
}

pub struct ReplayServer {
    cfg: ReplayConfig,
    algo: AlgoConfig,
    limiter: RateLimiter,
    inner: Mutex<Inner>,
    cond: Condvar,
    stop: AtomicBool,
    /// See [`ReplayServer::set_incarnation`].
    incarnation: AtomicU64,
    /// Return normalisation state (`algo.normalize_returns`); its own lock, taken before the
    /// store's and never together with it.
    scaler: Mutex<ReturnScaler>,
    metrics: Metrics,
}

impl ReplayServer {
    /// Checks the config and the memory budget against this machine without allocating.
    pub fn check(cfg: &ReplayConfig, algo: &AlgoConfig) -> Result<(), StartError> {
        cfg.validate()?;
        algo.validate()?;
        let need = Store::bytes_for(cfg.capacity_transitions) as u64;
        check_budget(
            cfg.capacity_transitions,
            need,
            mem_available_bytes()?,
            cfg.max_memory_fraction,
        )?;
        Ok(())
    }

    /// Checks the config and the memory budget against this machine, then allocates the store.
    pub fn new(cfg: ReplayConfig, algo: AlgoConfig) -> Result<ReplayServer, StartError> {
        Self::check(&cfg, &algo)?;
        tracing::info!(
            capacity = cfg.capacity_transitions,
            mib = Store::bytes_for(cfg.capacity_transitions) / (1 << 20),
            "allocating the replay store"
        );
        Self::with_store(cfg, algo)
    }

    /// [`new`](Self::new) without the memory check (tests, benches with known sizes).
    pub fn with_store(cfg: ReplayConfig, algo: AlgoConfig) -> Result<ReplayServer, StartError> {
        cfg.validate()?;
        algo.validate()?;
        let store = Store::new(
            cfg.capacity_transitions,
            algo.per,
            algo.per_alpha,
            cfg.initial_priority,
        )?;
        let metrics = Metrics::new()?;
        metrics.capacity.set(store.capacity() as i64);
        metrics.return_scale.set(1.0);
        let algo_gamma = algo.gamma as f64;
        let limiter = RateLimiter {
            min_size: cfg.min_size_to_sample,
            samples_per_insert: cfg.samples_per_insert,
            tolerance: cfg.rate_tolerance_samples,
        };
        let inner = Inner {
            store,
            tracker: ActorTracker::new(cfg.max_tracked_incarnations),
            limit: LimiterState::default(),
            learner_version: None,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            counts: Counts::default(),
            info: Box::new([SampledInfo::default(); MAX_BATCH]),
            at_last_batch: (0, 0),
        };
        Ok(ReplayServer {
            cfg,
            algo,
            limiter,
            inner: Mutex::new(inner),
            cond: Condvar::new(),
            stop: AtomicBool::new(false),
            incarnation: AtomicU64::new(0),
            scaler: Mutex::new(ReturnScaler::new(algo_gamma)),
            metrics,
        })
    }

    pub fn config(&self) -> &ReplayConfig {
        &self.cfg
    }

    pub fn algo(&self) -> &AlgoConfig {
        &self.algo
    }

    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// Ends every wait now and makes later waits return at once (inserts proceed, samples get
    /// `RateLimited`).
    pub fn shutdown(&self) {
        self.stop.store(true, Ordering::SeqCst);
        self.cond.notify_all();
    }

    pub fn is_shut_down(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves the counters consistent enough to keep serving.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn reject(&self, inner: &mut Inner, cause: &str) {
        *inner.counts.rejected.entry(cause.to_string()).or_default() += 1;
        add(&self.metrics.rejected, cause, 1);
    }

    /// Waits until `ready` holds, at most `timeout`.
    fn wait<'a>(
        &self,
        mut g: MutexGuard<'a, Inner>,
        timeout: Duration,
        side: &str,
        ready: impl Fn(&Inner) -> bool,
    ) -> (MutexGuard<'a, Inner>, Waited) {
        if ready(&g) {
            return (g, Waited::No);
        }
        add(&self.metrics.limiter_waits, side, 1);
        let start = Instant::now();
        let deadline = start + timeout;
        let outcome = loop {
            if self.is_shut_down() {
                break Waited::TimedOut;
            }
            let now = Instant::now();
            if now >= deadline {
                break Waited::TimedOut;
            }
            g = self
                .cond
                .wait_timeout(g, deadline - now)
                .map(|(g, _)| g)
                .unwrap_or_else(|e| e.into_inner().0);
            if ready(&g) {
                break Waited::Yes;
            }
        };
        add(
            &self.metrics.limiter_wait_seconds,
            side,
            start.elapsed().as_secs_f64(),
        );
        if outcome == Waited::TimedOut {
            add(&self.metrics.limiter_timeouts, side, 1);
        }
        (g, outcome)
    }

    /// The factor on this chunk's rewards: the return scaler's after counting the chunk, or 1
    /// with `algo.normalize_returns` off.
    fn reward_scale(&self, chunk: &Chunk) -> f64 {
        if !self.algo.normalize_returns {
            return 1.0;
        }
        let mut sc = match self.scaler.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        };
        let scale = sc.observe_chunk(chunk, |s| rpa_reward(s, &self.algo));
        self.metrics.return_scale.set(scale);
        scale
    }

    /// What claimed versions are judged against (`versions`).
    fn version_anchor(&self, inner: &Inner) -> Option<u64> {
        versions::anchor(inner.learner_version, inner.store.newest_version())
    }

    fn lag_too_large(&self, learner_version: Option<u64>, policy_version: u64) -> bool {
        learner_version
            .is_some_and(|lv| lv.saturating_sub(policy_version) > self.algo.max_policy_lag)
    }

    /// Validates, de-duplicates, computes targets and stores one chunk.
    pub fn insert(&self, chunk: &Chunk) -> Result<Inserted, InsertError> {
        self.metrics.received_chunks.inc();
        let h = chunk.header;
        let checked = chunk.validate().map_err(|source| InsertError::Invalid {
            actor_id: h.actor_id,
            source,
        });
        let mut targets = [StepTargets::default(); CHUNK_LEN];
        let checked = checked.and_then(|_| {
            self.metrics.chunk_length.observe(h.len as f64);
            let scale = self.reward_scale(chunk);
            chunk_targets(chunk, &self.algo, scale, &mut targets).map_err(|source| {
                InsertError::Targets {
                    actor_id: h.actor_id,
                    source,
                }
            })
        });
        let mut g = self.lock();
        g.counts.received_chunks += 1;
        // Steps' versions never decrease inside a valid chunk: the last is the newest.
        let newest = chunk
            .valid_steps()
            .last()
            .map_or(h.policy_version, |s| s.policy_version.max(h.policy_version));
        let checked = checked.and_then(|n| {
            versions::check(self.version_anchor(&g), newest)
                .map(|()| n)
                .map_err(|source| InsertError::ImplausibleVersion {
                    actor_id: h.actor_id,
                    source,
                })
        });
        let n = match checked {
            Ok(n) => n,
            Err(e) => {
                self.reject(&mut g, e.cause());
                return Err(e);
            }
        };
        let refused = match g.tracker.observe(h.actor_id, h.incarnation, h.seq) {
            SeqVerdict::Accept => None,
            SeqVerdict::Duplicate => Some(InsertError::Duplicate {
                actor_id: h.actor_id,
                incarnation: h.incarnation,
                seq: h.seq,
            }),
            SeqVerdict::OutOfRange => Some(InsertError::Invalid {
                actor_id: h.actor_id,
                source: WireError::OutOfRange {
                    field: "seq",
                    value: h.seq as f64,
                },
            }),
        };
        if let Some(e) = refused {
            self.reject(&mut g, e.cause());
            return Err(e);
        }
        self.refresh_missing(&g);
        let timeout = Duration::from_secs_f64(self.cfg.insert_timeout_s);
        let limiter = self.limiter;
        let (mut g, waited) = self.wait(g, timeout, "insert", |i| limiter.can_insert(&i.limit, n));
        match waited {
            Waited::No => {}
            Waited::Yes => g.counts.insert_waits += 1,
            Waited::TimedOut => {
                g.counts.insert_waits += 1;
                g.counts.insert_timeouts += 1;
            }
        }
        // Checked after the wait: the learner may have moved on meanwhile.
        if self.lag_too_large(g.learner_version, h.policy_version) {
            g.counts.evicted_lag_at_insert += n as u64;
            g.counts.too_old_chunks += 1;
            add(&self.metrics.evicted, "lag_at_insert", n as u64);
            return Ok(Inserted::TooOld { transitions: n });
        }
        let report = g.store.insert(&h, chunk.valid_steps(), &targets[..n], None);
        let inner = &mut *g;
        inner.limit.inserted += n as u64;
        inner.limit.size = inner.store.len();
        inner.counts.stored_chunks += 1;
        if n == CHUNK_LEN {
            inner.counts.full_length_chunks += 1;
        } else {
            inner.counts.short_chunks += 1;
        }
        let steps = chunk.valid_steps();
        if steps.first().map(|s| s.policy_version) != steps.last().map(|s| s.policy_version) {
            inner.counts.multi_version_chunks += 1;
        }
        inner.counts.stored_transitions += n as u64;
        // RPA acts here, in the replay server: the penalty goes into r' before the targets.
        let penalized = steps
            .iter()
            .filter(|s| rpa_reward(s, &self.algo) != s.reward as f64)
            .count() as u64;
        inner.counts.rpa_penalized_steps += penalized;
        self.metrics.rpa_penalized_steps.inc_by(penalized);
        inner.counts.evicted_fifo += report.fifo_evicted as u64;
        if report.fifo_evicted > 0 {
            self.limiter.forgive_evicted(&mut inner.limit);
        }
        self.metrics.inserted_chunks.inc();
        self.metrics.inserted_transitions.inc_by(n as u64);
        add(&self.metrics.evicted, "fifo", report.fifo_evicted as u64);
        add(&self.metrics.actor_chunks, &h.actor_id.to_string(), 1);
        self.refresh_gauges(inner);
        drop(g);
        self.cond.notify_all();
        Ok(Inserted::Stored {
            transitions: n,
            fifo_evicted: report.fifo_evicted,
            limiter_timed_out: waited == Waited::TimedOut,
        })
    }

    fn refresh_missing(&self, g: &Inner) {
        self.metrics
            .missing_chunks
            .set(g.tracker.missing_total() as i64);
        self.metrics
            .lost_in_restart_chunks
            .set(g.tracker.lost_in_restart_total() as i64);
    }

    /// Records that this server is incarnation `n` of its run folder's replay (see
    /// `incarnation::next`). From incarnation 1 on, the server is a restart: a stream it has not
    /// seen resumes at its first chunk, and what came before counts as lost in the restart.
    pub fn set_incarnation(&self, n: u64) {
        self.incarnation.store(n, Ordering::SeqCst);
        self.metrics.incarnation.set(n as i64);
        if n > 0 {
            let mut g = self.lock();
            g.tracker.set_after_restart();
        }
    }

    fn refresh_gauges(&self, inner: &Inner) {
        let t = inner.store.tree();
        let size = inner.store.len();
        self.metrics.size.set(size as i64);
        self.metrics.priority_sum.set(t.total());
        self.metrics.priority_max.set(t.max());
        self.metrics.priority_mean.set(if size > 0 {
            t.total() / size as f64
        } else {
            0.0
        });
    }

    /// Drops data more than `max_policy_lag` versions behind `learner_version`.
    fn evict_lagging(&self, inner: &mut Inner, learner_version: u64) {
        inner.learner_version = Some(learner_version);
        let threshold = learner_version.saturating_sub(self.algo.max_policy_lag);
        let evicted = inner.store.evict_versions_below(threshold);
        if evicted > 0 {
            inner.counts.evicted_lag += evicted as u64;
            inner.limit.size = inner.store.len();
            self.limiter.forgive_evicted(&mut inner.limit);
            add(&self.metrics.evicted, "lag", evicted as u64);
            self.refresh_gauges(inner);
        }
    }

    /// Writes and counts a `RateLimited` answer, with its cause: the most specific of what
    /// happened since the last batch (chunks dropped as too old, the store emptied by lag
    /// eviction) before what the limiter sees now (an empty store, the minimum size, the ratio).
    fn rate_limited(&self, inner: &mut Inner, out: &mut SampledBatch) -> BatchStatus {
        inner.counts.batches_rate_limited += 1;
        add(&self.metrics.batches, "rate_limited", 1);
        let size = inner.store.len();
        let (too_old, lag) = inner.at_last_batch;
        let cause = if inner.counts.too_old_chunks > too_old {
            LimitCause::TooOldChunks
        } else if size == 0 && inner.counts.evicted_lag > lag {
            LimitCause::LagEvicted
        } else if size == 0 {
            LimitCause::Empty
        } else if inner.limit.sampled == 0 && size < self.limiter.min_size {
            LimitCause::BelowMinSize
        } else {
            LimitCause::SampleRatio
        };
        out.header.status = BatchStatus::RateLimited as u32;
        out.header.limited_by = cause as u32;
        BatchStatus::RateLimited
    }

    /// Answers one sample request into `out` (header always written). Waits at most
    /// `sample_timeout_s` for the rate limiter, then answers `RateLimited`.
    pub fn sample(&self, req: &SampleRequest, out: &mut SampledBatch) -> BatchStatus {
        out.header = BatchHeader {
            protocol: PROTOCOL_VERSION,
            len: 0,
            request_id: req.request_id,
            status: BatchStatus::Ok as u32,
            limited_by: LimitCause::Unknown as u32,
            replay_size: 0,
        };
        let mut g = self.lock();
        // A version far ahead of everything seen would evict the whole store: refused, and the
        // store and the believed version stay as they are.
        let refused = req.validate().map_err(|e| e.cause()).and_then(|()| {
            versions::check(self.version_anchor(&g), req.learner_version).map_err(|e| {
                tracing::debug!(request_id = req.request_id, "refused: {e}");
                ImplausibleVersion::CAUSE
            })
        });
        if let Err(cause) = refused {
            self.reject(&mut g, cause);
            g.counts.batches_bad_request += 1;
            add(&self.metrics.batches, "bad_request", 1);
            out.header.status = BatchStatus::BadRequest as u32;
            out.header.replay_size = g.store.len() as u64;
            return BatchStatus::BadRequest;
        }
        let b = req.batch as usize;
        self.evict_lagging(&mut g, req.learner_version);
        let timeout = Duration::from_secs_f64(self.cfg.sample_timeout_s);
        let limiter = self.limiter;
        let (mut g, waited) = self.wait(g, timeout, "sample", |i| limiter.can_sample(&i.limit, b));
        if waited != Waited::No {
            g.counts.sample_waits += 1;
        }
        let inner = &mut *g;
        out.header.replay_size = inner.store.len() as u64;
        if waited == Waited::TimedOut {
            inner.counts.sample_timeouts += 1;
            return self.rate_limited(inner, out);
        }
        // Data may have aged past the limit while this request waited.
        self.evict_lagging(inner, req.learner_version);
        if !inner.store.sample(
            &mut inner.rng,
            req.beta_is,
            &mut out.items[..b],
            &mut inner.info[..b],
        ) {
            // Only reachable when lag eviction just emptied the store.
            return self.rate_limited(inner, out);
        }
        for info in &inner.info[..b] {
            self.metrics
                .policy_lag
                .observe(req.learner_version.saturating_sub(info.policy_version) as f64);
        }
        inner.limit.sampled += b as u64;
        inner.counts.sampled_transitions += b as u64;
        inner.counts.batches_ok += 1;
        inner.at_last_batch = (inner.counts.too_old_chunks, inner.counts.evicted_lag);
        self.metrics.sampled_transitions.inc_by(b as u64);
        add(&self.metrics.batches, "ok", 1);
        out.header.len = b as u32;
        drop(g);
        self.cond.notify_all();
        BatchStatus::Ok
    }

    /// Applies one priority-update message; keys whose slot was overwritten meanwhile are dropped
    /// and counted as stale.
    pub fn update_priorities(&self, upd: &PriorityUpdate) -> Result<UpdateReport, WireError> {
        let mut g = self.lock();
        if let Err(e) = upd.validate() {
            self.reject(&mut g, e.cause());
            return Err(e);
        }
        let mut report = UpdateReport::default();
        for item in upd.valid_items() {
            match g.store.update_priority(item.key, item.priority) {
                UpdateVerdict::Applied => report.applied += 1,
                UpdateVerdict::Stale => report.stale += 1,
            }
        }
        g.counts.priority_updates_applied += report.applied as u64;
        g.counts.priority_updates_stale += report.stale as u64;
        add(
            &self.metrics.priority_updates,
            "applied",
            report.applied as u64,
        );
        add(&self.metrics.priority_updates, "stale", report.stale as u64);
        self.refresh_gauges(&g);
        Ok(report)
    }

    /// Counts a message the transport refused on receipt (it failed `validate()`).
    pub fn count_transport_rejection(&self, cause: &str) {
        let mut g = self.lock();
        self.reject(&mut g, cause);
    }

    /// Counts a minibatch the learner did not take before the transport's send deadline.
    pub fn count_batch_send_timeout(&self) {
        self.lock().counts.batch_send_timeouts += 1;
        self.metrics.batch_send_timeouts.inc();
    }

    /// Transitions stored now.
    pub fn len(&self) -> usize {
        self.lock().store.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn counts(&self) -> Counts {
        self.lock().counts.clone()
    }

    pub fn summary(&self) -> Summary {
        let g = self.lock();
        Summary {
            counts: g.counts.clone(),
            size: g.store.len(),
            capacity: g.store.capacity(),
            learner_version: g.learner_version,
            limiter: g.limit,
            incarnation: self.incarnation.load(Ordering::SeqCst),
            lost_in_restart_chunks: g.tracker.lost_in_restart_total(),
            checkpoints_written: self.metrics.checkpoints.with_label_values(&["ok"]).get(),
            streams: g
                .tracker
                .streams()
                .iter()
                .map(|s| StreamSummary {
                    actor_id: s.actor_id,
                    incarnation: s.incarnation,
                    accepted: s.accepted,
                    duplicates: s.duplicates,
                    missing: s.missing,
                    lost_in_restart: s.lost_in_restart,
                    next_seq: s.next_seq,
                })
                .collect(),
        }
    }

    /// Calls `f` on every live transition, oldest first (tests and tools; holds the lock).
    pub fn for_each_live(
        &self,
        mut f: impl FnMut(&crate::store::SlotMeta, &hippo_proto::StepRecord),
    ) {
        let g = self.lock();
        for (m, s) in g.store.iter_oldest_first() {
            f(m, s);
        }
    }

    /// Writes the contents to `path` atomically; returns the bytes written. The store stays
    /// locked for the whole write.
    pub fn write_snapshot(&self, path: &Path) -> Result<u64, SnapshotError> {
        let g = self.lock();
        let state = Self::snapshot_state(&g);
        snapshot::write(
            path,
            &state,
            g.store.len() as u64,
            g.store.iter_oldest_first(),
        )
    }

    fn snapshot_state(g: &Inner) -> SnapshotState {
        SnapshotState {
            write_counter: g.store.write_counter(),
            learner_version: g.learner_version,
            limiter_inserted: g.limit.inserted,
            limiter_sampled: g.limit.sampled,
            streams: g.tracker.streams().into_iter().cloned().collect(),
            counts: Some(g.counts.clone()),
        }
    }

    /// Writes a periodic checkpoint to `path` ([`write_snapshot`](Self::write_snapshot)) and
    /// records its result, size and time in the metrics.
    /// A store of up to [`CHECKPOINT_COPY_BYTES`] is copied under the lock and written after it
    /// (the lock is held for the copy, not for the disk); a larger one is written under the lock.
    pub fn checkpoint(&self, path: &Path) -> Result<u64, SnapshotError> {
        let start = Instant::now();
        let g = self.lock();
        let n = g.store.len();
        let written = if n.saturating_mul(snapshot::RECORD_BYTES) <= CHECKPOINT_COPY_BYTES {
            let body = snapshot::encode(
                path,
                &Self::snapshot_state(&g),
                n as u64,
                g.store.iter_oldest_first(),
            );
            drop(g);
            self.metrics
                .checkpoint_locked_seconds
                .set(start.elapsed().as_secs_f64());
            body.and_then(|b| snapshot::write_encoded(path, &b))
        } else {
            drop(g);
            let w = self.write_snapshot(path);
            self.metrics
                .checkpoint_locked_seconds
                .set(start.elapsed().as_secs_f64());
            w
        };
        let result = if written.is_ok() { "ok" } else { "error" };
        add(&self.metrics.checkpoints, result, 1);
        if let Ok(bytes) = written {
            self.metrics.checkpoint_bytes.set(bytes as i64);
            self.metrics
                .checkpoint_seconds
                .set(start.elapsed().as_secs_f64());
        }
        written
    }

    /// Loads the snapshot at `path` when there is one, then consumes it
    /// (`<path>.loaded`, `snapshot::consume`), so that no later start loads the same, by then
    /// stale, contents again. None when there is no file. A file that does not load is left
    /// where it is (and the error says why).
    pub fn restore_snapshot(&self, path: &Path) -> Result<Option<Restored>, SnapshotError> {
        let present = path.try_exists().map_err(|source| SnapshotError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if !present {
            return Ok(None);
        }
        let transitions = self.load_snapshot(path)?;
        let moved_to = snapshot::consume(path)?;
        Ok(Some(Restored {
            transitions,
            moved_to,
        }))
    }

    /// Loads a snapshot into an empty server; returns the transitions loaded. A snapshot with
    /// more transitions than the capacity keeps the newest (the rest count as FIFO evictions).
    pub fn load_snapshot(&self, path: &Path) -> Result<usize, SnapshotError> {
        let mut g = self.lock();
        if !g.store.is_empty() {
            return Err(SnapshotError::Corrupt {
                path: path.to_path_buf(),
                what: "refusing to load into a non-empty store".into(),
            });
        }
        let (mut reader, state) = SnapshotReader::open(path)?;
        let inner = &mut *g;
        // Generations continue above the snapshot's, so no key from before a restart matches a
        // transition written after it.
        inner.store.advance_write_counter(state.write_counter);
        let mut step = boxed_zeroed::<hippo_proto::StepRecord>();
        let mut loaded = 0usize;
        let mut fifo = 0usize;
        loop {
            let meta = match reader.next_record(&mut step) {
                Ok(Some(m)) => m,
                Ok(None) => break,
                Err(e) => {
                    // Leave no partial contents behind a failed load.
                    inner.store.clear();
                    return Err(e);
                }
            };
            let header = ChunkHeader {
                protocol: PROTOCOL_VERSION,
                actor_id: meta.actor_id,
                env_id: meta.env_id,
                len: 1,
                episode_id: meta.episode_id,
                first_step: meta.step_in_episode,
                policy_version: meta.policy_version,
                seq: meta.seq,
                incarnation: meta.incarnation,
            };
            let r = inner.store.insert(
                &header,
                std::slice::from_ref(&*step),
                &[meta.targets],
                Some(meta.priority),
            );
            fifo += r.fifo_evicted;
            loaded += 1;
        }
        inner.learner_version = state.learner_version;
        inner.limit = LimiterState {
            inserted: state.limiter_inserted,
            sampled: state.limiter_sampled,
            size: inner.store.len(),
        };
        inner.tracker =
            ActorTracker::from_streams(self.cfg.max_tracked_incarnations, state.streams);
        if let Some(counts) = state.counts {
            inner.counts = counts;
        }
        inner.counts.snapshot_loaded_transitions += (loaded - fifo) as u64;
        inner.counts.evicted_fifo += fifo as u64;
        self.refresh_gauges(inner);
        Ok(loaded - fifo)
    }
}
