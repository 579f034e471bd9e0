//! One run from start to summary: check, start, supervise, stop, evaluate.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use thiserror::Error;

use hippo_proto::config::{ConfigError, ConsoleConfig, RunConfig, RunFile};
use hippo_proto::transport::SweepReport;

use crate::bench::{self, BenchError, LearningInputs, SeriesPoint};
use crate::config::LaunchConfig;
use crate::plan::{self, ProcSpec, Role, RunClock, RunDir};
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
    #[error(
        "run id {run_id} is in use: {nodes} live process(es) of another launch hold its shared \
         memory; pick another run id"
    )]
    RunIdInUse { run_id: String, nodes: usize },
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
    #[error("learning bench: {0}")]
    Bench(#[from] BenchError),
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
    /// The run files, layered in order (later ones win key by key).
    pub config_paths: Vec<PathBuf>,
    /// `section.key=value` overrides, applied after the files.
    pub overrides: Vec<String>,
    pub bin_dir: PathBuf,
    pub resume: Option<PathBuf>,
    pub bench: bool,
    pub eval: bool,
    /// After the run, evaluate the final checkpoint with the policy alone on colons 1 and 3,
    /// deterministic and sampled, and assemble the learning bench's JSON.
    pub learning_bench: bool,
    /// Episodes per colon and mode of the learning bench's evaluation.
    pub bench_episodes: u32,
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
    /// Of those restarts, the ones after a stall (heartbeat still past the liveness timeout).
    pub stalls: Vec<(String, u32)>,
    /// What the start-up sweep freed (`None`: it failed, see the log).
    pub sweep: Option<SweepReport>,
    pub shm_leftovers: Vec<String>,
    /// Counters at every progress scrape (from a zero point at the start to the end).
    pub series: Vec<SeriesPoint>,
    /// The learning bench's JSON, when asked for.
    pub learning_bench: Option<serde_json::Value>,
}

/// Loads the config, applies the overrides and checks every section the launcher owns.
pub fn effective_config(
    req: &LaunchRequest,
) -> Result<(toml::Table, LaunchConfig, RunConfig), LaunchError> {
    let file = RunFile::load(&req.config_paths, &req.overrides)?;
    let launch: LaunchConfig = file.section("launch")?;
    launch.validate()?;
    let run: RunConfig = file.section("run")?;
    run.validate()?;
    let mut table = file.table().clone();
    anneal_over_the_run(&mut table, &launch);
    Ok((table, launch, run))
}

/// An append-only JSON-lines file that never stops the run: a failed write is logged once and
/// the file is given up (the progress line on stdout has the same figures).
struct JsonLines {
    file: Option<std::io::BufWriter<std::fs::File>>,
}

impl JsonLines {
    fn create(path: &Path) -> JsonLines {
        let file = match std::fs::File::create(path) {
            Ok(f) => Some(std::io::BufWriter::new(f)),
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "cannot write the progress log");
                None
            }
        };
        JsonLines { file }
    }

    fn write(&mut self, v: &serde_json::Value) {
        use std::io::Write;
        let Some(f) = self.file.as_mut() else {
            return;
        };
        if let Err(e) = writeln!(f, "{v}").and_then(|_| f.flush()) {
            tracing::warn!(error = %e, "progress log write failed; giving it up");
            self.file = None;
        }
    }
}

