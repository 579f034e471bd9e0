//! hippo-learner: the HI-PPO learner process (a thin shell over `hippo_learner::run`).
//!
//! Reads `[run]`, `[algo]`, `[learner]` and `[transport]` from `--config`, applies the flags,
//! then loops: request a batch from the replay server -> update -> send priorities -> broadcast
//! weights -> checkpoint. SIGTERM / SIGINT: final checkpoint and exit 0.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;

use hippo_learner::Overrides;
use hippo_model::DevicePref;

/// A pair of `--x` / `--no-x` flags resolves to Some(true) / Some(false) / None.
fn pair(on: bool, off: bool) -> Option<bool> {
    match (on, off) {
        (true, _) => Some(true),
        (_, true) => Some(false),
        _ => None,
    }
}

#[derive(Debug, Parser)]
#[command(name = "hippo-learner", about = "HI-PPO learner (libtorch)")]
struct Cli {
    /// Run config (TOML with [run], [algo], [learner], [transport]); defaults when absent.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Continue from this checkpoint.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Accept a checkpoint written with other (non-architecture) settings, with a warning.
    #[arg(long)]
    allow_config_change: bool,
    /// Every HI-PPO component off (EEM, RPA, BCS, PER, KL); individual flags apply after.
    #[arg(long)]
    plain_ppo: bool,
    #[arg(long, overrides_with = "no_eem")]
    eem: bool,
    #[arg(long, overrides_with = "eem")]
    no_eem: bool,
    #[arg(long, overrides_with = "no_rpa")]
    rpa: bool,
    #[arg(long, overrides_with = "rpa")]
    no_rpa: bool,
    #[arg(long, overrides_with = "no_bcs")]
    bcs: bool,
    #[arg(long, overrides_with = "bcs")]
    no_bcs: bool,
    #[arg(long, overrides_with = "no_per")]
    per: bool,
    #[arg(long, overrides_with = "per")]
    no_per: bool,
    #[arg(long, overrides_with = "no_kl")]
    kl: bool,
    #[arg(long, overrides_with = "kl")]
    no_kl: bool,
    /// Overrides run.run_id.
    #[arg(long)]
    run_id: Option<String>,
    /// Overrides learner.max_updates (total, including updates before a resume).
    #[arg(long)]
    max_updates: Option<u64>,
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    /// auto, cpu or cuda.
    #[arg(long, value_parser = parse_device)]
    device: Option<DevicePref>,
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

fn parse_device(s: &str) -> Result<DevicePref, String> {
    match s {
        "auto" => Ok(DevicePref::Auto),
        "cpu" => Ok(DevicePref::Cpu),
        "cuda" => Ok(DevicePref::Cuda),
        _ => Err(format!("unknown device {s:?} (auto, cpu, cuda)")),
    }
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let table = match &cli.config {
        Some(p) => hippo_proto::config::load_table(p)?,
        None => toml::Table::new(),
    };
    let o = Overrides {
        eem: pair(cli.eem, cli.no_eem),
        rpa: pair(cli.rpa, cli.no_rpa),
        bcs: pair(cli.bcs, cli.no_bcs),
        per: pair(cli.per, cli.no_per),
        kl: pair(cli.kl, cli.no_kl),
        plain_ppo: cli.plain_ppo,
        run_id: cli.run_id,
        max_updates: cli.max_updates,
        threads: cli.threads,
        seed: cli.seed,
        device: cli.device,
        checkpoint_path: cli.checkpoint,
        log_path: cli.log,
        metrics_port: cli.metrics_port,
    };
    let resolved = hippo_learner::resolve_config(&table, &o)?;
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
