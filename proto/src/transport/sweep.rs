//! The machine-wide sweep: what runs that no longer have a live process left behind.
//!
//! A run killed whole (OOM killer, a cancelled job) leaves its shared memory in `/dev/shm` and
//! its node and service files under iceoryx2's root until reboot, and every clean run leaves
//! one `global_mgmt` file per prefix. [`sweep`] finds every hippo run prefix on the machine by
//! its files (`hippo.<run_id>.`), and for each prefix that has no node alive:
//!
//! 1. removes the resources of its dead nodes with iceoryx2's own cleanup
//!    (`DeadNodeView::try_remove_stale_resources`, what a node does for its own run);
//! 2. removes the files of the prefix that are left (the `global_mgmt` file, static service
//!    configs, what the cleanup could not reach), then the node folders this emptied.
//!
//! A prefix with a node that is alive, that this process cannot check (another user's), or in
//! an undefined state (possibly half created) is not touched at all: another run may be going on.
//! Liveness is checked again just before the files are removed, so only a node created in the
//! instant between that check and the removal could lose its files; run ids are unique per
//! launch, so that takes two launches on one id at once, which the launcher refuses.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use iceoryx2::node::{Node, NodeCleanupFailure, NodeState};
use iceoryx2::prelude::{CallbackProgression, FileName, SemanticString};

use super::leftovers::SHM_DIR;
use super::naming::{self, SERVICE_ROOT};
use super::{Ipc, TransportError, root};
use crate::config::RunConfig;

/// What one sweep freed, over every run prefix it found.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct SweepReport {
    /// Run ids found with files on the machine.
    pub runs_found: usize,
    /// Run ids whose files were removed (no live node).
    pub runs_freed: Vec<String>,
    /// Run ids left alone: a node alive, not checkable, or undefined.
    pub runs_live: Vec<String>,
    /// Dead nodes whose resources iceoryx2's cleanup removed.
    pub dead_nodes: u64,
    /// Dead nodes iceoryx2 could not clean (permissions, another cleaner at work); their files
    /// are still removed with the rest of the prefix.
    pub failed_nodes: u64,
    /// Files gone, by the cleanup and by name, in `/dev/shm` and the roots.
    pub files: u64,
    /// Their total size, bytes.
    pub bytes: u64,
}

impl std::fmt::Display for SweepReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "freed {} dead node(s), {} file(s), {} bytes of {} run(s); {} run(s) with live \
             processes left alone",
            self.dead_nodes,
            self.files,
            self.bytes,
            self.runs_freed.len(),
            self.runs_live.len()
        )
    }
}

/// How a prefix's nodes stand, over every root.
#[derive(Debug, Default)]
struct Nodes {
    /// Alive, inaccessible (another user's process) or undefined.
    not_dead: usize,
    dead: usize,
}

/// The folders the sweep reads: `/dev/shm` and every iceoryx2 root (this user's private one
/// and iceoryx2's old shared default, where older builds left files).
fn roots() -> Vec<PathBuf> {
    let mut roots = Vec::new();
    match root::root_dir() {
        Ok(r) => roots.push(r),
        Err(e) => tracing::warn!(error = %e, "the private iceoryx2 root is not swept"),
    }
    roots.push(PathBuf::from(root::LEGACY_ROOT));
    roots
}

/// Sweeps every hippo run prefix on the machine (see the module's text).
pub fn sweep() -> Result<SweepReport, TransportError> {
    sweep_in(Path::new(SHM_DIR), &roots())
}

