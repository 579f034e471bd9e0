#!/usr/bin/env bash
# Idempotent setup for a fresh machine of this kind (Debian, Rust toolchain present).
#
# Installs what is missing and nothing else:
#   * Debian packages the build and tests need (prometheus for the end-to-end scrape test,
#     chromium and chromium-driver for the live console's browser test);
#   * libtorch 2.13.0 for tch 0.26 into `.libtorch/` (git-ignored):
#       - CPU hosts: a CPU-only libtorch cut out of the PyPI torch wheel (no libtorch zip site is
#         reachable here). libtorch_cpu.so still needs libcudart/libcupti at load time; they come
#         from two small nvidia wheels. `lib/libtorch.so` links to libtorch_cpu.so so torch-sys
#         links the CPU parts only.
#       - hosts where `nvidia-smi` works may use the full CUDA torch instead: see README
#         ("GPU hosts"); this script always installs the CPU build, which works everywhere.
# A second run finds everything in place, prints one line and returns in seconds.
#
# Flags: --no-build  only install, do not run `cargo build`.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
TORCH_VERSION=2.13.0
CUDART_VERSION=13.0.96
CUPTI_VERSION=13.0.85
LT="$ROOT/.libtorch"
BUILD=1
for a in "$@"; do
  case "$a" in
    --no-build) BUILD=0 ;;
    *) echo "setup.sh: unknown flag $a" >&2; exit 2 ;;
  esac
done

log() { echo "[setup] $*"; }

# --- Debian packages -------------------------------------------------------------------------
need_pkgs=()
command -v prometheus >/dev/null 2>&1 || need_pkgs+=(prometheus)
command -v unzip >/dev/null 2>&1 || need_pkgs+=(unzip)
command -v g++ >/dev/null 2>&1 || need_pkgs+=(g++)
command -v chromium >/dev/null 2>&1 || need_pkgs+=(chromium)
command -v chromedriver >/dev/null 2>&1 || need_pkgs+=(chromium-driver)
if [ ${#need_pkgs[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    log "installing Debian packages: ${need_pkgs[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_pkgs[@]}" >/dev/null
    # The Debian package starts a system-wide prometheus on :9090; hippo runs its own per run.
    if command -v systemctl >/dev/null 2>&1; then systemctl disable --now prometheus >/dev/null 2>&1 || true; fi
    pkill -x prometheus >/dev/null 2>&1 || true
  else
    log "missing packages ${need_pkgs[*]} (not root or no apt-get): tests that need them will fail"
  fi
fi

# --- libtorch --------------------------------------------------------------------------------
if [ -f "$LT/.complete-$TORCH_VERSION" ]; then
  log "libtorch $TORCH_VERSION present in .libtorch/"
else
  log "installing CPU libtorch $TORCH_VERSION into .libtorch/ (from the PyPI wheels)"
  rm -rf "$LT"
  mkdir -p "$LT/lib" "$LT/wheels"
  PY=$(command -v python3)
  "$PY" -m pip download -q --no-deps --only-binary=:all: -d "$LT/wheels" \
    "torch==$TORCH_VERSION" "nvidia-cuda-runtime==$CUDART_VERSION" "nvidia-cuda-cupti==$CUPTI_VERSION"
  tw=$(ls "$LT"/wheels/torch-*.whl)
  (cd "$LT/wheels" && unzip -q -o "$tw" 'torch/lib/libtorch_cpu.so' 'torch/lib/libc10.so' \
      'torch/lib/libgomp*' 'torch/include/*')
  mv "$LT/wheels/torch/include" "$LT/include"
  mv "$LT"/wheels/torch/lib/* "$LT/lib/"
  for w in "$LT"/wheels/nvidia_cuda_runtime*.whl "$LT"/wheels/nvidia_cuda_cupti*.whl; do
    (cd "$LT/wheels" && unzip -q -o "$w" 'nvidia/*/lib/*')
  done
  find "$LT/wheels/nvidia" -name 'libcudart.so*' -exec cp -a {} "$LT/lib/" \;
  find "$LT/wheels/nvidia" -name 'libcupti.so*' -exec cp -a {} "$LT/lib/" \;
  ln -sf libtorch_cpu.so "$LT/lib/libtorch.so"
  rm -rf "$LT/wheels"
  touch "$LT/.complete-$TORCH_VERSION"
  log "libtorch installed: $(du -sh "$LT" | cut -f1)"
fi

if [ "$BUILD" = 1 ]; then
  log "cargo build --workspace --release"
  cargo build --workspace --release --quiet
fi
