"""Compiled accumulation kernels of :class:`harness.stats.ExceptionStats` (see
:mod:`harness.stats` for the statistics and the tiling of the sums).

Each statistic is written once, for one cluster's row of values over a block of
directions: :func:`_tile_sums` (sums in direction tiles, several rows at once; squared
gaps from :func:`_squares`), :func:`_gap_checks` (bound violations and the worst
excess), :func:`_exceptions` (exception counts and Δx_max), fed by :func:`_scaled_gap` /
:func:`_scaled_diff`. The array path
(:func:`accumulate_sum`, :func:`accumulate_pair`, :func:`accumulate_dx`, fed with (C, d)
arrays) and the fused path (:func:`fused_block`, fed with the packed attributes) both
call them, so both give the same bits.

The per-row helpers take arrays, allocate none and return none, so they are compiled
without reference counting (``_nrt=False``, as numba's own string kernels are): every call
would otherwise increment and decrement the counts of the arrays it is passed, atomic
operations on counts that both threads of :func:`fused_block` share. For the same reason
the fused kernel makes the tuple of arrays it passes on once per task, not once per row.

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


@numba.njit(cache=True, _nrt=False)
def _tile_sums(work, srcs, cols, tiles, c):
    """Add rows ``srcs[i]`` of ``work`` (directions ``first..``) to cluster ``c``'s running
    tile sums in columns ``cols[i]``, each in direction order; each tile that ends in the
    block (the last one at direction ``n_dirs - 1``) is added to the total and the next
    starts from 0. Four columns at a time: four independent running sums per loop (one
    alone waits on each add), the members a group lacks repeating its last row and column
    (the same sums computed and written twice)."""
    first, n_dirs, sums, part = tiles
    d = work.shape[1]
    n = len(srcs)
    has_part = part.shape[0] > 0
    for g in range(0, n, 4):
        i1, i2, i3 = min(g + 1, n - 1), min(g + 2, n - 1), min(g + 3, n - 1)
        x0, x1, x2, x3 = work[srcs[g]], work[srcs[i1]], work[srcs[i2]], work[srcs[i3]]
        c0, c1, c2, c3 = cols[g], cols[i1], cols[i2], cols[i3]
        s0, s1, s2, s3 = 0.0, 0.0, 0.0, 0.0
        if has_part:
            s0, s1, s2, s3 = part[c, c0], part[c, c1], part[c, c2], part[c, c3]
        t0, t1, t2, t3 = sums[c, c0], sums[c, c1], sums[c, c2], sums[c, c3]
        k = 0
        while k < d:
            end = min(d, k + SUM_TILE - (first + k) % SUM_TILE)
            for q in range(k, end):
                s0 += x0[q]
                s1 += x1[q]
                s2 += x2[q]
                s3 += x3[q]
            if (first + end) % SUM_TILE == 0 or first + end == n_dirs:
                t0, t1, t2, t3 = t0 + s0, t1 + s1, t2 + s2, t3 + s3
                s0, s1, s2, s3 = 0.0, 0.0, 0.0, 0.0
            k = end
        if has_part:
            part[c, c0], part[c, c1], part[c, c2], part[c, c3] = s0, s1, s2, s3
        sums[c, c0], sums[c, c1], sums[c, c2], sums[c, c3] = t0, t1, t2, t3


@numba.njit(cache=True, _nrt=False)
def _squares(xs, out):
    """``out[k] = xs[k] · xs[k]`` (summed by :func:`_tile_sums`: the same bits as adding
    each square as it is made)."""
    for k in range(len(out)):
        out[k] = xs[k] * xs[k]


@numba.njit(cache=True, _nrt=False)
def _gap_checks(xs, checks, c, r):
    """Violations (``−x > eps``) and the largest excess ``−x`` of cluster ``c``'s scaled
    gaps ``xs``, into column ``r``: the count in a loop that vectorises, the excess only
    for a row with a violation (rare)."""
    eps, nviol, worst = checks
    cnt = 0
    for k in range(len(xs)):
        cnt += 1 if -xs[k] > eps else 0
    if cnt:
        w = worst[c, r]
        for k in range(len(xs)):
            if -xs[k] > eps and -xs[k] > w:
                w = -xs[k]
        worst[c, r] = w
        nviol[c, r] += cnt


@numba.njit(cache=True, _nrt=False)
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


@numba.njit(cache=True, _nrt=False)
def _inverse(a):
    """``1 / a`` for a cluster area, 0 for a zero area (its gaps count as 0)."""
    return 1.0 / a if a > 0 else 0.0


@numba.njit(cache=True, _nrt=False)
def _scaled_gap(upper, lower, inv, out):
    """``out[k] = (upper[k] − lower[k]) · inv``: the bound checks' gaps, by a multiply (the
    divisions dominated the fused kernel)."""
    for k in range(len(out)):
        out[k] = (upper[k] - lower[k]) * inv


@numba.njit(cache=True, _nrt=False)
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
    srcs, cols = np.zeros(1, np.int64), np.full(1, col, np.int64)
    for c in range(values.shape[0]):
        _tile_sums(values[c : c + 1], srcs, cols, tiles, c)


@numba.njit(cache=True)
def accumulate_pair(upper, lower, A, r, tiles, checks):
    """Bound check of (C, d) ``upper`` against ``lower`` into column ``r`` of the checks
    (and ``SUM_PAIRS + r`` of the sums: the squared scaled gaps)."""
    C, d = upper.shape
    work = np.empty((2, d))  # the gaps, their squares
    srcs, cols = np.ones(1, np.int64), np.full(1, SUM_PAIRS + r, np.int64)
    for c in range(C):
        _scaled_gap(upper[c], lower[c], _inverse(A[c]), work[0])
        _squares(work[0], work[1])
        _tile_sums(work, srcs, cols, tiles, c)
        _gap_checks(work[0], checks, c, r)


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


@numba.njit(cache=True, _nrt=False)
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
def _sum_rows(pairs, has_vpa):
    """The rows of :func:`_row_stats`'s values summed over directions (SUPA, the VPA, then
    each pair's squared gaps at ``ROW_VPA + 1 + p``) and their columns of the sums."""
    n = 1 + int(has_vpa) + pairs.shape[0]
    srcs, cols = np.empty(n, np.int64), np.empty(n, np.int64)
    srcs[0], cols[0] = ROW_SUPA, SUM_SUPA
    if has_vpa:
        srcs[1], cols[1] = ROW_VPA, SUM_VPA
    for p in range(pairs.shape[0]):
        srcs[n - pairs.shape[0] + p] = ROW_VPA + 1 + p
        cols[n - pairs.shape[0] + p] = SUM_PAIRS + pairs[p, 2]
    return srcs, cols


