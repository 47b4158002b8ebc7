"""Strict JAX settings for every test (STYLE rule 10), set before JAX is first imported.

Four simulated host devices let sharding tests run on CPU.
"""

import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# One XLA compilation cache per test run, shared by the xdist workers and the child
# processes the scripts start: many tests compile the same programs (472 s with it,
# 521 s without, on 2 cores). Set MPJAX_TEST_XLA_CACHE to keep one across runs.
OWN_CACHE = "MPJAX_TEST_XLA_CACHE" not in os.environ  # False in xdist workers
if OWN_CACHE:
    os.environ["MPJAX_TEST_XLA_CACHE"] = tempfile.mkdtemp(prefix="mpjax-test-xla-")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.environ["MPJAX_TEST_XLA_CACHE"])
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
flags = os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in flags:
    flags += " --xla_force_host_platform_device_count=4"
# The tests' programs are tiny, so compiling dominates: without LLVM's optimisation
# passes the suite takes 472 s instead of 678 s on 2 cores (results agree to the tests'
# tolerances either way).
if "xla_backend_optimization_level" not in flags:
    flags += " --xla_backend_optimization_level=0"
os.environ["XLA_FLAGS"] = flags.strip()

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


def pytest_unconfigure(config):
    """A compilation cache this run made goes with it."""
    if OWN_CACHE and not hasattr(config, "workerinput"):
        shutil.rmtree(os.environ["MPJAX_TEST_XLA_CACHE"], ignore_errors=True)
