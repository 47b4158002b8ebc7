"""`benchmarks/gpu_hlo.py`'s reading of optimised HLO: launches per run through loop
trip counts, a fusion charged only the slices it reads and the updates it writes in
place, dot FLOPs (fused, bare and cuBLAS)."""

import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_gpu_hlo():
    spec = importlib.util.spec_from_file_location(
        "gpu_hlo", ROOT / "benchmarks" / "gpu_hlo.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["gpu_hlo"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


hlo = _load_gpu_hlo()


# A scan of 5 steps over a [10, 4] f32 stack: each step reads row i (a dynamic slice,
# 16 bytes of the 160-byte stack), multiplies it by a [4, 8] weight (a fused dot,
# 2 * 8 * 4 FLOPs) and writes the [1, 8] result into row i of a [10, 8] output in
# place; after the loop one cuBLAS gemm [10, 8] x [8, 3] (2 * 10 * 3 * 8 FLOPs).
MODULE = """HloModule jit_program, is_scheduled=true

%fused_step (param_0: f32[10,4], param_1: s32[], param_2: f32[4,8], param_3: f32[10,8]) -> f32[10,8] {
  %param_0 = f32[10,4]{1,0} parameter(0)
  %param_1 = s32[] parameter(1)
  %constant_0 = s32[] constant(0)
  %dynamic-slice.1 = f32[1,4]{1,0} dynamic-slice(%param_0, %param_1, %constant_0), dynamic_slice_sizes={1,4}
  %param_2 = f32[4,8]{1,0} parameter(2)
  %dot.1 = f32[1,8]{1,0} dot(%dynamic-slice.1, %param_2), lhs_contracting_dims={1}, rhs_contracting_dims={0}
  %param_3 = f32[10,8]{1,0} parameter(3)
  ROOT %dynamic-update-slice.1 = f32[10,8]{1,0} dynamic-update-slice(%param_3, %dot.1, %param_1, %constant_0)
}

%body (carry: (s32[], f32[10,4], f32[4,8], f32[10,8])) -> (s32[], f32[10,4], f32[4,8], f32[10,8]) {
  %carry = (s32[], f32[10,4]{1,0}, f32[4,8]{1,0}, f32[10,8]{1,0}) parameter(0)
  %i = s32[] get-tuple-element(%carry), index=0
  %stack = f32[10,4]{1,0} get-tuple-element(%carry), index=1
  %w = f32[4,8]{1,0} get-tuple-element(%carry), index=2
  %out = f32[10,8]{1,0} get-tuple-element(%carry), index=3
  %step_fusion = f32[10,8]{1,0} fusion(%stack, %i, %w, %out), kind=kCustom, calls=%fused_step, metadata={op_name="jit(program)/while/body/dot_general"}
  %one = s32[] constant(1)
  %next = s32[] add(%i, %one)
  ROOT %tuple.1 = (s32[], f32[10,4]{1,0}, f32[4,8]{1,0}, f32[10,8]{1,0}) tuple(%next, %stack, %w, %step_fusion)
}

%cond (carry: (s32[], f32[10,4], f32[4,8], f32[10,8])) -> pred[] {
  %carry = (s32[], f32[10,4]{1,0}, f32[4,8]{1,0}, f32[10,8]{1,0}) parameter(0)
  %i = s32[] get-tuple-element(%carry), index=0
  %five = s32[] constant(5)
  ROOT %lt = pred[] compare(%i, %five), direction=LT
}

ENTRY %main (stack: f32[10,4], w: f32[4,8], out: f32[10,8], head: f32[8,3]) -> (f32[10,3], s8[1024]) {
  %stack = f32[10,4]{1,0} parameter(0)
  %w = f32[4,8]{1,0} parameter(1)
  %out = f32[10,8]{1,0} parameter(2)
  %head = f32[8,3]{1,0} parameter(3)
  %zero = s32[] constant(0)
  %init = (s32[], f32[10,4]{1,0}, f32[4,8]{1,0}, f32[10,8]{1,0}) tuple(%zero, %stack, %w, %out)
  %while.1 = (s32[], f32[10,4]{1,0}, f32[4,8]{1,0}, f32[10,8]{1,0}) while(%init), condition=%cond, body=%body, backend_config={"known_trip_count":{"n":"5"},"known_init_step":{"init":"0","step":"1"}}
  %result = f32[10,8]{1,0} get-tuple-element(%while.1), index=3
  ROOT %gemm = (f32[10,3]{1,0}, s8[1024]{0}) custom-call(%result, %head), custom_call_target="__cublas$gemm", backend_config={"gemm_backend_config":{"dot_dimension_numbers":{"lhs_contracting_dimensions":["1"],"rhs_contracting_dimensions":["0"],"lhs_batch_dimensions":[],"rhs_batch_dimensions":[]}}}
}
"""  # noqa: E501 - HLO lines as XLA prints them


def test_loop_kernels_are_charged_their_slices_and_in_place_updates():
    comps, entry = hlo.parse_module(MODULE)
    assert entry == "main"
    by_name = {k.name: k for k in hlo.kernels(comps, entry)}
    assert set(by_name) == {"step_fusion", "next", "lt", "gemm"}
    step = by_name["step_fusion"]
    assert (step.trips, step.in_step) == (5, True)
    # row of the stack (16) + the scalar index (4) + the weight (128) read, the
    # [1, 8] update (32) written; the [10, 8] output buffer is updated in place
    assert step.bytes == 16 + 4 + 128 + 32
    assert step.flops == 2 * 8 * 4
    assert (by_name["lt"].trips, by_name["next"].trips) == (5, 5)
    gemm = by_name["gemm"]
    assert (gemm.trips, gemm.in_step) == (1, False)
    assert gemm.flops == 2 * 10 * 3 * 8
    assert gemm.bytes == (10 * 8 + 8 * 3 + 10 * 3) * 4 + 1024
    totals = hlo.per_step(list(by_name.values()), n_steps=5, n_configs=1)
    assert totals["kernels per step"] == 3  # fusion, add, compare: the gemm is outside
    assert totals["GFLOP"] == pytest.approx(2 * 8 * 4 / 1e9)


def test_dot_flops_of_a_cpu_compiled_matmul():
    a, b = jnp.ones((64, 32)), jnp.ones((32, 16))
    text = jax.jit(lambda a, b: jnp.tanh(a @ b)).lower(a, b).compile().as_text()
    comps, entry = hlo.parse_module(text)
    found = hlo.kernels(comps, entry)
    assert sum(k.flops for k in found) == 2 * 64 * 16 * 32


def test_bad_options_are_named():
    assert hlo.parse_options("leak_grads=true loss_reduction=lattice") == {
        "leak_grads": True,
        "loss_reduction": "lattice",
    }
    with pytest.raises(ValueError, match="'time_major'"):
        hlo.parse_options("time_major")


SCATTER = """HloModule jit_scatter, is_scheduled=true

%add (a: f32[], b: f32[]) -> f32[] {
  %a = f32[] parameter(0)
  %b = f32[] parameter(1)
  ROOT %sum = f32[] add(%a, %b)
}

%fused_scatter (param_0: f32[100], param_1: s32[3,1], param_2: f32[3]) -> f32[100] {
  %param_0 = f32[100]{0} parameter(0)
  %param_1 = s32[3,1]{1,0} parameter(1)
  %param_2 = f32[3]{0} parameter(2)
  ROOT %scatter.1 = f32[100]{0} scatter(%param_0, %param_1, %param_2), update_window_dims={}, inserted_window_dims={0}, scatter_dims_to_operand_dims={0}, index_vector_dim=1, to_apply=%add
}

ENTRY %main (x: f32[100], i: s32[3,1], u: f32[3]) -> f32[100] {
  %x = f32[100]{0} parameter(0)
  %i = s32[3,1]{1,0} parameter(1)
  %u = f32[3]{0} parameter(2)
  ROOT %input_scatter_fusion = f32[100]{0} fusion(%x, %i, %u), kind=kInput, calls=%fused_scatter
}
"""  # noqa: E501 - HLO lines as XLA prints them


def test_an_in_place_scatter_is_charged_its_updates_not_its_operand():
    comps, entry = hlo.parse_module(SCATTER)
    (scatter,) = hlo.kernels(comps, entry)
    # indices (12) and updates (12) read; the 3 places read and written (2 x 12);
    # none of the other 97 elements of the [100] operand
    assert scatter.bytes == 12 + 12 + 2 * 12


def _body(*lines: str) -> list:
    """A fused computation's instructions from its HLO lines."""
    return [hlo.parse_instruction(line) for line in lines]


def test_a_slice_through_a_transpose_reads_its_share_and_a_gather_its_picks():
    body = _body(
        "  %p0 = bf16[20,8,16]{2,1,0} parameter(0)",
        "  %t = bf16[8,20,16]{2,1,0} transpose(%p0), dimensions={1,0,2}",
        "  %c = f32[8,20,16]{2,1,0} convert(%t)",
        "  %s = f32[8,1,16]{2,1,0} slice(%c), slice={[0:8], [3:4], [0:16]}",
        "  %p1 = f32[100,16]{1,0} parameter(1)",
        "  %i = s32[8,1]{1,0} parameter(2)",
        "  %g = f32[8,16]{1,0} gather(%p1, %i), offset_dims={1}, "
        "collapsed_slice_dims={0}, start_index_map={0}, index_vector_dim=1, "
        "slice_sizes={1,16}",
        "  %b = f32[8,1,16]{2,1,0} bitcast(%g)",
        "  ROOT %out = f32[8,1,16]{2,1,0} add(%s, %b)",
    )
    share = hlo.utilization(body)
    assert share["p0"] == pytest.approx(1 / 20)
    assert share["p1"] == pytest.approx(8 / 100)
    assert share["i"] == 1.0


def test_two_element_wise_users_of_one_slice_read_it_once_and_two_slices_add_up():
    # the backward step of the unrolled recurrence: one step's row of the stacked
    # forward states feeds two element-wise paths (x - m and clip(x)) that end in the
    # same slice; the kernel reads that row once, not twice
    body = _body(
        "  %p0 = f32[20,8]{1,0} parameter(0)",
        "  %m = f32[20,8]{1,0} parameter(1)",
        "  %d = f32[20,8]{1,0} subtract(%p0, %m)",
        "  %lo = f32[] constant(0)",
        "  %hi = f32[] constant(1)",
        "  %c = f32[20,8]{1,0} clamp(%lo, %p0, %hi)",
        "  %y = f32[20,8]{1,0} multiply(%d, %c)",
        "  %a = f32[1,8]{1,0} slice(%y), slice={[8:9], [0:8]}",
        "  %p2 = f32[20,8]{1,0} parameter(2)",
        "  %s1 = f32[1,8]{1,0} slice(%p2), slice={[3:4], [0:8]}",
        "  %s2 = f32[1,8]{1,0} slice(%p2), slice={[5:6], [0:8]}",
        "  %b = f32[1,8]{1,0} add(%s1, %s2)",
        "  ROOT %out = f32[1,8]{1,0} add(%a, %b)",
    )
    share = hlo.utilization(body)
    assert share["p0"] == pytest.approx(1 / 20)
    assert share["m"] == pytest.approx(1 / 20)
    assert share["p2"] == pytest.approx(2 / 20)
