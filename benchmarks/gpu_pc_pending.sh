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
set -uo pipefail
out=${1:?usage: bash benchmarks/gpu_pc_pending.sh OUT_DIR [SECONDS]}
budget=${2:-540}
mkdir -p "$out"
cd "$(dirname "$0")/.."
export PYTHONUNBUFFERED=1
filter='^(WARNING|I0000|E0000|W0000)'
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
pip install --quiet --no-index --no-deps .whl/*.whl 2>&1 | tail -3 | tee "$out/install.md"
python3 -c "import mujoco, mujoco.mjx; print('mujoco', mujoco.__version__)" \
  | tee -a "$out/install.md"
left=$((budget - SECONDS - 20))
echo "== fig5 ($(date -u +%FT%TZ), limit ${left}s)"
timeout "$left" python3 experiments/fig5_constraints.py --robots 32 --steps 1000 \
  --epochs 10 --pi-steps 20000 --no-progress --out /tmp/pc_work/fig5 \
  --report /tmp/pc_reports/fig5_constraints 2>&1 | grep -Ev "$filter" | tee "$out/fig5.md"
tar czf "$out/pc_reports.tgz" -C /tmp pc_reports 2>/dev/null
