//! iceoryx2's root folder (node and service files): private to the user.
//!
//! iceoryx2's default, `/tmp/iceoryx2`, is one predictable folder shared by every user of the
//! machine: another user could create it first and read or replace the node and service files
//! of our runs. Ours is `/tmp/hippo-<uid>/iceoryx2/`, under a folder this user owns with mode
//! 0700, created so when missing; a folder of that name owned by someone else, open to others,
//! or a symbolic link is refused (nothing is created inside it). The name depends on the uid
//! only, so every process of a run and every later `hippo-launch --cleanup` of the same user find
//! the same folder whatever their environment.

use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

use super::TransportError;

/// The folder iceoryx2 used before: still swept for leftovers of older builds.
pub const LEGACY_ROOT: &str = "/tmp/iceoryx2/";

/// This user's private folder (`/tmp/hippo-<uid>`), checked or created.
pub fn private_dir() -> Result<PathBuf, TransportError> {
    // SAFETY: geteuid cannot fail and touches no memory.
    let uid = unsafe { libc::geteuid() };
    let dir = PathBuf::from(format!("/tmp/hippo-{uid}"));
    ensure_private(&dir, uid)?;
    Ok(dir)
}

/// iceoryx2's root folder for this user, with the trailing '/' iceoryx2 writes its own with.
pub fn root_dir() -> Result<PathBuf, TransportError> {
    Ok(private_dir()?.join("iceoryx2/"))
}

/// Creates `dir` with mode 0700 if it does not exist, then checks that it is a real folder
/// (not a link) owned by `uid` that no one else may enter, read or write.
pub fn ensure_private(dir: &Path, uid: u32) -> Result<(), TransportError> {
    let refused = |why: String| TransportError::UnsafeRoot {
        path: dir.display().to_string(),
        why,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(refused(format!("cannot create it: {e}"))),
    }
    // Not following a link: a link planted under the predictable name must not redirect us.
    let meta = std::fs::symlink_metadata(dir).map_err(|e| refused(format!("{e}")))?;
    if !meta.file_type().is_dir() {
        return Err(refused("not a folder (a link or a file)".into()));
    }
    if meta.uid() != uid {
        return Err(refused(format!(
            "owned by uid {}, not by this user (uid {uid})",
            meta.uid()
        )));
    }
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(refused(format!(
            "mode {mode:o} lets other users in; it must be 700"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn uid() -> u32 {
        // SAFETY: as above.
        unsafe { libc::geteuid() }
    }

    #[test]
    fn a_missing_folder_is_created_owner_only() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("hippo-x");
        ensure_private(&dir, uid()).unwrap();
        let meta = std::fs::symlink_metadata(&dir).unwrap();
        assert_eq!(meta.permissions().mode() & 0o777, 0o700);
        assert_eq!(meta.uid(), uid());
        // Checking it again accepts it as it is.
        ensure_private(&dir, uid()).unwrap();
    }

    #[test]
    fn a_folder_open_to_others_is_refused_and_left_as_it_is() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("wide");
        std::fs::create_dir(&dir).unwrap();
        for mode in [0o755, 0o770, 0o707, 0o701] {
            std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(mode)).unwrap();
            let e = ensure_private(&dir, uid()).unwrap_err();
            assert!(
                e.to_string().contains("lets other users in"),
                "{mode:o}: {e}"
            );
            let now = std::fs::metadata(&dir).unwrap().permissions().mode() & 0o777;
            assert_eq!(now, mode, "the check changed the mode");
        }
    }

    #[test]
    fn a_folder_of_another_user_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("theirs");
        ensure_private(&dir, uid()).unwrap();
        // The folder is ours; asked on behalf of another uid it is someone else's.
        let e = ensure_private(&dir, uid() + 1).unwrap_err();
        assert!(e.to_string().contains("not by this user"), "{e}");
    }

    #[test]
    fn a_link_is_refused_even_to_a_private_folder() {
        let tmp = tempfile::tempdir().unwrap();
        let real = tmp.path().join("real");
        ensure_private(&real, uid()).unwrap();
        let link = tmp.path().join("link");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let e = ensure_private(&link, uid()).unwrap_err();
        assert!(e.to_string().contains("not a folder"), "{e}");
    }

    #[test]
    fn the_root_is_under_this_users_private_folder() {
        let root = root_dir().unwrap();
        assert_eq!(
            root,
            PathBuf::from(format!("/tmp/hippo-{}/iceoryx2/", uid()))
        );
        let parent = root.parent().unwrap();
        let meta = std::fs::symlink_metadata(parent).unwrap();
        assert_eq!(meta.permissions().mode() & 0o777, 0o700);
    }
}
