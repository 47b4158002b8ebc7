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

Velocities from the robot: ``velocity[t] = [v_fwd, v_lat, yaw_rate]`` (body frame,
m/s and rad/s) sampled at frame ``t`` drives the interval ``t -> t+1`` of length
``dt_t = time[t+1] - time[t]``. The heading is integrated from 0 at the window start,
``psi_{t+1} = psi_t + yaw_rate_t dt_t``, and the displacement of the interval is
``R(psi_t + yaw_rate_t dt_t / 2) [v_fwd_t, v_lat_t] dt_t`` (midpoint rule), in the
egocentric frame of the window's first frame (x = forward at frame 1). It is multiplied
by ``ConstraintConfig.velocity_scale`` (dimensionless) to convert robot metres into the
PI's arena units (the PI was pretrained in a 1.2 m square arena with per-step
displacements in metres; ``velocity_scale = 1`` keeps metres). The oracle uses the
same frame and scale: ``scale * R(-heading_1) (position_t - position_1)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mpjax import motion
from mpjax.errors import require
from mpjax.pc.losses import GeoTarget, log_prob_from_code
from mpjax.pi import load_run
from mpjax.pi import model as pi_model

CONSTRAINTS = ("none", "velocity", "rate-pi", "brain-pi", "oracle")
PI_CONSTRAINTS = ("rate-pi", "brain-pi")
GEO_CONSTRAINTS = ("rate-pi", "brain-pi", "oracle")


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
    """

    kind: str = "none"
    pi_run: str | None = None
    velocity_scale: float = 1.0
    origin: tuple[float, float] = (0.0, 0.0)
    n_place: int = 3600
    n_latent: int = 256

    def validate(self) -> None:
        require(
            self.kind in CONSTRAINTS,
            f"unknown constraint {self.kind!r} (choose from {', '.join(CONSTRAINTS)})",
        )
        require(
            self.velocity_scale > 0,
            f"velocity_scale must be > 0, got {self.velocity_scale}",
        )
        if self.kind in PI_CONSTRAINTS:
            require(
                self.pi_run is not None,
                f"--constraint {self.kind} needs --pi PI_RUN (an `mpjax pi train` run)",
            )


class PISource(NamedTuple):
    """A frozen PI module: its params and hparams (array pytrees) and static cfg."""

    params: Any
    hparams: Any
    start_code: jax.Array  # [n_p] place code of pos_1


class OracleSource(NamedTuple):
    """Place-cell centres and encoder settings for the oracle."""

    centres: jax.Array  # [n_p, 2] (m)


def rotation(angle: jax.Array) -> jax.Array:
    """``[2, 2]`` rotation matrix by ``angle`` (rad), counter-clockwise."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])


def ego_displacements(
    velocity: jax.Array, time: jax.Array, scale: float | jax.Array = 1.0
) -> jax.Array:
    """Per-step displacements of one window in the first frame's egocentric frame.

    Args:
        velocity: ``[T, 3]`` body frame ``[v_fwd, v_lat, yaw_rate]`` (m/s, m/s, rad/s).
        time: ``[T]`` frame times (s).
        scale: robot metres -> PI arena units.

    Returns:
        ``[T-1, 2]`` displacement of each interval ``t -> t+1`` (PI units), see the
        module docstring for the integration rule.
    """
    dt = time[1:] - time[:-1]  # [T-1]
    yaw = velocity[:-1, 2] * dt  # [T-1] heading change of each interval
    heading = jnp.concatenate([jnp.zeros((1,), yaw.dtype), jnp.cumsum(yaw)[:-1]])
    mid = heading + 0.5 * yaw  # [T-1]
    body = velocity[:-1, :2] * dt[:, None]  # [T-1, 2]
    cos, sin = jnp.cos(mid), jnp.sin(mid)
    world = jnp.stack(
        [cos * body[:, 0] - sin * body[:, 1], sin * body[:, 0] + cos * body[:, 1]],
        axis=-1,
    )
    return world * scale


def true_displacements(
    position: jax.Array, heading: jax.Array, scale: float | jax.Array = 1.0
) -> jax.Array:
    """True positions of frames ``2..T`` relative to frame 1, in its egocentric frame.

    Args:
        position: ``[T, 2]`` world positions (m).
        heading: ``[T]`` world headings (rad).
        scale: robot metres -> PI arena units.

    Returns:
        ``[T-1, 2]`` ``scale * R(-heading_1) (position_t - position_1)``.
    """
    rel = position[1:] - position[:1]  # [T-1, 2]
    rot = rotation(-heading[0])  # [2, 2]
    return jnp.einsum("ij,tj->ti", rot, rel) * scale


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


def load_pi_source(cfg: ConstraintConfig):
    """Load the frozen PI of ``cfg.pi_run`` on the host.

    Returns:
        ``(PISource, pi_cfg, place_cfg_or_None)``.
    """
    pi_cfg, hparams, params = load_run(cfg.pi_run)
    centres = jnp.asarray(hparams.centres)
    place_cfg = pi_cfg.place_cell_config()
    start = jnp.asarray(cfg.origin, centres.dtype)  # [2]
    start_code = motion.encode(start, centres, place_cfg)  # [n_p]
    return PISource(params, hparams, start_code), pi_cfg, place_cfg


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
