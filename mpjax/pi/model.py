"""The path-integration (PI) model: place-code encoder E, recurrent core S, decoder D.

    g_1 = E(E_pc(pos_1)),   g_{t+1} = S(g_t, v_t),   p_{t+1} = D(g_{t+1})     (t = 1..T)

E and D are fully connected without bias (as Sorscher et al. 2019), S is the variant
cell of :mod:`mpjax.pi.cells`. :class:`PIConfig` is static (sizes, surrogate shape,
unrolling, init scales); :class:`PIHparams` holds ARRAYS only (variant flags as 0/1
floats, alpha, tau_s, ..., masks, centres) so a sweep can ``vmap`` over variants and
sizes. Use :func:`hparams_for_variant` for the paper's per-variant values.

Defaults that the paper does not give are OUR choices, tuned on small CPU runs:
``tau_s``, ``alpha``, ``threshold_init``, the surrogate shape and slope and the init
scales (see :data:`VARIANT_DEFAULTS` and the README).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mpjax.errors import UserError, require
from mpjax.motion.place_cells import (
    PlaceCellConfig,
    place_cell_centres,
    validate_place_cell_config,
)
from mpjax.pi import fused
from mpjax.pi.cells import CellParams, PIState, cell_step, effective_threshold
from mpjax.pi.choices import GRADIENTS, INIT_DISTRIBUTIONS, LOSS_REDUCTIONS, VARIANTS
from mpjax.pi.surrogate import SURROGATES


@dataclasses.dataclass(frozen=True)
class PIConfig:
    """Static settings of the PI model.

    Attributes:
        n_hidden: latent size n_g (paper: 256, also 128).
        n_place: place cells n_p (paper: 3600; also 400, 900, 1600); a perfect square
            on the lattice layout.
        n_velocity: velocity input size (2: world-frame displacement per step, metres).
        sigma1: excitatory place-field width, metres (0.06).
        sigma2: inhibitory width, metres (0.12).
        place_nonnegative: "shift" or "clip" (see :mod:`mpjax.motion.place_cells`).
        decode_k: cells averaged when decoding positions (3).
        surrogate: surrogate-gradient shape: ``fast_sigmoid`` (OUR choice, Zenke &
            Ganguli 2018), ``triangle`` or ``arctan``.
        unroll: ``lax.scan`` unroll of the recurrence (1 = rolled).
        encoder_scale: std of E's weights times sqrt(n_p) (OUR choice).
        input_scale: std of W_in's weights (OUR choice; inputs are ~0.02 m per step).
        recurrent_scale: std of W_rec times sqrt(n_h) (OUR choice).
        decoder_scale: std of D's weights times sqrt(n_h).
        init_distribution: the initial weights' distribution at those stds,
            ``"normal"`` or ``"uniform"`` (PyTorch's default layers draw uniform).
        decoder_dtype: "float32" or "bfloat16" (bf16 decoder operands and logits,
            f32 accumulation and loss arithmetic).
        gradient: "fused" (hand-written VJPs of :mod:`mpjax.pi.fused`) or
            "autodiff" (JAX differentiates the plain scan: the reference).
        loss_reduction: the fused cross-entropy over the cells: "separate", "window"
            (the clipped code on each position's window of cells) or "auto" ("window"
            on a GPU, else "separate"; resolved by :func:`resolve`).
        place_layout: the place-cell centres, "lattice" (the paper's) or "random".
        place_seed: the seed of the "random" centres.
    """

    n_hidden: int = 256
    n_place: int = 3600
    n_velocity: int = 2
    sigma1: float = 0.06
    sigma2: float = 0.12
    place_nonnegative: str = "clip"
    decode_k: int = 3
    surrogate: str = "fast_sigmoid"
    unroll: int = 1
    encoder_scale: float = 1.0
    input_scale: float = 1.0
    recurrent_scale: float = 1.0
    decoder_scale: float = 1.0
    init_distribution: str = "normal"
    decoder_dtype: str = "float32"
    gradient: str = "fused"
    loss_reduction: str = "auto"
    place_layout: str = "lattice"
    place_seed: int = 0

    def place_cell_config(self, arena_size: float = 1.2) -> PlaceCellConfig:
        """The matching :class:`~mpjax.motion.PlaceCellConfig`."""
        return PlaceCellConfig(
            n_place=self.n_place,
            arena_size=arena_size,
            sigma1=self.sigma1,
            sigma2=self.sigma2,
            nonnegative=self.place_nonnegative,
            decode_k=self.decode_k,
            layout=self.place_layout,
            layout_seed=self.place_seed,
        )


class PIHparams(NamedTuple):
    """Sweepable hyperparameters: every field is an array (vmap over a leading axis).

    Attributes:
        spiking: ``[]`` 1 = spike-based output, 0 = rate (ReLU) output.
        learnable_threshold: ``[]`` 1 = thresholds are trained.
        analog: ``[]`` 1 = spike amplitude ``clip(V, 0, 1)``, 0 = binary spikes.
        alpha: ``[]`` latent integration factor (``g`` leak).
        tau_s: ``[]`` somatic decay factor of the membrane.
        threshold_init: ``[]`` initial (or fixed) threshold.
        surrogate_slope: ``[]`` surrogate slope ``beta``.
        learning_rate: ``[]`` Adam learning rate.
        weight_decay: ``[]`` lambda_PI, the L2 penalty on ``W_rec`` in the loss.
        hidden_mask: ``[n_h]`` 1 for real units, 0 for padding.
        place_mask: ``[n_p]`` 1 for real place cells, 0 for padding.
        centres: ``[n_p, 2]`` place-cell centres, metres.
    """

    spiking: jax.Array
    learnable_threshold: jax.Array
    analog: jax.Array
    alpha: jax.Array
    tau_s: jax.Array
    threshold_init: jax.Array
    surrogate_slope: jax.Array
    learning_rate: jax.Array
    weight_decay: jax.Array
    hidden_mask: jax.Array
    place_mask: jax.Array
    centres: jax.Array


class PIOutputs(NamedTuple):
    """Outputs of :func:`apply` for one example.

    Attributes:
        logits: ``[T, n_p]`` place-code logits for positions 1..T (-inf on padded
            cells).
        latent: ``[T+1, n_h]`` latent states g_1 (from the start code) .. g_{T+1}.
        membrane: ``[T, n_h]`` membrane potentials V_2 .. V_{T+1}.
        spikes: ``[T, n_h]`` cell outputs s (binary or analog spikes; ReLU rates).
    """

    logits: jax.Array
    latent: jax.Array
    membrane: jax.Array
    spikes: jax.Array


# Per-variant values: flags from the paper's definitions; lr / weight decay from the
# paper (Methods, Supp. Table 4); alpha, tau_s, threshold_init, slope are OUR choices.
_SPIKE_COMMON = dict(
    alpha=0.5,
    tau_s=0.5,
    threshold_init=0.1,
    surrogate_slope=10.0,
    learning_rate=1e-3,
    weight_decay=1e-3,
)
VARIANT_DEFAULTS: dict[str, dict[str, float]] = {
    "rate": dict(
        spiking=0.0,
        learnable_threshold=0.0,
        analog=0.0,
        alpha=0.0,
        tau_s=0.0,
        threshold_init=0.1,
        surrogate_slope=10.0,
        learning_rate=1e-4,
        weight_decay=1e-4,
    ),
    "spike": dict(spiking=1.0, learnable_threshold=0.0, analog=0.0, **_SPIKE_COMMON),
    "spike-lt": dict(spiking=1.0, learnable_threshold=1.0, analog=0.0, **_SPIKE_COMMON),
    "spike-am": dict(spiking=1.0, learnable_threshold=0.0, analog=1.0, **_SPIKE_COMMON),
    "brain": dict(spiking=1.0, learnable_threshold=1.0, analog=1.0, **_SPIKE_COMMON),
}
SCALAR_HPARAMS = tuple(VARIANT_DEFAULTS["rate"])


def validate_config(cfg: PIConfig) -> None:
    """Raise :class:`UserError` for impossible static settings (host-side, before
    JAX)."""
    for name in ("n_hidden", "n_place", "n_velocity", "unroll", "decode_k"):
        value = getattr(cfg, name)
        require(
            isinstance(value, int) and not isinstance(value, bool) and value > 0,
            f"{name} must be a positive integer, got {value!r}",
        )
    validate_place_cell_config(cfg.place_cell_config())
    require(
        cfg.surrogate in SURROGATES,
        f"unknown surrogate {cfg.surrogate!r} (known: {', '.join(SURROGATES)})",
    )
    require(
        cfg.decoder_dtype in ("float32", "bfloat16"),
        f"decoder_dtype must be 'float32' or 'bfloat16', got {cfg.decoder_dtype!r}",
    )
    require(
        cfg.gradient in GRADIENTS,
        f"gradient must be one of {', '.join(GRADIENTS)}, got {cfg.gradient!r}",
    )
    require(
        cfg.loss_reduction in LOSS_REDUCTIONS,
        f"loss_reduction must be one of {', '.join(LOSS_REDUCTIONS)}, "
        f"got {cfg.loss_reduction!r}",
    )
    require(
        cfg.init_distribution in INIT_DISTRIBUTIONS,
        f"init_distribution must be one of {', '.join(INIT_DISTRIBUTIONS)}, "
        f"got {cfg.init_distribution!r}",
    )
    for name in ("encoder_scale", "input_scale", "recurrent_scale", "decoder_scale"):
        require(
            getattr(cfg, name) >= 0, f"{name} must be >= 0, got {getattr(cfg, name)}"
        )


def validate_hparam_values(values: dict[str, float]) -> None:
    """Range checks of scalar hparams (host-side); a bad value is a
    :class:`UserError`."""
    for key in ("alpha", "tau_s"):
        if key in values:
            require(
                0.0 <= values[key] < 1.0, f"{key} must be in [0, 1), got {values[key]}"
            )
    for key in ("learning_rate", "surrogate_slope"):
        if key in values:
            require(values[key] > 0, f"{key} must be > 0, got {values[key]}")
    if "weight_decay" in values:
        require(
            values["weight_decay"] >= 0,
            f"weight_decay must be >= 0, got {values['weight_decay']}",
        )
    for key in ("spiking", "learnable_threshold", "analog"):
        if key in values:
            require(
                values[key] in (0.0, 1.0), f"{key} must be 0 or 1, got {values[key]}"
            )


def hparams_for_variant(
    name: str, cfg: PIConfig, arena_size: float = 1.2, **overrides: float
) -> PIHparams:
    """The paper's hyperparameters for variant ``name`` (arrays, float32).

    Args:
        name: one of :data:`VARIANTS`.
        cfg: static config (sizes for the masks and centres).
        arena_size: arena side (metres) tiled by the place-cell lattice.
        **overrides: replacements for scalar fields (``alpha=0.9``,
            ``learning_rate=...``) or for ``hidden_mask``/``place_mask``/``centres``;
            ``None`` values are ignored.

    Returns:
        :class:`PIHparams`.
    """
    if name not in VARIANT_DEFAULTS:
        raise UserError(f"unknown variant {name!r} (known: {', '.join(VARIANTS)})")
    values = dict(VARIANT_DEFAULTS[name])
    arrays = {}
    for key, value in overrides.items():
        if value is None:
            continue
        if key in values:
            values[key] = float(value)
        elif key in ("hidden_mask", "place_mask", "centres"):
            arrays[key] = jnp.asarray(value, jnp.float32)
        else:
            raise UserError(f"unknown hyperparameter {key!r} for variant {name!r}")
    validate_hparam_values(values)
    centres = arrays.get("centres")
    if centres is None:
        centres = place_cell_centres(cfg.place_cell_config(arena_size))
    return PIHparams(
        **{k: jnp.asarray(v, jnp.float32) for k, v in values.items()},
        hidden_mask=arrays.get("hidden_mask", jnp.ones((cfg.n_hidden,), jnp.float32)),
        place_mask=arrays.get("place_mask", jnp.ones((cfg.n_place,), jnp.float32)),
        centres=centres,
    )


def _unit(key, shape, cfg: PIConfig):
    """Zero-mean, unit-variance weights of ``cfg.init_distribution``."""
    if cfg.init_distribution == "uniform":
        return jax.random.uniform(key, shape, minval=-(3**0.5), maxval=3**0.5)
    return jax.random.normal(key, shape)


def init(key: jax.Array, cfg: PIConfig, hparams: PIHparams) -> dict:
    """Initial parameters (weights of padded units/cells are exactly zero).

    Weight stds use the number of REAL units (mask sums), so a padded config draws the
    real block on the same scale as the unpadded one.

    Returns:
        ``{"encoder": {"w": [n_p, n_h]}, "recurrent": {"w_in": [n_v, n_h],
        "w_rec": [n_h, n_h], "threshold": [n_h]}, "decoder": {"w": [n_h, n_p]}}``.
    """
    k_enc, k_in, k_rec, k_dec = jax.random.split(key, 4)
    n_h, n_p, n_v = cfg.n_hidden, cfg.n_place, cfg.n_velocity
    h_mask, p_mask = hparams.hidden_mask, hparams.place_mask
    n_h_real = jnp.maximum(jnp.sum(h_mask), 1.0)
    n_p_real = jnp.maximum(jnp.sum(p_mask), 1.0)
    h_row = h_mask[None, :]
    encoder = _unit(k_enc, (n_p, n_h), cfg) * cfg.encoder_scale / jnp.sqrt(n_p_real)
    w_in = _unit(k_in, (n_v, n_h), cfg) * cfg.input_scale
    w_rec = _unit(k_rec, (n_h, n_h), cfg) * cfg.recurrent_scale / jnp.sqrt(n_h_real)
    decoder = _unit(k_dec, (n_h, n_p), cfg) * cfg.decoder_scale / jnp.sqrt(n_h_real)
    return {
        "encoder": {"w": encoder * p_mask[:, None] * h_row},
        "recurrent": {
            "w_in": w_in * h_row,
            "w_rec": w_rec * h_mask[:, None] * h_row,
            "threshold": hparams.threshold_init * h_mask,
        },
        "decoder": {"w": decoder * h_mask[:, None] * p_mask[None, :]},
    }


def cell_params(params: dict, hparams: PIHparams) -> CellParams:
    """Gather the per-step constants of the recurrent core."""
    rec = params["recurrent"]
    return CellParams(
        w_rec=rec["w_rec"],
        threshold=effective_threshold(rec["threshold"], hparams.learnable_threshold),
        tau_s=hparams.tau_s,
        alpha=hparams.alpha,
        spiking=hparams.spiking,
        analog=hparams.analog,
        slope=hparams.surrogate_slope,
        hidden_mask=hparams.hidden_mask,
    )


def initial_latent(
    params: dict, hparams: PIHparams, start_code: jax.Array
) -> jax.Array:
    """``g_1 = E(start_code)``: ``[n_p] -> [n_h]``."""
    mask = hparams.hidden_mask.reshape((1,) * (start_code.ndim - 1) + (-1,))
    return (start_code @ params["encoder"]["w"]) * mask


def mask_padded_cells(logits: jax.Array, hparams: PIHparams) -> jax.Array:
    """``logits [..., n_p]`` with -inf on the padded place cells."""
    mask = hparams.place_mask.reshape((1,) * (logits.ndim - 1) + (-1,))
    return jnp.where(mask > 0, logits, jnp.asarray(-jnp.inf, logits.dtype))


def decode_logits(
    params: dict,
    hparams: PIHparams,
    cfg: PIConfig,
    latent: jax.Array,
    mask: bool = True,
):
    """``D(g)``: ``[..., n_h] -> [..., n_p]`` logits, -inf on padded place cells
    (``mask=False``: left as they are, for a consumer that masks them itself)."""
    w = params["decoder"]["w"]
    if cfg.decoder_dtype == "bfloat16":
        logits = latent.astype(jnp.bfloat16) @ w.astype(jnp.bfloat16)
    else:
        logits = latent @ w
    return mask_padded_cells(logits, hparams) if mask else logits


def core_inputs(params, hparams, velocity, latent0):
    """What the recurrent core scans over: ``(cell, drive_in)``.

    ``cell`` is :func:`cell_params` with the per-unit vectors given as many leading
    unit axes as ``latent0 [..., n_h]`` has batch axes; ``drive_in`` is ``W_in v_t``
    for all steps at once, time-major ``[T, ..., n_h]``.
    """
    cell = cell_params(params, hparams)
    lead = (1,) * (latent0.ndim - 1)  # per-unit vectors against [..., n_h] states
    cell = cell._replace(
        threshold=cell.threshold.reshape(lead + cell.threshold.shape),
        hidden_mask=cell.hidden_mask.reshape(lead + cell.hidden_mask.shape),
    )
    drive_in = velocity @ params["recurrent"]["w_in"]  # [..., T, n_h], one matmul
    return cell, jnp.moveaxis(drive_in, -2, 0)  # time-major for the scan


def resolve(cfg: PIConfig, backend: str, arena_size: float = 1.2) -> PIConfig:
    """``cfg`` with ``loss_reduction = "auto"`` made concrete for ``backend`` ("gpu",
    "cpu", ...) and trajectories over an arena of side ``arena_size`` m: "window" on
    a GPU (measured fastest there), "separate" elsewhere. Called on the host when a
    program is built, never in traced code.

    The window is sized for lattices over ``cfg.place_cell_config()``'s 1.2 m arena;
    a smaller arena makes the lattice finer, so there "auto" runs "separate" and a
    named "window" is an error naming both sizes.

    Raises:
        UserError: a "window" reduction named with a smaller arena.
    """
    code_arena = cfg.place_cell_config().arena_size
    if cfg.place_layout != "lattice":  # the window needs the lattice's geometry
        require(
            cfg.loss_reduction != "window",
            f"loss_reduction 'window' needs place_layout 'lattice', got "
            f"{cfg.place_layout!r}",
        )
        return dataclasses.replace(cfg, loss_reduction="separate")
    finer = arena_size < code_arena
    if cfg.loss_reduction == "auto":
        fast = backend == "gpu" and not finer
        return dataclasses.replace(cfg, loss_reduction="window" if fast else "separate")
    require(
        not (finer and cfg.loss_reduction == "window"),
        f"loss_reduction 'window' is sized for place-cell lattices over a "
        f"{code_arena} m arena, but the trajectories' arena_size is {arena_size} m "
        f"(a finer lattice): use loss_reduction 'separate' or 'auto'",
    )
    return cfg


def run_core(params, hparams, cfg: PIConfig, velocity, latent0):
    """Run the recurrent core from ``g_1`` over ``velocity [..., T, n_v]``.

    Leading batch axes are allowed (``latent0 [..., n_h]``); the training step passes
    the whole batch so that the fused VJP reduces parameter gradients over it in one
    matmul.

    Returns:
        ``(membrane, spikes, latent)``, each ``[..., T, n_h]``, for steps 2..T+1.
    """
    cell, drive_in = core_inputs(params, hparams, velocity, latent0)
    if cfg.gradient == "fused":
        outs = fused.recurrence(cell, drive_in, latent0, cfg.surrogate, cfg.unroll)
    else:
        state0 = PIState(membrane=jnp.zeros_like(latent0), latent=latent0)

        def step(state, drive_t):
            return cell_step(state, drive_t, cell, cfg.surrogate)

        _, outs = jax.lax.scan(step, state0, drive_in, unroll=cfg.unroll)
    membrane, spikes, latent = (jnp.moveaxis(x, 0, -2) for x in outs)
    return membrane, spikes, latent


def apply(
    params: dict,
    hparams: PIHparams,
    cfg: PIConfig,
    velocity: jax.Array,
    start_code: jax.Array,
    mask_logits: bool = True,
) -> PIOutputs:
    """Path-integrate one trajectory (or a batch: any leading axes, the same on both).

    Write callers per example and vmap them; the training step is the exception and
    passes its batch directly (see :func:`run_core`).

    Args:
        params: from :func:`init`.
        hparams: :class:`PIHparams` (unbatched).
        cfg: static config.
        velocity: ``[..., T, n_v]`` per-step displacement, metres.
        start_code: ``[..., n_p]`` place code of the start position.
        mask_logits: put -inf on padded place cells (``False`` for a loss that
            masks them itself, saving a pass over the logits).

    Returns:
        :class:`PIOutputs` (fields with the same leading axes).
    """
    latent0 = initial_latent(params, hparams, start_code)
    membrane, spikes, latent = run_core(params, hparams, cfg, velocity, latent0)
    logits = decode_logits(params, hparams, cfg, latent, mask=mask_logits)
    return PIOutputs(
        logits=logits,
        latent=jnp.concatenate([latent0[..., None, :], latent], axis=-2),
        membrane=membrane,
        spikes=spikes,
    )
