//! Files of a run that other users must neither read nor replace: checkpoints and snapshots.
//!
//! A checkpoint holds the whole policy and a snapshot every stored transition; both are written
//! to a temporary file first and renamed into place, by the one [`write_atomic`]. The temporary name is unique (pid, clock,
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

/// Writes `path` atomically through an owner-only temporary beside it: `write` fills the file,
/// then it is synced, renamed into place and the folder synced (so the rename survives a crash).
/// Any failure removes the temporary and leaves an earlier `path` as it was. `io` turns an I/O
/// error into the caller's error type. The one atomic write of checkpoints and snapshots.
pub fn write_atomic<T, E>(
    path: &Path,
    io: impl Fn(std::io::Error) -> E,
    write: impl FnOnce(&mut File) -> Result<T, E>,
) -> Result<T, E> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(&io)?;
    let (mut file, tmp) = create_private_temp(path).map_err(&io)?;
    let written = write(&mut file).and_then(|t| file.sync_all().map(|()| t).map_err(&io));
    drop(file);
    let placed = written.and_then(|t| std::fs::rename(&tmp, path).map(|()| t).map_err(&io));
    if placed.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    let t = placed?;
    File::open(&dir).and_then(|d| d.sync_all()).map_err(&io)?;
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::os::unix::fs::{MetadataExt, symlink};

    #[test]
    fn temporaries_are_owner_only_unique_and_never_follow_a_link() {
        let guard = tempfile::tempdir().unwrap();
        let dir = guard.path();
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
    }

    #[test]
    fn an_atomic_write_replaces_the_file_or_leaves_it_and_no_temporary() {
        let guard = tempfile::tempdir().unwrap();
        let dir = guard.path();
        let path = dir.join("sub").join("state.bin");
        let io = |e: std::io::Error| e.to_string();
        // The folder is made; the file is owner-only.
        write_atomic(&path, io, |f| f.write_all(b"one").map_err(io)).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"one");
        assert_eq!(std::fs::metadata(&path).unwrap().mode() & 0o777, 0o600);
        // A writer that fails half-way leaves the earlier file whole and no temporary.
        let e = write_atomic(&path, io, |f| {
            f.write_all(b"tw").map_err(io)?;
            Err::<(), _>("disk full".to_string())
        })
        .unwrap_err();
        assert_eq!(e, "disk full");
        assert_eq!(std::fs::read(&path).unwrap(), b"one");
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("state.bin")]);
        // The writer's value comes back.
        let n = write_atomic(&path, io, |f| f.write_all(b"three").map(|()| 5).map_err(io)).unwrap();
        assert_eq!((n, std::fs::read(&path).unwrap()), (5, b"three".to_vec()));
    }
}
