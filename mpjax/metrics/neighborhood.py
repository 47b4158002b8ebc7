"""Neighbourhood preservation of a latent map: T(k), C(k), H(k) and LCMC(k).

Definitions (paper, Methods "Metrics"); ``X`` are the true positions ``[n, d_x]``,
``Z`` the latent states ``[n, d_z]`` of the same ``n`` samples, and
``c = 2 / (n k (2n - 3k - 1))``::

    T(k)    = 1 - c * sum_i sum_{j in N_k^Z(i) - N_k^X(i)} (r_X(i, j) - k)
    C(k)    = 1 - c * sum_i sum_{j in N_k^X(i) - N_k^Z(i)} (r_Z(i, j) - k)
    H(k)    = 2 T(k) C(k) / (T(k) + C(k))
    LCMC(k) = 1 / (n k) * sum_i |N_k^X(i) & N_k^Z(i)| - k / (n - 1)

``r_X(i, j)`` is the rank (1 = nearest) of sample ``j`` among the other ``n - 1``
samples by Euclidean distance from ``i`` in ``X``, and ``N_k^X(i)`` are the ``k``
samples of rank ``<= k``; the same for ``Z``. ``T(k)`` equals sklearn's
``trustworthiness(X, Z, n_neighbors=k)`` and ``C(k)`` equals
``trustworthiness(Z, X, n_neighbors=k)``.

**Tie rule.** Samples at equal distance from ``i`` are ranked in index order (lower
index = nearer), i.e. the order of a *stable* argsort of the distance row; sample ``i``
itself is excluded (its distance is +inf, as in sklearn). Duplicate positions, which
occur whenever an agent stands still, thus give reproducible scores. (sklearn's
``np.argsort`` is not stable, so on tied data sklearn may differ from any fixed rule.)

**Algorithm.** One ``lax.scan`` over blocks of ``b`` rows, fixed shapes, memory
``O(b n)``; no ``n x n`` matrix is ever formed. For each block the squared-distance
rows ``[b, n]`` of both spaces are computed once; the ``k_max`` nearest neighbours in
each space come with their exact ranks in the *other* space, from which every requested
``k`` is read (``[b, K, k_max]`` masks), so all ``k`` share one rank computation. Two
exact rank kernels give identical results:

- ``method="count"`` (CPU default): ``lax.top_k`` neighbours, then each row's ``n``
  distances are bucketed against the ``k_max`` sorted thresholds (each sample finds
  its group of ``k_max / 4`` thresholds with 3 compares, then is compared with that
  group only, in fused elementwise passes) and a per-row histogram gives the ranks
  (``O(n k_max / 4)`` compares, no sort of the row);
- ``method="sort"`` (GPU default): a stable argsort of each row gives neighbours and,
  through the inverse permutation, all ranks (``O(n log n)``).

Per-row sums are exact ``int32``; sums over rows use the default float dtype.

**Precision.** Distances use the default float dtype (float32 unless
``jax.enable_x64``). Inputs with ``d <= 8`` use explicit coordinate differences
(duplicates get bitwise-equal distances); wider inputs use the Gram form on centred
data. In float32, samples at near-equal distances may swap ranks relative to a float64
computation; run under ``jax.enable_x64(True)`` for float64.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from mpjax.errors import UserError, require

# Entries of one [b, n] block; a handful of such float32/int32 arrays live at once
# (~0.5 GiB at the default). Larger blocks are faster on GPU.
DEFAULT_BLOCK_ELEMENTS = 1 << 24
METHODS = ("auto", "count", "sort")
_DIRECT_MAX_DIM = 8
_CHUNK = 32  # at most this many thresholds per fused pass in method="count"
_GROUPS = 4  # method="count": thresholds split into groups; a sample scans one


def _host_array(x):
    """``x`` as a NumPy array, or None when ``x`` is traced (under ``jit``/``vmap``)."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def normalize_ks(ks: int | Sequence[int]) -> tuple[int, ...]:
    """Return ``ks`` as a non-empty tuple of Python ints (one int is allowed).

    Raises:
        UserError: if ``ks`` is empty or a value is not an integer.
    """
    if isinstance(ks, (int, np.integer)) and not isinstance(ks, bool):
        ks = (int(ks),)
    try:
        values = tuple(ks)
    except TypeError:
        raise UserError(
            f"k must be an integer or a list of integers, got {ks!r}"
        ) from None
    require(len(values) > 0, "the list of neighbourhood sizes k is empty")
    out = []
    for k in values:
        ok = isinstance(k, (int, np.integer)) and not isinstance(k, (bool, np.bool_))
        if not ok and isinstance(k, (float, np.floating)) and float(k).is_integer():
            ok = True
        require(ok, f"neighbourhood size k must be an integer, got {k!r}")
        out.append(int(k))
    return tuple(out)


