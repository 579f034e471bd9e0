//! `hippo-actor`: one actor process of a run, (`--eval`) an evaluation of a checkpoint, or
//! (`--evaluator`) the run's evaluator of the policy alone during training.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;

use hippo_actor::{
    ActorConfig, ActorMetrics, ActorSetup, EvalFile, EvalMode, EvaluatorMetrics, EvaluatorSetup,
};
use hippo_proto::config::{AlgoConfig, RunConfig, RunFileArgs};
use hippo_proto::metrics::MetricsServer;
use hippo_proto::transport::{Transport, TransportMetrics, TransportOptions};
use hippo_sim::env::{ColonSpec, EnvConfig};
use hippo_sim::supervisor::SupervisorConfig;

/// `--eval-mode`: one mode, or `both` (deterministic, then sampled).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ModeArg {
    Deterministic,
    Sampled,
    Argmax,
    Both,
}

impl ModeArg {
    fn modes(self) -> Vec<EvalMode> {
        match self {
            ModeArg::Deterministic => vec![EvalMode::Deterministic],
            ModeArg::Sampled => vec![EvalMode::Sampled],
            ModeArg::Argmax => vec![EvalMode::Argmax],
            ModeArg::Both => vec![EvalMode::Deterministic, EvalMode::Sampled],
        }
    }
}

#[derive(Debug, Parser)]
#[command(
    version,
    about = "hippo actor: envs + policy inference + takeovers -> replay server"
)]
struct Cli {
    /// The run file (sections [run], [algo], [actor], [sim], [supervisor], [transport] are read).
    #[command(flatten)]
    file: RunFileArgs,
    /// This actor's id within the run (0..16).
    #[arg(long, default_value_t = 0)]
    actor_id: u32,
    /// Port of /metrics (0: a free one, logged).
    #[arg(long, default_value_t = 0)]
    metrics_port: u16,
    /// Append one JSON line per finished episode here.
    #[arg(long)]
    episode_log: Option<PathBuf>,
    /// Save a person's takeovers here (a demonstration file, `actor.record_demos`).
    #[arg(long)]
    demo_out: Option<PathBuf>,
    /// Sets run.run_id.
    #[arg(long)]
    run_id: Option<String>,
    /// Sets actor.envs.
    #[arg(long)]
    envs: Option<u32>,
    /// Stop after this many steps per env (tests).
    #[arg(long)]
    max_steps: Option<u64>,
    /// Check the config (and build the colon it names), then exit.
    #[arg(long)]
    check: bool,
    /// Evaluate a checkpoint instead of acting for a run.
    #[arg(long)]
    eval: bool,
    /// Learner checkpoint to evaluate.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Colon to evaluate on: 1, 2, 3 (presets) or a bundled real colon (`hippo-sim colons`).
    #[arg(long, default_value = "3")]
    colon: String,
    /// Evaluation episodes (--eval: per mode; --evaluator: per colon and round).
    #[arg(long, default_value_t = 3)]
    episodes: u32,
    /// How --eval turns the policy into actions: deterministic (tanh(mean), bend by error
    /// diffusion), sampled (the stochastic training policy, seeded), argmax (most likely bend),
    /// both (deterministic, then sampled; both reports in the one --report file).
    #[arg(long, value_enum, default_value_t = ModeArg::Deterministic)]
    eval_mode: ModeArg,
    /// Write the evaluation as JSON here ({"checkpoint", "colon", "reports": [one per mode]}).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Run as the run's evaluator: every --eval-interval-s, deterministic episodes of the newest
    /// weights with no supervisor on colons 1 and 3; sends no chunks.
    #[arg(long)]
    evaluator: bool,
    /// Seconds between the evaluator's rounds on the run's clock (0: no rounds).
    #[arg(long, default_value_t = 180.0)]
    eval_interval_s: f64,
    /// The evaluator appends one JSON line per episode here.
    #[arg(long)]
    eval_log: Option<PathBuf>,
    /// When the run started, Unix time in seconds (the launcher's clock: intervention schedule,
    /// evaluator rounds). Default: this process's start.
    #[arg(long)]
    run_started_unix_s: Option<f64>,
    /// The run's planned duration, s (the intervention schedule's horizon). Default: none.
    #[arg(long)]
    run_duration_s: Option<f64>,
    /// Training actors in the run (the run-wide intervention budget is split over their envs).
    /// Default: 1.
    #[arg(long)]
    run_actors: Option<u32>,
}

