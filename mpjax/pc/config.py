"""The settings of a PC training run (:class:`TrainConfig`), the paper's recipes and
the one builder that the command line and the experiments share (:func:`build`).

Recipes (``RECIPES``, paper Methods and Supp. Table 3):

* ``"simulation"``: SGD, Nesterov momentum, lr 0.1, weight decay 5e-6 (coupled, as
  ``torch.optim.SGD``), OneCycle lr (cosine; momentum cycled 0.95 -> 0.85 -> 0.95 as
  torch's ``OneCycleLR`` does by default), batch 16, 10-frame windows, 200 epochs.
* ``"real"``: Adam lr 1e-3 with OneCycle, 50 epochs (EDEN). The paper also initialises
  the encoder from ImageNet weights; none is available offline, so the encoder trains
  from scratch.

Precedence in :func:`build` (later wins): ``TrainConfig`` defaults, the recipe, the
smoke or CPU reduced-size preset, a TOML file, explicit values; then the dataset's
frame size and the snapshot window (the final tenth of the epochs, at most 20).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mpjax import config as config_lib
from mpjax.errors import require
from mpjax.pc import constraint as constraint_lib
from mpjax.pc import data as data_lib
from mpjax.pc import losses
from mpjax.pc import model as model_lib

RECIPES = ("simulation", "real")
OPTIMIZERS = ("sgd", "adam")
SCHEDULES = ("onecycle", "constant")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that fixes a PC training run (static).

    Attributes:
        model: the PC architecture.
        constraint: the self-motion source.
        geo_loss: ``"kl"`` (primary), ``"mse"`` or ``"mse-grid"``.
        kl_direction: ``"forward"`` (``KL(p || p_hat)``, default) or ``"paper"``
            (``KL(p_hat || p)`` as written); see :mod:`mpjax.pc.losses`.
        geo_reduction: the place term of ``L_geo`` over the cells: ``"sum"`` (the
            KL itself) or ``"mean"`` (divided by ``n_p``); see :mod:`mpjax.pc.losses`.
        lambda_geo: default ``lambda`` (a sweepable hparam; see :class:`PCHparams`).
        grid_weight: weight of the grid-alignment term of ``mse-grid``.
        recipe: ``"simulation"`` or ``"real"`` (sets the optimizer defaults via
            :func:`recipe_config`; recorded for the run's report).
        optimizer: ``"sgd"`` (Nesterov) or ``"adam"``.
        learning_rate: peak learning rate (OneCycle's ``max_lr``).
        momentum: SGD momentum when ``cycle_momentum`` is False.
        cycle_momentum: SGD momentum follows OneCycle's 0.95 -> 0.85 -> 0.95 cycle.
        weight_decay: L2 coefficient (coupled, as torch's SGD/Adam).
        schedule: ``"onecycle"`` or ``"constant"``.
        epochs: passes over the training windows.
        max_steps: stop after this many steps if > 0 (the schedule spans them).
        batch_size: windows per step.
        window_stride: frames between window starts (0: ``seq_len``, non-overlapping).
        val_fraction: held-out robots (or trailing fraction of a single trajectory).
        val_batches: validation batches per epoch (0: all).
        seed: initialisation and shuffling seed.
        checkpoint_every: steps between checkpoints (plus one at every epoch end).
        log_every: steps between progress-bar updates (one host sync each).
        prefetch: batches read ahead on the loader thread.
        snapshot_epochs: keep the parameters of the last this many epochs in
            ``RUN_DIR/snapshots/`` so that ``mpjax pc eval`` can average the metrics
            over the final epochs as the paper does (H, LCMC and next-image error over
            the final 10, position errors over the final 20); 0: none.
    """

    model: model_lib.PCConfig = model_lib.PCConfig()
    constraint: constraint_lib.ConstraintConfig = constraint_lib.ConstraintConfig()
    geo_loss: str = "kl"
    kl_direction: str = "forward"
    geo_reduction: str = "sum"
    lambda_geo: float = 0.2
    grid_weight: float = 1.0
    recipe: str = "simulation"
    optimizer: str = "sgd"
    learning_rate: float = 0.1
    momentum: float = 0.9
    cycle_momentum: bool = True
    weight_decay: float = 5e-6
    schedule: str = "onecycle"
    epochs: int = 200
    max_steps: int = 0
    batch_size: int = 16
    window_stride: int = 0
    val_fraction: float = 0.1
    val_batches: int = 0
    seed: int = 0
    checkpoint_every: int = 1000
    log_every: int = 20
    prefetch: int = 4
    snapshot_epochs: int = 20

    def validate(self) -> None:
        """Raise :class:`~mpjax.errors.UserError` naming the first bad value."""
        self.model.validate()
        self.constraint.validate()
        require(
            self.geo_loss in losses.GEO_LOSSES,
            f"unknown geo loss {self.geo_loss!r} (choose from "
            f"{', '.join(losses.GEO_LOSSES)})",
        )
        require(
            self.kl_direction in losses.KL_DIRECTIONS,
            f"kl_direction must be one of {losses.KL_DIRECTIONS}, "
            f"got {self.kl_direction!r}",
        )
        require(
            self.geo_reduction in losses.GEO_REDUCTIONS,
            f"geo_reduction must be one of {losses.GEO_REDUCTIONS}, "
            f"got {self.geo_reduction!r}",
        )
        require(self.lambda_geo >= 0, f"lambda must be >= 0, got {self.lambda_geo}")
        require(
            self.grid_weight >= 0, f"grid_weight must be >= 0, got {self.grid_weight}"
        )
        require(
            self.recipe in RECIPES,
            f"recipe must be one of {RECIPES}, got {self.recipe!r}",
        )
        require(
            self.optimizer in OPTIMIZERS,
            f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}",
        )
        require(
            self.schedule in SCHEDULES,
            f"schedule must be one of {SCHEDULES}, got {self.schedule!r}",
        )
        require(
            self.learning_rate > 0,
            f"learning_rate must be > 0, got {self.learning_rate}",
        )
        require(
            self.weight_decay >= 0,
            f"weight_decay must be >= 0, got {self.weight_decay}",
        )
        require(self.epochs >= 1, f"epochs must be >= 1, got {self.epochs}")
        require(self.max_steps >= 0, f"max_steps must be >= 0, got {self.max_steps}")
        require(self.batch_size >= 1, f"batch size must be >= 1, got {self.batch_size}")
        require(
            self.window_stride >= 0,
            f"window_stride must be >= 0, got {self.window_stride}",
        )
        require(
            0 <= self.val_fraction < 1,
            f"val_fraction must be in [0, 1), got {self.val_fraction}",
        )
        require(self.checkpoint_every >= 1, "checkpoint_every must be >= 1")
        require(self.log_every >= 1, "log_every must be >= 1")
        require(
            self.snapshot_epochs >= 0,
            f"snapshot_epochs must be >= 0, got {self.snapshot_epochs}",
        )

    @property
    def uses_geo(self) -> bool:
        return self.constraint.kind in constraint_lib.GEO_CONSTRAINTS


