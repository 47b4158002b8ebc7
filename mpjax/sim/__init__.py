"""Simulation: MJX quadruped, world assembly, ray-cast camera, scenes and datasets.

Robot, world and camera (``quadruped``, ``world``, ``camera``, ``render_gl``) import
JAX and MuJoCo lazily where they can, so ``import mpjax.sim`` stays cheap.
"""