struct Sections {
    run: RunConfig,
    algo: AlgoConfig,
    actor: ActorConfig,
    sim: EnvConfig,
    supervisor: SupervisorConfig,
    transport: TransportOptions,
}

fn load(cli: &Cli) -> Result<Sections> {
    let mut file = cli.file.load()?;
    if let Some(r) = &cli.run_id {
        file.set_path("run.run_id", toml::Value::String(r.clone()))?;
    }
    if let Some(e) = cli.envs {
        file.set_path("actor.envs", toml::Value::Integer(e.into()))?;
    }
    file.check()?;
    let s = Sections {
        run: file.section("run")?,
        algo: file.section("algo")?,
        actor: file.section("actor")?,
        sim: file.section("sim")?,
        supervisor: file.section("supervisor")?,
        transport: file.section("transport")?,
    };
    s.run.validate()?;
    s.algo.validate()?;
    s.actor.validate()?;
    s.sim.validate()?;
    hippo_actor::check_reward_bound(&s.sim.reward)?;
    s.supervisor.validate()?;
    s.transport.validate()?;
    Ok(s)
}

fn main() -> Result<()> {
    // First: a SIGTERM from here on is a clean stop, not the default action's death.
    hippo_proto::stop::install().context("installing the stop handling")?;
    hippo_config::init_logging("info");
    let cli = Cli::parse();
    let mut s = load(&cli)?;
    for (flag, v) in [
        ("--run-started-unix-s", cli.run_started_unix_s),
        ("--run-duration-s", cli.run_duration_s),
    ] {
        if let Some(x) = v
            && !(x.is_finite() && x >= 0.0)
        {
            bail!("{flag} must be a finite number >= 0 (got {x})");
        }
    }
    if cli.eval {
        return run_eval(&cli, &mut s);
    }
    if cli.evaluator {
        return run_evaluator(&cli, s);
    }
    if cli.actor_id as usize >= hippo_proto::transport::spec::MAX_ACTORS {
        bail!(
            "--actor-id {} is out of range 0..{}",
            cli.actor_id,
            hippo_proto::transport::spec::MAX_ACTORS
        );
    }
    if cli.check {
        // Building the colon checks mesh files and geometry without starting anything.
        s.sim
            .colon
            .build()
            .with_context(|| format!("colon {:?}", s.sim.colon))?;
        println!("config ok");
        return Ok(());
    }
    hippo_model::set_threads(s.actor.torch_threads as usize);
    rayon::ThreadPoolBuilder::new()
        .num_threads(s.actor.sim_threads as usize)
        .build_global()
        .context("rayon pool")?;
    let registry = prometheus::Registry::new();
    let metrics = ActorMetrics::register(&registry)?;
    let tmetrics = TransportMetrics::register(&registry)?;
    let server = MetricsServer::start(registry.clone(), &s.run.metrics_host, cli.metrics_port)?;
    tracing::info!("metrics on http://{}/metrics", server.local_addr());
    let transport = Transport::new(
        &s.run,
        &format!("actor{}", cli.actor_id),
        s.transport.clone(),
        tmetrics,
    )?;
    let setup = ActorSetup {
        actor_id: cli.actor_id,
        run: s.run,
        algo: s.algo,
        actor: s.actor,
        env: s.sim,
        supervisor: s.supervisor,
        transport: s.transport,
        episode_log: cli.episode_log.clone(),
        max_steps_per_env: cli.max_steps,
        demo_out: cli.demo_out.clone(),
        run_started_unix_s: cli.run_started_unix_s,
        run_duration_s: cli.run_duration_s,
        run_actors: cli.run_actors,
    };
    let summary = match hippo_actor::run_actor(&setup, &transport, &metrics) {
        Ok(s) => s,
        // Stopped before the first weights came: a clean stop, nothing to report.
        Err(hippo_actor::ActorError::Transport(
            hippo_proto::transport::TransportError::TerminationRequested,
        )) => {
            tracing::info!("stopped before acting");
            return Ok(());
        }
        Err(e) => return Err(e.into()),
    };
    println!(
        "{}",
        serde_json::json!({
            "actor_id": setup.actor_id,
            "incarnation": summary.incarnation,
            "env_steps": summary.env_steps,
            "episodes": summary.episodes,
            "chunks_made": summary.chunks_made,
            "chunks_sent": summary.chunks_sent,
            "chunks_unsent": summary.chunks_unsent,
            "last_version": summary.last_version,
        })
    );
    Ok(())
}