/// Prioritized replay's importance exponent beta_IS should reach 1 at the end of the run, which
/// only the launcher knows: when `learner.beta_is_anneal_s` is 0 ("no duration given") and the
/// run has a planned duration, the learner anneals over that duration.
fn anneal_over_the_run(table: &mut toml::Table, launch: &LaunchConfig) {
    if launch.duration_s <= 0.0 {
        return;
    }
    let learner = table
        .entry("learner")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let Some(learner) = learner.as_table_mut() else {
        return;
    };
    let set = learner
        .get("beta_is_anneal_s")
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .unwrap_or(0.0);
    if set == 0.0 {
        learner.insert(
            "beta_is_anneal_s".into(),
            toml::Value::Float(launch.duration_s),
        );
    }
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

/// Frees what runs without a live process left on the machine (proto's [`hippo_proto::transport::sweep`]:
/// iceoryx2's dead-node cleanup, then the files of prefixes no live node uses), and says what.
/// A failure is logged, not fatal: the run itself does not need it.
pub fn sweep() -> Option<SweepReport> {
    match hippo_proto::transport::sweep() {
        Ok(r) => {
            tracing::info!(
                dead_nodes = r.dead_nodes,
                files = r.files,
                bytes = r.bytes,
                runs_freed = r.runs_freed.len(),
                runs_live = r.runs_live.len(),
                "swept shared memory of dead runs"
            );
            println!("sweep: {r}");
            Some(r)
        }
        Err(e) => {
            tracing::warn!(error = %e, "the shared-memory sweep failed");
            println!("sweep: failed ({e})");
            None
        }
    }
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
        match scrape::fetch(host, port, Duration::from_millis(500)) {
            Ok(text) => snap.add_samples(&scrape::parse(&text)),
            Err(e) => tracing::debug!(name = %m.spec.name, error = %e, "scrape failed"),
        }
    }
    snap
}

/// Starts the run, supervises it until its time is up or a signal arrives, and stops it. The
/// steps, in order: the run folder, the plan, every binary's `--check`, Prometheus, start,
/// supervise, stop, the outcome, then the evaluation or the learning bench.
pub fn run(req: &LaunchRequest) -> Result<RunOutcome, LaunchError> {
    let (table, launch, run_cfg) = effective_config(req)?;
    let host = run_cfg.metrics_host.clone();
    let swept = sweep();
    let run = create_run_dir(&table, &launch, &run_cfg)?;
    let actors = launch.actor_count();
    let (mut specs, prometheus_port) = plan_processes(req, &launch, &run, &host, actors)?;
    check_before_start(&specs, &run)?;
    if launch.prometheus {
        add_prometheus(&run, &host, &mut specs, prometheus_port)?;
    }
    let liveness = launch.liveness_timeout_s.map(Duration::from_secs_f64);
    let mut procs = start_all(specs, &host, liveness)?;
    print_console_url(req, &procs)?;
    let watched = supervise(req, &launch, &run, &host, &mut procs)?;
    stop_all(&mut procs, Duration::from_secs_f64(launch.stop_timeout_s));

    let (start_time, start) = watched.start.unwrap_or((watched.t0, Snapshot::default()));
    let mut outcome = RunOutcome {
        run_dir: run.root.clone(),
        wall_s: watched.end_time.duration_since(watched.t0).as_secs_f64(),
        window_s: watched
            .end_time
            .duration_since(start_time)
            .as_secs_f64()
            .max(1e-9),
        start,
        end: watched.end,
        actors,
        restarts: procs
            .iter()
            .map(|m| (m.spec.name.clone(), m.restarts))
            .collect(),
        stalls: procs
            .iter()
            .map(|m| (m.spec.name.clone(), m.stalls))
            .collect(),
        sweep: swept,
        shm_leftovers: shm_leftovers(&run_cfg.run_id),
        series: watched.series,
        learning_bench: None,
    };
    if let Some(why) = watched.abort {
        return Err(LaunchError::Aborted(why));
    }
    if req.learning_bench {
        let v = learning_bench(req, &run, &outcome)?;
        let path = run.learning_bench();
        std::fs::write(&path, format!("{v:#}\n")).map_err(io(&path))?;
        outcome.learning_bench = Some(v);
    } else if req.eval && launch.eval_episodes > 0 {
        evaluate(req, &run, &launch)?;
    }
    Ok(outcome)
}

