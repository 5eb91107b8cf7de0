"""Compiled accumulation kernels of :class:`harness.stats.ExceptionStats` (see
:mod:`harness.stats` for the statistics and the tiling of the sums).

Each statistic is written once, for one cluster's row of values over a block of
directions: :func:`_tile_sum` (sums in direction tiles), :func:`_gap_checks` (bound
violations and the worst excess), :func:`_exceptions` (exception counts and Δx_max),
fed by :func:`_scaled_gap` / :func:`_scaled_diff`. The array path
(:func:`accumulate_sum`, :func:`accumulate_pair`, :func:`accumulate_dx`, fed with (C, d)
arrays) and the fused path (:func:`fused_block`, fed with the packed attributes) both
call them, so both give the same bits.

The accumulators travel in three tuples:

* ``tiles = (first, n_dirs, sums, part)``: the block's first direction, the total
  number of directions, the (C, SUM_COLUMNS) sums of completed tiles and the running
  tile's partial sums (no rows: the block starts a tile and ends one);
* ``checks = (eps, nviol, worst)``: the violation tolerance and the (C, len(PAIRS))
  violation counts and largest excesses;
* ``dx = (thr, n_exc, dx_max, dx_argmax)``: the thresholds (eps added), the (C, T)
  exception counts and each cluster's Δx maximum and its direction.
"""

from __future__ import annotations

import numba
import numpy as np

from harness.estimators import ROW_NUPA, ROW_SUPA, TILE_VALUES, cluster_values, leaf_nupa
from harness.vpa.leaves import leaf_vpa

SUM_TILE = 32
"""Directions per tile of the sums over directions (:mod:`harness.stats`)."""
CHUNK = 256
"""Clusters per parallel chunk of the fused kernel."""
SUM_SUPA, SUM_VPA, SUM_PAIRS = 0, 1, 2
"""Columns of the sums: SUPA, VPA, then the squared gap of pair ``r`` at ``SUM_PAIRS + r``."""
ROW_VPA = len(TILE_VALUES)
"""Row of the VPA in the fused kernel's values (after :data:`harness.estimators.TILE_VALUES`)."""


@numba.njit(cache=True)
def _tile_sum(xs, tiles, c, col, square):
    """Add ``xs`` (directions ``first..``), or their squares, to cluster ``c``'s running
    tile sum in column ``col``, in direction order; each tile that ends in the block (the
    last one at direction ``n_dirs - 1``) is added to the total and the next starts from 0
    (loops that vectorise)."""
    first, n_dirs, sums, part = tiles
    d = len(xs)
    has_part = part.shape[0] > 0
    s = part[c, col] if has_part else 0.0
    tot = sums[c, col]
    k = 0
    while k < d:
        end = min(d, k + SUM_TILE - (first + k) % SUM_TILE)
        if square:
            for q in range(k, end):
                s += xs[q] * xs[q]
        else:
            for q in range(k, end):
                s += xs[q]
        if (first + end) % SUM_TILE == 0 or first + end == n_dirs:
            tot += s
            s = 0.0
        k = end
    if has_part:
        part[c, col] = s
    sums[c, col] = tot


@numba.njit(cache=True)
def _gap_checks(xs, checks, c, r):
    """Violations (``−x > eps``) and the largest excess ``−x`` of cluster ``c``'s scaled
    gaps ``xs``, into column ``r`` (accumulators in registers)."""
    eps, nviol, worst = checks
    nv = nviol[c, r]
    w = worst[c, r]
    for k in range(len(xs)):
        x = xs[k]
        if -x > eps:
            nv += 1
            if -x > w:
                w = -x
    nviol[c, r] = nv
    worst[c, r] = w


@numba.njit(cache=True)
def _exceptions(xs, first, dx, c):
    """Exception counts per threshold and the first maximum of cluster ``c``'s Δx ``xs``
    (directions ``first..``)."""
    thr, n_exc, dx_max, dx_argmax = dx
    for j in range(len(thr)):  # integer counts: any order, vectorises
        t = thr[j]
        cnt = 0
        for k in range(len(xs)):
            cnt += 1 if xs[k] > t else 0
        n_exc[c, j] += cnt
    m = dx_max[c]
    am = dx_argmax[c]
    for k in range(len(xs)):
        if xs[k] > m:
            m = xs[k]
            am = first + k
    dx_max[c] = m
    dx_argmax[c] = am


@numba.njit(cache=True)
def _inverse(a):
    """``1 / a`` for a cluster area, 0 for a zero area (its gaps count as 0)."""
    return 1.0 / a if a > 0 else 0.0


@numba.njit(cache=True)
def _scaled_gap(upper, lower, inv, out):
    """``out[k] = (upper[k] − lower[k]) · inv``: the bound checks' gaps, by a multiply (the
    divisions dominated the fused kernel)."""
    for k in range(len(out)):
        out[k] = (upper[k] - lower[k]) * inv


@numba.njit(cache=True)
def _scaled_diff(upper, lower, a, out):
    """``out[k] = (upper[k] − lower[k]) / a`` (0 where ``a`` is 0): Δx."""
    if a > 0:
        for k in range(len(out)):
            out[k] = (upper[k] - lower[k]) / a
    else:
        out[:] = 0.0


