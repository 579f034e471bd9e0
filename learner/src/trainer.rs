//! The training loop: request a batch -> update -> send priorities -> broadcast weights ->
//! checkpoint -> log. Written against [`ReplayLink`] / [`WeightsSink`] so tests drive it without
//! shared memory.
//!
//! Waiting is always bounded: every request has a timeout; a `RateLimited` answer, a missing
//! answer or a failed send is logged (throttled), counted in `hippo_learner_sample_failures_total`
//! / `hippo_learner_link_errors_total`, and the loop goes on. `give_up_after_s` turns a replay
//! that stays silent into a clear error instead of waiting forever. A stop request (SIGTERM via
//! the transport, or the caller's flag) ends the loop after the update in progress, with a final
//! checkpoint.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::batch::TrainBatch;
use crate::checkpoint::{self, CheckpointConfig, CheckpointError};
use crate::config::LearnerConfig;
use crate::demo::DemoMemory;
use crate::learner::{Learner, PriorityParams, ms};
use crate::link::{Answer, LinkError, ReplayLink, WeightsSink};
use crate::metrics::{LearnerMetrics, LogLine, TrainLog};
use crate::versions::{VersionLedger, VersionLedgerError};
use hippo_model::ModelError;
use hippo_proto::{LimitCause, PROTOCOL_VERSION, PriorityItem, SampleRequest, TransitionKey};

