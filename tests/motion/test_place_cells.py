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


def test_random_layout_is_seeded_uniform_centres_inside_the_arena():
    cfg = dataclasses.replace(CFG, layout="random", layout_seed=3)
    centres = np.asarray(place_cell_centres(cfg))
    assert centres.shape == (400, 2)
    half = cfg.arena_size / 2
    assert np.all(np.abs(centres) <= half)
    np.testing.assert_array_equal(centres, np.asarray(place_cell_centres(cfg)))
    other = np.asarray(place_cell_centres(dataclasses.replace(cfg, layout_seed=4)))
    assert not np.allclose(centres, other)
    lattice = np.asarray(place_cell_centres(CFG))
    # a lattice has sqrt(n) distinct x values; random centres have n
    assert len(np.unique(lattice[:, 0])) == 20 and len(np.unique(centres[:, 0])) == 400
    # the code over random centres is still a distribution
    code = np.asarray(encode(jnp.zeros((5, 2)), jnp.asarray(centres), cfg))
    np.testing.assert_allclose(code.sum(-1), 1.0, rtol=1e-5)
    with pytest.raises(UserError, match="layout"):
        validate_place_cell_config(dataclasses.replace(CFG, layout="hexagonal"))
    with pytest.raises(UserError, match="place_seed.*got -1"):
        validate_place_cell_config(dataclasses.replace(cfg, layout_seed=-1))