@numba.njit(cache=True, _nrt=False)
def _row_stats(x, c, y, vals, xs, data, tiles, checks, dx):
    """The statistics of row ``x`` (cluster ``c``, internal row ``y``) with its NUPA in
    ``vals[ROW_NUPA]``: the other values (:func:`harness.estimators.cluster_values`, the
    VPA) and each pair's squared gaps (rows from ``ROW_VPA + 1``), then the per-cluster
    kernels of :func:`accumulate_sum`, :func:`accumulate_pair` and :func:`accumulate_dx`
    (the sums of the rows :func:`_sum_rows` names at once)."""
    rows, an, vpa, dirs_t, A, pairs, srcs, cols = data
    has_vpa = vpa[0].shape[0] > 0
    cluster_values(rows, x, dirs_t, vals)
    if has_vpa:
        _vpa_values(vpa, x, y, c, an, vals[ROW_VPA])
    inv = _inverse(A[x])
    for p in range(pairs.shape[0]):
        _scaled_gap(vals[pairs[p, 0]], vals[pairs[p, 1]], inv, xs)
        _gap_checks(xs, checks, x, pairs[p, 2])
        _squares(xs, vals[ROW_VPA + 1 + p])
    _tile_sums(vals, srcs, cols, tiles, x)
    if has_vpa:
        _scaled_diff(vals[ROW_SUPA], vals[ROW_VPA], A[x], xs)
        _exceptions(xs, tiles[0], dx, x)


@numba.njit(cache=True, _nrt=False)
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
    srcs, cols = _sum_rows(pairs, vpa[0].shape[0] > 0)
    for t in numba.prange(tasks.shape[0]):
        vals = np.empty((ROW_VPA + 1 + pairs.shape[0], d))
        xs = np.empty(d)
        stack = np.empty((tasks[t, 2] + 1, d))
        nupa = vals[ROW_NUPA]
        data = (rows, an, vpa, dirs_t, A, pairs, srcs, cols)  # once per task (see above)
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
                _row_stats(x, c, yx, vals, xs, data, tiles, checks, dx)
            unit_vals[u] = stack[0]
    n_top = top.shape[0]
    top_vals = np.empty((n_top, d))
    for i in range(n_top - 1, -1, -1):  # children (later slots) first
        l_row = _child_row(top[i, 1], top_vals, unit_vals)
        r_row = _child_row(top[i, 2], top_vals, unit_vals)
        _node_sum(l_row, r_row, top_vals[i])
    for g in numba.prange((n_top + CHUNK - 1) // CHUNK):
        vals = np.empty((ROW_VPA + 1 + pairs.shape[0], d))
        xs = np.empty(d)
        data = (rows, an, vpa, dirs_t, A, pairs, srcs, cols)
        for i in range(g * CHUNK, min(n_top, (g + 1) * CHUNK)):
            s = top[i, 0]
            x = slot_row[s] if mapped else s
            c = ids[x] if has_ids else x
            vals[ROW_NUPA] = top_vals[i]
            yx = row_inner[x] if mapped else top[i, 3]
            _row_stats(x, c, yx, vals, xs, data, tiles, checks, dx)
