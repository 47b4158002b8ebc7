"""`benchmarks.pc_profile`: its categories on a GPU-shaped trace, and a CPU run at
`--smoke` size that prints and writes the report."""

import importlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

HLO = """HloModule jit_train_step, is_scheduled=true

%fused_reduce (param_0: f32[160,32,32,64]) -> f32[64] {
  %param_0 = f32[160,32,32,64]{3,2,1,0} parameter(0)
  %constant = f32[] constant(0)
  ROOT %reduce.1 = f32[64]{0} reduce(%param_0, %constant), dimensions={0,1,2}, \
to_apply=%add, metadata={op_name="jit(train_step)/jvp(batch_norm)/reduce_sum"}
}

%fused_transpose (param_0.1: f32[4,8]) -> f32[8,4] {
  %param_0.1 = f32[4,8]{1,0} parameter(0)
  ROOT %transpose.1 = f32[8,4]{1,0} transpose(%param_0.1), dimensions={1,0}
}

%fused_sgd (param_0.2: f32[64], param_1.2: f32[64]) -> f32[64] {
  %param_0.2 = f32[64]{0} parameter(0)
  %param_1.2 = f32[64]{0} parameter(1)
  ROOT %multiply.9 = f32[64]{0} multiply(%param_0.2, %param_1.2), \
metadata={op_name="jit(train_step)/mul"}
}

%gemm_computation (p0: f32[16,48], p1: f32[48,16]) -> f32[16,16] {
  %p0 = f32[16,48]{1,0} parameter(0)
  %p1 = f32[48,16]{1,0} parameter(1)
  ROOT %dot.1 = f32[16,16]{1,0} dot(%p0, %p1), lhs_contracting_dims={1}, \
rhs_contracting_dims={0}, metadata={op_name="jit(train_step)/jvp(vmap())/dot_general"}
}

ENTRY %main.1 (p: f32[160,64,64,3], w: f32[7,7,3,64]) -> f32[64] {
  %p = f32[160,64,64,3]{3,2,1,0} parameter(0)
  %w = f32[7,7,3,64]{3,2,1,0} parameter(1)
  %cudnn-conv.1 = (f32[160,32,32,64]{3,2,1,0}, u8[0]{0}) custom-call(%p, %w), \
window={size=7x7 stride=2x2 pad=3_3x3_3}, dim_labels=b01f_01io->b01f, \
custom_call_target="__cudnn$convForward", \
metadata={op_name="jit(train_step)/jvp(conv2d)/conv_general_dilated"}
  %cudnn-conv-bw-filter.2 = (f32[3,3,64,64]{3,2,1,0}, u8[0]{0}) custom-call(%p, %p), \
window={size=3x3}, dim_labels=b01f_01io->b01f, \
custom_call_target="__cudnn$convBackwardFilter", \
metadata={op_name="jit(train_step)/transpose(jvp(conv_transpose2d))/conv_general_dilated"}
  %input_reduce_fusion = f32[64]{0} fusion(%p), kind=kInput, calls=%fused_reduce
  %transpose_fusion = f32[8,4]{1,0} fusion(%p), kind=kLoop, calls=%fused_transpose
  %loop_multiply_fusion = f32[64]{0} fusion(%p, %p), kind=kLoop, calls=%fused_sgd
  %gemm_fusion_dot = f32[16,16]{1,0} fusion(%p, %p), kind=kCustom, \
calls=%gemm_computation
  ROOT %out = f32[64]{0} copy(%loop_multiply_fusion)
}
""".replace("\\\n", "")


def _trace():
    """One step on a GPU: a stream line, a derived "XLA Ops" line, a host line."""

    def kernel(tid, name, op, ts, dur, module="jit_train_step"):
        args = {"hlo_module": module} if module else {}
        if op:
            args["hlo_op"] = op
        return dict(ph="X", pid=1, tid=tid, ts=ts, dur=dur, name=name, args=args)

    def label(kind, pid, name, tid=None):
        return dict(ph="M", pid=pid, tid=tid, name=kind, args={"name": name})

    return {
        "traceEvents": [
            label("process_name", 1, "/device:GPU:0"),
            label("process_name", 2, "/host:CPU"),
            label("thread_name", 1, "Stream #7(Compute)", 7),
            label("thread_name", 1, "XLA Ops", 9),
            kernel(7, "sm90_xmma_fprop_implicit_gemm_f32", "cudnn-conv.1", 0, 100),
            kernel(7, "sm90_xmma_wgrad_f32", "cudnn-conv-bw-filter.2", 100, 50),
            kernel(7, "input_reduce_fusion", "input_reduce_fusion", 160, 10),
            kernel(7, "transpose_fusion", "transpose_fusion", 170, 10),
            kernel(7, "loop_multiply_fusion", "loop_multiply_fusion", 180, 10),
            kernel(7, "gemm_fusion_dot", "gemm_fusion_dot", 190, 10),
            kernel(7, "MemcpyD2H", None, 200, 5, module=None),
            kernel(7, "other_program", "fusion.3", 205, 40, module="jit_other"),
            kernel(9, "cudnn-conv.1", "cudnn-conv.1", 0, 100),  # derived: skipped
            dict(ph="X", pid=2, tid=1, ts=0, dur=300, name="PjitFunction"),
        ]
    }


def _rows(lines):
    rows = {}
    for line in lines:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 5 and cells[1].replace(".", "").isdigit():
            rows[cells[0]] = float(cells[1])
    return rows


def test_gpu_trace_kernels_are_categorised_by_their_xla_ops():
    pc_profile = importlib.import_module("benchmarks.pc_profile")
    lines, totals = pc_profile.summarise(_trace(), HLO, 1, 0.3, 5)
    rows = _rows(lines)
    assert totals["events"] == 7  # the derived line and the other program left out
    assert rows["conv forward"] == 0.1
    assert rows["transposed conv backward"] == 0.05
    assert rows["BatchNorm / reductions"] == 0.01
    assert rows["matmul (attention, dense)"] == 0.01
    assert rows["optimizer (outside the gradient)"] == 0.01
    assert rows["transposes / copies"] == 0.015  # the transpose and the memcpy
    assert abs(rows["gaps (step wall - device busy)"] - 0.105) < 1e-9
    assert any("`cudnn-conv.1`" in line for line in lines)  # top kernels


def test_smoke_run_prints_and_writes_its_report(tmp_path):
    env = {
        **os.environ,
        "JAX_PLATFORMS": "cpu",
        "XLA_FLAGS": "--xla_backend_optimization_level=0",
    }
    out = tmp_path / "profile.md"
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks.pc_profile", "--smoke", "--out", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    report = out.read_text()
    assert report in result.stdout
    assert "(cpu), jax " in report and "GFLOP" in report and "TFLOP/s" in report
    rows = _rows(report.splitlines())
    assert rows["conv forward"] > 0 and rows["elementwise fusions"] > 0
    assert "Top 15 kernels by total time" in report
