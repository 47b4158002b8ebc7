#!/usr/bin/env bash
# The predictive-coding figure runs (Fig. 5 first), sized for one short GPU lease.
#
#   run(command="bash benchmarks/gpu_pc_pending.sh $OUT [SECONDS]", carry=[".whl"])
#
# The device image has JAX with CUDA but not MuJoCo: the wheels in .whl/ (mujoco,
# mujoco-mjx and their pure-Python dependencies, git-ignored, carried) are installed
# first, offline. Then (issue 2) the PI step once more beside PyTorch, to measure what
# changed since the lease's last run, and Fig. 5 (every self-motion source in the
# aliased twin rooms) at a reduced size: 16 robots x 1,000 frames of 64 x 64,
# 10,000-step PIs, 10 PC epochs (paper: 64 x 2,000, 500k, 200). Work and reports go
# to /tmp; the reports come back as OUT/pc_reports.tgz and, should the step run out
# of time, the small files of the work directory (eval.json, metrics, configs) as
# OUT/pc_work_small.tgz. The log of each step is OUT/<step>.md. Re-running with the
# same --out reuses the dataset and the PIs it already made.
source "$(dirname "$0")/_gpu_lease.sh" "$@"
# the image's `pip` belongs to another interpreter than `python3`
python3 -m pip install --quiet --no-index --no-deps .whl/*.whl 2>&1 | grep -v "^WARNING: Running" \
  | tail -3 | tee "$out/install.md"
python3 -c "import mujoco, mujoco.mjx; print('mujoco', mujoco.__version__)" \
  | tee -a "$out/install.md"
step pi_train 75 python3 benchmarks/pi_train.py --variants brain --unroll 20 \
  --gradient fused --bf16 --repeats 5
step fig5 $(($(left_s) - 25)) python3 experiments/fig5_constraints.py --robots 16 \
  --steps 1000 --epochs 10 --pi-steps 10000 --no-progress --out /tmp/pc_work/fig5 \
  --sources none,brain-pi,rate-pi,velocity,oracle \
  --report /tmp/pc_reports/fig5_constraints
tar czf "$out/pc_reports.tgz" -C /tmp pc_reports 2>/dev/null
(cd /tmp && find pc_work \( -name '*.json' -o -name '*.csv' -o -name '*.md' \) \
  -size -2M -print0 | tar czf "$out/pc_work_small.tgz" --null -T - 2>/dev/null)