@numba.njit(cache=True)
def accumulate_sum(values, tiles, col):
    """Tile sums of (C, d) ``values`` into column ``col``."""
    for c in range(values.shape[0]):
        _tile_sum(values[c], tiles, c, col, False)


@numba.njit(cache=True)
def accumulate_pair(upper, lower, A, r, tiles, checks):
    """Bound check of (C, d) ``upper`` against ``lower`` into column ``r`` of the checks
    (and ``SUM_PAIRS + r`` of the sums: the squared scaled gaps)."""
    C, d = upper.shape
    xs = np.empty(d)
    for c in range(C):
        _scaled_gap(upper[c], lower[c], _inverse(A[c]), xs)
        _tile_sum(xs, tiles, c, SUM_PAIRS + r, True)
        _gap_checks(xs, checks, c, r)


@numba.njit(cache=True)
def accumulate_dx(supa, vpa, A, first, dx):
    """Δx statistics of (C, d) ``supa`` and ``vpa`` (directions ``first..``)."""
    C, d = supa.shape
    xs = np.empty(d)
    for c in range(C):
        _scaled_diff(supa[c], vpa[c], A[c], xs)
        _exceptions(xs, first, dx, c)


@numba.njit(cache=True)
def _vpa_values(vpa, x, y, c, an, out):
    """The VPA of row ``x`` (cluster ``c``) into ``out`` (:func:`fused_block`'s ``vpa``;
    ``y``: the next internal row, returned advanced past this one's)."""
    vrows, leaf_dirs, k, _ = vpa
    if leaf_dirs.shape[0] == 0:
        for q in range(len(out)):
            out[q] = vrows[q, x]
    elif c < an.shape[0]:
        for q in range(len(out)):
            out[q] = leaf_vpa(an, c, leaf_dirs[q], k)[0]
    else:
        for q in range(len(out)):
            out[q] = vrows[q, y]
        y += 1
    return y


@numba.njit(cache=True, parallel=True, nogil=True)
def fused_block(clusters, an, nupa, vpa, dirs_t, A, pairs, tiles, checks, dx):  # noqa: PLR0913 (kernel on flat arrays)
    """Estimators of one direction block, straight into the accumulators.

    ``clusters = (rows, ids)``: :attr:`harness.estimators.Packed.rows` and the cluster id of
    each row (no entries: row ``c`` is cluster ``c``), the order of the rows of ``A`` and of
    every accumulator too; ``an``: the (F, 3) face area normals (a leaf's NUPA,
    :func:`harness.estimators.leaf_nupa`); ``nupa``: the block's NUPA of the internal
    nodes by id, (C − F, d); ``vpa = (rows, leaf_dirs, k, inner_before)``: the block's VPA
    as (d, C) rows in row order, or no rows (no VPA), or, with ``leaf_dirs`` (d, 3), rows
    of the internal clusters only (in row order; ``inner_before``: how many come before
    each chunk), a leaf's VPA being :func:`harness.vpa.leaves.leaf_vpa` along ``leaf_dirs``
    with ``k`` samples. ``pairs`` rows are (upper value, lower value, accumulator column),
    values in :data:`~harness.estimators.TILE_VALUES` order then ``vpa``. Chunks of rows run
    in parallel. Per row: all values of the block
    (:func:`harness.estimators.cluster_values`), then the statistics of
    :func:`accumulate_sum`, :func:`accumulate_pair` and :func:`accumulate_dx`, by the same
    per-cluster kernels.
    """
    rows, ids = clusters
    vrows, leaf_dirs, _, inner_before = vpa
    C, F = rows.shape[0], an.shape[0]
    d = dirs_t.shape[1]
    has_vpa = vrows.shape[0] > 0
    has_ids = ids.shape[0] > 0
    by_leaf = leaf_dirs.shape[0] > 0
    first = tiles[0]
    for chunk in numba.prange((C + CHUNK - 1) // CHUNK):
        vals = np.empty((ROW_VPA + 1, d))
        xs = np.empty(d)
        y = inner_before[chunk] if by_leaf else 0  # the next internal row of vrows
        for x in range(chunk * CHUNK, min(C, (chunk + 1) * CHUNK)):
            c = ids[x] if has_ids else x
            cluster_values(rows, x, dirs_t, vals)
            if c < F:
                leaf_nupa(an, c, dirs_t, vals[ROW_NUPA])
            else:
                vals[ROW_NUPA, :] = nupa[c - F]
            if has_vpa:
                y = _vpa_values(vpa, x, y, c, an, vals[ROW_VPA])
            _tile_sum(vals[ROW_SUPA], tiles, x, SUM_SUPA, False)
            if has_vpa:
                _tile_sum(vals[ROW_VPA], tiles, x, SUM_VPA, False)
            inv = _inverse(A[x])
            for p in range(pairs.shape[0]):
                _scaled_gap(vals[pairs[p, 0]], vals[pairs[p, 1]], inv, xs)
                r = pairs[p, 2]
                _tile_sum(xs, tiles, x, SUM_PAIRS + r, True)
                _gap_checks(xs, checks, x, r)
            if has_vpa:
                _scaled_diff(vals[ROW_SUPA], vals[ROW_VPA], A[x], xs)
                _exceptions(xs, first, dx, x)
