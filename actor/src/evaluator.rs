//! The evaluator process (`hippo-actor --evaluator`): the policy alone, during training.
//!
//! Training episodes are supervisor-assisted (the scripted supervisor takes over when the tip
//! goes wrong), so their success says little about what the policy can do alone. Every
//! `interval_s` of the run's clock this process takes the newest weights from the broadcast (as
//! an actor does) and runs `episodes` deterministic episodes ([`EvalMode::Deterministic`]) with
//! no supervisor on each colon of [`DURING_COLONS`] (preset ids; every other env setting is the
//! run's `[sim]`), then exports the round on its own `/metrics` and appends one JSON line per
//! episode to its log.
//!
//! It is not a training actor: it opens no transitions publisher and sends no chunks, and it
//! exports no `hippo_actor_*` series, so the launcher does not count its steps. Every round
//! uses the same episode seeds, so rounds differ by the weights only.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use hippo_model::Policy;
use hippo_proto::metrics::register;
use hippo_proto::transport::{Transport, TransportError};
use hippo_sim::env::{ColonSpec, Env, EnvConfig, EnvError};
use prometheus::{GaugeVec, IntCounter, Opts, Registry};

use crate::error::ActorError;
use crate::eval::{self, EvalMode};
use crate::files::{open_append, unix_now_s};
use crate::seeds::episode_seed;

/// The colons of the evaluation during training: the training colon No.1 and the test colon
/// No.3.
pub const DURING_COLONS: [&str; 2] = ["1", "3"];

/// Everything the evaluator is configured with.
#[derive(Debug, Clone)]
pub struct EvaluatorSetup {
    pub run: hippo_proto::config::RunConfig,
    /// The run's `[sim]`; its colon is replaced by each of `colons`.
    pub env: EnvConfig,
    /// Seconds between rounds on the run's clock; round k starts at k * interval_s (k >= 1).
    pub interval_s: f64,
    /// Episodes per colon and round.
    pub episodes: u32,
    /// Colon names (`ColonSpec::from_name`).
    pub colons: Vec<String>,
    /// Episode seeds derive from this.
    pub seed: u64,
    /// How long to wait for the first weights before logging and waiting again, s.
    pub first_weights_timeout_s: f64,
    /// JSON lines, one per evaluated episode.
    pub log: Option<PathBuf>,
    /// When the run started (Unix time, s); `None`: this process's start.
    pub run_started_unix_s: Option<f64>,
    /// Arithmetic of inference (the actors' `actor.precision`, resolved).
    pub precision: hippo_model::Precision,
}

/// The evaluator's Prometheus series (labels: colon = colon name, mode = evaluation mode).
pub struct EvaluatorMetrics {
    pub success_rate: GaugeVec,
    pub progress: GaugeVec,
    pub ate_mm: GaugeVec,
    pub security: GaugeVec,
    pub policy_version: GaugeVec,
    pub rounds: IntCounter,
}

impl EvaluatorMetrics {
    pub fn register(r: &Registry) -> Result<Self, prometheus::Error> {
        fn gv(r: &Registry, n: &str, h: &str) -> Result<GaugeVec, prometheus::Error> {
            register(r, GaugeVec::new(Opts::new(n, h), &["colon", "mode"])?)
        }
        let rounds = register(
            r,
            IntCounter::new(
                "hippo_eval_rounds_total",
                "Evaluation rounds of the policy alone completed",
            )?,
        )?;
        Ok(EvaluatorMetrics {
            success_rate: gv(
                r,
                "hippo_eval_success_rate",
                "Fraction of the last round's policy-alone episodes that reached the cecum",
            )?,
            progress: gv(
                r,
                "hippo_eval_progress",
                "Mean arc-length progress of the last round's policy-alone episodes",
            )?,
            ate_mm: gv(
                r,
                "hippo_eval_ate_mm",
                "Mean ATE of the last round's policy-alone episodes, mm",
            )?,
            security: gv(
                r,
                "hippo_eval_security",
                "Mean security coefficient S of the last round's policy-alone episodes",
            )?,
            policy_version: gv(
                r,
                "hippo_eval_policy_version",
                "Weights version of the last round",
            )?,
            rounds,
        })
    }
}

/// Counts at exit.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EvaluatorSummary {
    pub rounds: u64,
    pub episodes: u64,
    pub last_version: Option<u64>,
}

/// When the next round is due on the run's clock, given the time now: the first multiple of
/// `interval_s` strictly after `elapsed_s` (a round that overran its interval skips the rounds
/// it missed instead of running them back to back).
pub fn next_due_s(elapsed_s: f64, interval_s: f64) -> f64 {
    ((elapsed_s / interval_s).floor() + 1.0) * interval_s
}

