//! Bakes libtorch's library folder into every binary, test and bench of this crate (the actor links libtorch through the learner's model) as an rpath,
//! so they run without `LD_LIBRARY_PATH` (NOTES: the CPU libtorch lives in `.libtorch/lib`).
//!
//! `LIBTORCH` comes from `.cargo/config.toml` (`[env]`, made absolute by `relative = true`). On a
//! host that builds against a Python torch (`LIBTORCH_USE_PYTORCH=1`) there is no `LIBTORCH`; torch
//! is then found through the Python install, and nothing is emitted here.

use std::path::PathBuf;

fn main() {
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
    let lib = root.join("lib");
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
}
