//! See hippo-build: an rpath to libtorch for every target of this crate.

fn main() {
    hippo_build::libtorch_rpath();
}
