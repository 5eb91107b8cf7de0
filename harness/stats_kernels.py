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
"""Top nodes per parallel chunk of the fused kernel (:class:`harness.estimators.NupaPlan`)."""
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
def count_bad(vrows):
    """NaN values and values below 0 in the (d, n) VPA rows (no temporary arrays)."""
    n_nan, n_neg = 0, 0
    for q in range(vrows.shape[0]):
        for x in range(vrows.shape[1]):
            v = vrows[q, x]
            if not v >= 0.0:
                if v != v:
                    n_nan += 1
                else:
                    n_neg += 1
    return n_nan, n_neg


@numba.njit(cache=True)
def _vpa_values(vpa, x, y, c, an, out):
    """The VPA of row ``x`` (cluster ``c``, internal row ``y``) into ``out``
    (:func:`fused_block`'s ``vpa``)."""
    vrows, leaf_dirs, k = vpa
    if leaf_dirs.shape[0] == 0:
        for q in range(len(out)):
            out[q] = vrows[q, x]
    elif c < an.shape[0]:
        for q in range(len(out)):
            out[q] = leaf_vpa(an, c, leaf_dirs[q], k)[0]
    else:
        for q in range(len(out)):
            out[q] = vrows[q, y]


@numba.njit(cache=True)
def _row_stats(x, c, y, vals, xs, data, tiles, checks, dx):
    """The statistics of row ``x`` (cluster ``c``, internal row ``y``) with its NUPA in
    ``vals[ROW_NUPA]``: the other values (:func:`harness.estimators.cluster_values`, the
    VPA), then the per-cluster kernels of :func:`accumulate_sum`, :func:`accumulate_pair`
    and :func:`accumulate_dx`."""
    rows, an, vpa, dirs_t, A, pairs = data
    has_vpa = vpa[0].shape[0] > 0
    cluster_values(rows, x, dirs_t, vals)
    if has_vpa:
        _vpa_values(vpa, x, y, c, an, vals[ROW_VPA])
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
        _exceptions(xs, tiles[0], dx, x)


@numba.njit(cache=True)
def _node_sum(left, right, out):
    """A node's NUPA from its children's: ``out[k] = left[k] + right[k]`` (:func:`nupa`)."""
    for k in range(len(out)):
        out[k] = left[k] + right[k]


@numba.njit(cache=True)
def _child_row(ref, top_vals, unit_vals):
    """The NUPA row of a top node's child: top node ``ref``, or unit ``-1 - ref``'s root."""
    return top_vals[ref] if ref >= 0 else unit_vals[-1 - ref]


@numba.njit(cache=True, parallel=True, nogil=True)
def fused_block(clusters, an, plan, vpa, dirs_t, A, pairs, tiles, checks, dx):  # noqa: PLR0913 (kernel on flat arrays)
    """Estimators of one direction block, straight into the accumulators.

    ``clusters = (rows, ids)``: :attr:`harness.estimators.Packed.rows` and the cluster id of
    each row (no entries: row ``c`` is cluster ``c``), the order of the rows of ``A`` and of
    every accumulator too; ``an``: the (F, 3) face area normals (a leaf's NUPA,
    :func:`harness.estimators.leaf_nupa`); ``plan``:
    :meth:`harness.estimators.NupaPlan.arrays`, how the NUPA is summed, children before
    parents, with no (C, d) array; ``vpa = (rows, leaf_dirs, k)``: the block's VPA as (d, C)
    rows in row order, or no rows (no VPA), or, with ``leaf_dirs`` (d, 3), rows of the
    internal clusters only (in row order), a leaf's VPA being
    :func:`harness.vpa.leaves.leaf_vpa` along ``leaf_dirs`` with ``k`` samples. ``pairs``
    rows are (upper value, lower value, accumulator column), values in
    :data:`~harness.estimators.TILE_VALUES` order then ``vpa``. The plan's tasks run in
    parallel, each unit in reverse pre-order with its NUPA rows on a stack; then the top
    nodes' NUPA (children first) and, in parallel, their statistics. Per row:
    :func:`_row_stats`. Each row's accumulators are written by one thread in direction
    order, so the results do not depend on the plan or the thread count.
    """
    rows, ids = clusters
    units, tasks, top, _, slot_row, row_inner = plan
    F = an.shape[0]
    d = dirs_t.shape[1]
    mapped = slot_row.shape[0] > 0
    has_ids = ids.shape[0] > 0
    unit_vals = np.empty((units.shape[0], d))
    for t in numba.prange(tasks.shape[0]):
        vals = np.empty((ROW_VPA + 1, d))
        xs = np.empty(d)
        stack = np.empty((tasks[t, 2] + 1, d))
        nupa = vals[ROW_NUPA]
        for u in range(tasks[t, 0], tasks[t, 1]):
            y = units[u, 2]  # internal rows before the unit's end
            sp = 0
            for s in range(units[u, 1] - 1, units[u, 0] - 1, -1):
                x = slot_row[s] if mapped else s
                c = ids[x] if has_ids else x
                if c < F:
                    leaf_nupa(an, c, dirs_t, nupa)
                else:  # the left child's row on top, the right's below
                    _node_sum(stack[sp - 1], stack[sp - 2], nupa)
                    sp -= 2
                    y -= 1
                stack[sp] = nupa
                sp += 1
                yx = row_inner[x] if mapped else y
                _row_stats(x, c, yx, vals, xs, (rows, an, vpa, dirs_t, A, pairs), tiles, checks, dx)
            unit_vals[u] = stack[0]
    n_top = top.shape[0]
    top_vals = np.empty((n_top, d))
    for i in range(n_top - 1, -1, -1):  # children (later slots) first
        l_row = _child_row(top[i, 1], top_vals, unit_vals)
        r_row = _child_row(top[i, 2], top_vals, unit_vals)
        _node_sum(l_row, r_row, top_vals[i])
    for g in numba.prange((n_top + CHUNK - 1) // CHUNK):
        vals = np.empty((ROW_VPA + 1, d))
        xs = np.empty(d)
        for i in range(g * CHUNK, min(n_top, (g + 1) * CHUNK)):
            s = top[i, 0]
            x = slot_row[s] if mapped else s
            c = ids[x] if has_ids else x
            vals[ROW_NUPA] = top_vals[i]
            yx = row_inner[x] if mapped else top[i, 3]
            _row_stats(x, c, yx, vals, xs, (rows, an, vpa, dirs_t, A, pairs), tiles, checks, dx)
