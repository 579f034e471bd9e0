#!/usr/bin/env bash
# Runs every check CI runs: setup (installs what is missing), formatting, clippy, all tests.
# Everything builds in release so build, clippy and tests share one set of compiled dependencies.
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/setup.sh --no-build
echo "[test] cargo fmt --check"
cargo fmt --all -- --check
echo "[test] cargo clippy --release --all-targets -- -D warnings"
cargo clippy --release --workspace --all-targets -- -D warnings
echo "[test] cargo build --release --workspace --bins"
# The system tests run the workspace's binaries (hippo-launch and the processes it starts):
# build them all first so no test runs a stale binary.
cargo build --release --workspace --bins
echo "[test] cargo test --release --workspace"
# Process tests spawn several processes each; two test binaries at a time suit 2 cores.
cargo test --release --workspace -- --test-threads "${HIPPO_TEST_THREADS:-2}"