/// Runs rounds until SIGTERM / Ctrl-C.
pub fn run(
    setup: &EvaluatorSetup,
    transport: &Transport,
    metrics: &EvaluatorMetrics,
) -> Result<EvaluatorSummary, ActorError> {
    let mut summary = EvaluatorSummary::default();
    if setup.interval_s <= 0.0 || setup.episodes == 0 || setup.colons.is_empty() {
        tracing::info!("evaluation during training disabled; idle until stopped");
        while !transport.termination_requested() {
            std::thread::sleep(Duration::from_millis(200));
        }
        return Ok(summary);
    }
    let started_unix = setup.run_started_unix_s.unwrap_or_else(unix_now_s);
    let elapsed = || unix_now_s() - started_unix;
    let stop = || transport.termination_requested();

    // Build the colons first: a bad colon is an error before any waiting.
    let mut envs = Vec::new();
    let insufflation = setup.env.colon.insufflation().cloned().unwrap_or_default();
    for id in &setup.colons {
        let cfg = EnvConfig {
            colon: ColonSpec::from_name_with(id, &insufflation).map_err(EnvError::from)?,
            ..setup.env.clone()
        };
        envs.push((id.clone(), Env::new(cfg)?));
    }

    let mut weights = transport.weights_subscriber()?;
    let first = loop {
        match weights.wait_latest(Duration::from_secs_f64(setup.first_weights_timeout_s)) {
            Ok(Some(w)) => break w,
            Ok(None) => tracing::info!("still waiting for the learner's first weights"),
            Err(TransportError::TerminationRequested) => return Ok(summary),
            Err(e) if !e.is_fatal() => tracing::warn!(error = %e, "weights broadcast refused"),
            Err(e) => return Err(e.into()),
        }
    };
    let rng_seed = episode_seed(setup.seed, u32::MAX, u32::MAX, 1);
    let mut policy = Policy::from_weights(first.bytes(), tch::Device::Cpu, rng_seed)?;
    policy.set_precision(setup.precision);
    let mut version = first.version();
    drop(first);
    let mut log = setup.log.as_deref().map(open_append).transpose()?;
    let mode = EvalMode::Deterministic;
    let mut due = next_due_s(elapsed(), setup.interval_s);
    tracing::info!(
        version,
        interval_s = setup.interval_s,
        "weights loaded; first round at {due:.0} s of the run"
    );

    'rounds: while !stop() {
        if elapsed() < due {
            std::thread::sleep(Duration::from_millis(200));
            continue;
        }
        // The newest weights for the whole round: every episode of a round has one version.
        match weights.try_latest() {
            Ok(Some(w)) => match policy.load_weights(w.bytes()) {
                Ok(()) => version = w.version(),
                Err(e) => tracing::warn!(error = %e, "refused weights version {}", w.version()),
            },
            Ok(None) => {}
            Err(TransportError::TerminationRequested) => break,
            // A round on the weights it has is still a measurement: counted by the transport,
            // logged, tried again next round.
            Err(e) => tracing::warn!(error = %e, version, "weights not received; evaluating on"),
        }
        let t_round = Instant::now();
        for (id, env) in envs.iter_mut() {
            let colon = id.clone();
            let report = eval::evaluate_in(
                env,
                &colon,
                &mut policy,
                setup.episodes,
                setup.seed,
                mode,
                &stop,
            )?;
            for (k, e) in report.episodes.iter().enumerate() {
                summary.episodes += 1;
                if let Some(f) = log.as_mut() {
                    let line = serde_json::json!({
                        "policy_version": version,
                        "colon": id,
                        "mode": mode,
                        "episode": k,
                        "seed": e.seed,
                        "success": e.metrics.success,
                        "progress": e.metrics.progress,
                        "ate_mm": e.metrics.total.ate_m * 1e3,
                        "security": e.metrics.total.security,
                        "jerk_mm_s3": e.metrics.total.jerk_m_per_s3 * 1e3,
                        "collisions": e.metrics.total.collisions,
                        "length_steps": e.metrics.length_steps,
                        "return": e.return_,
                        "wall_s": elapsed(),
                    });
                    if let Err(err) = writeln!(f, "{line}") {
                        tracing::warn!(error = %err, "evaluation log write failed");
                    }
                }
            }
            if report.stopped {
                break 'rounds;
            }
            let labels = [colon.as_str(), mode.name()];
            let s = &report.summary;
            metrics
                .success_rate
                .with_label_values(&labels)
                .set(s.success_rate);
            metrics
                .progress
                .with_label_values(&labels)
                .set(s.mean_progress);
            metrics.ate_mm.with_label_values(&labels).set(s.mean_ate_mm);
            metrics
                .security
                .with_label_values(&labels)
                .set(s.mean_security);
            metrics
                .policy_version
                .with_label_values(&labels)
                .set(version as f64);
            tracing::info!(
                colon = id.as_str(),
                version,
                success = s.success_rate,
                progress = s.mean_progress,
                "policy-alone evaluation"
            );
        }
        metrics.rounds.inc();
        summary.rounds += 1;
        summary.last_version = Some(version);
        tracing::info!(
            round = summary.rounds,
            secs = t_round.elapsed().as_secs_f64(),
            "round done"
        );
        due = next_due_s(elapsed(), setup.interval_s);
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounds_fall_on_multiples_of_the_interval_and_skip_missed_ones() {
        assert_eq!(next_due_s(0.0, 180.0), 180.0);
        assert_eq!(next_due_s(179.9, 180.0), 180.0);
        // Exactly at a due time: that round is taken now, the next is one interval later.
        assert_eq!(next_due_s(180.0, 180.0), 360.0);
        // A round that ran from 360 s to 600 s skips the one due at 540 s.
        assert_eq!(next_due_s(600.0, 180.0), 720.0);
        // A restarted evaluator joins the run's schedule, not its own.
        assert_eq!(next_due_s(1000.0, 180.0), 1080.0);
    }

    #[test]
    fn metrics_register_with_the_names_the_launcher_reads() {
        let r = Registry::new();
        let m = EvaluatorMetrics::register(&r).unwrap();
        m.progress
            .with_label_values(&["3", "deterministic"])
            .set(0.25);
        m.rounds.inc();
        let names: Vec<String> = r.gather().iter().map(|f| f.name().to_string()).collect();
        assert!(names.contains(&"hippo_eval_progress".to_string()));
        assert!(names.contains(&"hippo_eval_rounds_total".to_string()));
        assert!(!names.iter().any(|n| n.starts_with("hippo_actor_")));
    }
}
