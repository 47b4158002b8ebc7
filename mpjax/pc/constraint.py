"""Self-motion sources that constrain the predictive-coding model.

``CONSTRAINTS``:

* ``"none"``: plain predictive coding, ``L_total = L_img``.
* ``"velocity"``: the body-frame velocity ``[v_fwd, v_lat, yaw_rate]`` is fed to the
  sequence model S as an extra input (embedded and added to every token); no
  ``L_geo``. The paper's weakest form of self-motion information.
* ``"rate-pi"`` / ``"brain-pi"``: a frozen, pretrained PI module (an ``mpjax pi train``
  run directory) integrates the window's velocities from ``pos_1 = (0, 0)``; its place
  code ``p_t`` (and latent ``g_t``) are the targets of ``L_geo``. Both kinds run the
  same code: which recurrent cell the PI uses is data in its hparams; the two names only
  document (and check) which run is loaded.
* ``"oracle"``: the place code of the TRUE displacement from the window start (an upper
  bound on what a PI can supply).
* ``"oracle-absolute"``: a diagnostic, not the paper's constraint: the place code of
  the TRUE absolute position, the scene's bounds (``ConstraintConfig.bounds``, from the
  dataset's meta) mapped onto the place cells' arena. H(k), LCMC(k) and the probe score
  absolute position, so if this target does not sharply improve them the measuring
  chain is suspect.

Velocities become PI inputs and the oracle's true displacements by
:mod:`mpjax.motion.displacement` (midpoint rule, egocentric frame of the window's first
frame), times ``ConstraintConfig.velocity_scale`` (robot metres -> the PI's arena units;
the PI was pretrained in a 1.2 m square arena with per-step displacements in metres).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mpjax import motion
from mpjax.errors import require
from mpjax.motion.displacement import ego_displacements, true_displacements
from mpjax.pc.losses import GeoTarget, log_prob_from_code
from mpjax.pi import model as pi_model
from mpjax.pi.train import PISource, load_frozen_pi

CONSTRAINTS = ("none", "velocity", "rate-pi", "brain-pi", "oracle", "oracle-absolute")
PI_CONSTRAINTS = ("rate-pi", "brain-pi")
ORACLES = ("oracle", "oracle-absolute")
GEO_CONSTRAINTS = ("rate-pi", "brain-pi", "oracle", "oracle-absolute")


@dataclasses.dataclass(frozen=True)
class ConstraintConfig:
    """Static choice of the self-motion source.

    Attributes:
        kind: one of ``CONSTRAINTS``.
        pi_run: ``mpjax pi train`` run directory (``rate-pi`` / ``brain-pi``).
        velocity_scale: robot metres -> PI arena units (dimensionless).
        origin: ``pos_1`` in PI arena coordinates (m); the paper uses ``(0, 0)``.
        n_place: place-cell count of the oracle when no PI run is given.
        n_latent: width of the latent target (``n_g``); zeros for the oracle.
        bounds: ``(x_min, x_max, y_min, y_max)`` of the scene (m), for
            ``oracle-absolute`` (training takes them from the dataset's meta).
    """

    kind: str = "none"
    pi_run: str | None = None
    velocity_scale: float = 1.0
    origin: tuple[float, float] = (0.0, 0.0)
    n_place: int = 3600
    n_latent: int = 256
    bounds: tuple[float, ...] = ()

    def validate(self) -> None:
        require(
            self.kind in CONSTRAINTS,
            f"unknown constraint {self.kind!r} (choose from {', '.join(CONSTRAINTS)})",
        )
        require(
            self.velocity_scale > 0,
            f"velocity_scale must be > 0, got {self.velocity_scale}",
        )
        require(
            len(self.bounds) in (0, 4),
            f"bounds must be (x_min, x_max, y_min, y_max), got {self.bounds!r}",
        )
        if self.kind in PI_CONSTRAINTS:
            require(
                self.pi_run is not None,
                f"--constraint {self.kind} needs --pi PI_RUN (an `mpjax pi train` run)",
            )


class OracleSource(NamedTuple):
    """Place-cell centres and encoder settings for the oracle."""

    centres: jax.Array  # [n_p, 2] (m)


def pi_target(
    source: PISource,
    pi_cfg: Any,
    cfg: ConstraintConfig,
    velocity: jax.Array,
    time: jax.Array,
) -> GeoTarget:
    """Frozen-PI targets for one window.

    Args:
        source: the frozen PI (gradient is stopped on its params).
        pi_cfg: the PI's static ``PIConfig``.
        cfg: this constraint's config.
        velocity: ``[T, 3]`` body-frame velocities.
        time: ``[T]`` frame times (s).

    Returns:
        :class:`GeoTarget` with ``log_prob [T-1, n_p]`` (``p_2..p_T``) and
        ``latent [T-1, n_g]`` (``g_2..g_T``).
    """
    params = jax.lax.stop_gradient(source.params)
    hparams = jax.lax.stop_gradient(source.hparams)
    displacement = ego_displacements(velocity, time, cfg.velocity_scale)  # [T-1, 2]
    out = pi_model.apply(
        params, hparams, pi_cfg, displacement, jax.lax.stop_gradient(source.start_code)
    )
    logits = out.logits.astype(jnp.promote_types(out.logits.dtype, jnp.float32))
    log_prob = jax.nn.log_softmax(logits, axis=-1)
    if hasattr(hparams, "place_mask"):  # padded place cells carry no mass
        log_prob = jnp.where(hparams.place_mask > 0, log_prob, jnp.log(1e-30))
    return GeoTarget(
        jax.lax.stop_gradient(log_prob), jax.lax.stop_gradient(out.latent[1:])
    )


def oracle_target(
    source: OracleSource,
    place_cfg: Any,
    cfg: ConstraintConfig,
    position: jax.Array,
    heading: jax.Array,
) -> GeoTarget:
    """Oracle targets: the place code of the true displacement (one window).

    Args:
        source: place-cell centres (PI arena units).
        place_cfg: ``mpjax.motion.PlaceCellConfig`` (kernel widths).
        cfg: this constraint's config.
        position: ``[T, 2]`` world positions (m).
        heading: ``[T]`` world headings (rad).

    Returns:
        :class:`GeoTarget` with the oracle's ``log_prob [T-1, n_p]`` and zero latents.
    """
    rel = true_displacements(position, heading, cfg.velocity_scale)
    rel = rel + jnp.asarray(cfg.origin, rel.dtype)[None, :]
    # per position (motion.encode broadcasts [..., 1, 2] against [n_p, 2])
    code = jax.vmap(lambda p: motion.encode(p, source.centres, place_cfg))(rel)
    latent = jnp.zeros((rel.shape[0], cfg.n_latent), rel.dtype)
    return GeoTarget(log_prob_from_code(code), latent)


def absolute_target(
    source: OracleSource,
    place_cfg: Any,
    cfg: ConstraintConfig,
    position: jax.Array,
) -> GeoTarget:
    """Absolute-position oracle targets for one window: the place code of each frame's
    world position, the scene's ``cfg.bounds`` mapped onto the square arena of the
    place cells (centred, its longer side spanning ``place_cfg.arena_size``).

    Args:
        source: place-cell centres (arena units, centred on 0).
        place_cfg: ``mpjax.motion.PlaceCellConfig``.
        cfg: this constraint's config (``bounds`` set).
        position: ``[T, 2]`` world positions (m).

    Returns:
        :class:`GeoTarget` with ``log_prob [T-1, n_p]`` for frames ``2..T`` and zero
        latents.
    """
    x0, x1, y0, y1 = cfg.bounds
    centre = jnp.asarray([(x0 + x1) / 2, (y0 + y1) / 2], position.dtype)
    scale = place_cfg.arena_size / max(x1 - x0, y1 - y0)
    rel = (position[1:] - centre[None, :]) * scale
    code = jax.vmap(lambda p: motion.encode(p, source.centres, place_cfg))(rel)
    latent = jnp.zeros((rel.shape[0], cfg.n_latent), rel.dtype)
    return GeoTarget(log_prob_from_code(code), latent)


def load_pi_source(cfg: ConstraintConfig):
    """Load the frozen PI of ``cfg.pi_run`` on the host, started at ``cfg.origin``.

    Returns:
        ``(PISource, pi_cfg, place_cfg)`` (:func:`mpjax.pi.train.load_frozen_pi`).
    """
    return load_frozen_pi(cfg.pi_run, cfg.origin)


def _place_cfg_for(n_place: int) -> motion.PlaceCellConfig:
    return dataclasses.replace(motion.PlaceCellConfig(), n_place=n_place)


def make_oracle_source(cfg: ConstraintConfig):
    """Oracle centres from ``mpjax.motion`` (``cfg.n_place`` cells over the arena).

    Returns:
        ``(OracleSource, place_cfg)``.
    """
    place_cfg = _place_cfg_for(cfg.n_place)
    centres = jnp.asarray(motion.place_cell_centres(place_cfg))
    return OracleSource(centres), place_cfg
