//! The learner process behind the `hippo-learner` binary: config resolution (file sections +
//! command-line overrides) and the wiring of transport, metrics, learner and loop.

use std::path::Path;
use std::time::Duration;

use thiserror::Error;

use crate::checkpoint::{self, CheckpointConfig, CheckpointError};
use crate::config::{LearnerConfig, LearnerConfigError};
use crate::learner::Learner;
use crate::link::{LinkError, TransportReplay, TransportWeights};
use crate::metrics::LearnerMetrics;
use crate::trainer::{RunSummary, StopReason, TrainError, Trainer};
use hippo_model::set_threads;
use hippo_proto::config::{AlgoConfig, ConfigError, RunConfig, RunFile};
use hippo_proto::transport::{Transport, TransportMetrics, TransportOptions};

#[derive(Debug, Error)]
pub enum AppError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Learner(#[from] LearnerConfigError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("model: {0}")]
    Model(#[from] hippo_model::ModelError),
    #[error("metrics: {0}")]
    Metrics(String),
}

/// Every section the learner reads, after overrides and validation.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved {
    pub run: RunConfig,
    pub algo: AlgoConfig,
    pub learner: LearnerConfig,
    pub transport: TransportOptions,
}

/// Reads `[run]`, `[algo]`, `[learner]`, `[transport]` from the run file and checks them.
pub fn resolve(file: &RunFile) -> Result<Resolved, AppError> {
    let run: RunConfig = file.section("run")?;
    let algo: AlgoConfig = file.section("algo")?;
    let learner: LearnerConfig = file.section("learner")?;
    let transport: TransportOptions = file.section("transport")?;
    run.validate()?;
    algo.validate()?;
    learner.validate()?;
    transport.validate()?;
    learner.validate_with(&algo)?;
    Ok(Resolved {
        run,
        algo,
        learner,
        transport,
    })
}

/// A new learner, or the one in `resume` (checked against the config in force).
pub fn build_learner(
    r: &Resolved,
    resume: Option<&Path>,
    allow_config_change: bool,
) -> Result<Learner, AppError> {
    let device = r.learner.device.device()?;
    let loss = r.learner.loss_config(&r.algo);
    let adam = r.learner.adam_config();
    let precision = r.learner.precision.resolve(device);
    tracing::info!(precision = precision.name(), ?device, "training arithmetic");
    let mut learner = match resume {
        None => Learner::new(
            &r.learner.model,
            device,
            r.learner.seed,
            adam,
            loss,
            r.learner.max_grad_norm,
        )?,
        Some(path) => {
            let ck = checkpoint::load_newest_good(path)?;
            let current = CheckpointConfig {
                algo: r.algo.clone(),
                learner: r.learner.clone(),
            };
            for d in ck.check_config(&current, allow_config_change)? {
                tracing::warn!("resuming with a changed config: {d}");
            }
            let l = ck.restore(device, adam, loss, r.learner.max_grad_norm)?;
            tracing::info!(
                path = %path.display(),
                version = l.version(),
                samples = l.counters.samples,
                "resumed from checkpoint"
            );
            l
        }
    };
    learner.set_precision(precision);
    Ok(learner)
}

