//! What a run leaves behind in the file system, and removing what dead processes left.

use std::path::{Path, PathBuf};

use super::naming;
use super::{Transport, TransportError};
use crate::config::RunConfig;

/// Where iceoryx2 puts shared memory.
pub const SHM_DIR: &str = "/dev/shm";

/// iceoryx2 keeps this one small file per prefix after every clean exit.
pub const ALWAYS_KEPT_SUFFIX: &str = "global_mgmt";

/// Files and sockets of run `run_id` in `/dev/shm` and iceoryx2's root (this user's private
/// one, see [`super::root_dir`]), except the per-prefix `...global_mgmt` file. Empty after a
/// clean shutdown of every process.
pub fn leftovers(run_id: &str) -> Vec<PathBuf> {
    all_files(run_id)
        .into_iter()
        .filter(|p| {
            !p.file_name()
                .is_some_and(|n| n.to_string_lossy().ends_with(ALWAYS_KEPT_SUFFIX))
        })
        .collect()
}

/// Every file of run `run_id` in `/dev/shm` and the iceoryx2 roots (the private one and the
/// old shared one), the `global_mgmt` file included: empty once [`super::sweep`] freed the run.
pub fn all_files(run_id: &str) -> Vec<PathBuf> {
    let prefix = naming::prefix(run_id);
    let mut dirs = vec![
        PathBuf::from(SHM_DIR),
        PathBuf::from(super::root::LEGACY_ROOT),
    ];
    if let Ok(root) = super::root::root_dir() {
        dirs.push(root);
    }
    let mut found = Vec::new();
    for dir in &dirs {
        collect(dir, &prefix, &mut found, 0);
    }
    found.sort();
    found
}

fn collect(dir: &Path, prefix: &str, found: &mut Vec<PathBuf>, depth: usize) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_dir = entry.file_type().map(|t| t.is_dir()).unwrap_or(false);
        if is_dir {
            if depth < 4 {
                collect(&path, prefix, found, depth + 1);
            }
        } else if name.starts_with(prefix) {
            found.push(path);
        }
    }
}

/// Removes what dead processes of run `run_id` left (a temporary node cleans up dead nodes);
/// returns how many dead nodes were cleaned.
pub fn cleanup_dead(run_id: &str) -> Result<u64, TransportError> {
    let run = RunConfig::for_run(run_id);
    let metrics = super::TransportMetrics::unregistered()
        .map_err(|e| TransportError::ice("metrics", "cleanup", e))?;
    let t = Transport::new(&run, "cleanup", Default::default(), metrics)?;
    Ok(t.cleanup_dead_nodes())
}

/// Nodes of run `run_id` that are not known dead: alive, or held by a process whose liveness
/// this one cannot check (iceoryx2's `Inaccessible`). Another launch on the same run id would
/// exchange chunks and weights with them.
pub fn live_nodes(run_id: &str) -> Result<usize, TransportError> {
    let run = RunConfig::for_run(run_id);
    let config = naming::iceoryx_config(&run)?;
    let mut alive = 0;
    iceoryx2::node::Node::<super::Ipc>::list(&config, |state| {
        match state {
            iceoryx2::node::NodeState::Alive(_) | iceoryx2::node::NodeState::Inaccessible(_) => {
                alive += 1
            }
            iceoryx2::node::NodeState::Dead(_) | iceoryx2::node::NodeState::Undefined(_) => {}
        }
        iceoryx2::prelude::CallbackProgression::Continue
    })
    .map_err(|e| TransportError::ice("node list", "nodes", e))?;
    Ok(alive)
}
