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
}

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
    pub fn episode_log(&self, actor: u32) -> PathBuf {
        self.root.join(format!("episodes-actor{actor}.jsonl"))
    }
    pub fn log(&self, name: &str) -> PathBuf {
        self.root.join(format!("{name}.log"))
    }
    pub fn eval_report(&self) -> PathBuf {
        self.root.join("eval.json")
    }
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// The replay server.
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
    }
}

/// Actor `id`.
pub fn actor(bin: &Path, run: &RunDir, port: u16, id: u32) -> ProcSpec {
    ProcSpec {
        name: format!("actor{id}"),
        role: Role::Actor(id),
        program: bin.join("hippo-actor"),
        args: vec![
            "--config".into(),
            s(&run.config()),
            "--metrics-port".into(),
            port.to_string(),
            "--actor-id".into(),
            id.to_string(),
            "--episode-log".into(),
            s(&run.episode_log(id)),
        ],
        log: run.log(&format!("actor{id}")),
        metrics_port: Some(port),
    }
}

/// Command line that only checks a binary's config (and the files it names) and exits.
pub fn check_args(spec: &ProcSpec) -> Vec<String> {
    let mut a = spec.args.clone();
    a.push("--check".into());
    a
}

/// The final evaluation of `checkpoint` on `colon`.
pub fn eval_args(run: &RunDir, checkpoint: &Path, colon: u8, episodes: u32) -> Vec<String> {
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
        "--report".into(),
        s(&run.eval_report()),
    ]
}
