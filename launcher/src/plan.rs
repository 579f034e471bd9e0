//! The processes of a run and their command lines.
//!
//! This file is the launcher's whole contract with the other binaries: their flags here, their
//! metric names in [`crate::progress::names`].

use std::path::{Path, PathBuf};

/// What a process is, for restart policy and stop order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Replay,
    Learner,
    Actor(u32),
    /// The policy-alone evaluator during training (`hippo-actor --evaluator`): not a training
    /// actor, sends no chunks.
    Evaluator,
    /// The live console (`hippo-console`): sends no chunks, holds no data.
    Console,
    Prometheus,
}

/// One process to start and keep alive.
#[derive(Debug, Clone)]
pub struct ProcSpec {
    pub name: String,
    pub role: Role,
    pub program: PathBuf,
    pub args: Vec<String>,
    pub log: PathBuf,
    /// Port of its `/metrics`, when it serves one.
    pub metrics_port: Option<u16>,
    /// Niceness added at start (0: the launcher's own priority).
    pub nice: i32,
}

/// The run's clock and size as the actors' intervention schedule needs them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunClock {
    /// When the run started, Unix time, s.
    pub started_unix_s: f64,
    /// Planned duration, s; 0 (until Ctrl-C) passes no duration.
    pub duration_s: f64,
    /// Training actors in the run.
    pub actors: u32,
}

/// The niceness of the evaluator: it measures the training and must not slow it down.
pub const EVALUATOR_NICE: i32 = 10;

/// The files of one run, all under `runs/<run-id>/`.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub root: PathBuf,
}

impl RunDir {
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }
    /// The learner keeps its newest checkpoint under this name.
    pub fn latest_checkpoint(&self) -> PathBuf {
        self.checkpoints().join("latest.ckpt")
    }
    pub fn snapshot(&self) -> PathBuf {
        self.root.join("replay.snapshot")
    }
    pub fn train_log(&self) -> PathBuf {
        self.root.join("train.jsonl")
    }
    /// Where actor `actor` saves a person's takeovers (a demonstration file).
    pub fn demo(&self, actor: u32) -> PathBuf {
        self.root.join(format!("demo-actor{actor}.hdemo"))
    }
    pub fn episode_log(&self, actor: u32) -> PathBuf {
        self.root.join(format!("episodes-actor{actor}.jsonl"))
    }
    pub fn log(&self, name: &str) -> PathBuf {
        self.root.join(format!("{name}.log"))
    }
    pub fn eval_report(&self) -> PathBuf {
        self.root.join("eval.json")
    }
    /// The evaluator's log: one JSON line per policy-alone episode during training.
    /// One JSON line per progress line (`Snapshot::json`).
    pub fn progress_log(&self) -> PathBuf {
        self.root.join("progress.jsonl")
    }

    pub fn eval_during_log(&self) -> PathBuf {
        self.root.join("eval_during.jsonl")
    }
    /// The learning bench's evaluation of the final checkpoint on `colon` (both modes).
    pub fn bench_eval_report(&self, colon: u8) -> PathBuf {
        self.root.join(format!("bench_eval_colon{colon}.json"))
    }
    /// The learning bench's figures (also the bench's last stdout line).
    pub fn learning_bench(&self) -> PathBuf {
        self.root.join("learning_bench.json")
    }
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// The replay server. Its snapshot path is where a replay that stopped on a failure leaves its
/// contents and where the restarted one finds them; the run's final, requested stop writes none
/// unless the run file sets `replay.snapshot_on_stop` (no later start would read it: runs start
/// in new folders).
pub fn replay(bin: &Path, run: &RunDir, port: u16) -> ProcSpec {
    ProcSpec {
        name: "replay".into(),
        role: Role::Replay,
        program: bin.join("hippo-replay"),
        args: vec![
            "--config".into(),
            s(&run.config()),
            "--metrics-port".into(),
            port.to_string(),
            "--snapshot".into(),
            s(&run.snapshot()),
        ],
        log: run.log("replay"),
        metrics_port: Some(port),
        nice: 0,
    }
}

