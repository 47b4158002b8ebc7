#!/usr/bin/env bash
# The benchmarks at full size, in priority order, within a time budget.
#
#   bash benchmarks/gpu.sh OUT_DIR [BUDGET_S=540]
#
# Each benchmark's output goes to OUT_DIR/NAME.md as it prints (a benchmark stopped at
# its own time limit keeps what it printed); one whose limit is more than the budget
# left is skipped and listed in OUT_DIR/skipped.txt. OUT_DIR/card.txt names the card.
#   ONLY="pi_step pi_sweep"   run only these (names as below)
#   SMOKE=1                   run `python3 -m benchmarks.NAME --smoke` instead (a CPU
#                             check of this script and of the benchmarks)
#   WHEELS=DIR                install the wheels in DIR offline first (default .whl, if
#                             present): MuJoCo for the simulation benchmark, which is
#                             skipped where `import mujoco.mjx` fails; the others need
#                             only JAX (and PyTorch for their baselines).
set -uo pipefail
out=${1:?usage: bash benchmarks/gpu.sh OUT_DIR [BUDGET_S]}
budget=${2:-540}
mkdir -p "$out"
out=$(cd "$out" && pwd)
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export PYTHONUNBUFFERED=1
start=$SECONDS
noise='^(WARNING|I0000|E0000|W0000)'

run() {  # run NAME LIMIT_S COMMAND...
  local name=$1 limit=$2 left
  shift 2
  if [[ -n ${ONLY:-} && " $ONLY " != *" $name "* ]]; then
    return
  fi
  left=$((budget - (SECONDS - start)))
  if ((left < limit)); then
    echo "skipped $name: ${left}s left, needs ${limit}s" | tee -a "$out/skipped.txt"
    return
  fi
  if [[ -n ${SMOKE:-} ]]; then set -- "$1" "$2" "$3" --smoke; fi  # python3 -m MODULE --smoke
  echo "== $name ($(date -u +%FT%TZ), limit ${limit}s): $*"
  { echo "\`$*\`"; echo; } >"$out/$name.md"
  timeout "$limit" "$@" 2>&1 | grep -Ev "$noise" | tee -a "$out/$name.md"
}

{ nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null \
  || echo "no NVIDIA card"; } | tee "$out/card.txt"
wheels=${WHEELS:-.whl}
if compgen -G "$wheels/*.whl" >/dev/null; then
  python3 -m pip install --quiet --no-index --no-deps "$wheels"/*.whl 2>&1 \
    | grep -v "^WARNING: Running" | tail -3
fi

run pi_step 200 python3 -m benchmarks.pi_step --variants brain --torch-forms eager,compile,cuda-graphs
run pi_sweep 150 python3 -m benchmarks.pi_sweep --sizes 64 --chunk 50 --repeats 2 \
  --decoder-dtype bfloat16
run pi_study 240 python3 -m benchmarks.pi_sweep --sizes none --study --chunk 50 \
  --repeats 2 --decoder-dtype bfloat16
run pc_train 200 python3 -m benchmarks.pc_train --torch-forms channels-last,cuda-graphs
run nn_resnet 150 python3 -m benchmarks.nn_resnet --torch-forms channels-last,cuda-graphs
run metrics 60 python3 -m benchmarks.metrics
if python3 -c "import mujoco.mjx" >/dev/null 2>&1; then
  run sim 120 python3 -m benchmarks.sim --batches 4096 --rows walk,camera --no-gl
else
  echo "skipped sim: no MuJoCo (import mujoco.mjx failed)" | tee -a "$out/skipped.txt"
fi
