"""Unoccluded projected-area estimators (docs/math.md §2–4), one signature for all.

Every estimator is ``f(attrs, dirs) -> (C, D) float64`` for a block of
directions ``dirs (D, 3)`` (unit vectors): value ``[c, k]`` for cluster ``c``
along ``ω = dirs[k]``. Call them on blocks of directions: the result is the
only O(C·D) allocation.

* ``supa``: (S·ω)⁺, the lower bound (Eq. 45).
* ``nupa``: Σ_i (a_i·ω)⁺ exactly (Eq. 44), accumulated bottom-up over the tree
  (node = left + right) so every cluster's value is accurate relative to its
  own area.
* ``upper_obb``: Eq. 49 with the six NUPA samples on the cluster's box axes:
  ``Σ_k |d_k| P(sgn d_k · e_k)``, ``d = frame · ω``. A rigorous NUPA bound.
* ``upper_obb_box``: the same with each sample capped by the box side area
  facing it (Eq. 52); claimed (Eq. 54) to bound the VPA.
* ``upper_aabb``: Eq. 49 with the world-axis samples (Fig. 65).
* ``projected_box``: projected area of the OBB, ``Σ_k |ω·e_k| side_k`` (Fig. 65).

All dot products are written out in compiled code in one fixed order, so
``supa`` and ``nupa`` of a single-face cluster are bit-identical.

Each formula is written once, as a scalar kernel for one cluster and one direction
(``_dot``, ``_interpolate``, ``_box_area``); the array kernels and the fused path
(:func:`pack`, :func:`leaf_nupa`, :func:`cluster_values`) both call it, so they
give the same numbers bit for bit. The fused path serves the statistics kernel of
:meth:`harness.stats.ExceptionStats.add_estimators`, which never builds the
(C, D) arrays; its per-cluster functions are compiled without reference counting
(``_nrt=False``, see :mod:`harness.stats_kernels`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

from harness.attributes import ClusterAttrs
from harness.stats_frame import gather_rows


def _dirs(dirs: np.ndarray) -> np.ndarray:
    d = np.ascontiguousarray(dirs, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"dirs must be a (D, 3) array, got shape {d.shape}")
    return d


def supa(attrs: ClusterAttrs, dirs: np.ndarray) -> np.ndarray:
    """Signed unoccluded projected area (S·ω)⁺, (C, D) float64."""
    return _clipped_dots(attrs.S, _dirs(dirs))


def nupa(attrs: ClusterAttrs, dirs: np.ndarray) -> np.ndarray:
    """Non-negative unoccluded projected area Σ_i (a_i·ω)⁺, exact, (C, D) float64."""
    return _nupa(attrs.face_area_normals, attrs.left, attrs.right, _dirs(dirs))


def upper_obb(attrs: ClusterAttrs, dirs: np.ndarray) -> np.ndarray:
    """Eq. 49 interpolation of the six OBB-axis NUPA samples, (C, D) float64."""
    return _interp_frame(attrs.frame, attrs.nupa_obb, _dirs(dirs))


def upper_obb_box(attrs: ClusterAttrs, dirs: np.ndarray) -> np.ndarray:
    """Eq. 49 with samples capped by the facing box side area (Eq. 52), (C, D) float64."""
    capped = _capped(attrs.nupa_obb, attrs.side_areas)
    return _interp_frame(attrs.frame, capped, _dirs(dirs))


def upper_aabb(attrs: ClusterAttrs, dirs: np.ndarray) -> np.ndarray:
    """Eq. 49 interpolation of the six world-axis NUPA samples, (C, D) float64."""
    return _interp_world(attrs.nupa_world, _dirs(dirs))


def projected_box(attrs: ClusterAttrs, dirs: np.ndarray) -> np.ndarray:
    """Projected area of each cluster's OBB, Σ_k |ω·e_k| side_k, (C, D) float64."""
    return _projected_box(attrs.frame, attrs.side_areas, _dirs(dirs))


ESTIMATORS: dict[str, Callable[[ClusterAttrs, np.ndarray], np.ndarray]] = {
    "supa": supa,
    "nupa": nupa,
    "upper_obb": upper_obb,
    "upper_obb_box": upper_obb_box,
    "upper_aabb": upper_aabb,
    "projected_box": projected_box,
}

#: The estimators that bound the NUPA from above (rigorously, by Eq. 49).
NUPA_UPPER = ("upper_obb", "upper_aabb")
#: The estimators claimed to bound the VPA from above.
VPA_UPPER = ("upper_obb_box", "projected_box")


