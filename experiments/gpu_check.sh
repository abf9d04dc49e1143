#!/usr/bin/env bash
# The GPU check (issue 12, item 5): under 10 minutes on one GPU; writes experiments/RESULTS_gpu.md.
#
# It installs nothing. On the GPU machine, once:
#   python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[gpu,test]"
# then:
#   . .venv/bin/activate && bash experiments/gpu_check.sh
#
# Prints nvidia-smi and jax.devices(); times the compiled HPSO frame with 1, 32, 256 and 1024 trials batched
# (experiments/bench_batch.py: ms per call, frames/s summed over the batch, evaluations, compile seconds); runs
# the example end to end (`apsojax demo --trials 32`); writes both, with the GPU, machine and commit, to
# experiments/RESULTS_gpu.md (numbers also in RESULTS_gpu.json beside it). Each part has its own time limit
# and what finished is written even if a later part fails. Overrides: TRIALS="1 32", DEMO_TRIALS=32,
# OUT=FILE.md, ALLOW_CPU=1 (run without a GPU, e.g. to try the script: ALLOW_CPU=1 TRIALS=1 DEMO_TRIALS=2).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-experiments/RESULTS_gpu.md}
TRIALS=${TRIALS:-1 32 256 1024}
DEMO_TRIALS=${DEMO_TRIALS:-32}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
t_start=$(date +%s)

echo "== nvidia-smi"
nvidia-smi || echo "(no nvidia-smi)"
gpu=$(nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null | head -1)
echo "== jax.devices()"
backend=$(python -c 'import jax; print(jax.devices()); print(jax.default_backend())' | tee /dev/stderr | tail -1)
if [ "$backend" != gpu ] && [ -z "${ALLOW_CPU:-}" ]; then
  echo "gpu_check: JAX sees no GPU (backend: $backend); install with pip install -e \".[gpu,test]\"" >&2
  exit 1
fi

echo "== bench_batch --trials $TRIALS"
# shellcheck disable=SC2086  # TRIALS is a list of numbers
timeout 400 python experiments/bench_batch.py --trials $TRIALS --out "$tmp/bench.md" --json "${OUT%.md}.json"
bench_rc=$?

echo "== apsojax demo --trials $DEMO_TRIALS"
t0=$(date +%s)
timeout 170 apsojax demo --trials "$DEMO_TRIALS" --no-progress 2>&1 | tee "$tmp/demo.txt"
demo_rc=${PIPESTATUS[0]}
demo_s=$(($(date +%s) - t0))

{
  echo "# GPU check"
  echo
  echo "\`bash experiments/gpu_check.sh\` ($(date -u +%Y-%m-%d), $(($(date +%s) - t_start)) s in all); GPU: ${gpu:-none}; JAX backend: $backend."
  echo
  if [ "$bench_rc" -eq 0 ]; then cat "$tmp/bench.md"; else echo "bench_batch.py failed or ran past 400 s (exit $bench_rc)."; fi
  echo
  echo "## The example end to end (\`apsojax demo --trials $DEMO_TRIALS\`: APSO, 29 frames, $DEMO_TRIALS trials batched)"
  echo
  [ "$demo_rc" -eq 0 ] || echo "The demo failed or ran past 170 s (exit $demo_rc)."
  echo "$demo_s s wall for the whole command (imports, data, body calibration and compilation included):"
  echo
  echo '```'
  cat "$tmp/demo.txt"
  echo '```'
} >"$OUT"
echo "gpu_check: wrote $OUT"
[ "$bench_rc" -eq 0 ] && [ "$demo_rc" -eq 0 ]
