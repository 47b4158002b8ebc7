"""Place-cell code: float64 reference, properties, masks, decoding and its floor."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.motion import (
    PlaceCellConfig,
    decode,
    decoding_floor,
    encode,
    place_cell_centres,
    place_cells,
    validate_place_cell_config,
)

CFG = PlaceCellConfig(n_place=400)
encode = jax.jit(encode, static_argnums=2)  # one compile per shape, not per op
decode = jax.jit(decode, static_argnums=2)


def reference_code(position, centres, sigma1, sigma2, nonnegative):
    """The paper's centre-surround code in float64 NumPy."""
    d2 = np.sum((position[:, None, :] - centres[None]) ** 2, axis=-1)

    def normalised(sigma):
        e = np.exp(-d2 / (2 * sigma**2))
        return e / e.sum(-1, keepdims=True)

    u = normalised(sigma1) - normalised(sigma2)
    if nonnegative == "shift":
        u = u - u.min(-1, keepdims=True)
    else:
        u = np.maximum(u, 0)
    return u / u.sum(-1, keepdims=True)


def test_paper_defaults():
    cfg = PlaceCellConfig()
    assert (cfg.n_place, cfg.sigma1, cfg.sigma2, cfg.arena_size, cfg.decode_k) == (
        3600,
        0.06,
        0.12,
        1.2,
        3,
    )


def test_centres_are_a_uniform_lattice():
    centres = np.asarray(place_cell_centres(CFG), np.float64)
    assert centres.shape == (400, 2)
    spacing = CFG.arena_size / 20
    np.testing.assert_allclose(centres.min(0), -0.6 + spacing / 2, atol=1e-6)
    np.testing.assert_allclose(centres.max(0), 0.6 - spacing / 2, atol=1e-6)
    np.testing.assert_allclose(np.unique(np.round(centres[:, 0], 6)).size, 20)
    np.testing.assert_allclose(np.diff(np.unique(np.round(centres[:, 0], 6))), spacing)


@pytest.mark.parametrize("nonnegative", ["clip", "shift"])
def test_code_matches_float64_reference(nonnegative):
    cfg = dataclasses.replace(CFG, nonnegative=nonnegative)
    centres = place_cell_centres(cfg)
    position = np.random.default_rng(0).uniform(-0.6, 0.6, (64, 2))
    code = np.asarray(encode(jnp.asarray(position, jnp.float32), centres, cfg))
    ref = reference_code(
        position, np.asarray(centres, np.float64), 0.06, 0.12, nonnegative
    )
    np.testing.assert_allclose(code, ref, atol=2e-6, rtol=1e-4)
    assert np.all(code >= 0) and np.all(code <= 1)
    np.testing.assert_allclose(code.sum(-1), 1.0, atol=1e-5)


def test_code_peaks_at_the_nearest_cell_and_batches():
    centres = place_cell_centres(CFG)
    position = centres[jnp.array([0, 57, 399])] + 0.001
    code = encode(position, centres, CFG)
    np.testing.assert_array_equal(np.argmax(code, -1), [0, 57, 399])
    stacked = encode(position.reshape(3, 1, 2), centres, CFG)
    assert stacked.shape == (3, 1, 400)
    np.testing.assert_allclose(stacked[:, 0], code, atol=1e-7)


def test_masked_cells_are_zero_and_do_not_change_the_rest():
    centres = place_cell_centres(CFG)
    pad = jnp.concatenate([centres, jnp.full((44, 2), 0.1)], axis=0)  # 444 cells
    mask = jnp.concatenate([jnp.ones(400), jnp.zeros(44)])
    position = jnp.asarray(
        np.random.default_rng(1).uniform(-0.6, 0.6, (16, 2)), jnp.float32
    )
    for nonneg in ("clip", "shift"):
        cfg = dataclasses.replace(CFG, nonnegative=nonneg)
        padded = encode(position, pad, cfg, mask)
        assert np.all(np.asarray(padded[:, 400:]) == 0)
        np.testing.assert_allclose(
            padded[:, :400], encode(position, centres, cfg), atol=1e-7
        )


def test_decoding_and_its_floor():
    centres = place_cell_centres(CFG)
    position = jnp.asarray(np.random.default_rng(2).uniform(-0.55, 0.55, (256, 2)))
    decoded = decode(encode(position, centres, CFG), centres, 3)
    spacing = CFG.arena_size / 20
    error = np.linalg.norm(np.asarray(decoded - position), axis=-1)
    assert error.max() < spacing  # true codes decode within a lattice spacing
    floor = float(decoding_floor(jax.random.key(0), centres, CFG, 2048))
    assert 0 < floor < spacing / 2
    np.testing.assert_allclose(floor, error.mean(), rtol=0.3)
    # k = 1 decodes to the nearest centre exactly
    near = decode(encode(centres[:5] + 0.002, centres, CFG), centres, 1)
    np.testing.assert_allclose(near, centres[:5], atol=1e-6)


