"""Path integration: surrogate spikes, the five recurrent cells, the PI model,
pretraining.

``load_run(run_dir) -> (cfg, hparams, params)`` loads a trained run (e.g. as the frozen
PI of the predictive-coding model); see :mod:`mpjax.pi.train` for the run-directory
layout, :mod:`mpjax.pi.step` for the pure training step.
"""


def load_run(run_dir):
    """Load ``RUN_DIR/config.json`` + ``checkpoint.npz`` -> ``(PIConfig, PIHparams,
    params)``."""
    # imported here so that the modules the command line is built from (choices,
    # sweep.spec, sweep.cli) stay importable before JAX is configured
    from mpjax.pi.train import load_run as _load_run

    return _load_run(run_dir)


__all__ = ["load_run"]
