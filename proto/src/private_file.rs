//! Files of a run that other users must neither read nor replace: checkpoints and snapshots.
//!
//! A checkpoint holds the whole policy and a snapshot every stored transition; both are written
//! to a temporary file first and renamed into place. The temporary name is unique (pid, clock,
//! a counter), the file is created with `O_CREAT | O_EXCL` (so a symlink or file planted at
//! that name is refused, never followed) and mode 0600 (owner only, whatever the umask).

use std::fs::{File, OpenOptions};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Creates a new owner-only temporary file beside `path` (same folder, so the final rename is
/// atomic); returns it and its name. The caller removes it if it does not rename it.
pub fn create_private_temp(path: &Path) -> std::io::Result<(File, PathBuf)> {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(format!(
        ".{}.{nanos:08x}.{}.tmp",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let tmp = path.with_file_name(name);
    let file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)?;
    Ok((file, tmp))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::{MetadataExt, symlink};

    #[test]
    fn temporaries_are_owner_only_unique_and_never_follow_a_link() {
        let dir = std::env::temp_dir().join(format!("hippo-private-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let target = dir.join("latest.ckpt");
        let (_a, ta) = create_private_temp(&target).unwrap();
        let (_b, tb) = create_private_temp(&target).unwrap();
        assert_ne!(ta, tb);
        assert_eq!(std::fs::metadata(&ta).unwrap().mode() & 0o777, 0o600);
        assert_eq!(ta.parent(), target.parent());
        // A name that exists (here a planted symlink) is refused, not followed.
        let victim = dir.join("victim");
        std::fs::write(&victim, b"keep").unwrap();
        let planted = dir.join("planted.tmp");
        symlink(&victim, &planted).unwrap();
        let err = OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&planted)
            .unwrap_err();
        assert_eq!(err.kind(), std::io::ErrorKind::AlreadyExists);
        assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
