"""The PI loss's reductions over the place cells against the stored code: the dot
with a reduction per normaliser, the closed-form lattice normalisers and the window
of cells outside which the clipped code is zero (float64 where it is exact)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.motion import PlaceCellConfig, encode, place_cell_centres, place_cells
from mpjax.pi import loss

encode = jax.jit(encode, static_argnums=2)  # one compile per shape, not per op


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
            window = loss.window_code(position, pad, cfg, mask)
            return window.norms, *loss.window_dot_and_lse(window, values, mask)

        norms, dot, lse = jax.jit(window_dot, static_argnums=3)(
            position, pad, values, cfg, mask
        )
        want = jax.nn.logsumexp(values[..., :n_place], axis=-1, keepdims=True)
        np.testing.assert_allclose(lse, want, rtol=1e-6)
    else:
        norms, dot = jax.jit(loss.code_normalisers_and_dot, static_argnums=3)(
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
                closed = loss.lattice_normalisers(position, c, cfg, m)
                reduced = place_cells.code_normalisers(position, c, cfg, m)[:3]
                return closed, reduced

            closed, reduced = jax.vmap(both)(centres, masks)
            for got, want in zip(closed, reduced, strict=True):
                np.testing.assert_allclose(got, want, rtol=1e-12)
            dense = loss.lattice_normalisers(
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
            window = loss.window_code(position, c, cfg, m)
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
    wrong = loss.window_code(position, centres, PlaceCellConfig(n_place=900))
    right = loss.window_code(position, centres, small)
    assert np.all(np.isfinite(np.asarray(right.norms.total)))
    assert np.any(np.isnan(np.asarray(wrong.norms.total)))