/// The run folder with the effective config in it; refused when the folder exists or another
/// launch holds the run id.
fn create_run_dir(
    table: &toml::Table,
    launch: &LaunchConfig,
    run_cfg: &RunConfig,
) -> Result<RunDir, LaunchError> {
    let run = RunDir {
        root: Path::new(&launch.runs_dir).join(&run_cfg.run_id),
    };
    if run.root.exists() {
        return Err(LaunchError::RunExists(run.root.display().to_string()));
    }
    // Another launch on this id (in another runs folder) would share one shared-memory
    // namespace with this one: chunks and weights would cross.
    match hippo_proto::transport::live_nodes(&run_cfg.run_id) {
        Ok(0) => {}
        Ok(nodes) => {
            return Err(LaunchError::RunIdInUse {
                run_id: run_cfg.run_id.clone(),
                nodes,
            });
        }
        Err(e) => tracing::warn!(error = %e, "could not list the run id's live processes"),
    }
    std::fs::create_dir_all(run.checkpoints()).map_err(io(&run.root))?;
    let text = toml::to_string_pretty(table)
        .map_err(|e| LaunchError::Aborted(format!("cannot write the effective config: {e}")))?;
    std::fs::write(
        run.config(),
        format!("# Effective config of run {}\n{text}", run_cfg.run_id),
    )
    .map_err(io(&run.config()))?;
    Ok(run)
}

/// Every process of the run with its port, and the port kept for Prometheus.
fn plan_processes(
    req: &LaunchRequest,
    launch: &LaunchConfig,
    run: &RunDir,
    host: &str,
    actors: u32,
) -> Result<(Vec<ProcSpec>, u16), LaunchError> {
    // Ports: replay, learner, prometheus, the actors, the evaluator, the console's metrics and
    // page.
    let port_list = ports::free_ports(host, actors as usize + 6).map_err(io(Path::new("ports")))?;
    let clock = RunClock {
        started_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0),
        duration_s: launch.duration_s,
        actors,
    };
    let mut specs = vec![
        plan::replay(&req.bin_dir, run, port_list[0]),
        plan::learner(&req.bin_dir, run, port_list[1], req.resume.as_deref()),
    ];
    for i in 0..actors {
        specs.push(plan::actor(
            &req.bin_dir,
            run,
            port_list[3 + i as usize],
            i,
            &clock,
        ));
    }
    if launch.evaluator_enabled() {
        specs.push(plan::evaluator(
            &req.bin_dir,
            run,
            port_list[3 + actors as usize],
            &clock,
            launch.eval_interval_s,
            launch.eval_episodes_during,
        ));
    }
    if launch.console {
        let at = 4 + actors as usize;
        specs.push(plan::console(
            &req.bin_dir,
            run,
            port_list[at],
            port_list[at + 1],
        ));
    }
    Ok((specs, port_list[2]))
}

/// Every binary checks the config and the files it names before anything starts; a refusal
/// leaves no run folder behind. One actor stands for all of them.
fn check_before_start(specs: &[ProcSpec], run: &RunDir) -> Result<(), LaunchError> {
    let to_check = specs
        .iter()
        .enumerate()
        .filter(|(k, s)| *k < 3 || matches!(s.role, Role::Evaluator | Role::Console))
        .map(|(_, s)| s);
    for spec in to_check {
        if let Err(e) = check(spec) {
            let _ = std::fs::remove_dir_all(&run.root);
            return Err(e);
        }
    }
    Ok(())
}

/// A Prometheus server scraping every process, where one is installed.
fn add_prometheus(
    run: &RunDir,
    host: &str,
    specs: &mut Vec<ProcSpec>,
    port: u16,
) -> Result<(), LaunchError> {
    match prometheus::find() {
        Some(prog) => {
            let cfg = run.root.join("prometheus.yml");
            prometheus::write_config(&cfg, host, specs, 5).map_err(io(&cfg))?;
            specs.push(prometheus::spec(prog, &run.root, host, port));
            println!("prometheus: http://{host}:{port} (scraping every process)");
        }
        None => println!("prometheus: not installed; skipped (deploy/setup.sh installs it)"),
    }
    Ok(())
}

