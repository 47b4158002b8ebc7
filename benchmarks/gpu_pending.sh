#!/usr/bin/env bash
# The GPU measurements still owed by the open issues, in priority order, each with its
# own time limit, so that one short GPU lease gets the most out of it.
#
#   bash benchmarks/gpu_pending.sh OUT_DIR [SECONDS]
#
# Writes one markdown/log file per step into OUT_DIR (partial output survives a step
# that hits its limit) and the PI study reports as OUT_DIR/pi_study_reports.tgz. Order:
# the time-major loss and the two-pass window loss against the defaults in the
# 64-config sweep (the faster of each is used below), the study in two programs, the
# loss passes against their yardsticks, the sweep's kernels, the study in one program
# per hidden size and by shape, then (with STUDY=run or STUDY=train) the PI study
# itself (all the budget but AFTER seconds), then pi_train. SECONDS (default 540) is
# the whole budget; steps that would start with less than their limit left are skipped
# and say so. Record the numbers with card and date in benchmarks/RESULTS.md.
source "$(dirname "$0")/_gpu_lease.sh" "$@"
# LOSS="--loss-reduction R" / RECURRENCE / LAYOUT="--time-major" override the defaults
# ("auto": on a GPU the window loss and the barrier scan, measured fastest in GPU runs
# 10-12)
recur=${RECURRENCE:-auto}
loss=${LOSS:-}
# issue 6: at 64 configurations, PIConfig.time_major (the loss on the scan's time-major
# states: no transposes, 13.3 us per config-step in run 12's sweep profile) and the
# "window-two-pass" loss (the log-sum-exp as two plain reductions instead of one online
# variadic one), each against the default (batch-major, "window") in one step; the
# faster of each pair is used below (LAYOUT / LOSS, if set, win)
sweep64="--sizes 64 --unroll 20 --repeats 2 --chunk 50 --decoder-dtype bfloat16 \
  --no-sequential --no-unshared --recurrence $recur"
step sweep_options 200 bash -c "for o in '--no-time-major $loss' '--time-major $loss' \
  '--no-time-major --loss-reduction window-two-pass'; do \
  python3 benchmarks/pi_sweep.py $sweep64 \$o ${SMOKE:+--smoke}; done"
picked=$(python3 benchmarks/_pick_options.py "$out/sweep_options.md")
layout=${LAYOUT-$([[ $picked == *--time-major* ]] && echo --time-major)}
if [[ -z $loss && $picked == *window-two-pass* ]]; then
  loss="--loss-reduction window-two-pass"
fi
loss="$loss $layout"
echo "recurrence $recur, loss '${loss:-auto}' for the steps below" | tee "$out/recurrence.txt"
sweep="--sizes none --unroll 20 --repeats 2 --chunk 50 --decoder-dtype bfloat16 \
  --no-sequential --no-unshared --recurrence $recur $loss"
# issue 6: the study in fewer, larger programs (run 12 by shape: 2.01 device-hours, the
# seven small shapes' programs of 9 trainings each 1.12 h of it, at 79-156 us per
# config-step, far from their floors): "two" = all 3600-cell trainings padded to 256 / 3600 and
# all others to 256 / 1600; "hidden" = one program per hidden size, cells padded
step study_two 130 python3 benchmarks/pi_sweep.py $sweep --study two
# issue 6: the loss passes (forward, forward + backward) against yardsticks on the same
# bf16 logits: one plain read, a maximum, a two-pass log-sum-exp (run 12's profile put
# the loss passes at ~3x their memory floor)
step parts 150 python3 benchmarks/pi_parts.py --decoder-dtype bfloat16 \
  --only logits,loss --repeats 3 $loss
# issue 6: the 64-config sweep's kernels with the window loss (run 12 profiled the
# lattice loss: 235.5 us per config-step under the profiler)
step profile_sweep 90 python3 benchmarks/profile_pi.py --sweep 64 --chunk 20 \
  --chunks 2 --top 40 --decoder-dtype bfloat16 --recurrence "$recur" $loss \
  --hlo "$out/sweep_hlo.txt"
gzip -f "$out/sweep_hlo.txt" 2>/dev/null || true
step study_hidden 130 python3 benchmarks/pi_sweep.py $sweep --study hidden
# issue 6: the real study's programs, one per (hidden, cells) shape as
# `pi_study.py --buckets` runs them, timed; the projection from measured rates (run 12,
# window loss: 2.01 device-hours)
step study_shape 240 python3 benchmarks/pi_sweep.py $sweep --study shape
# issue 6: with STUDY=run (or STUDY=train) as much of the PI study as the budget allows, less AFTER seconds
# (default 0) kept for the steps after it (440 s for both): one seed, STEPS (default
# 100k) steps, ONE padded program (in a lease of minutes the 7 extra compiles of
# --buckets cost more than the padding). The sweep lives in runs/pi_study_gpu, which a
# later call on the same warm machine resumes with the same settings: STUDY=train
# trains to the budget and only checkpoints, for a call that another follows
# (`STUDY=train SKIP="sweep_options parts profile_sweep" LAYOUT=<the first pick> bash
# benchmarks/gpu_pending.sh $OUT 580`); otherwise training stops 150 s before the end
# and the study is evaluated and its reports written (OUT/pi_study_reports.tgz; run 12:
# ~50 s for the evaluation at the stop and the reports). Its compiled programs are
# cached in runs/jax_cache, so a resuming call on the same machine does not compile
# them again (run 12: first chunk 9 s instead of ~25 s of compile)
left=$(($(left_s) - 30 - ${AFTER:-0}))
if [[ ${STUDY:-} == train ]]; then
  train_s=$((left - 30)) study_end=--train-only
else
  train_s=$((left - 150)) study_end=""  # the evaluation at the stop, the reports
fi
if [[ -n ${STUDY:-} ]] && ((train_s > 60)); then
  step pi_study "$left" env JAX_COMPILATION_CACHE_DIR="$PWD/runs/jax_cache" \
    python3 experiments/pi_study.py --seeds 1 \
    --unroll 20 --steps "${STEPS:-100000}" --time-budget "$train_s" --out runs/pi_study_gpu \
    --decoder-dtype bfloat16 --recurrence "$recur" $loss $study_end \
    --report /tmp/pi_study_reports
  if [[ -z $study_end && -d /tmp/pi_study_reports ]]; then
    tar czf "$out/pi_study_reports.tgz" -C /tmp pi_study_reports
  fi
else
  echo "skipped pi_study: STUDY='${STUDY:-}', ${left}s left" | tee -a "$out/skipped.txt"
fi
# issue 2: the time-major loss in the single-run step, beside the window loss that a
# GPU's "auto" runs (0.458 ms in run 12)
step pi_train 200 python3 benchmarks/pi_train.py --variants brain --unroll 20 \
  --gradient fused --bf16 --online-loss --barrier --loss-fence --window-loss \
  --time-major --no-torch --repeats 5
