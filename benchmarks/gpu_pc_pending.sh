#!/usr/bin/env bash
# The predictive-coding experiments owed by issue 5, sized for one short GPU lease.
#
#   run(command="bash benchmarks/gpu_pc_pending.sh $OUT [SECONDS]", carry=[".whl"])
#
# The device image has JAX with CUDA but not MuJoCo: the wheels in .whl/ (mujoco,
# mujoco-mjx and their pure-Python dependencies, git-ignored, carried) are installed
# first, offline. Then Fig. 5 (every self-motion source in the aliased twin rooms) at a
# reduced size: 32 robots x 1,000 frames of 64 x 64, 20,000-step PIs, 10 PC epochs
# (paper: 64 x 2,000, 500k, 200). Work and reports go to /tmp and come back as
# OUT/pc_reports.tgz; the log of each step is OUT/<step>.md. Re-running with the same
# --out reuses the dataset and the PIs it already made.
source "$(dirname "$0")/_gpu_lease.sh" "$@"
pip install --quiet --no-index --no-deps .whl/*.whl 2>&1 | tail -3 | tee "$out/install.md"
python3 -c "import mujoco, mujoco.mjx; print('mujoco', mujoco.__version__)" \
  | tee -a "$out/install.md"
step fig5 $(($(left_s) - 20)) python3 experiments/fig5_constraints.py --robots 32 \
  --steps 1000 --epochs 10 --pi-steps 20000 --no-progress --out /tmp/pc_work/fig5 \
  --report /tmp/pc_reports/fig5_constraints
tar czf "$out/pc_reports.tgz" -C /tmp pc_reports 2>/dev/null
