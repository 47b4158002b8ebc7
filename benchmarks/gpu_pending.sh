#!/usr/bin/env bash
# The GPU measurements still owed by the open issues, in priority order, each with its
# own time limit, so that one short GPU lease gets the most out of it.
#
#   bash benchmarks/gpu_pending.sh OUT_DIR [SECONDS]
#
# Writes one markdown/log file per step into OUT_DIR (partial output survives a step
# that hits its limit) and, last, the PI study reports as OUT_DIR/pi_study_reports.tgz.
# SECONDS (default 540) is the whole budget; steps that would start with less than
# their limit left are skipped and say so. Record the numbers with card and date in
# benchmarks/RESULTS.md.
set -uo pipefail
out=${1:?usage: bash benchmarks/gpu_pending.sh OUT_DIR [SECONDS]}
budget=${2:-540}
mkdir -p "$out"
cd "$(dirname "$0")/.."
export PYTHONUNBUFFERED=1
start=$SECONDS
filter='^(WARNING|I0000|E0000|W0000)'

step() {  # step NAME LIMIT_S COMMAND...
  local name=$1 limit=$2
  shift 2
  local left=$((budget - (SECONDS - start)))
  if ((left < limit)); then
    echo "skipped $name: ${left}s left, needs ${limit}s" | tee -a "$out/skipped.txt"
    return
  fi
  echo "== $name ($(date -u +%FT%TZ), limit ${limit}s)"
  timeout "$limit" "$@" 2>&1 | grep -Ev "$filter" | tee "$out/$name.md"
}

nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
# issue 2: fused vs autodiff PI step, bf16 decoder, PyTorch eager and compiled
step pi_train 150 python3 benchmarks/pi_train.py --variants brain,rate --unroll 20 \
  --gradient fused,autodiff --bf16 --torch-compile --repeats 5
step profile_pi 60 python3 benchmarks/profile_pi.py --top 25
# issue 6: sweep throughput and the projection of the whole study
step pi_sweep 120 python3 benchmarks/pi_sweep.py --sizes 1,8,32 --unroll 20 \
  --repeats 3 --no-unshared
# issue 5: PC step vs PyTorch, float32 (profiled) and bfloat16
step pc_train 90 python3 benchmarks/pc_train.py --chunk 0 --profile 3
step pc_train_bf16 70 python3 benchmarks/pc_train.py --dtype bfloat16 --chunk 0
# issue 6: as much of the PI study as the rest allows (one seed, 50k steps; training
# stops at its time budget, then evaluation and reports take up to ~150 s more)
left=$((budget - (SECONDS - start) - 30))
train_s=$((left - 150))
if ((train_s > 60)); then
  step pi_study "$left" python3 experiments/pi_study.py --seeds 1 --unroll 20 \
    --steps 50000 --time-budget "$train_s" --out /tmp/pi_study \
    --report /tmp/pi_study_reports
  tar czf "$out/pi_study_reports.tgz" -C /tmp pi_study_reports 2>/dev/null
else
  echo "skipped pi_study: ${left}s left" | tee -a "$out/skipped.txt"
fi