fn sweep_in(shm: &Path, roots: &[PathBuf]) -> Result<SweepReport, TransportError> {
    let mut dirs = vec![shm.to_path_buf()];
    dirs.extend(roots.iter().cloned());
    let before = files_by_run(&dirs);
    let mut report = SweepReport {
        runs_found: before.len(),
        ..SweepReport::default()
    };
    for (run_id, files) in &before {
        if nodes(run_id, roots)?.not_dead > 0 {
            report.runs_live.push(run_id.clone());
            continue;
        }
        let (cleaned, failed) = clean_dead(run_id, roots)?;
        report.dead_nodes += cleaned;
        report.failed_nodes += failed;
        // A node that appeared meanwhile makes the run live again: leave its files.
        if nodes(run_id, roots)?.not_dead > 0 {
            report.runs_live.push(run_id.clone());
            continue;
        }
        let left = files_of(&dirs, &naming::prefix(run_id));
        let mut emptied = BTreeSet::new();
        for (path, _) in &left {
            match std::fs::remove_file(path) {
                Ok(()) => {
                    if let Some(parent) = path.parent() {
                        emptied.insert(parent.to_path_buf());
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => tracing::warn!(path = %path.display(), error = %e, "cannot remove"),
            }
        }
        // A node's folder (`nodes/<node id>/`) holds that one node's files: remove it once
        // empty. `remove_dir` refuses a folder that is not.
        for dir in emptied {
            let kept = dirs.contains(&dir) || roots.iter().any(|r| dir.parent() == Some(r));
            if !kept {
                let _ = std::fs::remove_dir(&dir);
            }
        }
        let after = files_of(&dirs, &naming::prefix(run_id));
        let size = |f: &[(PathBuf, u64)]| f.iter().map(|(_, n)| n).sum::<u64>();
        report.files += (files.len() as u64).saturating_sub(after.len() as u64);
        report.bytes += size(files).saturating_sub(size(&after));
        report.runs_freed.push(run_id.clone());
    }
    Ok(report)
}

/// Every run's files in `dirs` (recursively), with their sizes, by run id.
fn files_by_run(dirs: &[PathBuf]) -> BTreeMap<String, Vec<(PathBuf, u64)>> {
    let mut by_run: BTreeMap<String, Vec<(PathBuf, u64)>> = BTreeMap::new();
    let lead = format!("{SERVICE_ROOT}.");
    for dir in dirs {
        walk(dir, 0, &mut |path, name, size| {
            let Some(rest) = name.strip_prefix(&lead) else {
                return;
            };
            let Some(run_id) = rest.split('.').next() else {
                return;
            };
            if RunConfig::for_run(run_id).validate().is_ok() {
                by_run
                    .entry(run_id.to_string())
                    .or_default()
                    .push((path.to_path_buf(), size));
            }
        });
    }
    by_run
}

/// The files in `dirs` (recursively) whose names start with `prefix`, with their sizes.
fn files_of(dirs: &[PathBuf], prefix: &str) -> Vec<(PathBuf, u64)> {
    let mut found = Vec::new();
    for dir in dirs {
        walk(dir, 0, &mut |path, name, size| {
            if name.starts_with(prefix) {
                found.push((path.to_path_buf(), size));
            }
        });
    }
    found
}

/// Calls `f(path, name, size)` for every file below `dir`, four levels deep at most (iceoryx2
/// nests two), never following links.
fn walk(dir: &Path, depth: usize, f: &mut dyn FnMut(&Path, &str, u64)) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let Ok(meta) = entry.metadata() else {
            continue;
        };
        let path = entry.path();
        if meta.is_dir() {
            if depth < 4 {
                walk(&path, depth + 1, f);
            }
        } else {
            f(&path, &entry.file_name().to_string_lossy(), meta.len());
        }
    }
}

/// iceoryx2's config for prefix `run_id` at `root`.
fn config_for(run_id: &str, root: &Path) -> Result<iceoryx2::config::Config, TransportError> {
    let mut config = naming::config_at(root)?;
    config.global.prefix =
        FileName::new(naming::prefix(run_id).as_bytes()).map_err(|_| TransportError::BadRunId {
            run_id: run_id.to_string(),
            why: "not usable in a file name",
        })?;
    Ok(config)
}

/// The nodes of run `run_id` under every root, by state.
fn nodes(run_id: &str, roots: &[PathBuf]) -> Result<Nodes, TransportError> {
    let mut n = Nodes::default();
    for root in roots {
        if !root.exists() {
            continue;
        }
        let config = config_for(run_id, root)?;
        Node::<Ipc>::list(&config, |state| {
            match state {
                NodeState::Dead(_) => n.dead += 1,
                NodeState::Alive(_) | NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                    n.not_dead += 1
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| TransportError::ice("node list", run_id, e))?;
    }
    Ok(n)
}

/// Removes the resources of run `run_id`'s dead nodes under every root with iceoryx2's
/// cleanup; returns (cleaned, failed).
fn clean_dead(run_id: &str, roots: &[PathBuf]) -> Result<(u64, u64), TransportError> {
    let (mut cleaned, mut failed) = (0, 0);
    for root in roots {
        if !root.exists() {
            continue;
        }
        let config = config_for(run_id, root)?;
        Node::<Ipc>::list(&config, |state| {
            if let NodeState::Dead(view) = state {
                match view.try_remove_stale_resources() {
                    Ok(()) => cleaned += 1,
                    Err(NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {}
                    Err(e) => {
                        tracing::debug!(run = run_id, error = %e, "dead node not cleaned");
                        failed += 1
                    }
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| TransportError::ice("node list", run_id, e))?;
    }
    Ok((cleaned, failed))
}
