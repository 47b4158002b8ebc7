"""Predictive-coding cognitive maps with self-motion constraints (paper
Methods, "Predictive coding", "Formulation of self-motion constraints", "Training and
evaluation").

Modules: :mod:`~mpjax.pc.model` (E, S, D_img, D_pos), :mod:`~mpjax.pc.losses`,
:mod:`~mpjax.pc.constraint` (none / velocity / rate-PI / brain-PI / oracle),
:mod:`~mpjax.pc.data` (window loader), :mod:`~mpjax.pc.step` (the pure training step),
:mod:`~mpjax.pc.train` (the host loop), :mod:`~mpjax.pc.evaluate`,
:mod:`~mpjax.pc.fit` (train-or-resume then evaluate), :mod:`~mpjax.pc.summary` (tables
and figures of evaluations), :mod:`~mpjax.pc.cli`. Import submodules directly (the CLI
imports JAX lazily).
"""
