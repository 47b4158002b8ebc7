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
source "$(dirname "$0")/_gpu_lease.sh" "$@"
# issue 2: the PI step (separate / online / lattice loss, f32 / bf16 logits, the scan
# with its steps behind optimization barriers, the loss backward fenced) beside the
# PyTorch reference. The Pallas kernels measured slower in GPU run 9
# (benchmarks/RESULTS.md): add --pallas --pallas-loss to time them again.
step pi_train 260 python3 benchmarks/pi_train.py --variants brain --unroll 20 \
  --gradient fused --bf16 --online-loss --barrier --loss-fence --lattice-loss \
  --repeats 5
# later steps take the loss reduction and fence of the fastest bf16 case measured
# (LOSS="--loss-reduction lattice --loss-fence" forces them, for a lease that SKIPs
# pi_train); the recurrence is the default "auto" (scan-barrier on a GPU, measured
# faster in run 10) unless RECURRENCE names another
recur=${RECURRENCE:-auto}
loss=${LOSS:-$(python3 - "$out/pi_train.md" <<'PY'
import re, sys
# the per-case lines pi_train prints as each case ends (there even if it was cut off)
cases = re.findall(r"^# (mpjax brain .*decoder bfloat16.*): \{.*'steps_per_s': ([\d.]+)",
                   open(sys.argv[1]).read(), re.M)
if cases:
    name = max(cases, key=lambda c: float(c[1]))[0]
    reduction = next(w for w in ("lattice", "online", "separate") if w in name)
    print(f"--loss-reduction {reduction}" + (" --loss-fence" if "fenced" in name else ""))
PY
)}
loss=${loss:---loss-reduction online}
echo "recurrence $recur, loss '$loss' for the steps below" | tee "$out/recurrence.txt"
sweep="--sizes none --unroll 20 --repeats 2 --chunk 50 --decoder-dtype bfloat16 \
  --no-sequential --no-unshared --recurrence $recur $loss"
# issue 6: the real study's programs, one per (hidden, cells) shape as
# `pi_study.py --buckets` runs them, timed; the projection from measured rates
step study_shape 240 python3 benchmarks/pi_sweep.py $sweep --study shape
# issue 2: kernels of the fastest step (online loss, bf16 logits)
step profile_pi 80 python3 benchmarks/profile_pi.py --chunk 200 --chunks 2 --top 40 \
  --decoder-dtype bfloat16 --recurrence "$recur" $loss \
  --hlo "$out/pi_chunk_hlo.txt"
gzip -f "$out/pi_chunk_hlo.txt" 2>/dev/null
# issue 6: where the 64-config sweep step spends its time
step profile_sweep 90 python3 benchmarks/profile_pi.py --sweep 64 --chunk 20 \
  --chunks 2 --top 40 --decoder-dtype bfloat16 --recurrence "$recur" $loss \
  --hlo "$out/sweep_hlo.txt"
gzip -f "$out/sweep_hlo.txt" 2>/dev/null
# issue 6: the study as one program per place-cell count, and as ONE padded program
step study_cells 140 python3 benchmarks/pi_sweep.py $sweep --study cells
step study_none 80 python3 benchmarks/pi_sweep.py $sweep --study none
# issue 6: as much of the PI study as the rest allows (one seed, 50k steps, ONE padded
# program: in a lease of minutes the 7 extra compiles of --buckets cost more than the
# padding; training stops at its time budget, then evaluation and reports take ~240 s)
left=$(($(left_s) - 30))
train_s=$((left - 240))  # evaluation + the four reports took > 150 s on an H100
if ((train_s > 60)); then
  step pi_study "$left" python3 experiments/pi_study.py --seeds 1 \
    --unroll 20 --steps 50000 --time-budget "$train_s" --out /tmp/pi_study \
    --decoder-dtype bfloat16 --recurrence "$recur" $loss \
    --report /tmp/pi_study_reports
  tar czf "$out/pi_study_reports.tgz" -C /tmp pi_study_reports 2>/dev/null
else
  echo "skipped pi_study: ${left}s left" | tee -a "$out/skipped.txt"
fi