#[derive(Debug, Error)]
pub enum TrainError {
    #[error("model: {0}")]
    Model(#[from] ModelError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("link: {0}")]
    Link(#[from] LinkError),
    #[error("training log {path}: {source}")]
    Log {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the replay server refused a sample request as malformed (a learner bug)")]
    BadRequest,
    #[error("no batch from the replay server for {waited_s:.1} s (give_up_after_s): {detail}")]
    ReplaySilent { waited_s: f64, detail: String },
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    #[error(transparent)]
    Versions(#[from] VersionLedgerError),
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// `max_updates` reached.
    MaxUpdates,
    /// The stop flag / SIGTERM.
    Requested,
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RunSummary {
    pub updates: u64,
    /// Transitions trained on in this run (not counting those before a resume).
    pub samples: u64,
    /// Transitions of batches that took no step (every row bad, or a non-finite loss or
    /// gradient).
    pub skipped_samples: u64,
    /// Bad rows dropped from their batches (`batch` module docs), skipped batches' included.
    pub dropped_bad: u64,
    /// Transitions served by the replay server too late to be used (see `ReplayLink`).
    pub late_samples: u64,
    pub rate_limited: u64,
    pub no_answer: u64,
    pub link_errors: u64,
    pub weights_published: u64,
    pub checkpoints: u64,
    pub last_version: u64,
}

/// Milliseconds spent in the phases of one update (for the training log).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StepTimes {
    /// Request sent -> batch received.
    pub wait_ms: f64,
    /// Batch -> tensors.
    pub gather_ms: f64,
    /// Forward, loss, backward, clipping, Adam, priorities.
    pub update_ms: f64,
    /// Priorities sent, weights broadcast, checkpoint (when due).
    pub send_ms: f64,
    /// Transitions the replay held when it drew this batch (after lag eviction): a store that
    /// lag eviction keeps emptying shows here first.
    pub replay_size: u64,
    /// The newest version published to the actors, from which the batch's lags count.
    pub published_version: u64,
    /// Seconds without a batch before this one, when that passed `learner.starved_after_s`
    /// (else 0).
    pub starved_s: f64,
    /// Why the learner was starved then: the replay's cause of its last refusal
    /// ([`Starvation::name`]); absent when it was not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub starved_by: Option<&'static str>,
}

/// Updates and samples per second over the last (up to) 20 updates.
struct Rates {
    start: Instant,
    marks: std::collections::VecDeque<(Instant, u64)>,
}

impl Rates {
    const WINDOW: usize = 20;

    fn new() -> Self {
        Rates {
            start: Instant::now(),
            marks: Default::default(),
        }
    }

    fn record(&mut self, batch: u64) -> (f64, f64) {
        let now = Instant::now();
        self.marks.push_back((now, batch));
        if self.marks.len() > Self::WINDOW + 1 {
            self.marks.pop_front();
        }
        let (t0, n, samples) = match self.marks.front() {
            Some((t0, _)) if self.marks.len() >= 2 => (
                *t0,
                (self.marks.len() - 1) as f64,
                self.marks.iter().skip(1).map(|m| m.1).sum::<u64>() as f64,
            ),
            _ => (self.start, 1.0, batch as f64),
        };
        let dt = now.duration_since(t0).as_secs_f64().max(1e-9);
        (n / dt, samples / dt)
    }
}

/// Counters of failed requests, for throttled logging.
#[derive(Debug, Default)]
struct Waits {
    rate_limited: u64,
    no_answer: u64,
    last_log: Option<Instant>,
    /// The latest refusal since the last batch.
    last: Option<Starvation>,
    /// Whether the current wait has passed `starved_after_s` (gauges set, logged).
    starved: bool,
    last_starved_log: Option<Instant>,
}

/// Why the learner gets no batch: the replay's latest answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Starvation {
    /// No answer within `learner.sample_timeout_s`.
    NoAnswer,
    /// The replay's rate limiter refused, for `cause`, holding `replay_size` transitions.
    Limited { cause: LimitCause, replay_size: u64 },
}

impl Starvation {
    /// Every [`name`](Self::name) (the `hippo_learner_starved{cause}` labels).
    pub const NAMES: [&'static str; 7] = [
        "no_answer",
        "rate_limited",
        "too_old_chunks",
        "lag_evicted",
        "below_min_size",
        "empty_store",
        "sample_ratio",
    ];

    /// A short name: the metric label and the training log's `starved_by`.
    pub fn name(self) -> &'static str {
        match self {
            Starvation::NoAnswer => "no_answer",
            Starvation::Limited { cause, .. } => cause.name(),
        }
    }

    /// What stops the learner, naming the setting or the replay's counter to look at.
    pub fn explain(self) -> String {
        let Starvation::Limited { cause, replay_size } = self else {
            return "the replay server does not answer within learner.sample_timeout_s (absent, \
                    restarting or stuck)"
                .into();
        };
        match cause {
            LimitCause::TooOldChunks => {
                "the replay drops the chunks that arrive as too old: acted \
                more than algo.max_policy_lag versions before the published weights \
                (hippo_replay_evicted_total{cause=\"lag_at_insert\"})"
                    .into()
            }
            LimitCause::LagEvicted => "lag eviction emptied the replay's store and nothing newer \
                has arrived (hippo_replay_evicted_total{cause=\"lag\"})"
                .into(),
            LimitCause::BelowMinSize => format!(
                "the replay holds {replay_size} transitions, fewer than \
                 replay.min_size_to_sample, and serves none before it has that many"
            ),
            LimitCause::Empty => {
                "the replay's store is empty: no chunk has arrived (are the actors running?)".into()
            }
            LimitCause::SampleRatio => format!(
                "the replay's rate limiter waits for inserts (replay.samples_per_insert; \
                 {replay_size} transitions stored): the actors are slower than the learner"
            ),
            LimitCause::Unknown => format!(
                "the replay's rate limiter did not serve ({replay_size} transitions stored; the \
                 server gave no cause)"
            ),
        }
    }
}

/// The training loop and what it owns.
pub struct Trainer<R: ReplayLink, W: WeightsSink> {
    pub learner: Learner,
    pub replay: R,
    pub weights: W,
    pub cfg: LearnerConfig,
    pub ckpt_cfg: CheckpointConfig,
    pub prio: PriorityParams,
    pub metrics: LearnerMetrics,
    log: Option<TrainLog>,
    next_request: u64,
    summary: RunSummary,
    waits: Waits,
    /// Human steps kept for imitation after the replay evicts them ([`crate::demo`]).
    demos: DemoMemory,
    /// The newest version whose weights went out to the actors: the reference of every lag
    /// (see `run`).
    published_version: u64,
    /// When bad rows were last logged (throttled: a bad actor may send many).
    last_bad_log: Option<Instant>,
    /// The highest version any incarnation may have published ([`crate::versions`]).
    ledger: VersionLedger,
}

impl<R: ReplayLink, W: WeightsSink> Trainer<R, W> {
    /// `ckpt_cfg` carries the full config recorded in checkpoints (its `learner` is `cfg`). The
    /// version ledger beside `cfg.checkpoint_path` may move the learner's version up: past every
    /// version an earlier incarnation of this learner may have published ([`crate::versions`]).
    pub fn new(
        mut learner: Learner,
        replay: R,
        weights: W,
        ckpt_cfg: CheckpointConfig,
        metrics: LearnerMetrics,
    ) -> Result<Self, TrainError> {
        let cfg = ckpt_cfg.learner.clone();
        let log = TrainLog::open(&cfg.log_path).map_err(|source| TrainError::Log {
            path: cfg.log_path.clone(),
            source,
        })?;
        let prio = PriorityParams {
            gap_beta: ckpt_cfg.algo.per_gap_beta,
            epsilon: ckpt_cfg.algo.per_epsilon,
        };
        let demos = DemoMemory::new(cfg.demo_capacity as usize, cfg.seed);
        let ledger = VersionLedger::open(&VersionLedger::path_for(&cfg.checkpoint_path))?;
        let first_free = ledger.first_free(ckpt_cfg.algo.max_policy_lag);
        if let Some(mark) = ledger.mark()
            && learner.version() < first_free
        {
            tracing::info!(
                from = learner.version(),
                to = first_free,
                published_up_to = mark,
                "an earlier incarnation may have published versions up to the mark: versions continue above it, past the lag limit"
            );
            learner.continue_versions_at(first_free);
        }
        let published_version = learner.version();
        Ok(Trainer {
            learner,
            replay,
            weights,
            cfg,
            ckpt_cfg,
            prio,
            metrics,
            log: Some(log),
            next_request: 1,
            summary: RunSummary::default(),
            waits: Waits::default(),
            demos,
            published_version,
            last_bad_log: None,
            ledger,
        })
    }

    fn publish(&mut self) -> Result<(), TrainError> {
        let v = self.learner.version();
        // Recorded before the weights go out: a crash right after the send must not let the
        // next incarnation name other weights `v`.
        self.ledger.cover(v)?;
        let bytes = self.learner.weights_bytes()?;
        match self.weights.publish(v, &bytes) {
            Ok(()) => {
                self.published_version = v;
                self.metrics.weights_published.inc();
                self.summary.weights_published += 1;
                Ok(())
            }
            Err(e) if !e.is_fatal() => {
                tracing::warn!(version = v, "weights broadcast failed: {e}");
                self.metrics
                    .link_errors
                    .with_label_values(&["weights", e.cause()])
                    .inc();
                self.summary.link_errors += 1;
                Ok(())
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Writes a checkpoint; a failure is logged and counted (training goes on) except at exit.
    pub fn checkpoint(&mut self) -> Result<(), CheckpointError> {
        let path = self.cfg.checkpoint_path.clone();
        match checkpoint::save(&path, &self.learner, &self.ckpt_cfg) {
            Ok(bytes) => {
                self.metrics.checkpoints.inc();
                self.summary.checkpoints += 1;
                tracing::info!(path = %path.display(), bytes, version = self.learner.version(), "checkpoint written");
                Ok(())
            }
            Err(e) => {
                self.metrics.checkpoint_errors.inc();
                Err(e)
            }
        }
    }

    /// Sends the new priority of each of `keys` (none when `priorities` is empty); a delivery
    /// failure is counted, not fatal.
    fn send_priorities(
        &mut self,
        keys: &[TransitionKey],
        priorities: &[f32],
    ) -> Result<(), TrainError> {
        if priorities.is_empty() {
            return Ok(());
        }
        let items: Vec<PriorityItem> = keys
            .iter()
            .zip(priorities)
            .map(|(k, p)| PriorityItem {
                key: *k,
                priority: *p,
                _reserved: 0,
            })
            .collect();
        match self.replay.send_priorities(&items) {
            Ok(()) | Err(LinkError::Terminated) => Ok(()),
            Err(e) if !e.is_fatal() => {
                tracing::warn!("priority update not delivered: {e}");
                self.metrics
                    .link_errors
                    .with_label_values(&["priorities", e.cause()])
                    .inc();
                self.summary.link_errors += 1;
                Ok(())
            }
            Err(e) => Err(e.into()),
        }
    }

    fn note_wait(&mut self, why: Starvation, started_waiting: Instant) -> Result<(), TrainError> {
        let what = match why {
            Starvation::NoAnswer => "no_answer",
            Starvation::Limited { .. } => "rate_limited",
        };
        let w = &mut self.waits;
        match why {
            Starvation::Limited { .. } => w.rate_limited += 1,
            Starvation::NoAnswer => w.no_answer += 1,
        }
        w.last = Some(why);
        let (rl, na) = (w.rate_limited, w.no_answer);
        let due = w
            .last_log
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(10));
        if due {
            w.last_log = Some(Instant::now());
        }
        self.metrics
            .sample_failures
            .with_label_values(&[what])
            .inc();
        if what == "rate_limited" {
            self.summary.rate_limited += 1;
        } else {
            self.summary.no_answer += 1;
        }
        let waited_s = started_waiting.elapsed().as_secs_f64();
        if due {
            tracing::warn!(
                rate_limited = rl,
                no_answer = na,
                waiting_s = waited_s,
                cause = why.name(),
                "no batch from the replay server yet ({what})"
            );
        }
        self.note_starvation(why, waited_s);
        let limit = self.cfg.give_up_after_s;
        if limit > 0.0 && waited_s >= limit {
            return Err(TrainError::ReplaySilent {
                waited_s,
                detail: format!(
                    "{rl} rate-limited answers, {na} requests without an answer; last: {}",
                    why.explain()
                ),
            });
        }
        Ok(())
    }

    /// Past `starved_after_s` without a batch: says why, in the log (every 10 s) and in the
    /// gauges `hippo_learner_starved_seconds` and `hippo_learner_starved{cause}`.
    fn note_starvation(&mut self, why: Starvation, waited_s: f64) {
        let after = self.cfg.starved_after_s;
        if after <= 0.0 || waited_s < after {
            return;
        }
        let w = &mut self.waits;
        w.starved = true;
        self.metrics.starved_seconds.set(waited_s);
        for name in Starvation::NAMES {
            self.metrics
                .starved
                .with_label_values(&[name])
                .set(i64::from(name == why.name()));
        }
        if w.last_starved_log
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(10))
        {
            w.last_starved_log = Some(Instant::now());
            tracing::warn!(
                waited_s,
                cause = why.name(),
                "learner starved: no batch for {waited_s:.0} s: {}",
                why.explain()
            );
        }
    }

    /// A batch came after `waited_s`: ends a starvation (gauges back to 0) and returns its cause
    /// for the training log.
    fn end_wait(&mut self, waited_s: f64) -> Option<&'static str> {
        let last = self.waits.last.take();
        if !std::mem::replace(&mut self.waits.starved, false) {
            return None;
        }
        self.waits.last_starved_log = None;
        self.metrics.starved_seconds.set(0.0);
        for name in Starvation::NAMES {
            self.metrics.starved.with_label_values(&[name]).set(0);
        }
        let name = last.map(Starvation::name);
        tracing::info!(waited_s, cause = ?name, "a batch again after the starvation");
        name
    }

    /// Runs until `max_updates` or `stop()` returns true. Publishes the weights at start, after
    /// every `broadcast_every` updates; checkpoints every `checkpoint_every` updates and at the
    /// end (also when stopped).
    pub fn run(
        &mut self,
        mut stop: impl FnMut() -> bool,
    ) -> Result<(StopReason, RunSummary), TrainError> {
        let started = Instant::now();
        self.publish()?;
        let mut waiting_since = Instant::now();
        let mut rates = Rates::new();
        let reason = loop {
            if stop() {
                break StopReason::Requested;
            }
            let done = self.learner.counters.updates;
            if self.cfg.max_updates > 0 && done >= self.cfg.max_updates {
                break StopReason::MaxUpdates;
            }
            let beta_is = self.cfg.beta_is(done, started.elapsed().as_secs_f64());
            let req = SampleRequest {
                protocol: PROTOCOL_VERSION,
                batch: self.cfg.batch_size,
                request_id: self.next_request,
                // Lags count from the newest published weights, not from the learner's own
                // unpublished updates: no actor can act with those, so with
                // `broadcast_every` > 1 they would age every chunk by up to that many versions,
                // and lag eviction would empty the store once per broadcast (measured: the
                // learner waited 0.5 s every 4th update, the pipeline ran at half speed).
                learner_version: self.published_version,
                beta_is,
                _reserved: 0,
            };
            self.next_request += 1;
            let timeout = Duration::from_secs_f64(self.cfg.sample_timeout_s);
            let version = self.published_version;
            let obs_side = self.cfg.model.obs_side;
            let device = self.learner.net().device();
            let t_request = Instant::now();
            let mut times = StepTimes {
                published_version: version,
                ..StepTimes::default()
            };
            let answer = self.replay.sample(&req, timeout);
            self.metrics
                .wait_seconds
                .inc_by(t_request.elapsed().as_secs_f64());
            let built = match answer {
                Ok(Answer::Batch { items, replay_size }) => {
                    times.wait_ms = ms(t_request);
                    times.replay_size = replay_size;
                    let t = Instant::now();
                    self.demos.observe(items);
                    let demos = self.demos.draw(self.cfg.demo_rows as usize);
                    let b = TrainBatch::from_sampled_with_demos(
                        items, &demos, obs_side, version, device,
                    );
                    times.gather_ms = ms(t);
                    Some(b)
                }
                Ok(Answer::RateLimited { cause, replay_size }) => {
                    let why = Starvation::Limited { cause, replay_size };
                    self.note_wait(why, waiting_since)?;
                    None
                }
                Ok(Answer::NoAnswer) => {
                    self.note_wait(Starvation::NoAnswer, waiting_since)?;
                    None
                }
                Ok(Answer::BadRequest) => {
                    self.metrics
                        .sample_failures
                        .with_label_values(&["bad_request"])
                        .inc();
                    return Err(TrainError::BadRequest);
                }
                Err(LinkError::Terminated) => break StopReason::Requested,
                Err(e) if !e.is_fatal() => {
                    self.metrics
                        .link_errors
                        .with_label_values(&["sample", e.cause()])
                        .inc();
                    self.summary.link_errors += 1;
                    self.note_wait(Starvation::NoAnswer, waiting_since)?;
                    None
                }
                Err(e) => return Err(e.into()),
            };
            let Some(built) = built else { continue };
            let (batch, info) = built?;
            let waited_s = waiting_since.elapsed().as_secs_f64();
            times.starved_by = self.end_wait(waited_s);
            if times.starved_by.is_some() {
                times.starved_s = waited_s;
            }
            waiting_since = Instant::now();
            let lr = self.cfg.lr_at(done, started.elapsed().as_secs_f64());
            self.learner.adam_mut().cfg.lr = lr;
            let t = Instant::now();
            let report = self.learner.update(&batch, &info, self.prio)?;
            if let Some(cap) = self.cfg.log_std_cap(
                self.learner.counters.updates,
                started.elapsed().as_secs_f64(),
            ) {
                self.learner.net().cap_log_std(cap);
            }
            times.update_ms = ms(t);
            self.metrics
                .dropped_bad
                .inc_by(report.stats.dropped_bad as u64);
            self.summary.dropped_bad += report.stats.dropped_bad as u64;
            if report.stats.dropped_bad > 0
                && self
                    .last_bad_log
                    .is_none_or(|t| t.elapsed() >= Duration::from_secs(10))
            {
                self.last_bad_log = Some(Instant::now());
                tracing::warn!(
                    rows = report.stats.dropped_bad,
                    batch = info.keys.len(),
                    total = self.summary.dropped_bad,
                    "rows with a non-finite or absurd value dropped from the batch"
                );
            }
            // Priorities first, also for a batch that took no step: every row of it then was
            // bad, and without their low priority the replay would keep drawing them.
            let t = Instant::now();
            self.send_priorities(&info.keys, &report.priorities)?;
            if report.skipped {
                self.summary.skipped_samples += info.keys.len() as u64;
                self.metrics.skipped_nonfinite.inc();
                tracing::warn!(
                    loss = report.stats.loss,
                    grad_norm = report.grad_norm,
                    bad_rows = report.stats.dropped_bad,
                    "no sound row, or a non-finite loss or gradient: batch skipped, weights unchanged"
                );
                continue;
            }
            let version = self.learner.version();
            let updates = self.learner.counters.updates;
            if updates.is_multiple_of(self.cfg.broadcast_every) {
                self.publish()?;
            }
            if self.cfg.checkpoint_every > 0
                && updates.is_multiple_of(self.cfg.checkpoint_every)
                && let Err(e) = self.checkpoint()
            {
                tracing::error!("periodic checkpoint failed (training goes on): {e}");
            }

            times.send_ms = ms(t);
            let (ups, sps) = rates.record(report.batch as u64);
            self.metrics.updates_per_s.set(ups);
            self.metrics.samples_per_s.set(sps);
            self.metrics.observe(&report, version, &info.lags, beta_is);
            self.metrics.demo_memory_steps.set(self.demos.len() as f64);
            self.metrics
                .future_version
                .inc_by(info.future_version as u64);
            let line = LogLine {
                update: updates,
                version,
                time_s: started.elapsed().as_secs_f64(),
                samples_total: self.learner.counters.samples,
                updates_per_s: ups,
                samples_per_s: sps,
                beta_is,
                lr,
                times,
                report: &report,
            };
            if let Some(log) = self.log.as_mut() {
                log.write(&line).map_err(|source| TrainError::Log {
                    path: self.cfg.log_path.clone(),
                    source,
                })?;
            }
            self.summary.updates += 1;
            self.summary.samples += info.keys.len() as u64;
        };
        self.checkpoint()?;
        self.summary.last_version = self.learner.version();
        // An answer to the request in flight at the stop is read and counted, not lost: the
        // replay server answers within its sample timeout, which `sample_timeout_s` exceeds.
        self.replay
            .drain(Duration::from_secs_f64(self.cfg.sample_timeout_s));
        self.summary.late_samples = self.replay.late_samples();
        tracing::info!(
            ?reason,
            updates = self.learner.counters.updates,
            "learner stopped"
        );
        Ok((reason, self.summary.clone()))
    }
}