/// The learner; `resume` when a checkpoint exists (restart after a crash, or `--resume`).
pub fn learner(bin: &Path, run: &RunDir, port: u16, resume: Option<&Path>) -> ProcSpec {
    let mut args = vec![
        "--config".into(),
        s(&run.config()),
        "--metrics-port".into(),
        port.to_string(),
        "--checkpoint".into(),
        s(&run.latest_checkpoint()),
        "--log".into(),
        s(&run.train_log()),
    ];
    if let Some(r) = resume {
        args.push("--resume".into());
        args.push(s(r));
    }
    ProcSpec {
        name: "learner".into(),
        role: Role::Learner,
        program: bin.join("hippo-learner"),
        args,
        log: run.log("learner"),
        metrics_port: Some(port),
        nice: 0,
    }
}

/// The run clock flags every actor-binary process gets (a restarted one keeps the run's start).
fn clock_args(clock: &RunClock) -> Vec<String> {
    // `{:?}` prints an f64 that parses back to the same value.
    let mut a = vec![
        "--run-started-unix-s".into(),
        format!("{:?}", clock.started_unix_s),
    ];
    if clock.duration_s > 0.0 {
        a.push("--run-duration-s".into());
        a.push(format!("{:?}", clock.duration_s));
    }
    a
}

/// Actor `id`.
pub fn actor(bin: &Path, run: &RunDir, port: u16, id: u32, clock: &RunClock) -> ProcSpec {
    let mut args = vec![
        "--config".into(),
        s(&run.config()),
        "--metrics-port".into(),
        port.to_string(),
        "--actor-id".into(),
        id.to_string(),
        "--episode-log".into(),
        s(&run.episode_log(id)),
        "--demo-out".into(),
        s(&run.demo(id)),
    ];
    args.extend(clock_args(clock));
    args.push("--run-actors".into());
    args.push(clock.actors.to_string());
    ProcSpec {
        name: format!("actor{id}"),
        role: Role::Actor(id),
        program: bin.join("hippo-actor"),
        args,
        log: run.log(&format!("actor{id}")),
        metrics_port: Some(port),
        nice: 0,
    }
}

/// The evaluator of the policy alone during training: a round of `episodes` deterministic
/// episodes per colon every `interval_s` of the run's clock, niced.
pub fn evaluator(
    bin: &Path,
    run: &RunDir,
    port: u16,
    clock: &RunClock,
    interval_s: f64,
    episodes: u32,
) -> ProcSpec {
    let mut args = vec![
        "--config".into(),
        s(&run.config()),
        "--evaluator".into(),
        "--metrics-port".into(),
        port.to_string(),
        "--eval-interval-s".into(),
        format!("{interval_s:?}"),
        "--episodes".into(),
        episodes.to_string(),
        "--eval-log".into(),
        s(&run.eval_during_log()),
    ];
    args.extend(clock_args(clock));
    ProcSpec {
        name: "evaluator".into(),
        role: Role::Evaluator,
        program: bin.join("hippo-actor"),
        args,
        log: run.log("evaluator"),
        metrics_port: Some(port),
        nice: EVALUATOR_NICE,
    }
}

/// The live console on `port`, its `/metrics` on `metrics_port`.
pub fn console(bin: &Path, run: &RunDir, metrics_port: u16, port: u16) -> ProcSpec {
    ProcSpec {
        name: "console".into(),
        role: Role::Console,
        program: bin.join("hippo-console"),
        args: vec![
            "--config".into(),
            s(&run.config()),
            "--metrics-port".into(),
            metrics_port.to_string(),
            "--port".into(),
            port.to_string(),
        ],
        log: run.log("console"),
        metrics_port: Some(metrics_port),
        nice: 0,
    }
}

/// Command line that only checks a binary's config (and the files it names) and exits.
pub fn check_args(spec: &ProcSpec) -> Vec<String> {
    let mut a = spec.args.clone();
    a.push("--check".into());
    a
}

