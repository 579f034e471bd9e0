#!/usr/bin/env bash
# One command on a fresh machine: set up (deploy/setup.sh installs libtorch and Debian packages and
# builds), then start a whole training run (replay server, learner, actors, Prometheus), print its
# progress, stop it cleanly and evaluate the last checkpoint on colon 3.
#
#   ./deploy/run.sh                 default run: HI-PPO on colon 1 with the scripted supervisor,
#                                   15 minutes (deploy/configs/default.toml)
#   ./deploy/run.sh --ci            reduced mode for 2 cores and a few minutes (deploy/configs/ci.toml)
#   ./deploy/run.sh --bench         fixed-time pipeline run; last line is one JSON object
#   ./deploy/run.sh --learning-bench   default training, then the final checkpoint with the policy
#                                   alone on colons 1 and 3 (deterministic and sampled,
#                                   --bench-episodes N, default 3); last line is one JSON object
#   ./deploy/run.sh --variant ppo   one of the paper's variants (Table 3), as its preset in
#                                   deploy/configs/variants/: ppo, eem, rpa, bcs, eem-rpa, eem-bcs,
#                                   rpa-bcs, hi-ppo (combines with --ci and --config)
#   ./deploy/run.sh --set algo.kl=false --duration-s 300    any config value, any launcher flag
#
# Ctrl-C stops the run in order (learner checkpoint, actors, replay snapshot) and leaves nothing in
# shared memory. Everything of a run is under runs/<run-id>/.
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/setup.sh
bench=0
for a in "$@"; do [ "$a" = "--bench" ] && bench=1; done
if [ "$bench" = 1 ]; then
  # The bench also reports the learner's standalone speed, so the ratio shows the bottleneck.
  standalone=$(./target/release/learner-bench --quick | tail -n 1)
  # The run's own output goes to stderr; the merged figures are the last line on stdout.
  log=$(mktemp)
  ./target/release/hippo-launch --ci "$@" | tee "$log" >&2
  pipeline=$(tail -n 1 "$log")
  rm -f "$log"
  python3 - "$pipeline" "$standalone" <<'PY'
import json, sys
p = json.loads(sys.argv[1]); s = json.loads(sys.argv[2])
# The standalone speed at the precision the run trained at ("auto": bf16 only where native).
auto = s.get("auto_precision", "bf16")
p["train_samples_per_s"] = s.get("train_samples_per_s" if auto == "bf16" else "train_samples_per_s_f32")
p["train_precision"] = auto
if p.get("train_samples_per_s"):
    p["pipeline_over_standalone"] = p["learner_samples_per_s"] / p["train_samples_per_s"]
print(json.dumps(p))
PY
else
  exec ./target/release/hippo-launch "$@"
fi