# ------------------------------------------------------------------ the formulas, once
# Each estimator's value for one cluster and one direction, on scalars: the array kernels
# below and the fused :func:`cluster_values` both call these, so every value is the same
# floating-point operation in the same order on either path.


@numba.njit(cache=True, inline="always")
def _pos(s):
    """(s)⁺ (+0.0 for s <= 0)."""
    return s if s > 0 else 0.0


@numba.njit(cache=True, inline="always")
def _dot(x0, x1, x2, w0, w1, w2):
    """``x·ω``, summed left to right."""
    return x0 * w0 + x1 * w1 + x2 * w2


@numba.njit(cache=True, inline="always")
def _lobe(acc, t, pp, pm):
    """One axis of Eq. 49: ``acc + t·P(+e)`` if t > 0, ``acc + (−t)·P(−e)`` if t < 0.

    Written without branches (so loops over directions vectorise): the other
    term adds +0.0, which leaves the non-negative ``acc`` bit for bit unchanged.
    """
    acc = acc + (t if t > 0 else 0.0) * pp
    return acc + (-t if t < 0 else 0.0) * pm


@numba.njit(cache=True, inline="always")
def _interpolate(t0, t1, t2, p0, p1, p2, p3, p4, p5):
    """Eq. 49: ``Σ_j |t_j| P(sgn t_j · e_j)`` from the direction's coordinates ``t`` on the
    axes ``e`` and the six samples ``P(+e_0), P(−e_0), …``."""
    return _lobe(_lobe(_lobe(0.0, t0, p0, p1), t1, p2, p3), t2, p4, p5)


@numba.njit(cache=True, inline="always")
def _box_area(t0, t1, t2, e0, e1, e2):
    """Projected area of a box, ``Σ_j |t_j| side_j`` (``t``: the direction on its axes)."""
    acc = 0.0
    acc += abs(t0) * e0
    acc += abs(t1) * e1
    acc += abs(t2) * e2
    return acc


# ------------------------------------------------------------------------ array kernels


@numba.njit(cache=True)
def _clipped_dots(vecs, dirs):
    n, d = vecs.shape[0], dirs.shape[0]
    out = np.empty((n, d))
    for c in range(n):
        v0, v1, v2 = vecs[c, 0], vecs[c, 1], vecs[c, 2]
        for k in range(d):
            out[c, k] = _pos(_dot(v0, v1, v2, dirs[k, 0], dirs[k, 1], dirs[k, 2]))
    return out


