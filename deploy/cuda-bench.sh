#!/usr/bin/env bash
# The CUDA path's check: build learner-bench against a CUDA libtorch and time it on the GPU.
#
#   ./deploy/cuda-bench.sh [learner-bench flags]
#
# Needs a working `nvidia-smi`, Python 3 with venv + pip, and either PyPI or a folder of wheels
# (TORCH_WHEEL_DIR: torch 2.13.0 and its nvidia-* dependencies, from `pip download torch==2.13.0`
# on a machine with network). Installs the CUDA torch into .venv-cuda/ and builds into
# target-cuda/ (both git-ignored), so the CPU build in .libtorch/ and target/ is untouched.
# The last stdout line is learner-bench's JSON, with "device": "Cuda(0)"; the training figures are
# bf16 and f32 on the GPU, the inference figures too.
set -euo pipefail
cd "$(dirname "$0")/.."
TORCH_VERSION=2.13.0
VENV=.venv-cuda

if ! nvidia-smi -L >&2; then
  echo "cuda-bench: nvidia-smi does not work here: no GPU to run on" >&2
  exit 2
fi
if [ ! -f "$VENV/.complete-$TORCH_VERSION" ]; then
  echo "[cuda-bench] installing CUDA torch $TORCH_VERSION into $VENV/" >&2
  rm -rf "$VENV"
  python3 -m venv "$VENV"
  if [ -n "${TORCH_WHEEL_DIR:-}" ]; then
    "$VENV/bin/pip" install -q --no-index --find-links "$TORCH_WHEEL_DIR" "torch==$TORCH_VERSION"
  else
    "$VENV/bin/pip" install -q "torch==$TORCH_VERSION"
  fi
  touch "$VENV/.complete-$TORCH_VERSION"
fi
TORCH_DIR=$("$VENV/bin/python" -c 'import os, torch; print(os.path.dirname(torch.__file__))')
"$VENV/bin/python" -c 'import torch; assert torch.cuda.is_available(), "torch sees no GPU"' >&2
# The wheel's torch/ folder is a libtorch (lib/ and include/); LIBTORCH in the environment wins
# over .cargo/config.toml's, and hippo-build bakes $LIBTORCH/lib into the binary's rpath.
export LIBTORCH="$TORCH_DIR"
export CARGO_TARGET_DIR=target-cuda
echo "[cuda-bench] building learner-bench against $LIBTORCH" >&2
cargo build --release -p hippo-learner --bin learner-bench >&2
exec target-cuda/release/learner-bench --device cuda "$@"
