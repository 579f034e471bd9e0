//! A Prometheus server for the run, when Debian's `prometheus` is installed.

use std::path::{Path, PathBuf};

use crate::plan::{ProcSpec, Role};

/// Writes the run's scrape config: one job per process, labelled with its name.
pub fn write_config(
    path: &Path,
    host: &str,
    procs: &[ProcSpec],
    scrape_interval_s: u32,
) -> std::io::Result<()> {
    let mut y = format!(
        "# Written by hippo-launch for this run.\nglobal:\n  scrape_interval: {scrape_interval_s}s\n  evaluation_interval: {scrape_interval_s}s\nscrape_configs:\n"
    );
    for p in procs {
        if let Some(port) = p.metrics_port {
            y.push_str(&format!(
                "  - job_name: \"{name}\"\n    static_configs:\n      - targets: [\"{host}:{port}\"]\n        labels:\n          process: \"{name}\"\n",
                name = p.name
            ));
        }
    }
    std::fs::write(path, y)
}

/// The `prometheus` program on PATH, if any.
pub fn find() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join("prometheus"))
        .find(|p| p.is_file())
}

/// The Prometheus process spec: its own data folder in the run, its web port on `host`.
pub fn spec(program: PathBuf, run_root: &Path, host: &str, port: u16) -> ProcSpec {
    let cfg = run_root.join("prometheus.yml");
    ProcSpec {
        name: "prometheus".into(),
        role: Role::Prometheus,
        program,
        args: vec![
            format!("--config.file={}", cfg.display()),
            format!(
                "--storage.tsdb.path={}",
                run_root.join("prometheus-data").display()
            ),
            format!("--web.listen-address={host}:{port}"),
        ],
        log: run_root.join("prometheus.log"),
        metrics_port: None,
        nice: 0,
    }
}