def recipe_config(recipe: str, base: TrainConfig | None = None) -> TrainConfig:
    """The paper's optimiser settings for ``recipe`` applied to ``base``."""
    base = TrainConfig() if base is None else base
    require(recipe in RECIPES, f"recipe must be one of {RECIPES}, got {recipe!r}")
    if recipe == "simulation":
        return dataclasses.replace(
            base,
            recipe=recipe,
            optimizer="sgd",
            learning_rate=0.1,
            weight_decay=5e-6,
            epochs=200,
            schedule="onecycle",
        )
    return dataclasses.replace(
        base,
        recipe=recipe,
        optimizer="adam",
        learning_rate=1e-3,
        weight_decay=0.0,
        epochs=50,
        schedule="onecycle",
    )


#: the smoke model's optimiser: in standardised pixel units the tiny model diverges
#: under the simulation recipe's SGD 0.1 (the paper-size model does not); Adam 3e-3
#: trains it
SMOKE_OPTIMIZER = dict(optimizer="adam", learning_rate=3e-3, weight_decay=0.0)


def smoke_config(base: TrainConfig | None = None) -> TrainConfig:
    """Tiny model, few steps, :data:`SMOKE_OPTIMIZER`: finishes in about a minute on
    CPU (a pipeline check, not the recipe)."""
    base = TrainConfig() if base is None else base
    model = model_lib.smoke_config(
        image_size=base.model.image_size if base.model.image_size <= 32 else 16,
        n_place=base.model.n_place if base.model.n_place <= 400 else 64,
        pos_hidden=base.model.pos_hidden if base.model.pos_hidden <= 64 else 32,
    )
    model = dataclasses.replace(model, seq_len=base.model.seq_len)
    return dataclasses.replace(
        base,
        model=model,
        epochs=min(base.epochs, 2),
        max_steps=base.max_steps or 30,
        checkpoint_every=10,
        log_every=5,
        val_batches=2,
        batch_size=min(base.batch_size, 8),
        **SMOKE_OPTIMIZER,
    )