@numba.njit(cache=True, parallel=True, nogil=True)
def _nupa(an, left, right, dirs):
    """Leaves' (a_f·ω)⁺, then node = left + right; parallel over groups of 8 directions
    (a cache line of a result row each), every value the same operation."""
    n_leaves = an.shape[0]
    n, d = len(left), dirs.shape[0]
    out = np.empty((n, d))
    for g in numba.prange((d + 7) // 8):
        k0, k1 = 8 * g, min(d, 8 * g + 8)
        for f in range(n_leaves):
            for k in range(k0, k1):
                out[f, k] = _leaf_nupa(an, f, dirs[k, 0], dirs[k, 1], dirs[k, 2])
        for c in range(n_leaves, n):
            a, b = left[c], right[c]
            for k in range(k0, k1):
                out[c, k] = out[a, k] + out[b, k]
    return out


@numba.njit(cache=True, inline="always")
def _leaf_nupa(an, f, w0, w1, w2):
    """NUPA of leaf ``f``: ``(a_f·ω)⁺``."""
    return _pos(_dot(an[f, 0], an[f, 1], an[f, 2], w0, w1, w2))


@numba.njit(cache=True, inline="always")
def _on_frame(frame, c, w0, w1, w2):
    """The direction's coordinates on cluster ``c``'s box axes (rows of ``frame[c]``)."""
    f = frame[c]
    t0 = _dot(f[0, 0], f[0, 1], f[0, 2], w0, w1, w2)
    t1 = _dot(f[1, 0], f[1, 1], f[1, 2], w0, w1, w2)
    t2 = _dot(f[2, 0], f[2, 1], f[2, 2], w0, w1, w2)
    return t0, t1, t2


@numba.njit(cache=True)
def _interp_frame(frame, P, dirs):
    n, d = frame.shape[0], dirs.shape[0]
    out = np.empty((n, d))
    for c in range(n):
        p = P[c]
        for k in range(d):
            t0, t1, t2 = _on_frame(frame, c, dirs[k, 0], dirs[k, 1], dirs[k, 2])
            out[c, k] = _interpolate(t0, t1, t2, p[0], p[1], p[2], p[3], p[4], p[5])
    return out


@numba.njit(cache=True)
def _interp_world(P, dirs):
    n, d = P.shape[0], dirs.shape[0]
    out = np.empty((n, d))
    for c in range(n):
        p = P[c]
        for k in range(d):
            w0, w1, w2 = dirs[k, 0], dirs[k, 1], dirs[k, 2]
            out[c, k] = _interpolate(w0, w1, w2, p[0], p[1], p[2], p[3], p[4], p[5])
    return out


@numba.njit(cache=True)
def _projected_box(frame, side, dirs):
    n, d = frame.shape[0], dirs.shape[0]
    out = np.empty((n, d))
    for c in range(n):
        e = side[c]
        for k in range(d):
            t0, t1, t2 = _on_frame(frame, c, dirs[k, 0], dirs[k, 1], dirs[k, 2])
            out[c, k] = _box_area(t0, t1, t2, e[0], e[1], e[2])
    return out


# ----------------------------------------------------------------------------- fused path

#: Columns of :attr:`Packed.rows`.
_S, _FRAME, _OBB, _WORLD, _SIDE = 0, 3, 12, 18, 24
#: Value rows of :func:`cluster_values` (``nupa`` from :func:`nupa`), then ``vpa`` if given.
TILE_VALUES = ("supa", "nupa", "upper_obb", "upper_obb_box", "upper_aabb", "projected_box")
ROW_SUPA, ROW_NUPA, ROW_OBB, ROW_OBB_BOX, ROW_AABB, ROW_BOX = range(len(TILE_VALUES))
"""Their rows in :func:`cluster_values`'s output."""


UNIT = 2048
"""Largest subtree (nodes) whose NUPA the fused kernel sums on one thread, children before
parents with a stack as deep as the subtree (:class:`NupaPlan`)."""
TASK_ROWS = 1024
"""Rows per parallel task of the fused kernel (whole units)."""


@dataclass(frozen=True, eq=False)
class NupaPlan:
    """The order in which the fused kernel sums the NUPA bottom-up (node = left + right, as
    :func:`nupa`) with no (C, d) array: the tree cut into *units*, the maximal subtrees of at
    most :data:`UNIT` nodes (contiguous in pre-order), each summed in reverse pre-order on
    one thread with a stack of ``height`` rows, and the few nodes above them (the *top*),
    summed last from their children's rows.

    Attributes
    ----------
    units : (U, 3) int64
        Each unit's first and end pre-order slot and the internal nodes before its end.
    tasks : (T, 3) int64
        Parallel tasks: units ``tasks[t, 0]..tasks[t, 1]-1``, and the height of the deepest
        (its stack's rows).
    top : (N, 4) int64
        Each top node's slot, its left and right child (its top index, or ``-1 - u`` for
        unit ``u``) and the internal nodes before its slot.
    height : int
        The deepest unit's height (nodes on its longest root-to-leaf path).
    slot_row, row_inner : (C,) int64, or (0,) when the rows are in pre-order
        The row of each pre-order slot and each row's rank among the internal rows.
    """

    units: np.ndarray
    tasks: np.ndarray
    top: np.ndarray
    height: int
    slot_row: np.ndarray
    row_inner: np.ndarray

    def arrays(self) -> tuple:
        """The plan as the tuple the kernels take."""
        return (self.units, self.tasks, self.top, self.height, self.slot_row, self.row_inner)


@numba.njit(cache=True)
def _plan(left, right, n_faces, order, n_top, unit, task_rows):
    """:func:`nupa_plan`'s pre-order walk (explicit stack, right child pushed first)."""
    C = len(left)
    F = (C + 1) // 2
    node_at = np.empty(C, np.int64)
    units = np.empty((n_top + 1, 3), np.int64)
    heights = np.zeros(n_top + 1, np.int64)
    top = np.empty((n_top, 4), np.int64)
    cap = 64
    stack = np.empty((cap, 3), np.int64)  # node, unit (-1 above the units), depth in it
    stack[0, 0], stack[0, 1], stack[0, 2] = C - 1, -1, 0
    sp, nt, nu, inner = 1, 0, 0, 0
    identity = len(order) == C
    for s in range(C):
        sp -= 1
        c, u, dep = stack[sp, 0], stack[sp, 1], stack[sp, 2]
        node_at[s] = c
        if identity and order[s] != c:
            identity = False
        if u < 0 and 2 * n_faces[c] - 1 > unit:
            top[nt, 0], top[nt, 1], top[nt, 3] = s, s + 1, inner
            top[nt, 2] = s + 2 * n_faces[left[c]]  # past the left subtree
            nt += 1
            inner += 1
        elif u < 0:  # a unit's root
            u, dep, size = nu, 0, 2 * n_faces[c] - 1
            inner += (size - 1) // 2
            units[u, 0], units[u, 1], units[u, 2] = s, s + size, inner
            nu += 1
        if u >= 0:
            heights[u] = max(heights[u], dep + 1)
        if c >= F:
            if sp + 2 > cap:
                cap *= 2
                grown = np.empty((cap, 3), np.int64)
                grown[:sp] = stack[:sp]
                stack = grown
            stack[sp, 0], stack[sp, 1], stack[sp, 2] = right[c], u, dep + 1
            stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2] = left[c], u, dep + 1
            sp += 2
    _refer(top, units)
    return units, _tasks(units, heights, task_rows), top, heights.max(), node_at, identity


