//! Shared by the build scripts of every crate that links libtorch (learner, actor, tests).
//!
//! Bakes libtorch's library folder into each binary, test and bench as an rpath, so they run
//! without `LD_LIBRARY_PATH` (the CPU libtorch lives in `.libtorch/lib`, see deploy/setup.sh).
//!
//! `LIBTORCH` comes from `.cargo/config.toml` (`[env]`, made absolute by `relative = true`). On a
//! host that builds against a Python torch (`LIBTORCH_USE_PYTORCH=1`) there is no `LIBTORCH`; torch
//! is then found through the Python install, and nothing is emitted here.

use std::path::PathBuf;

/// Call from `build.rs`: emits the rpath link argument for the calling package's targets.
pub fn libtorch_rpath() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-changed=build.rs");
    let Some(root) = std::env::var_os("LIBTORCH") else {
        println!(
            "cargo:warning=LIBTORCH is not set: no rpath emitted (set LD_LIBRARY_PATH to run)"
        );
        return;
    };
    let root = PathBuf::from(root);
    // A relative LIBTORCH (set by hand) is taken relative to the workspace root.
    let root = if root.is_absolute() {
        root
    } else {
        let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
        manifest.parent().map(|p| p.join(&root)).unwrap_or(root)
    };
    println!(
        "cargo:rustc-link-arg=-Wl,-rpath,{}",
        root.join("lib").display()
    );
}
