#!/usr/bin/env bash
# Latency, throughput and accuracy on CUDA, for when a GPU machine is lent (about 8 minutes on one GPU).
#
#   bash benchmarks/gpu.sh            # from the repository root, in the project's environment
#
# Generates data/quickstart if it is missing (~20 s), runs benchmarks/latency.py at the quickstart
# sizes and at the paper's (224², FlowNet2-S with random weights) and benchmarks/throughput.py
# (--quick), all with --device cuda, then benchmarks/accuracy.py on the industry3 preset at its own
# size (data generation included) with a training budget per stage (ACCURACY_BUDGET, seconds),
# prints the figures and copies the JSON results to $OUT if set.
set -euo pipefail

cd "$(dirname "$0")/.."
if [[ -f .venv/bin/activate ]]; then
  # shellcheck disable=SC1091
  source .venv/bin/activate
fi

python - <<'PY'
import sys, torch
if not torch.cuda.is_available():
    sys.exit("benchmarks/gpu.sh: no CUDA device (torch.cuda.is_available() is False)")
print(f"CUDA device: {torch.cuda.get_device_name(0)}, torch {torch.__version__}")
PY
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
echo "host: $(hostname), $(nproc) cores, $(date -u +%FT%TZ), $(uptime)"

if [[ ! -d data/quickstart ]]; then
  echo "== vipr synth --preset quickstart --out data/quickstart"
  vipr synth --preset quickstart --out data/quickstart
fi

status=0
run() {
  echo "== $*"
  # timeout keeps one stuck step from eating the whole budget; the other steps still run.
  timeout "${STEP_TIMEOUT:-240}" "$@" || { echo "!! failed (exit $?): $*"; status=1; }
}
run python benchmarks/latency.py --device cuda --quick
run python benchmarks/latency.py --device cuda --quick --size paper
run python benchmarks/throughput.py --device cuda --quick --data data/quickstart
# Training seconds per stage: the whole accuracy run (data, seven stages, their tests, the fusion)
# takes about the sum plus two minutes.
read -r -a budget <<< "${ACCURACY_BUDGET:-apr=75 posenet=40 apr_lstm=40 rpr=25 pe=25 pe_online=20 e2e=25}"
STEP_TIMEOUT=420 run python benchmarks/accuracy.py --presets industry3 --accelerator gpu --threads 4 \
  --budget "${budget[@]}" --out runs/accuracy-cuda --data data/accuracy-cuda \
  --json benchmarks/results/accuracy_cuda.json

if [[ -n "${OUT:-}" ]]; then
  mkdir -p "$OUT"
  cp benchmarks/results/*cuda*.json "$OUT"/ 2>/dev/null || echo "!! no CUDA results to copy"
  echo "copied $(ls benchmarks/results/*cuda*.json 2>/dev/null | wc -l) result files to $OUT"
fi
exit "$status"
