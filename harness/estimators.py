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
"""

from __future__ import annotations

from collections.abc import Callable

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


@numba.njit(cache=True)
def _clipped_dots(vecs, dirs):
    n, d = vecs.shape[0], dirs.shape[0]
    out = np.empty((n, d))
    for c in range(n):
        v0, v1, v2 = vecs[c, 0], vecs[c, 1], vecs[c, 2]
        for k in range(d):
            s = v0 * dirs[k, 0] + v1 * dirs[k, 1] + v2 * dirs[k, 2]
            out[c, k] = s if s > 0 else 0.0
    return out


@numba.njit(cache=True)
def _nupa(an, left, right, dirs):
    n_leaves = an.shape[0]
    n, d = len(left), dirs.shape[0]
    out = np.empty((n, d))
    for f in range(n_leaves):
        v0, v1, v2 = an[f, 0], an[f, 1], an[f, 2]
        for k in range(d):
            s = v0 * dirs[k, 0] + v1 * dirs[k, 1] + v2 * dirs[k, 2]
            out[f, k] = s if s > 0 else 0.0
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
                if t > 0:
                    acc += t * P[c, 2 * j]
                elif t < 0:
                    acc -= t * P[c, 2 * j + 1]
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
                t = dirs[k, j]
                if t > 0:
                    acc += t * P[c, 2 * j]
                elif t < 0:
                    acc -= t * P[c, 2 * j + 1]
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