def validate_inputs(X, Z, ks: int | Sequence[int]) -> tuple[int, ...]:
    """Check the contract of :func:`neighborhood_scores`; return ``ks`` as a tuple.

    Args:
        X: positions ``[n, d_x]``.
        Z: latent states ``[n, d_z]``.
        ks: neighbourhood sizes.

    Raises:
        UserError: for arrays that are not 2-D, mismatched ``n``, ``n < 3``, NaN or
            infinite values (checked for concrete arrays only, not under ``jit``),
            ``k < 1`` or ``k >= n / 2``.
    """
    ks = normalize_ks(ks)
    for name, a in (("X (positions)", X), ("Z (latents)", Z)):
        shape = tuple(np.shape(a))
        require(
            len(shape) == 2, f"{name} must be a 2-D array [n, d], got shape {shape}"
        )
        require(shape[1] >= 1, f"{name} has no feature columns: shape {shape}")
    n_x, n_z = np.shape(X)[0], np.shape(Z)[0]
    require(
        n_x == n_z, f"X and Z must have the same number of samples, got {n_x} and {n_z}"
    )
    n = n_x
    require(n >= 3, f"need at least 3 samples, got n={n}")
    for k in ks:
        require(k >= 1, f"neighbourhood size k must be >= 1, got k={k}")
        require(
            k < n / 2, f"neighbourhood size k={k} must be < n/2 = {n / 2:g} (n={n})"
        )
    for name, a in (("X (positions)", X), ("Z (latents)", Z)):
        arr = _host_array(a)
        if arr is not None:
            require(
                np.issubdtype(arr.dtype, np.number) and not np.iscomplexobj(arr),
                f"{name} must be a real numeric array, got dtype {arr.dtype}",
            )
            bad = int(arr.size - np.count_nonzero(np.isfinite(arr)))
            require(bad == 0, f"{name} contains {bad} NaN or infinite values")
    return ks


def auto_block_size(n: int, block_elements: int = DEFAULT_BLOCK_ELEMENTS) -> int:
    """Rows per block so that a ``[b, n]`` block holds about ``block_elements`` entries.

    The ``n`` rows are split into equal blocks, so little padding is wasted.
    """
    n_blocks = max(1, math.ceil(n * n / block_elements))
    return max(1, math.ceil(n / n_blocks))


def resolve_method(method: str) -> str:
    """``"auto"`` -> ``"count"`` on CPU, ``"sort"`` on accelerators; checks the name."""
    require(method in METHODS, f"method must be one of {METHODS}, got {method!r}")
    if method == "auto":
        return "count" if jax.default_backend() == "cpu" else "sort"
    return method


def _squared_distances(rows, data):
    """Squared Euclidean distances ``[b, n]`` of ``rows [b, d]`` to ``data [n, d]``."""
    d = data.shape[1]
    if d <= _DIRECT_MAX_DIM:
        total = jnp.zeros((rows.shape[0], data.shape[0]), data.dtype)
        for c in range(d):
            diff = rows[:, c : c + 1] - data[None, :, c]  # [b, n]
            total = total + diff * diff
    else:
        gram = rows @ data.T  # [b, n]
        row_sq = jnp.sum(rows * rows, axis=1)[:, None]  # [b, 1]
        data_sq = jnp.sum(data * data, axis=1)[None, :]  # [1, n]
        total = row_sq + data_sq - 2.0 * gram
    return jnp.where(total > 0, total, 0.0)  # +0.0 for exact zeros and round-off


def _row_grid(b: int, width: int):
    return jnp.broadcast_to(jnp.arange(b, dtype=jnp.int32)[:, None], (b, width))


def _ranks_by_sort(dist, k_max: int):
    """Stable-argsort kernel: ``(neighbours [b, k_max], 1-based rank [b, n])``."""
    b, n = dist.shape
    order = jnp.argsort(dist, axis=1, stable=True).astype(jnp.int32)
    positions = jnp.broadcast_to(jnp.arange(1, n + 1, dtype=jnp.int32)[None, :], (b, n))
    rank = (
        jnp.zeros((b, n), jnp.int32)
        .at[_row_grid(b, n), order]
        .set(positions, unique_indices=True)
    )
    return order[:, :k_max], rank


def _sortable_key(dist):
    """Order-preserving unsigned-integer image of non-negative distances, times two."""
    utype = jnp.uint64 if dist.dtype == jnp.float64 else jnp.uint32
    return lax.bitcast_convert_type(dist, utype) * utype(2)