@numba.njit(cache=True)
def _refer(top, units):
    """The top nodes' children's slots (columns 1, 2) as references: a top index, or
    ``-1 - u`` for unit ``u``."""
    nt = len(top)
    top_slots, unit_slots = top[:, 0].copy(), units[:, 0].copy()
    for t in range(nt):
        for j in (1, 2):
            i = np.searchsorted(top_slots, top[t, j])
            if i < nt and top_slots[i] == top[t, j]:
                top[t, j] = i
            else:
                top[t, j] = -1 - np.searchsorted(unit_slots, top[t, j])


@numba.njit(cache=True)
def _tasks(units, heights, task_rows):
    """Runs of whole units of at least ``task_rows`` rows (the last one shorter), with the
    largest of their ``heights``."""
    tasks = []
    first, rows, height = 0, 0, 0
    for u in range(len(units)):
        rows += units[u, 1] - units[u, 0]
        height = max(height, heights[u])
        if rows >= task_rows or u == len(units) - 1:
            tasks.append((first, u + 1, height))
            first, rows, height = u + 1, 0, 0
    out = np.empty((len(tasks), 3), np.int64)
    for t in range(len(tasks)):
        out[t, 0], out[t, 1], out[t, 2] = tasks[t]
    return out


def nupa_plan(attrs: ClusterAttrs, order: np.ndarray | None = None, unit: int = UNIT) -> NupaPlan:
    """The :class:`NupaPlan` of ``attrs``'s tree for rows in ``order`` (row ``x``: cluster
    ``order[x]``; None: row ``c`` is cluster ``c``). O(C), once per model."""
    n_faces = np.asarray(attrs.n_faces, np.int64)
    n_top = int(np.count_nonzero(2 * n_faces - 1 > unit))
    ids = np.empty(0, np.int64) if order is None else np.asarray(order, np.int64)
    units, tasks, top, height, node_at, identity = _plan(
        attrs.left, attrs.right, n_faces, ids, n_top, int(unit), TASK_ROWS
    )
    none = np.empty(0, np.int64)
    if identity:
        return NupaPlan(units, tasks, top, int(height), none, none)
    C = len(n_faces)
    if order is None:
        slot_row, ids = node_at, np.arange(C)
    else:
        row_of = np.empty(C, np.int64)
        row_of[ids] = np.arange(C)
        slot_row = row_of[node_at]
    row_inner = np.cumsum(ids >= len(attrs.face_area_normals)) - 1
    return NupaPlan(units, tasks, top, int(height), slot_row, row_inner)


@dataclass(frozen=True, eq=False)
class Packed:
    """Cluster attributes laid out for the fused kernels (one row per cluster).

    Attributes
    ----------
    rows : (C, 27) float64
        S (3), frame x, y, z rows (9), ``nupa_obb`` (6), ``nupa_world`` (6), side areas
        (3); row ``x`` is cluster ``order[x]``.
    face_area_normals : (F, 3) float64
    plan : NupaPlan
        How the fused kernel sums the NUPA of the rows.
    order : (C,) int64 or None
        The rows' clusters (None: row ``c`` is cluster ``c``).
    """

    rows: np.ndarray
    face_area_normals: np.ndarray
    plan: NupaPlan
    order: np.ndarray | None = None

    @property
    def n_clusters(self) -> int:
        return self.rows.shape[0]


def pack(attrs: ClusterAttrs, order: np.ndarray | None = None) -> Packed:
    """Lay out ``attrs`` for :func:`cluster_values` and the fused NUPA (O(C), once per model),
    the clusters in ``order`` if given (row ``x``: cluster ``order[x]``)."""
    parts = [attrs.S, attrs.frame.reshape(-1, 9), attrs.nupa_obb, attrs.nupa_world,
             attrs.side_areas]  # fmt: skip
    rows = np.empty((len(attrs.S), sum(p.shape[1] for p in parts)))
    if order is None:
        np.concatenate(parts, axis=1, out=rows)
    else:  # each row's parts read at once, in parallel
        parts = tuple(np.ascontiguousarray(p, np.float64) for p in parts)
        gather_rows(parts, np.asarray(order, np.int64), rows)
    return Packed(
        rows=rows,
        face_area_normals=attrs.face_area_normals,
        plan=nupa_plan(attrs, order),
        order=None if order is None else np.asarray(order, np.int64),
    )


