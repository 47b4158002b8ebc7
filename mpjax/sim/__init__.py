"""Simulation: MJX quadruped, world assembly, ray-cast camera, scenes and datasets.

The package imports no submodule: ``import mpjax.sim.dataset`` (the shard reader) needs
NumPy and JAX only, while the simulator modules import MuJoCo and MJX (through
:mod:`mpjax.sim._mjx`, which keeps MJX's notice about its optional Warp backend off
stdout).
"""