def _precedes(thr_key, thr_index, sample_key, sample):
    """Whether threshold ``(t, j)`` precedes sample ``m`` at distance ``d``.

    The stable tie rule orders ``(t, j) < (d, m)`` iff ``t < d or (t == d and j < m)``.
    With ``key = 2 * bits`` (the bits of a non-negative float are ordered like the
    float) this is the single unsigned compare ``key(t) + [j >= m] < key(d) + 1``;
    ``sample_key`` already holds ``key(d) + 1``. Shapes broadcast to ``[b, n]``.
    """
    later = (thr_index >= sample).astype(sample_key.dtype)
    return thr_key + later < sample_key


def _bucket_step(sample_key, pivots, groups, chunk, chunk_id, bucket):
    """Add, for every sample, how many thresholds of one chunk of its group precede it.

    Args:
        sample_key: ``[b, n]`` keys ``2 * bits(d) + 1`` of the row's distances.
        pivots: ``(p_1, .., p_{G-1})`` bool ``[b, n]``: the sample lies after group
            ``g - 1``'s last threshold, i.e. in group ``>= g``.
        groups: ``(G,)`` tuple of ``(key [b, S], index [b, S])`` sorted thresholds.
        chunk: thresholds per chunk (static).
        chunk_id: which chunk of every group.
        bucket: ``int32 [b, n]`` running count.
    """
    n = sample_key.shape[1]
    sample = jnp.arange(n, dtype=jnp.int32)[None, :]  # [1, n]
    sliced = [
        (
            lax.dynamic_slice_in_dim(key, chunk_id * chunk, chunk, axis=1),
            lax.dynamic_slice_in_dim(idx, chunk_id * chunk, chunk, axis=1),
        )
        for key, idx in groups
    ]
    count = jnp.zeros(sample_key.shape, jnp.int32)
    for q in range(chunk):  # unrolled: one fused elementwise pass per chunk
        key, idx = sliced[0][0][:, q : q + 1], sliced[0][1][:, q : q + 1]
        for in_group, (g_key, g_idx) in zip(pivots, sliced[1:], strict=True):
            key = jnp.where(in_group, g_key[:, q : q + 1], key)  # [b, n]
            idx = jnp.where(in_group, g_idx[:, q : q + 1], idx)
        count = count + _precedes(key, idx, sample_key, sample).astype(jnp.int32)
    return bucket + count