/// The console's address, as a person opens it (with the token when one is set).
fn print_console_url(req: &LaunchRequest, procs: &[Managed]) -> Result<(), LaunchError> {
    let Some(m) = procs.iter().find(|m| m.spec.role == Role::Console) else {
        return Ok(());
    };
    let file = RunFile::load(&req.config_paths, &req.overrides)?;
    let cfg: ConsoleConfig = file.section("console")?;
    let port = m
        .spec
        .args
        .iter()
        .position(|a| a == "--port")
        .and_then(|i| m.spec.args.get(i + 1))
        .cloned()
        .unwrap_or_default();
    let token = cfg
        .access_token
        .map(|t| format!("?token={t}"))
        .unwrap_or_default();
    println!(
        "console: http://{}:{port}/{token} (watch any env, take over with the arrow keys)",
        cfg.bind
    );
    Ok(())
}

/// Starts every process and prints its pid, metrics address and log.
fn start_all(
    specs: Vec<ProcSpec>,
    host: &str,
    liveness: Option<Duration>,
) -> Result<Vec<Managed>, LaunchError> {
    let mut procs: Vec<Managed> = specs
        .into_iter()
        .map(|s| Managed::new(s).with_liveness(liveness))
        .collect();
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
    Ok(procs)
}

/// What supervising the run saw, from the start to the stop.
struct Watched {
    t0: Instant,
    end_time: Instant,
    /// The bench's first snapshot (after its warm-up), or the zero point at the start.
    start: Option<(Instant, Snapshot)>,
    end: Snapshot,
    series: Vec<SeriesPoint>,
    /// Why the run must stop with an error (a process that crashed too often).
    abort: Option<String>,
}

/// What tending one process decided for the run.
enum Tended {
    Goes,
    /// The learner exited cleanly (`learner.max_updates`): the run ends as if its time were up.
    Finished,
    Abort(String),
}

