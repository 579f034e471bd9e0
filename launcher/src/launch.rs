//! One run from start to summary: check, start, supervise, stop, evaluate.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use thiserror::Error;

use hippo_proto::config::{self, ConfigError, RunConfig};

use crate::config::{LaunchConfig, apply_override};
use crate::plan::{self, ProcSpec, Role, RunDir};
use crate::progress::Snapshot;
use crate::supervise::{Backoff, Managed, SuperviseError, stop_rank};
use crate::{ports, prometheus, scrape, signals};

#[derive(Debug, Error)]
pub enum LaunchError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Supervise(#[from] SuperviseError),
    #[error("run folder {0} already exists; pick another run id")]
    RunExists(String),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{name} refused the configuration (exit {code:?}):\n{output}")]
    CheckFailed {
        name: String,
        code: Option<i32>,
        output: String,
    },
    #[error("the run stopped because {0}")]
    Aborted(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LaunchError + '_ {
    move |source| LaunchError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// What the caller asked for on the command line.
#[derive(Debug, Clone)]
pub struct LaunchRequest {
    pub config_path: PathBuf,
    pub overrides: Vec<String>,
    pub bin_dir: PathBuf,
    pub resume: Option<PathBuf>,
    pub bench: bool,
    pub eval: bool,
}

/// Figures of a finished run.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    pub run_dir: PathBuf,
    pub wall_s: f64,
    pub start: Snapshot,
    pub end: Snapshot,
    /// Seconds between the two snapshots used for rates (the bench's measuring window).
    pub window_s: f64,
    pub actors: u32,
    pub restarts: Vec<(String, u32)>,
    pub shm_leftovers: Vec<String>,
}

/// Loads the config, applies the overrides and checks every section the launcher owns.
pub fn effective_config(
    req: &LaunchRequest,
) -> Result<(toml::Table, LaunchConfig, RunConfig), LaunchError> {
    let mut table = config::load_table(&req.config_path)?;
    for o in &req.overrides {
        apply_override(&mut table, o)?;
    }
    let launch: LaunchConfig = config::section(&table, "launch")?;
    launch.validate()?;
    let run: RunConfig = config::section(&table, "run")?;
    run.validate()?;
    Ok((table, launch, run))
}

/// Runs the binary with `--check` and turns a refusal into an error with its output.
fn check(spec: &ProcSpec) -> Result<(), LaunchError> {
    let out = Command::new(&spec.program)
        .args(plan::check_args(spec))
        .output()
        .map_err(|source| LaunchError::Io {
            path: spec.program.display().to_string(),
            source,
        })?;
    if out.status.success() {
        return Ok(());
    }
    let mut output = String::from_utf8_lossy(&out.stderr).to_string();
    output.push_str(&String::from_utf8_lossy(&out.stdout));
    Err(LaunchError::CheckFailed {
        name: spec.name.clone(),
        code: out.status.code(),
        output,
    })
}

/// Shared-memory files of the run left in `/dev/shm` (proto's check; iceoryx2's one
/// `global_mgmt` file per prefix is not counted).
pub fn shm_leftovers(run_id: &str) -> Vec<String> {
    hippo_proto::transport::leftovers(run_id)
        .into_iter()
        .map(|p| p.display().to_string())
        .collect()
}

fn scrape_all(host: &str, procs: &[Managed]) -> Snapshot {
    let mut snap = Snapshot::default();
    for m in procs {
        let Some(port) = m.spec.metrics_port else {
            continue;
        };
        if !m.running() {
            continue;
        }
        match scrape::fetch(host, port, Duration::from_millis(500)).and_then(|t| scrape::parse(&t))
        {
            Ok(samples) => snap.add(&scrape::totals(&samples)),
            Err(e) => tracing::debug!(name = %m.spec.name, error = %e, "scrape failed"),
        }
    }
    snap
}

/// Starts the run, supervises it until its time is up or a signal arrives, and stops it.
pub fn run(req: &LaunchRequest) -> Result<RunOutcome, LaunchError> {
    let (table, launch, run_cfg) = effective_config(req)?;
    let host = run_cfg.metrics_host.clone();
    let run = RunDir {
        root: Path::new(&launch.runs_dir).join(&run_cfg.run_id),
    };
    if run.root.exists() {
        return Err(LaunchError::RunExists(run.root.display().to_string()));
    }
    std::fs::create_dir_all(run.checkpoints()).map_err(io(&run.root))?;
    let text = toml::to_string_pretty(&table)
        .map_err(|e| LaunchError::Aborted(format!("cannot write the effective config: {e}")))?;
    std::fs::write(
        run.config(),
        format!("# Effective config of run {}\n{text}", run_cfg.run_id),
    )
    .map_err(io(&run.config()))?;

    let actors = launch.actor_count();
    let port_list =
        ports::free_ports(&host, actors as usize + 3).map_err(io(Path::new("ports")))?;
    let mut specs = vec![
        plan::replay(&req.bin_dir, &run, port_list[0]),
        plan::learner(&req.bin_dir, &run, port_list[1], req.resume.as_deref()),
    ];
    for i in 0..actors {
        specs.push(plan::actor(
            &req.bin_dir,
            &run,
            port_list[3 + i as usize],
            i,
        ));
    }
    // Every binary checks the config and the files it names before anything starts; a refusal
    // leaves no run folder behind.
    for spec in specs.iter().take(3) {
        if let Err(e) = check(spec) {
            let _ = std::fs::remove_dir_all(&run.root);
            return Err(e);
        }
    }
    if launch.prometheus {
        match prometheus::find() {
            Some(prog) => {
                let cfg = run.root.join("prometheus.yml");
                prometheus::write_config(&cfg, &host, &specs, 5).map_err(io(&cfg))?;
                specs.push(prometheus::spec(prog, &run.root, &host, port_list[2]));
                println!(
                    "prometheus: http://{host}:{} (scraping every process)",
                    port_list[2]
                );
            }
            None => println!("prometheus: not installed; skipped (deploy/setup.sh installs it)"),
        }
    }

    let mut procs: Vec<Managed> = specs.into_iter().map(Managed::new).collect();
    for m in &mut procs {
        m.start()?;
        if let Some(p) = m.spec.metrics_port {
            println!(
                "{:<10} pid {:>7}  metrics http://{host}:{p}/metrics  log {}",
                m.spec.name,
                m.pid().unwrap_or(0),
                m.spec.log.display()
            );
        }
    }

    let backoff = Backoff {
        initial_s: launch.restart_backoff_initial_s,
        max_s: launch.restart_backoff_max_s,
    };
    let t0 = Instant::now();
    let mut next_progress = t0 + Duration::from_secs_f64(launch.progress_interval_s);
    // The bench measures after a warm-up of a quarter of the run (start-up, first weights).
    let warmup = Duration::from_secs_f64(launch.duration_s * 0.25);
    let mut start_snap: Option<(Instant, Snapshot)> = if req.bench {
        None
    } else {
        Some((t0, Snapshot::default()))
    };
    let mut last = Snapshot::default();
    let mut abort: Option<String> = None;

    while !signals::stop_requested() && abort.is_none() {
        let now = Instant::now();
        if launch.duration_s > 0.0 && now.duration_since(t0).as_secs_f64() >= launch.duration_s {
            break;
        }
        for m in &mut procs {
            if let Some(status) = m.poll_exit() {
                let delay = match m.schedule_restart(backoff, launch.max_restarts) {
                    Ok(d) => d,
                    Err(e) => {
                        abort = Some(e.to_string());
                        break;
                    }
                };
                println!(
                    "{} exited ({status}); restart {} in {:.1}s",
                    m.spec.name,
                    m.restarts,
                    delay.as_secs_f64()
                );
            }
            if m.restart_due(now) {
                if m.spec.role == Role::Learner && run.latest_checkpoint().exists() {
                    // A restarted learner continues from its newest checkpoint.
                    m.spec = plan::learner(
                        &req.bin_dir,
                        &run,
                        m.spec.metrics_port.unwrap_or(0),
                        Some(&run.latest_checkpoint()),
                    );
                }
                m.start()?;
                println!(
                    "{:<10} pid {:>7}  restarted",
                    m.spec.name,
                    m.pid().unwrap_or(0)
                );
            }
        }
        if req.bench && start_snap.is_none() && now.duration_since(t0) >= warmup {
            start_snap = Some((now, scrape_all(&host, &procs)));
        }
        if now >= next_progress {
            let snap = scrape_all(&host, &procs);
            println!("{}", snap.line(now.duration_since(t0).as_secs_f64(), &last));
            last = snap;
            next_progress = now + Duration::from_secs_f64(launch.progress_interval_s);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if let Some(sig) = signals::stop_signal() {
        println!("signal {sig}: stopping the run");
    }
    let end_time = Instant::now();
    let end = scrape_all(&host, &procs);
    let end = if end == Snapshot::default() {
        last
    } else {
        end
    };

    // Orderly stop: learner (checkpoint), actors, replay (snapshot), prometheus.
    procs.sort_by_key(|m| stop_rank(m.spec.role));
    let grace = Duration::from_secs_f64(launch.stop_timeout_s);
    for m in &mut procs {
        if let Some(st) = m.stop(grace) {
            tracing::info!(name = %m.spec.name, status = %st, "stopped");
        }
    }
    let (start_time, start) = start_snap.unwrap_or((t0, Snapshot::default()));
    let outcome = RunOutcome {
        run_dir: run.root.clone(),
        wall_s: end_time.duration_since(t0).as_secs_f64(),
        window_s: end_time.duration_since(start_time).as_secs_f64().max(1e-9),
        start,
        end,
        actors,
        restarts: procs
            .iter()
            .map(|m| (m.spec.name.clone(), m.restarts))
            .collect(),
        shm_leftovers: shm_leftovers(&run_cfg.run_id),
    };
    if let Some(why) = abort {
        return Err(LaunchError::Aborted(why));
    }
    if req.eval && launch.eval_episodes > 0 {
        evaluate(req, &run, &launch)?;
    }
    Ok(outcome)
}

/// Evaluates the newest checkpoint on the test colon; its table goes to stdout.
fn evaluate(req: &LaunchRequest, run: &RunDir, launch: &LaunchConfig) -> Result<(), LaunchError> {
    let ckpt = run.latest_checkpoint();
    if !ckpt.exists() {
        println!("evaluation skipped: no checkpoint at {}", ckpt.display());
        return Ok(());
    }
    println!(
        "evaluating {} on colon {} ({} episodes)",
        ckpt.display(),
        launch.eval_colon,
        launch.eval_episodes
    );
    let prog = req.bin_dir.join("hippo-actor");
    let status = Command::new(&prog)
        .args(plan::eval_args(
            run,
            &ckpt,
            launch.eval_colon,
            launch.eval_episodes,
        ))
        .status()
        .map_err(io(&prog))?;
    if !status.success() {
        return Err(LaunchError::Aborted(format!(
            "evaluation failed ({status})"
        )));
    }
    Ok(())
}