def test_finer_lattices_have_lower_floors():
    floors = [
        float(decoding_floor(jax.random.key(0), place_cell_centres(c), c, 1024))
        for c in (PlaceCellConfig(n_place=n) for n in (100, 3600))
    ]
    assert floors[1] < floors[0]


def test_bad_config_is_a_user_error():
    with pytest.raises(UserError, match="perfect square"):
        validate_place_cell_config(PlaceCellConfig(n_place=1000))
    with pytest.raises(UserError, match="perfect square"):
        place_cell_centres(PlaceCellConfig(n_place=10))
    with pytest.raises(UserError, match="n_place"):
        validate_place_cell_config(PlaceCellConfig(n_place=0))
    with pytest.raises(UserError, match="sigma2"):
        validate_place_cell_config(PlaceCellConfig(sigma1=0.2, sigma2=0.1))


def test_coarse_lattice_code_is_finite_and_normalised():
    """4 cells 0.6 m apart: the clipped difference of Gaussians vanishes at a centre;
    the code falls back to the excitatory one instead of 0/0 = NaN."""
    cfg = PlaceCellConfig(n_place=4)
    centres = place_cell_centres(cfg)
    position = jnp.concatenate([centres, jnp.zeros((1, 2))])  # on each centre + middle
    code = np.asarray(encode(position, centres, cfg))
    assert np.all(np.isfinite(code))
    np.testing.assert_allclose(code.sum(-1), 1.0, rtol=1e-6)
    np.testing.assert_array_equal(np.argmax(code[:4], -1), np.arange(4))


@pytest.mark.parametrize("reduction", ["separate", "window"])
@pytest.mark.parametrize(
    "n_place, nonnegative", [(400, "clip"), (400, "shift"), (4, "clip")]
)
def test_code_dot_equals_the_stored_code_dot(n_place, nonnegative, reduction):
    """The fused loss's ``sum_i y_i z_i`` without a stored code (a reduction per
    normaliser, or the window of cells of the clipped code) equals the dot with the
    stored code: padded cells holding -inf included, and the coarse lattice's
    zero-total fallback (4 cells) too; also the normalisers and (window) the
    log-sum-exp."""
    if reduction == "window" and nonnegative == "shift":
        pytest.skip("the shifted code has no window")
    cfg = PlaceCellConfig(n_place=n_place, nonnegative=nonnegative)
    centres = place_cell_centres(cfg)
    pad = jnp.concatenate([centres, jnp.full((12, 2), 1e3)], axis=0)
    mask = jnp.concatenate([jnp.ones(n_place), jnp.zeros(12)])
    rng = np.random.default_rng(3)
    position = jnp.asarray(rng.uniform(-0.6, 0.6, (3, 5, 2)), jnp.float32)
    if n_place == 4:  # on the centres, where the clipped code is all zero
        position = position.at[0, :4].set(centres)
    values = jnp.asarray(rng.normal(size=(3, 5, n_place + 12)), jnp.float32)
    values = values.at[..., n_place:].set(-jnp.inf)
    if reduction == "window":

        def window_dot(position, pad, values, cfg, mask):
            window = place_cells.window_code(position, pad, cfg, mask)
            return window.norms, *place_cells.window_dot_and_lse(window, values, mask)

        norms, dot, lse = jax.jit(window_dot, static_argnums=3)(
            position, pad, values, cfg, mask
        )
        want = jax.nn.logsumexp(values[..., :n_place], axis=-1, keepdims=True)
        np.testing.assert_allclose(lse, want, rtol=1e-6)
    else:
        norms, dot = jax.jit(place_cells.code_normalisers_and_dot, static_argnums=3)(
            position, pad, values, cfg, mask
        )
    code = encode(position, pad, cfg, mask)
    expect = jnp.sum(code[..., :n_place] * values[..., :n_place], -1, keepdims=True)
    assert dot.shape == (3, 5, 1)
    np.testing.assert_allclose(dot, expect, rtol=2e-5, atol=1e-6)
    reference = place_cells.code_normalisers(position, pad, cfg, mask)
    # the window's sums are products of per-axis sums, rounded differently; the
    # total (of the clipped difference of two softmaxes, O(1) terms) then differs by
    # float32 rounding of those terms where it is a small cancellation (4 cells)
    atol = 2e-6 if reduction == "window" else 1e-12
    for got, want in zip(norms, reference, strict=True):
        np.testing.assert_allclose(got, want, rtol=2e-6, atol=atol)


