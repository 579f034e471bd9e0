//! `hippo-actor`: one actor process of a run, or (`--eval`) an evaluation of a checkpoint.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;

use hippo_actor::actor::{self, ActorSetup};
use hippo_actor::metrics::ActorMetrics;
use hippo_actor::{ActorConfig, eval};
use hippo_proto::config::{self, AlgoConfig, RunConfig};
use hippo_proto::metrics::MetricsServer;
use hippo_proto::transport::{Transport, TransportMetrics, TransportOptions};
use hippo_sim::env::{ColonSpec, EnvConfig};
use hippo_sim::supervisor::SupervisorConfig;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "hippo actor: envs + policy inference + takeovers -> replay server"
)]
struct Cli {
    /// The run's TOML config (sections [run], [algo], [actor], [sim], [supervisor], [transport]).
    #[arg(long)]
    config: Option<PathBuf>,
    /// This actor's id within the run (0..16).
    #[arg(long, default_value_t = 0)]
    actor_id: u32,
    /// Port of /metrics (0: a free one, logged).
    #[arg(long, default_value_t = 0)]
    metrics_port: u16,
    /// Append one JSON line per finished episode here.
    #[arg(long)]
    episode_log: Option<PathBuf>,
    /// Override [run] run_id.
    #[arg(long)]
    run_id: Option<String>,
    /// Override [actor] envs.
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
    /// Colon preset to evaluate on (1, 2, 3).
    #[arg(long, default_value_t = 3)]
    colon: u8,
    /// Evaluation episodes.
    #[arg(long, default_value_t = 3)]
    episodes: u32,
    /// Write the evaluation as JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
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
    let table = match &cli.config {
        Some(p) => config::load_table(p)?,
        None => toml::Table::new(),
    };
    let mut s = Sections {
        run: config::section(&table, "run")?,
        algo: config::section(&table, "algo")?,
        actor: config::section(&table, "actor")?,
        sim: config::section(&table, "sim")?,
        supervisor: config::section(&table, "supervisor")?,
        transport: config::section(&table, "transport")?,
    };
    if let Some(r) = &cli.run_id {
        s.run.run_id = r.clone();
    }
    if let Some(e) = cli.envs {
        s.actor.envs = e;
    }
    s.run.validate()?;
    s.algo.validate()?;
    s.actor.validate()?;
    Ok(s)
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .init();
    let cli = Cli::parse();
    let mut s = load(&cli)?;
    if cli.eval {
        return run_eval(&cli, &mut s);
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
    hippo_learner::model::set_threads(s.actor.torch_threads as usize);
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
    };
    let summary = match actor::run(&setup, &transport, &metrics) {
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
    if !(1..=3).contains(&cli.colon) {
        bail!("--colon must be 1, 2 or 3 (got {})", cli.colon);
    }
    s.sim.colon = ColonSpec::Preset { id: cli.colon };
    let weights = checkpoint_weights(ckpt)?;
    if cli.check {
        s.sim.colon.build()?;
        println!("config ok");
        return Ok(());
    }
    hippo_learner::model::set_threads(s.actor.torch_threads as usize);
    let policy = hippo_learner::model::policy::Policy::from_weights(&weights, tch::Device::Cpu, 0)?;
    let report = eval::evaluate(&policy, &s.sim, cli.episodes, s.actor.seed)?;
    print!(
        "evaluation on colon {} ({} episodes, greedy policy):\n{}",
        cli.colon,
        cli.episodes,
        eval::table(&report)
    );
    if let Some(p) = &cli.report {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// The policy parameters of a learner checkpoint, in the weights-broadcast format.
fn checkpoint_weights(path: &std::path::Path) -> Result<Vec<u8>> {
    let ck = hippo_learner::checkpoint::load(path)?;
    let learner = ck.restore(
        tch::Device::Cpu,
        hippo_learner::adam::AdamConfig::default(),
        hippo_learner::loss::LossConfig::default(),
        1.0,
    )?;
    Ok(hippo_learner::model::weights::encode(learner.net())?)
}