/// Runs the learner process until SIGTERM / SIGINT or `max_updates`.
pub fn run(
    r: &Resolved,
    resume: Option<&Path>,
    allow_config_change: bool,
) -> Result<(StopReason, RunSummary), AppError> {
    set_threads(r.learner.threads);
    let registry = prometheus::Registry::new();
    let lm = LearnerMetrics::register(&registry).map_err(|e| AppError::Metrics(e.to_string()))?;
    let tm = TransportMetrics::register(&registry).map_err(|e| AppError::Metrics(e.to_string()))?;
    let _server = if r.learner.metrics_port > 0 {
        Some(
            hippo_proto::metrics::MetricsServer::start(
                registry.clone(),
                &r.run.metrics_host,
                r.learner.metrics_port,
            )
            .map_err(|e| AppError::Metrics(e.to_string()))?,
        )
    } else {
        None
    };
    let learner = build_learner(r, resume, allow_config_change)?;
    // `main` installed the stop handling (proto's `stop`); a SIGTERM that came during the
    // start-up is seen by the trainer's first look at the flag: checkpoint and exit.
    let t = Transport::new(&r.run, "learner", r.transport.clone(), tm)
        .map_err(|e| AppError::Link(LinkError::Transport(e)))?;
    let timeout = Duration::from_secs_f64(r.learner.sample_timeout_s);
    let replay = TransportReplay::new(&t, timeout)?;
    let weights_len = learner.weights_bytes().map(|b| b.len()).unwrap_or(1 << 20);
    let weights = TransportWeights::new(&t, weights_len)?;
    tracing::info!(
        run_id = %r.run.run_id,
        params = learner.net().num_params(),
        device = ?learner.net().device(),
        version = learner.version(),
        eem = r.algo.eem,
        rpa = r.algo.rpa,
        bcs = r.algo.bcs,
        per = r.algo.per,
        kl = r.algo.kl,
        "learner starting"
    );
    let ckpt_cfg = CheckpointConfig {
        algo: r.algo.clone(),
        learner: r.learner.clone(),
    };
    let mut trainer = Trainer::new(learner, replay, weights, ckpt_cfg, lm)?;
    let stop_t = t.clone();
    Ok(trainer.run(move || stop_t.termination_requested())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> RunFile {
        RunFile::from_text(text).unwrap()
    }

    #[test]
    fn defaults_without_a_file() {
        let r = resolve(&RunFile::new()).unwrap();
        assert_eq!(r.algo, AlgoConfig::default());
        assert_eq!(r.learner, LearnerConfig::default());
        assert_eq!(r.learner.model.obs_side, hippo_proto::OBS_SIDE);
    }

    #[test]
    fn the_file_then_the_overrides_decide_the_switches() {
        let mut f = file("[algo]\nkl = false\n[learner]\nlr = 0.001\n");
        f.set_spec("algo.eem=false").unwrap();
        let r = resolve(&f).unwrap();
        assert_eq!((r.algo.eem, r.algo.kl, r.algo.bcs), (false, false, true));
        assert_eq!(r.learner.lr, 0.001);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors() {
        for (text, named) in [
            ("[learner]\nlearning_rate = 0.1\n", "learning_rate"),
            ("[learner]\nbatch_size = 300\n", "batch_size"),
            ("[learner.model]\nobs_side = 20\n", "model"),
            ("[learner]\nratio_cap = 1.1\n", "ratio_cap"),
            ("[transport]\nsend_deadline_ms = 0\n", "send_deadline_ms"),
            ("[run]\nmetrics_host = \"0.0.0.0\"\n", "metrics_host"),
        ] {
            let e = resolve(&file(text)).unwrap_err().to_string();
            assert!(e.contains(named), "{text}: {e}");
        }
    }

    #[test]
    fn a_broadcast_cadence_beyond_the_lag_limit_is_refused_naming_both_keys() {
        // The livelock: the defaults (max_policy_lag 8) with broadcast_every 16.
        let mut f = RunFile::new();
        f.set_spec("learner.broadcast_every=16").unwrap();
        let e = resolve(&f).unwrap_err().to_string();
        assert!(
            e.contains("learner.broadcast_every = 16")
                && e.contains("must be <= algo.max_policy_lag (8)"),
            "{e}"
        );
        // At the limit, or with a wider limit, it runs.
        let mut f = RunFile::new();
        f.set_spec("learner.broadcast_every=8").unwrap();
        resolve(&f).unwrap();
        let mut f = file("[algo]\nmax_policy_lag = 16\n");
        f.set_spec("learner.broadcast_every=16").unwrap();
        resolve(&f).unwrap();
    }

    #[test]
    fn beta_is_anneals_linearly_to_one() {
        // Update-count form (beta_is_anneal_s = 0): 0.4 + 0.6 * u / 100; time is ignored.
        let c = LearnerConfig {
            beta_is_start: 0.4,
            beta_is_anneal_updates: 100,
            ..Default::default()
        };
        assert_eq!(c.beta_is(0, 500.0), 0.4);
        // 0.4 + 0.6 * 0.5 = 0.7
        assert!((c.beta_is(50, 0.0) - 0.7).abs() < 1e-6);
        assert_eq!(c.beta_is(100, 0.0), 1.0);
        assert_eq!(c.beta_is(1000, 0.0), 1.0);
        // 0 updates to anneal over: 1 from the start.
        let c0 = LearnerConfig {
            beta_is_anneal_updates: 0,
            ..c.clone()
        };
        assert_eq!(c0.beta_is(0, 0.0), 1.0);
    }

    #[test]
    fn the_exploration_cap_falls_from_the_initial_std_to_the_final_one() {
        // log_std_init -0.5, final sigma 0.2 (ln = -1.6094), horizon 900 s:
        // cap(t) = -0.5 + (-1.6094 + 0.5) * t / 900.
        let mut c = LearnerConfig {
            beta_is_anneal_s: 900.0,
            exploration_std_final: 0.2,
            ..Default::default()
        };
        c.model.log_std_init = -0.5;
        assert_eq!(c.log_std_cap(0, 0.0), Some(-0.5));
        let half = c.log_std_cap(0, 450.0).unwrap();
        assert!(
            (half - (-0.5 + (0.2f64.ln() + 0.5) * 0.5)).abs() < 1e-12,
            "{half}"
        );
        assert!((c.log_std_cap(0, 900.0).unwrap() - 0.2f64.ln()).abs() < 1e-12);
        assert!((c.log_std_cap(0, 9000.0).unwrap() - 0.2f64.ln()).abs() < 1e-12);
        // Off, or no horizon: no cap.
        c.exploration_std_final = 0.0;
        assert_eq!(c.log_std_cap(0, 450.0), None);
        let none = LearnerConfig {
            beta_is_anneal_s: 0.0,
            beta_is_anneal_updates: 0,
            ..Default::default()
        };
        assert_eq!(none.log_std_cap(10, 10.0), None);
        // The projection lowers the parameter and leaves a smaller one alone.
        let net =
            hippo_model::PolicyNet::new(&hippo_model::ModelConfig::tiny(), tch::Device::Cpu, 0)
                .unwrap();
        net.cap_log_std(-1.0);
        let x = tch::Tensor::zeros([1, 36, 36, 3], (tch::Kind::Uint8, tch::Device::Cpu));
        let t = tch::Tensor::zeros(
            [1, hippo_proto::TARGET_DIM as i64],
            (tch::Kind::Float, tch::Device::Cpu),
        );
        let ls = tch::no_grad(|| net.forward(&x, &t)).log_std;
        assert_eq!(ls.double_value(&[0]), -1.0);
        net.cap_log_std(0.0);
        let ls = tch::no_grad(|| net.forward(&x, &t)).log_std;
        assert_eq!(ls.double_value(&[1]), -1.0);
    }

    #[test]
    fn beta_is_anneals_over_wall_time_when_a_duration_is_set() {
        // beta_is_anneal_s = 900 (a 15-minute run), start 0.4: beta = 0.4 + 0.6 * t / 900; the
        // update count (here far past beta_is_anneal_updates) no longer matters.
        let c = LearnerConfig {
            beta_is_start: 0.4,
            beta_is_anneal_updates: 100,
            beta_is_anneal_s: 900.0,
            ..Default::default()
        };
        assert_eq!(c.beta_is(10_000, 0.0), 0.4);
        // t = 225 s: 0.4 + 0.6 * 0.25 = 0.55
        assert!((c.beta_is(10_000, 225.0) - 0.55).abs() < 1e-6);
        // t = 600 s: 0.4 + 0.6 * (2/3) = 0.8
        assert!((c.beta_is(0, 600.0) - 0.8).abs() < 1e-6);
        assert_eq!(c.beta_is(0, 900.0), 1.0);
        assert_eq!(c.beta_is(0, 5000.0), 1.0);
        // A negative or non-finite duration is refused by name.
        for bad in [-1.0, f64::INFINITY, f64::NAN] {
            let e = LearnerConfig {
                beta_is_anneal_s: bad,
                ..Default::default()
            }
            .validate()
            .unwrap_err();
            assert_eq!(e.key, "beta_is_anneal_s");
        }
        // The defaults: update-count form over 3,000 updates.
        let d = LearnerConfig::default();
        assert_eq!((d.beta_is_anneal_updates, d.beta_is_anneal_s), (3000, 0.0));
    }
}