fn run_eval(cli: &Cli, s: &mut Sections) -> Result<()> {
    let ckpt = cli
        .checkpoint
        .as_ref()
        .context("--eval needs --checkpoint PATH")?;
    let insufflation = s.sim.colon.insufflation().cloned().unwrap_or_default();
    s.sim.colon = ColonSpec::from_name_with(&cli.colon, &insufflation)
        .with_context(|| format!("--colon {}", cli.colon))?;
    let weights = hippo_model::checkpoint_policy_weights(ckpt)?;
    if cli.check {
        s.sim.colon.build()?;
        println!("config ok");
        return Ok(());
    }
    hippo_model::set_threads(s.actor.torch_threads as usize);
    // The sampled mode's RNG is seeded from the run's seed: the same checkpoint and config give
    // the same report.
    let rng_seed = hippo_actor::episode_seed(s.actor.seed, u32::MAX, u32::MAX, 0);
    let mut policy = hippo_model::Policy::from_weights(&weights, tch::Device::Cpu, rng_seed)?;
    policy.set_precision(s.actor.inference_precision());
    let mut reports = Vec::new();
    for mode in cli.eval_mode.modes() {
        let report = hippo_actor::evaluate(&mut policy, &s.sim, cli.episodes, s.actor.seed, mode)?;
        print!(
            "evaluation on colon {} ({} episodes, {mode} policy alone):\n{}",
            cli.colon,
            cli.episodes,
            hippo_actor::eval_table(&report)
        );
        reports.push(report);
    }
    if let Some(p) = &cli.report {
        let file = EvalFile {
            checkpoint: ckpt.display().to_string(),
            colon: cli.colon.clone(),
            reports,
        };
        std::fs::write(p, serde_json::to_string_pretty(&file)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

fn run_evaluator(cli: &Cli, s: Sections) -> Result<()> {
    if !(cli.eval_interval_s.is_finite() && cli.eval_interval_s >= 0.0) {
        bail!(
            "--eval-interval-s must be a finite number >= 0 (got {})",
            cli.eval_interval_s
        );
    }
    if cli.check {
        for name in hippo_actor::DURING_COLONS {
            ColonSpec::from_name(name)?
                .build()
                .with_context(|| format!("colon {name}"))?;
        }
        println!("config ok");
        return Ok(());
    }
    // One thread each: the evaluator shares the machine with the training it measures (the
    // launcher also starts it niced).
    hippo_model::set_threads(1);
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global()
        .context("rayon pool")?;
    let registry = prometheus::Registry::new();
    let metrics = EvaluatorMetrics::register(&registry)?;
    let tmetrics = TransportMetrics::register(&registry)?;
    let server = MetricsServer::start(registry.clone(), &s.run.metrics_host, cli.metrics_port)?;
    tracing::info!("metrics on http://{}/metrics", server.local_addr());
    let transport = Transport::new(&s.run, "evaluator", s.transport.clone(), tmetrics)?;
    let setup = EvaluatorSetup {
        run: s.run,
        env: s.sim,
        interval_s: cli.eval_interval_s,
        episodes: cli.episodes,
        colons: hippo_actor::DURING_COLONS.map(String::from).to_vec(),
        seed: s.actor.seed,
        first_weights_timeout_s: s.actor.first_weights_timeout_s,
        log: cli.eval_log.clone(),
        run_started_unix_s: cli.run_started_unix_s,
        precision: s.actor.inference_precision(),
    };
    let summary = hippo_actor::run_evaluator(&setup, &transport, &metrics)?;
    println!(
        "{}",
        serde_json::json!({
            "evaluator_rounds": summary.rounds,
            "episodes": summary.episodes,
            "last_version": summary.last_version,
        })
    );
    Ok(())
}