/// An evaluation of `checkpoint` on `colon` in `mode` (deterministic, sampled, argmax, both),
/// written to `report`.
pub fn eval_args(
    run: &RunDir,
    checkpoint: &Path,
    colon: &str,
    episodes: u32,
    mode: &str,
    report: &Path,
) -> Vec<String> {
    vec![
        "--config".into(),
        s(&run.config()),
        "--eval".into(),
        "--checkpoint".into(),
        s(checkpoint),
        "--colon".into(),
        colon.to_string(),
        "--episodes".into(),
        episodes.to_string(),
        "--eval-mode".into(),
        mode.into(),
        "--report".into(),
        s(report),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value_of<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
        let i = args.iter().position(|a| a == flag)?;
        args.get(i + 1).map(String::as_str)
    }

    #[test]
    fn actors_get_the_run_clock_and_the_evaluator_is_niced() {
        let run = RunDir {
            root: PathBuf::from("runs/r1"),
        };
        let clock = RunClock {
            started_unix_s: 1_700_000_000.25,
            duration_s: 900.0,
            actors: 3,
        };
        let a = actor(Path::new("bin"), &run, 9200, 1, &clock);
        assert_eq!(
            value_of(&a.args, "--run-started-unix-s"),
            Some("1700000000.25")
        );
        assert_eq!(value_of(&a.args, "--run-duration-s"), Some("900.0"));
        assert_eq!(value_of(&a.args, "--run-actors"), Some("3"));
        assert_eq!(a.nice, 0);
        // Until Ctrl-C: no planned duration to pass.
        let open = RunClock {
            duration_s: 0.0,
            ..clock
        };
        let a = actor(Path::new("bin"), &run, 9200, 1, &open);
        assert_eq!(value_of(&a.args, "--run-duration-s"), None);

        let e = evaluator(Path::new("bin"), &run, 9300, &clock, 180.0, 2);
        assert_eq!(e.role, Role::Evaluator);
        assert!(e.args.contains(&"--evaluator".to_string()));
        assert!(!e.args.contains(&"--episode-log".to_string()));
        assert_eq!(value_of(&e.args, "--eval-interval-s"), Some("180.0"));
        assert_eq!(value_of(&e.args, "--episodes"), Some("2"));
        assert_eq!(
            value_of(&e.args, "--eval-log"),
            Some("runs/r1/eval_during.jsonl")
        );
        assert_eq!(e.nice, EVALUATOR_NICE);
        assert_eq!(e.program, PathBuf::from("bin/hippo-actor"));
    }

    #[test]
    fn the_console_gets_its_ports_and_actors_save_demonstrations() {
        let run = RunDir {
            root: PathBuf::from("runs/r1"),
        };
        let c = console(Path::new("bin"), &run, 9400, 9401);
        assert_eq!(c.role, Role::Console);
        assert_eq!(value_of(&c.args, "--metrics-port"), Some("9400"));
        assert_eq!(value_of(&c.args, "--port"), Some("9401"));
        assert_eq!(c.metrics_port, Some(9400));
        assert_eq!(c.program, PathBuf::from("bin/hippo-console"));
        let clock = RunClock {
            started_unix_s: 0.0,
            duration_s: 0.0,
            actors: 2,
        };
        let a = actor(Path::new("bin"), &run, 9200, 1, &clock);
        assert_eq!(
            value_of(&a.args, "--demo-out"),
            Some("runs/r1/demo-actor1.hdemo")
        );
    }

    #[test]
    fn eval_args_name_the_mode_and_the_report() {
        let run = RunDir {
            root: PathBuf::from("runs/r1"),
        };
        let a = eval_args(
            &run,
            Path::new("c.ckpt"),
            "3",
            4,
            "both",
            &run.bench_eval_report(3),
        );
        assert_eq!(value_of(&a, "--eval-mode"), Some("both"));
        assert_eq!(value_of(&a, "--colon"), Some("3"));
        assert_eq!(value_of(&a, "--episodes"), Some("4"));
        assert_eq!(
            value_of(&a, "--report"),
            Some("runs/r1/bench_eval_colon3.json")
        );
    }
}
