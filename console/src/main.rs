//! `hippo-console`: serves the live console of a run (see the crate docs).

use anyhow::{Context, Result};
use clap::Parser;

use hippo_console::ConsoleMetrics;
use hippo_proto::config::{ConsoleConfig, RunConfig, RunFileArgs};
use hippo_proto::metrics::MetricsServer;
use hippo_proto::transport::{Transport, TransportMetrics, TransportOptions};

#[derive(Debug, Parser)]
#[command(
    version,
    about = "hippo console: watch a run's envs in a browser and take over"
)]
struct Cli {
    /// The run file (sections [run], [transport], [console] are read).
    #[command(flatten)]
    file: RunFileArgs,
    /// Port of /metrics (0: a free one, logged).
    #[arg(long, default_value_t = 0)]
    metrics_port: u16,
    /// Sets console.port.
    #[arg(long)]
    port: Option<u16>,
    /// Sets run.run_id.
    #[arg(long)]
    run_id: Option<String>,
    /// Check the config, then exit.
    #[arg(long)]
    check: bool,
}

fn main() -> Result<()> {
    hippo_proto::stop::install().context("installing the stop handling")?;
    hippo_config::init_logging("info");
    let cli = Cli::parse();
    let mut file = cli.file.load()?;
    if let Some(r) = &cli.run_id {
        file.set_path("run.run_id", toml::Value::String(r.clone()))?;
    }
    if let Some(p) = cli.port {
        file.set_path("console.port", toml::Value::Integer(p.into()))?;
    }
    file.check()?;
    let run: RunConfig = file.section("run")?;
    let transport_opts: TransportOptions = file.section("transport")?;
    let cfg: ConsoleConfig = file.section("console")?;
    run.validate()?;
    transport_opts.validate()?;
    cfg.validate()?;
    if cli.check {
        println!("config ok");
        return Ok(());
    }
    let registry = prometheus::Registry::new();
    let metrics = ConsoleMetrics::register(&registry)?;
    let tmetrics = TransportMetrics::register(&registry)?;
    let server = MetricsServer::start(registry.clone(), &run.metrics_host, cli.metrics_port)?;
    tracing::info!("metrics on http://{}/metrics", server.local_addr());
    let transport = Transport::new(&run, "console", transport_opts, tmetrics)?;
    let token = cfg.access_token.clone();
    hippo_console::run(cfg, &transport, metrics, |addr| {
        let q = token.map(|t| format!("?token={t}")).unwrap_or_default();
        // The launcher and the tests read this line.
        println!("console: http://{addr}/{q}");
        tracing::info!("console on http://{addr}/");
    })?;
    Ok(())
}
