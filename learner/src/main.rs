//! hippo-learner: the HI-PPO learner process (a thin shell over `hippo_learner::run`).
//!
//! Reads `[run]`, `[algo]`, `[learner]` and `[transport]` from the run file, applies the flags,
//! then loops: request a batch from the replay server -> update -> send priorities -> broadcast
//! weights -> checkpoint. SIGTERM / SIGINT: final checkpoint and exit 0.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;

use hippo_proto::config::RunFileArgs;

#[derive(Debug, Parser)]
#[command(name = "hippo-learner", about = "HI-PPO learner (libtorch)")]
struct Cli {
    /// The run file ([run], [algo], [learner], [transport] are read; HI-PPO's switches are in
    /// [algo], shared with the actors and the replay server).
    #[command(flatten)]
    file: RunFileArgs,
    /// Continue from this checkpoint.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Accept a checkpoint written with other (non-architecture) settings, with a warning.
    #[arg(long)]
    allow_config_change: bool,
    /// Sets run.run_id.
    #[arg(long)]
    run_id: Option<String>,
    /// Sets learner.max_updates (total, including updates before a resume).
    #[arg(long)]
    max_updates: Option<u64>,
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    /// Sets learner.device: auto, cpu or cuda.
    #[arg(long)]
    device: Option<String>,
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Training log (JSON lines).
    #[arg(long)]
    log: Option<PathBuf>,
    /// Prometheus port (0 disables).
    #[arg(long)]
    metrics_port: Option<u16>,
    /// Check the config (and the `--resume` checkpoint against it), then exit; starts nothing.
    #[arg(long)]
    check: bool,
}

fn main() -> Result<()> {
    // First: a SIGTERM from here on is a clean stop, not the default action's death.
    hippo_proto::stop::install().context("installing the stop handling")?;
    hippo_config::init_logging("info");
    let cli = Cli::parse();
    let mut file = cli.file.load()?;
    let path = |p: &Option<PathBuf>| {
        p.as_ref()
            .map(|p| toml::Value::String(p.display().to_string()))
    };
    let int = |v: Option<u64>| v.map(|v| toml::Value::Integer(v as i64));
    for (key, v) in [
        ("run.run_id", cli.run_id.clone().map(toml::Value::String)),
        ("learner.max_updates", int(cli.max_updates)),
        ("learner.threads", int(cli.threads.map(|t| t as u64))),
        ("learner.seed", int(cli.seed)),
        (
            "learner.device",
            cli.device.clone().map(toml::Value::String),
        ),
        ("learner.checkpoint_path", path(&cli.checkpoint)),
        ("learner.log_path", path(&cli.log)),
        ("learner.metrics_port", int(cli.metrics_port.map(u64::from))),
    ] {
        if let Some(v) = v {
            file.set_path(key, v)?;
        }
    }
    file.check()?;
    let resolved = hippo_learner::resolve_config(&file)?;
    if cli.check {
        if let Some(path) = cli.resume.as_deref() {
            hippo_learner::build_learner(&resolved, Some(path), cli.allow_config_change)
                .with_context(|| format!("checkpoint {}", path.display()))?;
        }
        println!("config ok");
        return Ok(());
    }
    let (reason, summary) =
        hippo_learner::run(&resolved, cli.resume.as_deref(), cli.allow_config_change)
            .context("learner failed")?;
    tracing::info!(?reason, ?summary, "exit");
    // The last stdout line: exact counts of this run, for the launcher and the system tests.
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
