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
use hippo_model::ModelError;
use hippo_proto::{PROTOCOL_VERSION, PriorityItem, SampleRequest};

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
    /// Transitions of batches skipped for a non-finite loss or gradient.
    pub skipped_samples: u64,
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
}

impl<R: ReplayLink, W: WeightsSink> Trainer<R, W> {
    /// `ckpt_cfg` carries the full config recorded in checkpoints (its `learner` is `cfg`).
    pub fn new(
        learner: Learner,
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
        })
    }

    fn publish(&mut self) -> Result<(), TrainError> {
        let v = self.learner.version();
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

    fn note_wait(&mut self, what: &str, started_waiting: Instant) -> Result<(), TrainError> {
        let w = &mut self.waits;
        match what {
            "rate_limited" => w.rate_limited += 1,
            _ => w.no_answer += 1,
        }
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
        if due {
            tracing::warn!(
                rate_limited = rl,
                no_answer = na,
                waiting_s = started_waiting.elapsed().as_secs_f64(),
                "no batch from the replay server yet ({what})"
            );
        }
        let limit = self.cfg.give_up_after_s;
        if limit > 0.0 && started_waiting.elapsed().as_secs_f64() >= limit {
            return Err(TrainError::ReplaySilent {
                waited_s: started_waiting.elapsed().as_secs_f64(),
                detail: format!("{rl} rate-limited answers, {na} requests without an answer"),
            });
        }
        Ok(())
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
                Ok(Answer::RateLimited) => {
                    self.note_wait("rate_limited", waiting_since)?;
                    None
                }
                Ok(Answer::NoAnswer) => {
                    self.note_wait("no_answer", waiting_since)?;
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
                    self.note_wait("no_answer", waiting_since)?;
                    None
                }
                Err(e) => return Err(e.into()),
            };
            let Some(built) = built else { continue };
            let (batch, info) = built?;
            waiting_since = Instant::now();
            let lr = self.cfg.lr_at(done, started.elapsed().as_secs_f64());
            self.learner.adam_mut().cfg.lr = lr;
            let t = Instant::now();
            let report = self.learner.update(&batch, &info, self.prio)?;
            if let Some(cap) = self
                .cfg
                .log_std_cap(self.learner.version(), started.elapsed().as_secs_f64())
            {
                self.learner.net().cap_log_std(cap);
            }
            times.update_ms = ms(t);
            if report.skipped {
                self.summary.skipped_samples += info.keys.len() as u64;
                self.metrics.skipped_nonfinite.inc();
                tracing::warn!(
                    loss = report.stats.loss,
                    grad_norm = report.grad_norm,
                    "non-finite loss or gradient: batch skipped, weights unchanged"
                );
                continue;
            }
            let t = Instant::now();
            let items: Vec<PriorityItem> = info
                .keys
                .iter()
                .zip(&report.priorities)
                .map(|(k, p)| PriorityItem {
                    key: *k,
                    priority: *p,
                    _reserved: 0,
                })
                .collect();
            match self.replay.send_priorities(&items) {
                Ok(()) => {}
                Err(LinkError::Terminated) => {}
                Err(e) if !e.is_fatal() => {
                    tracing::warn!("priority update not delivered: {e}");
                    self.metrics
                        .link_errors
                        .with_label_values(&["priorities", e.cause()])
                        .inc();
                    self.summary.link_errors += 1;
                }
                Err(e) => return Err(e.into()),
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