/// Supervises until the run's time is up, a signal arrives, the learner finishes or a process
/// gives up; prints a progress line every `launch.progress_interval_s`.
fn supervise(
    req: &LaunchRequest,
    launch: &LaunchConfig,
    run: &RunDir,
    host: &str,
    procs: &mut [Managed],
) -> Result<Watched, LaunchError> {
    let t0 = Instant::now();
    let mut next_progress = t0 + Duration::from_secs_f64(launch.progress_interval_s);
    // The bench measures after a warm-up of a quarter of the run (start-up, first weights).
    let warmup = Duration::from_secs_f64(launch.duration_s * 0.25);
    let mut start = if req.bench {
        None
    } else {
        Some((t0, Snapshot::default()))
    };
    let mut last = Snapshot::default();
    let mut series = vec![SeriesPoint::default()];
    let mut progress_log = JsonLines::create(&run.progress_log());
    let mut abort: Option<String> = None;
    let mut finished = false;
    // Heartbeats are read a few times per timeout, so a stall is caught within 1.25 timeouts.
    let liveness_every = launch
        .liveness_timeout_s
        .map(|t| Duration::from_secs_f64((t / 4.0).clamp(0.5, 5.0)));
    let mut next_liveness = t0;
    while !signals::stop_requested() && abort.is_none() && !finished {
        let now = Instant::now();
        if launch.duration_s > 0.0 && now.duration_since(t0).as_secs_f64() >= launch.duration_s {
            break;
        }
        for m in procs.iter_mut() {
            match tend(m, now, req, launch, run)? {
                Tended::Goes => {}
                Tended::Finished => {
                    finished = true;
                    break;
                }
                Tended::Abort(why) => {
                    abort = Some(why);
                    break;
                }
            }
        }
        if let Some(every) = liveness_every
            && now >= next_liveness
        {
            watch_heartbeats(host, procs, now);
            next_liveness = now + every;
        }
        if req.bench && start.is_none() && now.duration_since(t0) >= warmup {
            start = Some((now, scrape_all(host, procs)));
        }
        if now >= next_progress {
            let snap = scrape_all(host, procs);
            let t = now.duration_since(t0).as_secs_f64();
            println!("{}", snap.line(t, &last));
            progress_log.write(&snap.json(t, &last));
            series.push(SeriesPoint::of(t, &snap));
            last = snap;
            next_progress = now + Duration::from_secs_f64(launch.progress_interval_s);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if let Some(sig) = signals::stop_signal() {
        println!("signal {sig}: stopping the run");
    }
    let end_time = Instant::now();
    let end = scrape_all(host, procs);
    let end = if end == Snapshot::default() {
        last
    } else {
        end
    };
    series.push(SeriesPoint::of(
        end_time.duration_since(t0).as_secs_f64(),
        &end,
    ));
    Ok(Watched {
        t0,
        end_time,
        start,
        end,
        series,
        abort,
    })
}

/// Reads every watched process's heartbeat; a stalled one is SIGKILLed, and its exit is then
/// restarted like a crash.
fn watch_heartbeats(host: &str, procs: &mut [Managed], now: Instant) {
    for m in procs.iter_mut() {
        let Some(port) = m.spec.metrics_port else {
            continue;
        };
        if m.heartbeat.is_none() {
            continue;
        }
        let count = scrape::fetch(host, port, Duration::from_millis(500))
            .ok()
            .and_then(|text| {
                scrape::totals(&scrape::parse(&text))
                    .get(hippo_proto::transport::HEARTBEAT)
                    .copied()
            });
        let Some(still) = m.heartbeat.as_mut().and_then(|h| h.observe(count, now)) else {
            continue;
        };
        println!(
            "{} stalled: no heartbeat for {:.0}s (pid {}); SIGKILL, then restart",
            m.spec.name,
            still.as_secs_f64(),
            m.pid().unwrap_or(0)
        );
        tracing::warn!(name = %m.spec.name, still_s = still.as_secs_f64(), "stalled; killing it");
        m.kill_stalled();
    }
}

/// One process's turn: an exit is scheduled for a restart with back-off (or ends or aborts the
/// run), and a restart that is due happens (a learner continues from its newest checkpoint).
fn tend(
    m: &mut Managed,
    now: Instant,
    req: &LaunchRequest,
    launch: &LaunchConfig,
    run: &RunDir,
) -> Result<Tended, LaunchError> {
    if let Some(status) = m.poll_exit() {
        if m.spec.role == Role::Learner && status.success() {
            println!("learner finished ({status}); the run ends");
            return Ok(Tended::Finished);
        }
        let backoff = Backoff {
            initial_s: launch.restart_backoff_initial_s,
            max_s: launch.restart_backoff_max_s,
        };
        let healthy = Duration::from_secs_f64(launch.restart_reset_after_s);
        let delay = match m.schedule_restart(backoff, launch.max_restarts, healthy) {
            Ok(d) => d,
            // The evaluator only measures: giving up on it must not end the training.
            Err(e) if m.spec.role == Role::Evaluator => {
                println!("{e}; the run goes on without evaluation during training");
                return Ok(Tended::Goes);
            }
            Err(e) => return Ok(Tended::Abort(e.to_string())),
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
            m.spec = plan::learner(
                &req.bin_dir,
                run,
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
    Ok(Tended::Goes)
}

/// The orderly stop: evaluator, learner (checkpoint), actors, replay, Prometheus.
fn stop_all(procs: &mut [Managed], grace: Duration) {
    procs.sort_by_key(|m| stop_rank(m.spec.role));
    for m in procs.iter_mut() {
        if let Some(st) = m.stop(grace) {
            tracing::info!(name = %m.spec.name, status = %st, "stopped");
        }
    }
}

/// Runs `hippo-actor --eval` on the newest checkpoint.
fn run_eval(
    req: &LaunchRequest,
    run: &RunDir,
    colon: &str,
    episodes: u32,
    mode: &str,
    report: &Path,
) -> Result<(), LaunchError> {
    let ckpt = run.latest_checkpoint();
    let prog = req.bin_dir.join("hippo-actor");
    let status = Command::new(&prog)
        .args(plan::eval_args(run, &ckpt, colon, episodes, mode, report))
        .status()
        .map_err(io(&prog))?;
    if !status.success() {
        return Err(LaunchError::Aborted(format!(
            "evaluation on colon {colon} failed ({status})"
        )));
    }
    Ok(())
}

/// The learning bench after the run: the final checkpoint with the policy alone on colons 1
/// and 3, deterministic then sampled, and the training-time figures to compare them with.
fn learning_bench(
    req: &LaunchRequest,
    run: &RunDir,
    outcome: &RunOutcome,
) -> Result<serde_json::Value, LaunchError> {
    let ckpt = run.latest_checkpoint();
    if !ckpt.exists() {
        return Err(LaunchError::Aborted(format!(
            "the learning bench has no checkpoint to evaluate ({} is missing)",
            ckpt.display()
        )));
    }
    let mut eval = std::collections::BTreeMap::new();
    for colon in [1u8, 3] {
        println!(
            "learning bench: evaluating {} on colon {colon} ({} episodes, deterministic and sampled, no supervisor)",
            ckpt.display(),
            req.bench_episodes
        );
        let report = run.bench_eval_report(colon);
        run_eval(
            req,
            run,
            &colon.to_string(),
            req.bench_episodes,
            "both",
            &report,
        )?;
        let text = std::fs::read_to_string(&report).map_err(io(&report))?;
        eval.insert(colon, bench::read_eval_file(&text)?);
    }
    // Training episodes of the last quarter: those acted by a version published after 3/4 of
    // the run.
    let from_version = bench::version_at(&outcome.series, 0.75 * outcome.wall_s).unwrap_or(0.0);
    let mut text = String::new();
    for a in 0..outcome.actors {
        match std::fs::read_to_string(run.episode_log(a)) {
            Ok(t) => text.push_str(&t),
            Err(e) => tracing::warn!(actor = a, error = %e, "no episode log"),
        }
        text.push('\n');
    }
    let tail = bench::training_tail(text.lines(), from_version);
    Ok(bench::learning_json(&LearningInputs {
        wall_s: outcome.wall_s,
        end: outcome.end.clone(),
        series: outcome.series.clone(),
        eval,
        bench_episodes: req.bench_episodes,
        tail,
    }))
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
    run_eval(
        req,
        run,
        &launch.eval_colon,
        launch.eval_episodes,
        "deterministic",
        &run.eval_report(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn launch(duration_s: f64) -> LaunchConfig {
        LaunchConfig {
            duration_s,
            ..LaunchConfig::default()
        }
    }

    #[test]
    fn beta_is_anneals_over_the_planned_run_unless_set() {
        // Unset (0): the run's duration.
        let mut t =
            hippo_proto::config::parse_table("[learner]\nbeta_is_anneal_s = 0.0\n").unwrap();
        anneal_over_the_run(&mut t, &launch(900.0));
        assert_eq!(t["learner"]["beta_is_anneal_s"].as_float(), Some(900.0));
        // No [learner] section at all: the same.
        let mut t = toml::Table::new();
        anneal_over_the_run(&mut t, &launch(300.0));
        assert_eq!(t["learner"]["beta_is_anneal_s"].as_float(), Some(300.0));
        // Set by the user: kept.
        let mut t =
            hippo_proto::config::parse_table("[learner]\nbeta_is_anneal_s = 42.0\n").unwrap();
        anneal_over_the_run(&mut t, &launch(900.0));
        assert_eq!(t["learner"]["beta_is_anneal_s"].as_float(), Some(42.0));
        // A run without a planned end: nothing to anneal over (the update count form is used).
        let mut t =
            hippo_proto::config::parse_table("[learner]\nbeta_is_anneal_s = 0.0\n").unwrap();
        anneal_over_the_run(&mut t, &launch(0.0));
        assert_eq!(t["learner"]["beta_is_anneal_s"].as_float(), Some(0.0));
    }
}