def cpu_config(base: TrainConfig | None = None) -> TrainConfig:
    """``base`` with the CPU reduced-size model (:func:`mpjax.pc.model.cpu_config`);
    the optimiser recipe and the epochs stay ``base``'s."""
    base = TrainConfig() if base is None else base
    model = model_lib.cpu_config(
        image_size=min(base.model.image_size, 32),
        n_place=min(base.model.n_place, 900),
        pos_hidden=min(base.model.pos_hidden, 128),
    )
    model = dataclasses.replace(model, seq_len=base.model.seq_len)
    return dataclasses.replace(base, model=model)


def match_resolution(cfg: TrainConfig, data_dir, smoke: bool = False) -> TrainConfig:
    """``cfg`` with the dataset's frame size (UserError if the encoder cannot take it).

    The smoke model uses the ResNet "cifar" stem (no down-sampling) below 32 pixels and
    the standard stem (/4) from 32 pixels up, so its latent map stays small.
    """
    traj = data_lib.open_trajectories(data_dir)
    h, w = traj.resolution
    require(h == w, f"PC frames must be square, dataset has {h}x{w}")
    model = cfg.model
    if model.image_size != h:
        model = dataclasses.replace(model, image_size=h)
    if smoke:
        stem = "cifar" if h < 32 else "imagenet"
        model = dataclasses.replace(
            model, encoder=dataclasses.replace(model.encoder, stem=stem)
        )
    model.validate()
    return dataclasses.replace(cfg, model=model)


def build(
    data_dir: str | Path,
    *,
    recipe: str = "simulation",
    smoke: bool = False,
    cpu: bool = False,
    toml: str | Path | None = None,
    constraint: str | None = None,
    pi: str | Path | None = None,
    velocity_scale: float | None = None,
    **values,
) -> TrainConfig:
    """The :class:`TrainConfig` of a run on ``data_dir``: ``recipe``, the ``smoke`` or
    ``cpu`` preset, the ``toml`` file's keys, then ``constraint`` (``pi``: the frozen
    PI's run directory, ``velocity_scale``) and the top-level ``values`` that are not
    None (``geo_loss``, ``lambda_geo``, ``epochs``, ``seed``, ...); validated, with the
    dataset's frame size and the snapshot window of the final epochs."""
    cfg = recipe_config(recipe)
    if smoke:
        cfg = smoke_config(cfg)
    elif cpu:
        cfg = cpu_config(cfg)
    if toml:
        cfg = config_lib.from_dict(TrainConfig, config_lib.read_toml(toml), base=cfg)
    cfg = dataclasses.replace(cfg, **{k: v for k, v in values.items() if v is not None})
    ccfg = cfg.constraint
    for key, value in (
        ("kind", constraint),
        ("pi_run", None if pi is None else str(pi)),
        ("velocity_scale", velocity_scale),
    ):
        if value is not None:
            ccfg = dataclasses.replace(ccfg, **{key: value})
    cfg = dataclasses.replace(cfg, constraint=ccfg)
    cfg.validate()
    cfg = match_resolution(cfg, data_dir, smoke)
    window = min(20, cfg.epochs // 10)
    return dataclasses.replace(cfg, snapshot_epochs=window if window > 1 else 0)
