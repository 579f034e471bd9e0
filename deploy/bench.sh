#!/usr/bin/env bash
# Runs the benches, appends each one's last stdout line (one JSON object) to
# benchmarks/results.jsonl with the commit, the date and the command, and rewrites the generated
# section of BENCHMARKS.md from that file. Run it on an otherwise idle machine.
#
#   ./deploy/bench.sh [NAME ...]     NAME: sim transport replay learner pipeline (default: all)
#
# HIPPO_BENCH_ROOT=DIR runs the benches of another checkout of hippo (built there, e.g. a
# `git worktree` of an older commit), recorded under that checkout's commit: the way to measure
# "before" and "after" on one machine. The results still go to this checkout's file.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
root="$(cd "${HIPPO_BENCH_ROOT:-$here}" && pwd)"
cd "$here"
./deploy/setup.sh --no-build >&2
cargo build --release -p hippo-tests --bin bench-report >&2
report="$here/target/release/bench-report"
if [ "$root" = "$here" ]; then
  cargo build --release --workspace --bins >&2
fi
commit=$(git -C "$root" rev-parse --short=12 HEAD)
# Uncommitted changes to code make the figures no commit's: say so in the record.
if ! git -C "$root" diff --quiet HEAD -- . ':(exclude)benchmarks' ':(exclude)BENCHMARKS.md'; then
  commit="$commit+dirty"
fi

# The matrix and vector units decide the learner's and the renderer's speed: name them.
simd=$(grep -m1 '^flags' /proc/cpuinfo | tr ' ' '\n' | grep -x -E 'amx_bf16|avx512_bf16|avx2' | tr '\n' ' ' | sed 's/ $//' || true)
machine="$(nproc)-core $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//') (${simd:-no avx2})"

command_of() {
  case "$1" in
    sim) echo "taskset -c 1 ./target/release/hippo-sim bench" ;;
    transport) echo "./target/release/transport-bench" ;;
    replay) echo "./target/release/replay-bench" ;;
    learner) echo "./target/release/learner-bench" ;;
    pipeline) echo "./deploy/run.sh --bench" ;;
    *) return 1 ;;
  esac
}

names=("$@")
[ ${#names[@]} -eq 0 ] && names=(sim transport replay learner pipeline)
for n in "${names[@]}"; do
  command_of "$n" >/dev/null || { echo "unknown bench $n (sim transport replay learner pipeline)" >&2; exit 2; }
done
for n in "${names[@]}"; do
  cmd=$(command_of "$n")
  echo "[bench] $n at $commit: $cmd" >&2
  out=$(mktemp)
  (cd "$root" && $cmd) | tee "$out" >&2
  tail -n 1 "$out" | "$report" append --file benchmarks/results.jsonl \
    --bench "$n" --commit "$commit" --command "$cmd" --date "$(date -u +%FT%TZ)" \
    --machine "$machine"
  rm -f "$out"
done
"$report" render --file benchmarks/results.jsonl --doc BENCHMARKS.md
echo "[bench] BENCHMARKS.md rewritten from benchmarks/results.jsonl" >&2
