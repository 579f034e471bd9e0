//! hippo-replay: the replay server process (a thin shell over `hippo_replay`).
//!
//! Prints one JSON summary (exact counts, actor streams) as its last stdout line at shutdown,
//! also when writing the snapshot fails: the error is logged, the summary printed, and the exit
//! status is non-zero.

use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Parser;
use hippo_proto::metrics::MetricsServer;
use hippo_proto::transport::{Transport, TransportMetrics};
use hippo_replay::CliArgs as Args;
use hippo_replay::ReplayServer;
use hippo_replay::Service;

fn main() -> Result<()> {
    // First: a SIGTERM from here on is a clean stop, not the default action's death.
    hippo_proto::stop::install().context("installing the stop handling")?;
    hippo_config::init_logging("info");
    let args = Args::parse();
    let cfg = args.resolve()?;
    let snapshot = cfg.replay.snapshot_path.clone();
    if args.check {
        ReplayServer::check(&cfg.replay, &cfg.algo)?;
        if let Some(path) = snapshot.as_deref().filter(|p| p.exists()) {
            // A snapshot that would not load must fail the check, not the start. Loaded, not
            // consumed: the check only reads, the start that follows loads it.
            let probe = ReplayServer::with_store(cfg.replay.clone(), cfg.algo.clone())?;
            probe
                .load_snapshot(path)
                .with_context(|| format!("snapshot {}", path.display()))?;
        }
        println!("config ok");
        return Ok(());
    }
    let server = Arc::new(ReplayServer::new(cfg.replay.clone(), cfg.algo.clone())?);
    if let Some(path) = snapshot.as_deref() {
        let incarnation = hippo_replay::next_incarnation(path)?;
        server.set_incarnation(incarnation);
        restore(&server, path, cfg.replay.checkpoints().is_some())?;
        tracing::info!(incarnation, "replay incarnation");
    }
    let registry = server.metrics().registry.clone();
    let transport = Transport::new(
        &cfg.run,
        "replay",
        cfg.transport.clone(),
        TransportMetrics::register(&registry)?,
    )?;
    let _metrics = match cfg.replay.metrics_port {
        0 => None,
        port => Some(MetricsServer::start(registry, &cfg.run.metrics_host, port)?),
    };
    let service = Service::start(server.clone(), transport)?;
    tracing::info!(run_id = %cfg.run.run_id, "replay server running");
    let result = service.run_until_stopped();
    tracing::info!("shutting down");
    let written = match cfg.replay.snapshot_to_write(result.is_err()) {
        Some(path) => server
            .write_snapshot(path)
            .map(|bytes| {
                tracing::info!(
                    "snapshot of {} transitions ({bytes} bytes) written to {}",
                    server.len(),
                    path.display()
                )
            })
            .with_context(|| format!("writing snapshot {}", path.display())),
        // A requested stop: no later start will read the periodic checkpoint.
        None => match cfg.replay.checkpoints() {
            Some((path, _)) if result.is_ok() => remove_stale(path),
            _ => Ok(()),
        },
    };
    if let Err(e) = &written {
        tracing::error!("{e:#}");
    }
    // The summary's counts stand whatever happened to the snapshot.
    println!("{}", serde_json::to_string(&server.summary())?);
    result?;
    written
}

/// Loads the snapshot at `path` when there is one. With periodic checkpoints it stays in place
/// (the newest checkpoint until the next replaces it, so a second crash before that reloads it);
/// without them it is consumed, so no later start reloads the same, by then stale, contents.
fn restore(server: &ReplayServer, path: &std::path::Path, checkpoints: bool) -> Result<()> {
    let context = || format!("loading snapshot {}", path.display());
    if !checkpoints {
        if let Some(r) = server.restore_snapshot(path).with_context(context)? {
            tracing::info!(
                "loaded {} transitions from {} (now {})",
                r.transitions,
                path.display(),
                r.moved_to.display()
            );
        }
        return Ok(());
    }
    if path.try_exists().with_context(context)? {
        let n = server.load_snapshot(path).with_context(context)?;
        tracing::info!("loaded {n} transitions from checkpoint {}", path.display());
    }
    Ok(())
}

/// Removes the checkpoint at a requested stop (nothing reads it after the run).
fn remove_stale(path: &std::path::Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Ok(()) => {
            tracing::info!("removed checkpoint {}", path.display());
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("removing checkpoint {}", path.display())),
    }
}