def _ranks_of(dist, index):
    """Exact 1-based ranks ``[b, K]`` of samples ``index [b, K]`` (distinct per row).

    The ``K`` thresholds are sorted and split into ``_GROUPS`` consecutive groups; each
    sample first finds its group from the groups' last thresholds (``_GROUPS - 1``
    compares), then is compared only with the thresholds of its own group, selected
    elementwise. ``bucket[m]`` = number of thresholds preceding sample ``m``, and the
    rank of sorted threshold ``q`` is ``#{m: bucket[m] <= q}`` (a per-row histogram).

    Args:
        dist: ``[b, n]`` distances >= 0, +inf at each row's own sample (never in
            ``index``).
        index: ``int32 [b, K]`` sample indices.
    """
    b, n = dist.shape
    n_thr = index.shape[1]
    per_group = -(-n_thr // _GROUPS)
    n_chunks = -(-per_group // _CHUNK)
    chunk = -(-per_group // n_chunks)
    group_size = n_chunks * chunk
    padded = _GROUPS * group_size
    thr_dist = jnp.take_along_axis(dist, index, axis=1)
    slot = jnp.broadcast_to(jnp.arange(n_thr, dtype=jnp.int32)[None, :], (b, n_thr))
    thr_dist, thr_index, slot = lax.sort(
        (thr_dist, index, slot), dimension=1, num_keys=2
    )
    # Padding thresholds (+inf, n) precede no sample, not even the row's own (+inf).
    pad = padded - n_thr
    thr_dist = jnp.pad(thr_dist, ((0, 0), (0, pad)), constant_values=jnp.inf)
    thr_index = jnp.pad(thr_index, ((0, 0), (0, pad)), constant_values=n)
    thr_key = _sortable_key(thr_dist)
    sample_key = _sortable_key(dist) + _sortable_key(dist).dtype.type(1)
    sample = jnp.arange(n, dtype=jnp.int32)[None, :]
    groups = tuple(
        (
            lax.slice_in_dim(thr_key, g * group_size, (g + 1) * group_size, axis=1),
            lax.slice_in_dim(thr_index, g * group_size, (g + 1) * group_size, axis=1),
        )
        for g in range(_GROUPS)
    )
    pivots = tuple(
        _precedes(
            thr_key[:, g * group_size - 1 : g * group_size],
            thr_index[:, g * group_size - 1 : g * group_size],
            sample_key,
            sample,
        )
        for g in range(1, _GROUPS)
    )  # sorted thresholds: pivots[g - 1] implies every pivot before it
    group_index = sum(p.astype(jnp.int32) for p in pivots)  # [b, n]
    step = functools.partial(_bucket_step, sample_key, pivots, groups, chunk)
    bucket = lax.fori_loop(0, n_chunks, step, group_index * group_size)
    hist = jnp.zeros((b, padded + 1), jnp.int32).at[_row_grid(b, n), bucket].add(1)
    # rank of sorted threshold q = #samples preceding it + 1 = #{m: bucket[m] <= q}
    sorted_rank = jnp.cumsum(hist, axis=1)[:, :n_thr]
    return (
        jnp.zeros((b, n_thr), jnp.int32)
        .at[_row_grid(b, n_thr), slot]
        .set(sorted_rank, unique_indices=True)
    )


def _block_step(X, Z, ks, k_max, block_size, method, carry, start):
    """``lax.scan`` step over rows ``start .. start + block_size``.

    Returns:
        ``int32 [3, b, K]`` per-row sums (zero for padding rows past ``n``): the
        trustworthiness penalty, the continuity penalty and the neighbour overlap.
    """
    n = X.shape[0]
    row_ids = start + jnp.arange(block_size, dtype=jnp.int32)  # [b]
    valid = row_ids < n
    row_ids = jnp.minimum(row_ids, n - 1)
    is_self = jnp.arange(n, dtype=jnp.int32)[None, :] == row_ids[:, None]  # [b, n]

    def distances(data):
        rows = jnp.take(data, row_ids, axis=0)
        return jnp.where(is_self, jnp.inf, _squared_distances(rows, data))

    dist_x = distances(X)
    dist_z = distances(Z)
    if method == "sort":
        nbr_x, rank_x = _ranks_by_sort(dist_x, k_max)
        nbr_z, rank_z = _ranks_by_sort(dist_z, k_max)
        rx_of_z = jnp.take_along_axis(rank_x, nbr_z, axis=1)  # r_X(i, j), j in N^Z
        rz_of_x = jnp.take_along_axis(rank_z, nbr_x, axis=1)  # r_Z(i, j), j in N^X
    else:
        nbr_x = lax.top_k(-dist_x, k_max)[1].astype(jnp.int32)  # ties: lower index
        nbr_z = lax.top_k(-dist_z, k_max)[1].astype(jnp.int32)
        rx_of_z = _ranks_of(dist_x, nbr_z)
        rz_of_x = _ranks_of(dist_z, nbr_x)

    k_arr = jnp.asarray(ks, jnp.int32)[None, :, None]  # [1, K, 1]
    in_k = jnp.arange(k_max, dtype=jnp.int32)[None, None, :] < k_arr  # [1, K, k_max]
    rx = rx_of_z[:, None, :]  # [b, 1, k_max]
    rz = rz_of_x[:, None, :]
    zero = jnp.zeros((), jnp.int32)
    t_pen = jnp.sum(jnp.where(in_k, jnp.maximum(rx - k_arr, zero), zero), axis=2)
    c_pen = jnp.sum(jnp.where(in_k, jnp.maximum(rz - k_arr, zero), zero), axis=2)
    overlap = jnp.sum((in_k & (rx <= k_arr)).astype(jnp.int32), axis=2)  # [b, K]
    out = jnp.stack([t_pen, c_pen, overlap])  # [3, b, K]
    return carry, jnp.where(valid[None, :, None], out, zero)


@functools.partial(jax.jit, static_argnames=("ks", "block_size", "method"))
def per_sample_sums(X, Z, ks: tuple[int, ...], block_size: int, method: str = "count"):
    """Per-sample sums behind T, C and LCMC, for every ``k`` in ``ks`` at once.

    Unchecked kernel (see :func:`validate_inputs`), jitted with ``ks``, ``block_size``
    and ``method`` (``"count"`` or ``"sort"``) static.

    Args:
        X: positions ``[n, d_x]``.
        Z: latents ``[n, d_z]``.
        ks: neighbourhood sizes ``(K,)``, each ``1 <= k < n/2``.
        block_size: rows per block ``b``.
        method: rank kernel.

    Returns:
        ``int32 [3, n, K]``: ``[0]`` = ``sum_{j in N_k^Z(i)} max(0, r_X(i,j) - k)``,
        ``[1]`` = ``sum_{j in N_k^X(i)} max(0, r_Z(i,j) - k)``,
        ``[2]`` = ``|N_k^X(i) & N_k^Z(i)|``.
    """
    dtype = jnp.result_type(float)
    X = jnp.asarray(X, dtype)
    Z = jnp.asarray(Z, dtype)
    n = X.shape[0]
    # The Gram form loses precision far from the origin: centre wide inputs (distances
    # are translation invariant). Narrow inputs use exact differences, uncentred, so
    # that symmetric ties (e.g. grid positions) stay exact.
    if X.shape[1] > _DIRECT_MAX_DIM:
        X = X - jnp.mean(X, axis=0, keepdims=True)
    if Z.shape[1] > _DIRECT_MAX_DIM:
        Z = Z - jnp.mean(Z, axis=0, keepdims=True)
    n_blocks = -(-n // block_size)
    starts = jnp.arange(n_blocks, dtype=jnp.int32) * block_size
    step = functools.partial(_block_step, X, Z, ks, max(ks), block_size, method)
    _, out = lax.scan(step, None, starts)  # [n_blocks, 3, b, K]
    out = jnp.moveaxis(out, 1, 0).reshape(3, n_blocks * block_size, len(ks))
    return out[:, :n, :]


def scores_from_sums(sums, n: int, ks: tuple[int, ...]):
    """T, C, H and LCMC, each ``[K]``, from :func:`per_sample_sums` ``[3, n, K]``."""
    dtype = jnp.result_type(float)
    k = jnp.asarray(ks, dtype)
    totals = jnp.sum(sums.astype(dtype), axis=1)  # [3, K]
    norm = 2.0 / (n * k * (2.0 * n - 3.0 * k - 1.0))
    t = 1.0 - norm * totals[0]
    c = 1.0 - norm * totals[1]
    h = 2.0 * t * c / (t + c)
    lcmc_k = totals[2] / (n * k) - k / (n - 1.0)
    return {"T": t, "C": c, "H": h, "LCMC": lcmc_k}


def neighborhood_scores(
    X,
    Z,
    ks: int | Sequence[int],
    *,
    block_size: int | None = None,
    method: str = "auto",
):
    """Trustworthiness, continuity, their harmonic mean and LCMC for every ``k``.

    All ``k`` come from one rank computation. Jittable with ``ks``, ``block_size`` and
    ``method`` static (the NaN check is skipped for traced arrays).

    Args:
        X: true positions ``[n, d_x]`` (metres; any real dtype).
        Z: latent states ``[n, d_z]``.
        ks: neighbourhood sizes ``(K,)``, each ``1 <= k < n/2``; an int for one value.
        block_size: rows per block; default :func:`auto_block_size`.
        method: ``"auto"``, ``"count"`` or ``"sort"`` (identical results; speed only).

    Returns:
        dict with ``"T"``, ``"C"``, ``"H"`` and ``"LCMC"``: arrays ``[K]`` in the
        order of ``ks``.

    Raises:
        UserError: see :func:`validate_inputs`; also for a bad ``block_size`` or
            ``method``.
    """
    ks = validate_inputs(X, Z, ks)
    method = resolve_method(method)
    n = int(np.shape(X)[0])
    if block_size is None:
        block_size = auto_block_size(n)
    require(
        isinstance(block_size, (int, np.integer))
        and not isinstance(block_size, bool)
        and block_size >= 1,
        f"block_size must be a positive integer, got {block_size!r}",
    )
    block_size = int(min(block_size, n))
    sums = per_sample_sums(X, Z, ks, block_size, method)
    return scores_from_sums(sums, n, ks)


def trustworthiness(X, Z, k: int, **kwargs):
    """Trustworthiness T(k) of latents ``Z [n, d_z]`` for positions ``X [n, d_x]``.

    Keyword arguments go to :func:`neighborhood_scores`. Returns a scalar.
    """
    return neighborhood_scores(X, Z, (k,), **kwargs)["T"][0]


def continuity(X, Z, k: int, **kwargs):
    """Continuity C(k) of latents ``Z [n, d_z]`` for positions ``X [n, d_x]``."""
    return neighborhood_scores(X, Z, (k,), **kwargs)["C"][0]


def lcmc(X, Z, k: int, **kwargs):
    """LCMC(k) of latents ``Z [n, d_z]`` for positions ``X [n, d_x]``: scalar."""
    return neighborhood_scores(X, Z, (k,), **kwargs)["LCMC"][0]
