//! Policy versions never repeat across learner incarnations.
//!
//! A version names one set of weights for every process of the run: the actors record it in
//! every step, the replay evicts by it, the evaluator and the logs report it. A learner killed
//! at version 1,499 and resumed from its checkpoint at 1,000 used to publish 1,001-1,499 again,
//! now naming other weights. So the learner keeps a ledger beside its checkpoint
//! ([`VersionLedger::path_for`]): before it publishes a version beyond the ledger's mark it
//! raises the mark (written atomically, `hippo_proto::private_file::write_atomic`), by
//! [`RESERVATION`] versions at a time so that the hot loop writes a file only every hundred
//! broadcasts. Every version any incarnation has published is therefore at or below the mark,
//! and a new incarnation (resumed or, after a crash before the first checkpoint, fresh) starts
//! at [`VersionLedger::first_free`] = mark + `max_policy_lag` + 1.
//!
//! *Why `+ max_policy_lag`, and why the lags stay right.* The replay evicts data acted more than
//! `max_policy_lag` versions before the published one, and the learner drops such rows itself.
//! Data acted by the dead incarnation's weights is not data of the resumed policy's past: those
//! weights descend from the checkpoint along updates the resumed learner never made. Starting
//! above every such version by more than the lag limit makes all of it (whatever part of a
//! reservation block the crash fell in) count as too old, and it is evicted on the first
//! request, as are the chunks actors still send with the old weights until they load the new
//! ones. From the jump on, versions rise by one per update again, so `published - acted` counts
//! updates as before; nothing in the run ever sees a version go down, so no lag saturates at 0
//! and no chunk is cut early for a falling version. The cost is the replay's content at the
//! crash (a few seconds of data), which was stale for the resumed weights anyway.

use std::io::Write;
use std::path::{Path, PathBuf};

use thiserror::Error;

/// Versions reserved per write of the ledger.
pub const RESERVATION: u64 = 100;

#[derive(Debug, Error)]
pub enum VersionLedgerError {
    #[error("version ledger {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "version ledger {path} holds {text:?}, not a version (remove it only if no process of this run ever saw this learner's weights)"
    )]
    Corrupt { path: PathBuf, text: String },
}

/// The highest version any incarnation of this learner may have published.
#[derive(Debug)]
pub struct VersionLedger {
    path: PathBuf,
    /// Every published version is <= this; `None` before the first publication.
    mark: Option<u64>,
}

impl VersionLedger {
    /// The ledger of the learner whose checkpoint is `checkpoint`: `<stem>.versions` beside it.
    pub fn path_for(checkpoint: &Path) -> PathBuf {
        let stem = checkpoint
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        checkpoint.with_file_name(format!("{stem}.versions"))
    }

    /// Reads the ledger at `path`; a missing file is an empty ledger.
    pub fn open(path: &Path) -> Result<VersionLedger, VersionLedgerError> {
        let mark = match std::fs::read_to_string(path) {
            Ok(text) => {
                Some(
                    text.trim()
                        .parse::<u64>()
                        .map_err(|_| VersionLedgerError::Corrupt {
                            path: path.into(),
                            text: text.chars().take(40).collect(),
                        })?,
                )
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(source) => {
                return Err(VersionLedgerError::Io {
                    path: path.into(),
                    source,
                });
            }
        };
        Ok(VersionLedger {
            path: path.into(),
            mark,
        })
    }

    /// The highest version an earlier publication may have used.
    pub fn mark(&self) -> Option<u64> {
        self.mark
    }

    /// The first version a new incarnation may use (module docs): 0 for a learner that never
    /// published, else mark + `max_policy_lag` + 1.
    pub fn first_free(&self, max_policy_lag: u64) -> u64 {
        self.mark
            .map_or(0, |m| m.saturating_add(max_policy_lag).saturating_add(1))
    }

    /// Makes the ledger cover `version` before it is published: raises the mark to
    /// `version + RESERVATION` (written atomically and synced) when `version` is beyond it.
    pub fn cover(&mut self, version: u64) -> Result<(), VersionLedgerError> {
        if self.mark.is_some_and(|m| version <= m) {
            return Ok(());
        }
        let mark = version.saturating_add(RESERVATION);
        let io = |source| VersionLedgerError::Io {
            path: self.path.clone(),
            source,
        };
        hippo_proto::private_file::write_atomic(&self.path, io, |f| {
            writeln!(f, "{mark}").map_err(io)
        })?;
        self.mark = Some(mark);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mark_covers_every_published_version_and_a_new_incarnation_starts_above_it() {
        let d = tempfile::tempdir().unwrap();
        let path = VersionLedger::path_for(&d.path().join("latest.ckpt"));
        assert_eq!(path, d.path().join("latest.versions"));
        let mut l = VersionLedger::open(&path).unwrap();
        assert_eq!((l.mark(), l.first_free(8)), (None, 0));
        // Version 0 reserves 0..=100; 1..=100 write nothing; 101 reserves up to 201.
        l.cover(0).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "100\n");
        std::fs::remove_file(&path).unwrap();
        l.cover(100).unwrap();
        assert!(!path.exists(), "a covered version wrote the file");
        l.cover(101).unwrap();
        assert_eq!(l.mark(), Some(201));
        // A new incarnation: 201 + 8 + 1.
        let again = VersionLedger::open(&path).unwrap();
        assert_eq!((again.mark(), again.first_free(8)), (Some(201), 210));
        std::fs::write(&path, "twelve\n").unwrap();
        let e = VersionLedger::open(&path).unwrap_err();
        assert!(e.to_string().contains("\"twelve\\n\""), "{e}");
    }
}