@numba.njit(cache=True, _nrt=False)
def leaf_nupa(an, f, dirs_t, out):
    """``out[k]`` = :func:`nupa` of leaf ``f`` along ``dirs_t[:, k]`` (``dirs_t``: (3, d))."""
    for k in range(len(out)):
        out[k] = _leaf_nupa(an, f, dirs_t[0, k], dirs_t[1, k], dirs_t[2, k])


@numba.njit(cache=True)
def _np_min(a, b):
    """``min(a, b)``, ``b`` for equal values, NaN if either is NaN (as ``np.minimum``; numba's
    differs on the sign of a zero)."""
    return a if a < b or a != a else b


@numba.njit(cache=True)
def _capped(obb, side):
    """The (C, 6) samples of :func:`upper_obb_box`: ``obb[:, k]`` capped by ``side[:, k // 2]``
    (the box side area facing the sample)."""
    out = np.empty_like(obb)
    for c in range(len(obb)):
        for k in range(6):
            out[c, k] = _np_min(obb[c, k], side[c, k // 2])
    return out


@numba.njit(cache=True, _nrt=False)
def cluster_values(rows, c, dirs_t, vals):
    """SUPA and the four upper bounds of cluster ``c`` along every direction of a block.

    The same operations, in the same order, as the public estimators.

    Parameters
    ----------
    rows : (C, 27) float
        :attr:`Packed.rows`.
    c : int
        Cluster id.
    dirs_t : (3, d) float
        The block's directions, one row per component.
    vals : (>= 6, d) float
        Output rows in :data:`TILE_VALUES` order; row ``ROW_NUPA`` is left untouched.
    """
    s0, s1, s2 = rows[c, _S], rows[c, _S + 1], rows[c, _S + 2]
    f00, f01, f02 = rows[c, _FRAME], rows[c, _FRAME + 1], rows[c, _FRAME + 2]
    f10, f11, f12 = rows[c, _FRAME + 3], rows[c, _FRAME + 4], rows[c, _FRAME + 5]
    f20, f21, f22 = rows[c, _FRAME + 6], rows[c, _FRAME + 7], rows[c, _FRAME + 8]
    o0, o1, o2 = rows[c, _OBB], rows[c, _OBB + 1], rows[c, _OBB + 2]
    o3, o4, o5 = rows[c, _OBB + 3], rows[c, _OBB + 4], rows[c, _OBB + 5]
    g0, g1, g2 = rows[c, _WORLD], rows[c, _WORLD + 1], rows[c, _WORLD + 2]
    g3, g4, g5 = rows[c, _WORLD + 3], rows[c, _WORLD + 4], rows[c, _WORLD + 5]
    e0, e1, e2 = rows[c, _SIDE], rows[c, _SIDE + 1], rows[c, _SIDE + 2]
    # the samples of upper_obb_box: each capped by the box side area facing it
    b0, b1, b2 = _np_min(o0, e0), _np_min(o1, e0), _np_min(o2, e1)
    b3, b4, b5 = _np_min(o3, e1), _np_min(o4, e2), _np_min(o5, e2)
    d0, d1, d2 = dirs_t[0], dirs_t[1], dirs_t[2]
    v_supa, v_obb, v_box = vals[ROW_SUPA], vals[ROW_OBB], vals[ROW_OBB_BOX]
    v_world, v_pbox = vals[ROW_AABB], vals[ROW_BOX]
    for k in range(len(d0)):
        w0, w1, w2 = d0[k], d1[k], d2[k]
        v_supa[k] = _pos(_dot(s0, s1, s2, w0, w1, w2))
        t0 = _dot(f00, f01, f02, w0, w1, w2)
        t1 = _dot(f10, f11, f12, w0, w1, w2)
        t2 = _dot(f20, f21, f22, w0, w1, w2)
        v_obb[k] = _interpolate(t0, t1, t2, o0, o1, o2, o3, o4, o5)
        v_box[k] = _interpolate(t0, t1, t2, b0, b1, b2, b3, b4, b5)
        v_world[k] = _interpolate(w0, w1, w2, g0, g1, g2, g3, g4, g5)
        v_pbox[k] = _box_area(t0, t1, t2, e0, e1, e2)