def _padded_lattices(n_places, n_cells=3600):
    """``(centres [k, n_cells, 2], masks [k, n_cells])`` in float64: each lattice of
    ``n_places`` first, padded with far centres as the sweeps pad them."""
    centres = np.full((len(n_places), n_cells, 2), 1e3)
    for k, n_place in enumerate(n_places):
        centres[k, :n_place] = place_cell_centres(PlaceCellConfig(n_place=n_place))
    masks = np.arange(n_cells)[None] < np.asarray(n_places)[:, None]
    return jnp.asarray(centres), jnp.asarray(masks.astype(np.float64))


def test_lattice_normalisers_equal_the_reductions_float64():
    """The closed-form normalisers of ``lattice_normalisers`` (per-axis sums of the
    factored Gaussians) against the reductions over every cell, in float64: a dense
    lattice, and lattices of 400 and 900 cells padded to 3600 (far centres) in ONE
    vmapped call, so each configuration's lattice side is traced data."""
    with jax.enable_x64(True):
        rng = np.random.default_rng(11)
        position = jnp.asarray(rng.uniform(-0.6, 0.6, (6, 2)))
        position = position.at[0].set(jnp.asarray([0.6, -0.6]))  # a corner
        centres, masks = _padded_lattices((400, 900, 3600))
        for sigma2 in (0.12, 0.1):  # a width ratio of 4 (integer power) and not
            cfg = PlaceCellConfig(sigma2=sigma2)

            def both(c, m, cfg=cfg):
                closed = place_cells.lattice_normalisers(position, c, cfg, m)
                reduced = place_cells.code_normalisers(position, c, cfg, m)[:3]
                return closed, reduced

            closed, reduced = jax.vmap(both)(centres, masks)
            for got, want in zip(closed, reduced, strict=True):
                np.testing.assert_allclose(got, want, rtol=1e-12)
            dense = place_cells.lattice_normalisers(
                position, centres[2], cfg
            )  # no mask: the whole array is the lattice
            for got, want in zip(dense, reduced, strict=True):
                np.testing.assert_allclose(got, want[2], rtol=1e-12)


def test_the_code_is_zero_outside_its_window_float64():
    """``window_half_width``'s bound, checked by brute force in float64: every cell
    with a positive clipped difference lies in the window ``window_code`` builds,
    for lattices from 3 x 3 to the paper's 60 x 60 (padded to 3600 in one vmap, so
    each side is traced), positions inside the arena, on its edges and corners and
    up to 1.5 m outside; the window's code equals the dense one there and sums to
    one."""
    with jax.enable_x64(True):
        cfg = PlaceCellConfig()
        rng = np.random.default_rng(7)
        inside = rng.uniform(-0.6, 0.6, (300, 2))
        edges = np.array([[0.6, -0.6], [-0.6, 0.6], [0.6, 0.0], [0.0, -0.6]])
        outside = rng.uniform(-2.1, 2.1, (300, 2))
        position = jnp.asarray(np.concatenate([inside, edges, outside]))
        sides = (3, 5, 20, 33, 60)
        centres, masks = _padded_lattices([side**2 for side in sides])

        def both(c, m):
            window = place_cells.window_code(position, c, cfg, m)
            return window, encode(position, c, cfg, m)

        window, dense = jax.vmap(both)(centres, masks)
        assert window.index.shape[-1] == (2 * 7 + 1) ** 2  # the paper's W = 7
        index, valid = np.asarray(window.index), np.asarray(window.valid)
        dense, code = np.asarray(dense), np.asarray(window.code)
        for k, side in enumerate(sides):
            on = np.zeros(dense[k].shape, dtype=bool)
            rows, slots = np.nonzero(valid[k])
            on[rows, index[k][rows, slots]] = True
            assert not np.any(dense[k][~on]), side  # zero outside the window
            assert np.all(index[k][valid[k]] < side**2), side
            picked = np.take_along_axis(dense[k], np.minimum(index[k], 3599), -1)
            np.testing.assert_allclose(
                np.where(valid[k], picked, 0.0), code[k], atol=1e-15
            )
            np.testing.assert_allclose(code[k].sum(-1), 1.0, rtol=1e-12)


def test_window_code_flags_a_lattice_finer_than_its_config():
    """Centres of a 0.6 m arena read with the 1.2 m arena's window (half the spacing,
    the bound no longer holds): the positions the window cannot cover get a NaN total,
    the matching config none."""
    small = PlaceCellConfig(n_place=900, arena_size=0.6)
    centres = place_cell_centres(small)
    rng = np.random.default_rng(2)
    position = jnp.asarray(rng.uniform(-0.3, 0.3, (64, 2)), jnp.float32)
    wrong = place_cells.window_code(position, centres, PlaceCellConfig(n_place=900))
    right = place_cells.window_code(position, centres, small)
    assert np.all(np.isfinite(np.asarray(right.norms.total)))
    assert np.any(np.isnan(np.asarray(wrong.norms.total)))
