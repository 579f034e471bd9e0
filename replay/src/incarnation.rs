//! The server's incarnation in its run folder: 0 for the first start with a snapshot path, one
//! more for each start after it.
//!
//! A restarted server must know it is one even when its predecessor died before writing any
//! checkpoint: otherwise the first chunk of a stream at seq N would count N chunks as missing
//! (gaps a live server saw) when they were in fact taken by the dead server. The count lives in
//! `<snapshot_path>.incarnation`, a decimal number, written atomically before the server serves.

use std::path::{Path, PathBuf};

use thiserror::Error;

/// The file holds a decimal u64: anything longer is not ours.
const MAX_FILE_BYTES: u64 = 32;

#[derive(Debug, Error)]
pub enum IncarnationError {
    #[error("incarnation file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("incarnation file {path} does not hold a number of starts: {what}")]
    Corrupt { path: PathBuf, what: String },
}

/// Where the count beside `snapshot` lives.
pub fn path_for(snapshot: &Path) -> PathBuf {
    let mut name = snapshot.as_os_str().to_os_string();
    name.push(".incarnation");
    PathBuf::from(name)
}

/// This start's incarnation (the starts recorded before it), recorded before it returns.
pub fn next(snapshot: &Path) -> Result<u64, IncarnationError> {
    let path = path_for(snapshot);
    let io = |source| IncarnationError::Io {
        path: path.clone(),
        source,
    };
    let before = match std::fs::metadata(&path) {
        Ok(m) if m.len() > MAX_FILE_BYTES => {
            return Err(IncarnationError::Corrupt {
                path,
                what: format!("{} bytes", m.len()),
            });
        }
        Ok(_) => {
            let text = std::fs::read_to_string(&path).map_err(io)?;
            text.trim()
                .parse::<u64>()
                .ok()
                .filter(|n| *n < u64::MAX)
                .ok_or_else(|| IncarnationError::Corrupt {
                    path: path.clone(),
                    what: format!("{:?}", text.trim()),
                })?
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(e) => return Err(io(e)),
    };
    hippo_proto::private_file::write_atomic(&path, io, |f| {
        use std::io::Write;
        writeln!(f, "{}", before + 1).map_err(io)
    })?;
    Ok(before)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_starts_and_refuses_what_it_did_not_write() {
        let dir = tempfile::tempdir().unwrap();
        let snap = dir.path().join("replay.snapshot");
        assert_eq!(next(&snap).unwrap(), 0);
        assert_eq!(next(&snap).unwrap(), 1);
        assert_eq!(next(&snap).unwrap(), 2);
        assert_eq!(std::fs::read_to_string(path_for(&snap)).unwrap(), "3\n");
        for bad in [
            "x\n",
            "-1",
            "18446744073709551615",
            "99999999999999999999999999999999999",
        ] {
            std::fs::write(path_for(&snap), bad).unwrap();
            assert!(
                matches!(next(&snap), Err(IncarnationError::Corrupt { .. })),
                "{bad:?}"
            );
        }
    }
}
