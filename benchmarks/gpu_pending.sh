#!/usr/bin/env bash
# The GPU measurements still owed by the open issues, in priority order, each with its
# own time limit, so that one short GPU lease gets the most out of it.
#
#   bash benchmarks/gpu_pending.sh OUT_DIR [SECONDS]
#
# Writes one markdown/log file per step into OUT_DIR (partial output survives a step
# that hits its limit) and the PI study reports as OUT_DIR/pi_study_reports.tgz. Order:
# the loss comparison, the partial PI study (all the budget but AFTER seconds; STUDY=train
# for a call that another resumes), then pi_train / study_shape / profile_sweep.
# SECONDS (default 540) is the whole budget; steps that would start with less than
# their limit left are skipped and say so. Record the numbers with card and date in
# benchmarks/RESULTS.md.
source "$(dirname "$0")/_gpu_lease.sh" "$@"
# issue 6 (and 2): the window loss (the code on each position's window of cells; CPU
# 80 vs 129 ms per paper-size loss forward + backward against the lattice loss) against
# the lattice loss a sweep's "auto" runs on a GPU, at 64 configurations; the faster
# one is used by the sweep steps below unless LOSS names one
recur=${RECURRENCE:-auto}
sweep64="--sizes 64 --unroll 20 --repeats 2 --chunk 50 --decoder-dtype bfloat16 \
  --no-sequential --no-unshared --recurrence $recur"
step sweep_loss 130 bash -c "for r in lattice window; do \
  python3 benchmarks/pi_sweep.py $sweep64 --loss-reduction \$r ${SMOKE:+--smoke}; done"
loss=${LOSS:-$(python3 - "$out/sweep_loss.md" <<'PY'
import re, sys
try:
    text = open(sys.argv[1]).read()
except OSError:
    sys.exit()
rates = {}  # loss reduction -> config-steps/s of its 64-config sweep
for part in text.split("device: ")[1:]:
    name = re.search(r"loss reduction (\w+)", part)
    row = re.search(r"^\| 64 \| vmapped sweep \| [\d.]+ \| [\d.]+ \| ([\d,]+) \|", part, re.M)
    if name and row:
        rates[name.group(1)] = float(row.group(1).replace(",", ""))
if rates:
    print(f"--loss-reduction {max(rates, key=rates.get)}")
PY
)}
echo "recurrence $recur, loss '${loss:-auto}' for the steps below" | tee "$out/recurrence.txt"
# issue 6: then as much of the PI study as the budget allows, less AFTER seconds
# (default 0) kept for the measurement steps after it (~530 s for all three): one seed,
# STEPS (default 100k) steps, ONE padded program (in a lease of minutes the 7 extra compiles of
# --buckets cost more than the padding). The sweep lives in runs/pi_study_gpu, which a
# later call on the same warm machine resumes: STUDY=train trains to the budget and
# only checkpoints, for a call that another follows (`STUDY=train SKIP=sweep_loss
# LOSS=... bash benchmarks/gpu_pending.sh $OUT 580`); otherwise training stops ~240 s
# before the end and the study is evaluated and its reports written
# (OUT/pi_study_reports.tgz). Its compiled programs are cached in runs/jax_cache, so a
# resuming call on the same machine does not compile them again
left=$(($(left_s) - 30 - ${AFTER:-0}))
if [[ ${STUDY:-} == train ]]; then
  train_s=$((left - 30)) study_end=--train-only
else
  train_s=$((left - 240)) study_end=""  # evaluation + the reports took > 150 s on an H100
fi
if ((train_s > 60)); then
  step pi_study "$left" env JAX_COMPILATION_CACHE_DIR="$PWD/runs/jax_cache" \
    python3 experiments/pi_study.py --seeds 1 \
    --unroll 20 --steps "${STEPS:-100000}" --time-budget "$train_s" --out runs/pi_study_gpu \
    --decoder-dtype bfloat16 --recurrence "$recur" $loss $study_end \
    --report /tmp/pi_study_reports
  if [[ -z $study_end && -d /tmp/pi_study_reports ]]; then
    tar czf "$out/pi_study_reports.tgz" -C /tmp pi_study_reports
  fi
else
  echo "skipped pi_study: ${left}s left" | tee -a "$out/skipped.txt"
fi
# measurements after the study (SKIP=pi_study or AFTER=530 to run them)
# issue 2: the window loss in the single-run step, beside the fenced online loss
# (0.496 ms in run 11) that a single run's "auto" picks
step pi_train 200 python3 benchmarks/pi_train.py --variants brain --unroll 20 \
  --gradient fused --bf16 --online-loss --barrier --loss-fence --window-loss \
  --no-torch --repeats 5
# issue 6: the real study's programs, one per (hidden, cells) shape as
# `pi_study.py --buckets` runs them, timed; the projection from measured rates. The
# defaults are what GPU run 11 measured fastest (benchmarks/RESULTS.md): the barrier
# scan, the fenced loss backward and, in a sweep, the lattice loss, or the window loss
# if sweep_loss found it faster; LOSS / RECURRENCE override them
sweep="--sizes none --unroll 20 --repeats 2 --chunk 50 --decoder-dtype bfloat16 \
  --no-sequential --no-unshared --recurrence $recur $loss"
step study_shape 240 python3 benchmarks/pi_sweep.py $sweep --study shape
# issue 6: the 64-config sweep's kernels with that loss (run 11 profiled the online one)
step profile_sweep 90 python3 benchmarks/profile_pi.py --sweep 64 --chunk 20 \
  --chunks 2 --top 40 --decoder-dtype bfloat16 --recurrence "$recur" $loss \
  --hlo "$out/sweep_hlo.txt"
gzip -f "$out/sweep_hlo.txt" 2>/dev/null
