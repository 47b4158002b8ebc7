"""Strict JAX settings for every test (STYLE rule 10), set before JAX is first imported.

Four simulated host devices let sharding tests run on CPU.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
flags = os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in flags:
    os.environ["XLA_FLAGS"] = (
        flags + " --xla_force_host_platform_device_count=4"
    ).strip()

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_debug_key_reuse", True)

# The modules that take longest on 2 cores run first: with `--dist loadscope` (the
# README's test command) each module goes whole to one worker, so the long ones start
# early and the two workers finish close together.
LONGEST_FIRST = (
    "test_pc_study.py",
    "test_sweep.py",
    "test_pi_fused.py",
    "test_pc_group.py",
    "test_fig4cd_zero_shot.py",
    "test_quickstart.py",
    "test_grids.py",
    "test_pc_train.py",
    "test_benchmark_scripts.py",
)


def pytest_collection_modifyitems(config, items):
    """Longest modules first; every other test keeps pytest's order (a stable sort)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
