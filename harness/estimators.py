"""Unoccluded projected-area estimators (chapter4-math.md §2–4), one signature for all.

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

The fused path (:func:`pack`, :func:`nupa_rows`, :func:`tile_values`) computes
the same numbers with the same floating-point operations in the same order
(the scalar helpers below are shared), for the statistics kernel of
:meth:`harness.stats.ExceptionStats.add_estimators`, which never builds the
(C, D) arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

from harness.attributes import ClusterAttrs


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
    capped = np.minimum(attrs.nupa_obb, np.repeat(attrs.side_areas, 2, axis=1))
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


@numba.njit(cache=True, inline="always")
def _pos(s):
    """(s)⁺ (+0.0 for s <= 0)."""
    return s if s > 0 else 0.0


@numba.njit(cache=True, inline="always")
def _lobe(acc, t, pp, pm):
    """One axis of Eq. 49: ``acc + t·P(+e)`` if t > 0, ``acc + (−t)·P(−e)`` if t < 0.

    Written without branches (so tiles of clusters vectorise): the other term
    adds +0.0, which leaves the non-negative ``acc`` bit for bit unchanged.
    """
    acc = acc + (t if t > 0 else 0.0) * pp
    return acc + (-t if t < 0 else 0.0) * pm


@numba.njit(cache=True)
def _clipped_dots(vecs, dirs):
    n, d = vecs.shape[0], dirs.shape[0]
    out = np.empty((n, d))
    for c in range(n):
        v0, v1, v2 = vecs[c, 0], vecs[c, 1], vecs[c, 2]
        for k in range(d):
            out[c, k] = _pos(v0 * dirs[k, 0] + v1 * dirs[k, 1] + v2 * dirs[k, 2])
    return out


@numba.njit(cache=True)
def _nupa(an, left, right, dirs):
    n_leaves = an.shape[0]
    n, d = len(left), dirs.shape[0]
    out = np.empty((n, d))
    for f in range(n_leaves):
        v0, v1, v2 = an[f, 0], an[f, 1], an[f, 2]
        for k in range(d):
            out[f, k] = _pos(v0 * dirs[k, 0] + v1 * dirs[k, 1] + v2 * dirs[k, 2])
    for c in range(n_leaves, n):
        a, b = left[c], right[c]
        for k in range(d):
            out[c, k] = out[a, k] + out[b, k]
    return out


@numba.njit(cache=True)
def _interp_frame(frame, P, dirs):
    n, d = frame.shape[0], dirs.shape[0]
    out = np.empty((n, d))
    for c in range(n):
        for k in range(d):
            acc = 0.0
            for j in range(3):
                t = frame[c, j, 0] * dirs[k, 0] + frame[c, j, 1] * dirs[k, 1]
                t += frame[c, j, 2] * dirs[k, 2]
                acc = _lobe(acc, t, P[c, 2 * j], P[c, 2 * j + 1])
            out[c, k] = acc
    return out


@numba.njit(cache=True)
def _interp_world(P, dirs):
    n, d = P.shape[0], dirs.shape[0]
    out = np.empty((n, d))
    for c in range(n):
        for k in range(d):
            acc = 0.0
            for j in range(3):
                acc = _lobe(acc, dirs[k, j], P[c, 2 * j], P[c, 2 * j + 1])
            out[c, k] = acc
    return out


@numba.njit(cache=True)
def _projected_box(frame, side, dirs):
    n, d = frame.shape[0], dirs.shape[0]
    out = np.empty((n, d))
    for c in range(n):
        for k in range(d):
            acc = 0.0
            for j in range(3):
                t = frame[c, j, 0] * dirs[k, 0] + frame[c, j, 1] * dirs[k, 1]
                t += frame[c, j, 2] * dirs[k, 2]
                acc += abs(t) * side[c, j]
            out[c, k] = acc
    return out


# ----------------------------------------------------------------------------- fused path

#: Rows of :attr:`Packed.rows`.
_S, _FRAME, _OBB, _BOX, _WORLD, _SIDE = 0, 3, 12, 18, 24, 30
#: Value rows filled by :func:`tile_values`, in this order (then ``vpa`` if given).
TILE_VALUES = ("supa", "nupa", "upper_obb", "upper_obb_box", "upper_aabb", "projected_box")


@dataclass(frozen=True, eq=False)
class Packed:
    """Cluster attributes laid out for the fused kernels (one row per quantity).

    Attributes
    ----------
    rows : (33, C) float64
        S (3), frame x, y, z rows (9), ``nupa_obb`` (6), the capped samples of
        :func:`upper_obb_box` (6), ``nupa_world`` (6), side areas (3).
    an_t : (3, F) float64
        Face area normals, one row per component.
    left, right : (C,) int64
    """

    rows: np.ndarray
    an_t: np.ndarray
    left: np.ndarray
    right: np.ndarray

    @property
    def n_clusters(self) -> int:
        return self.rows.shape[1]


def pack(attrs: ClusterAttrs) -> Packed:
    """Lay out ``attrs`` for :func:`nupa_rows` and :func:`tile_values` (O(C), once per model)."""
    capped = np.minimum(attrs.nupa_obb, np.repeat(attrs.side_areas, 2, axis=1))
    rows = np.concatenate(
        [attrs.S, attrs.frame.reshape(-1, 9), attrs.nupa_obb, capped, attrs.nupa_world,
         attrs.side_areas], axis=1,
    )  # fmt: skip
    return Packed(
        rows=np.ascontiguousarray(rows.T),
        an_t=np.ascontiguousarray(attrs.face_area_normals.T),
        left=attrs.left,
        right=attrs.right,
    )


def nupa_rows(packed: Packed, dirs: np.ndarray) -> np.ndarray:
    """:func:`nupa` direction-major: (d, C) float64, bit-identical to ``nupa(attrs, dirs).T``."""
    return _nupa_rows(packed.an_t, packed.left, packed.right, _dirs(dirs))


@numba.njit(cache=True, parallel=True)
def _nupa_rows(an_t, left, right, dirs):
    n_leaves = an_t.shape[1]
    n, d = len(left), dirs.shape[0]
    out = np.empty((d, n))
    for k in numba.prange(d):
        w0, w1, w2 = dirs[k, 0], dirs[k, 1], dirs[k, 2]
        row = out[k]
        for f in range(n_leaves):
            row[f] = _pos(an_t[0, f] * w0 + an_t[1, f] * w1 + an_t[2, f] * w2)
        for c in range(n_leaves, n):
            row[c] = row[left[c]] + row[right[c]]
    return out


@numba.njit(cache=True)
def tile_values(rows, nupa_t, k, w0, w1, w2, c0, c1, vals):
    """Every estimator of clusters ``c0..c1-1`` along ``ω = (w0, w1, w2)``.

    Parameters
    ----------
    rows : (33, C) float
        :attr:`Packed.rows`.
    nupa_t : (d, C) float
        :func:`nupa_rows` of the block; ``k`` is ω's row in it.
    vals : (>= 6, >= c1 - c0) float
        Output: rows in :data:`TILE_VALUES` order, column ``c - c0``.
    """
    for i in range(c1 - c0):
        c = c0 + i
        vals[0, i] = _pos(rows[_S, c] * w0 + rows[_S + 1, c] * w1 + rows[_S + 2, c] * w2)
        vals[1, i] = nupa_t[k, c]
        obb = 0.0
        box = 0.0
        pbox = 0.0
        for j in range(3):
            f = _FRAME + 3 * j
            t = rows[f, c] * w0 + rows[f + 1, c] * w1
            t += rows[f + 2, c] * w2
            obb = _lobe(obb, t, rows[_OBB + 2 * j, c], rows[_OBB + 2 * j + 1, c])
            box = _lobe(box, t, rows[_BOX + 2 * j, c], rows[_BOX + 2 * j + 1, c])
            pbox += abs(t) * rows[_SIDE + j, c]
        world = 0.0
        world = _lobe(world, w0, rows[_WORLD, c], rows[_WORLD + 1, c])
        world = _lobe(world, w1, rows[_WORLD + 2, c], rows[_WORLD + 3, c])
        world = _lobe(world, w2, rows[_WORLD + 4, c], rows[_WORLD + 5, c])
        vals[2, i] = obb
        vals[3, i] = box
        vals[4, i] = world
        vals[5, i] = pbox
