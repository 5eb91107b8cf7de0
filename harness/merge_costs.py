"""Merge costs of the face cluster hierarchy (MixKit's ``MxDualSlim``, docs/math.md §14).

Every cluster carries a row of additive moments (:func:`face_moments` per face, rows
added on a merge; column 24 is the cluster's perimeter, updated from the shared edge
length). The cost of merging two clusters (:func:`merge_cost`, compiled as
``pair_cost`` for :mod:`harness.hierarchy`) has three terms, with a correct 3x3
eigenvalue and every component laid out:

* **fit**: each face adds one homogeneous point per corner (``Σ p pᵀ``,
  ``Σ p``, ``N``); the cost is the smallest eigenvalue of
  ``Z = Σ p pᵀ − (Σ p)(Σ p)ᵀ / N`` divided by ``N`` (mean squared distance of
  the corners to the best-fit plane), by the closed-form trigonometric method.
* **orientation**: ``Σ_f √A_f (1 − n_f·n̄)² / Σ_f A_f`` with ``n̄`` the
  normalised sum of the face unit normals, expanded into additive moments
  (``Σ w``, ``Σ w n``, ``Σ w n nᵀ`` with ``w = √A``, ``Σ n``, ``Σ A``).
* **shape**: irregularity ``γ = P² / A``, merged perimeter
  ``P₁ + P₂ − 2 ℓ_shared``, cost ``(γ_new − max(γ₁, γ₂)) / γ_new``.

Total cost ``w_fit·fit + w_orient·orientation + w_shape·shape``
(:class:`harness.config.HierarchyConfig`). Degenerate input cannot give NaN or
inf: a cluster with ``N = 0``, zero area or a zero normal sum gets a finite
value (γ = 0 for zero area, so its shape term is 0; ``n̄ = 0`` when the normals
cancel; the fit and orientation terms are clamped at 0 against rounding).
"""

from __future__ import annotations

import numba
import numpy as np

from harness.config import HierarchyConfig
from harness.mesh import Mesh, dual_edges

# Columns of the per-cluster moment table.
_N, _SP, _SPP, _SW, _SWN, _SWNN, _SN, _SA, _P = 0, 1, 4, 10, 11, 14, 20, 23, 24
#: Columns of a moment row; the first ``PERIMETER`` are plain sums over faces.
K = 25
PERIMETER = _P
#: Column of the total area.
AREA = _SA

DEFAULT_WEIGHTS = HierarchyConfig()


def face_moments(mesh: Mesh) -> np.ndarray:
    """Per-face additive moments of the three cost terms.

    Returns
    -------
    (F, 25) float64
        Columns: ``N`` (3 corners), ``Σp`` (3), ``Σppᵀ`` (xx, xy, xz, yy, yz,
        zz), ``Σw`` with ``w = √A``, ``Σ w n`` (3), ``Σ w n nᵀ`` (6, same
        order), ``Σ n`` (3), ``ΣA``, perimeter ``P``.
    """
    out = np.empty((mesh.n_faces, K))
    _face_moments(mesh.triangles, mesh.normals, mesh.areas, out)
    return out


@numba.njit(cache=True, parallel=True)
def _face_moments(t, n, a, out):  # pragma: no cover (compiled)
    """Rows of :func:`face_moments` into ``out`` (F, 25) from the (F, 3, 3) corners, (F, 3)
    unit normals and (F,) areas, in parallel over faces (each sum in corner order)."""
    for f in numba.prange(t.shape[0]):
        out[f, _N] = 3.0
        for i in range(3):
            out[f, _SP + i] = t[f, 0, i] + t[f, 1, i] + t[f, 2, i]
        c = _SPP
        for i in range(3):
            for j in range(i, 3):
                acc = 0.0
                for k in range(3):
                    acc += t[f, k, i] * t[f, k, j]
                out[f, c] = acc
                c += 1
        w = np.sqrt(a[f])
        out[f, _SW] = w
        c = _SWNN
        for i in range(3):
            out[f, _SWN + i] = w * n[f, i]
            out[f, _SN + i] = n[f, i]
            for j in range(i, 3):
                out[f, c] = w * n[f, i] * n[f, j]
                c += 1
        out[f, _SA] = a[f]
        perim = 0.0
        for k in range(3):
            d0 = t[f, k, 0] - t[f, k - 1, 0]
            d1 = t[f, k, 1] - t[f, k - 1, 1]
            d2 = t[f, k, 2] - t[f, k - 1, 2]
            length = np.sqrt((d0 * d0 + d1 * d1) + d2 * d2)
            perim = length if k == 0 else perim + length
        out[f, _P] = perim


@numba.njit(cache=True)
def smallest_eigenvalue_sym3(a00, a01, a02, a11, a12, a22):
    """Smallest eigenvalue of a symmetric 3x3 matrix (closed-form trigonometric method).

    Parameters
    ----------
    a00, a01, a02, a11, a12, a22 : float
        Upper triangle.

    Returns
    -------
    float
    """
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)
    if p2 <= 0.0:
        return q
    p = np.sqrt(p2 / 6.0)
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    r = det / (2.0 * p * p * p)
    r = min(max(r, -1.0), 1.0)
    phi = np.arccos(r) / 3.0
    return q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)


@numba.njit(cache=True)
def _fit_orient(m):
    """Fit and orientation terms of one moment row (length >= 24)."""
    n = m[_N]
    fit = 0.0
    if n > 0.0:
        sx, sy, sz = m[_SP], m[_SP + 1], m[_SP + 2]
        lam = smallest_eigenvalue_sym3(
            m[_SPP] - sx * sx / n,
            m[_SPP + 1] - sx * sy / n,
            m[_SPP + 2] - sx * sz / n,
            m[_SPP + 3] - sy * sy / n,
            m[_SPP + 4] - sy * sz / n,
            m[_SPP + 5] - sz * sz / n,
        )
        fit = max(lam / n, 0.0)
    orient = 0.0
    area = m[_SA]
    if area > 0.0:
        nx, ny, nz = m[_SN], m[_SN + 1], m[_SN + 2]
        ln = np.sqrt(nx * nx + ny * ny + nz * nz)
        if ln > 0.0:
            nx, ny, nz = nx / ln, ny / ln, nz / ln
        else:
            nx, ny, nz = 0.0, 0.0, 0.0
        lin = m[_SWN] * nx + m[_SWN + 1] * ny + m[_SWN + 2] * nz
        quad = (
            m[_SWNN] * nx * nx
            + m[_SWNN + 3] * ny * ny
            + m[_SWNN + 5] * nz * nz
            + 2.0 * (m[_SWNN + 1] * nx * ny + m[_SWNN + 2] * nx * nz + m[_SWNN + 4] * ny * nz)
        )
        orient = max((m[_SW] - 2.0 * lin + quad) / area, 0.0)
    return fit, orient


@numba.njit(cache=True)
def _irregularity(perimeter, area):
    """γ = P² / A, 0 for a zero-area cluster."""
    if area > 0.0:
        return perimeter * perimeter / area
    return 0.0


@numba.njit(cache=True)
def _shape(p1, a1, p2, a2, shared):
    """Shape term of merging two clusters with perimeters p, areas a and shared length."""
    g_new = _irregularity(max(p1 + p2 - 2.0 * shared, 0.0), a1 + a2)
    if g_new <= 0.0:
        return 0.0
    return (g_new - max(_irregularity(p1, a1), _irregularity(p2, a2))) / g_new


@numba.njit(cache=True)
def pair_cost(mom, tmp, a, b, shared, w_fit, w_orient, w_shape):
    """Weighted cost of merging the clusters in rows ``a``, ``b`` of ``mom`` (``tmp``: scratch)."""
    for j in range(_P):
        tmp[j] = mom[a, j] + mom[b, j]
    fit, orient = _fit_orient(tmp)
    shape = _shape(mom[a, _P], mom[a, _SA], mom[b, _P], mom[b, _SA], shared)
    return w_fit * fit + w_orient * orient + w_shape * shape


def merge_cost(
    m1: np.ndarray, m2: np.ndarray, shared: float, weights: HierarchyConfig = DEFAULT_WEIGHTS
) -> tuple[float, float, float, float]:
    """Cost of merging two clusters, from their moment rows (sums of :func:`face_moments` rows).

    Parameters
    ----------
    m1, m2 : (25,) float
        Moments of the two clusters; column 24 is the cluster's perimeter (not
        a sum over faces; :func:`cluster_moments` gives a face set's row).
    shared : float
        Length of the mesh edges the two clusters share.

    Returns
    -------
    total, fit, orientation, shape : float
        ``total`` is the weighted sum the greedy contraction uses.
    """
    m1 = np.asarray(m1, dtype=np.float64)
    m2 = np.asarray(m2, dtype=np.float64)
    fit, orient = _fit_orient(m1 + m2)
    shape = _shape(m1[_P], m1[_SA], m2[_P], m2[_SA], float(shared))
    total = weights.fit * fit + weights.orientation * orient + weights.shape * shape
    return float(total), float(fit), float(orient), float(shape)


def cluster_moments(mesh: Mesh, faces: np.ndarray) -> np.ndarray:
    """(25,) moment row of a face set: sums of :func:`face_moments`, its own perimeter.

    The perimeter counts every edge of the set that is not shared by exactly
    two of its faces through a dual edge (the same rule the contraction uses).
    """
    faces = np.asarray(faces, dtype=np.int64)
    row = face_moments(mesh)[faces].sum(axis=0)
    pairs, length = dual_graph(mesh)
    inside = np.zeros(mesh.n_faces, bool)
    inside[faces] = True
    internal = inside[pairs[:, 0]] & inside[pairs[:, 1]]
    row[_P] -= 2.0 * length[internal].sum()
    return row


def dual_graph(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Dual edges with parallel edges (face pairs sharing several edges) combined.

    Returns
    -------
    pairs : (M, 2) int64
        Face pairs, smaller id first, sorted.
    length : (M,) float64
        Total length of the mesh edges each pair shares (normalised units).
    """
    pairs, edge_vertices = dual_edges(mesh.faces)
    v = mesh.vertices
    length = np.linalg.norm(v[edge_vertices[:, 0]] - v[edge_vertices[:, 1]], axis=1)
    return _combine_pairs(pairs, length, mesh.n_faces)


@numba.njit(cache=True)
def _combine_pairs(pairs, length, n_faces):  # pragma: no cover (compiled)
    """The distinct face pairs of ``pairs`` (M, 2) (smaller id first) sorted, and the sums of
    their ``length`` in ``pairs``' order (:func:`dual_graph`): bucketed by first face (a
    face is in at most three pairs), each bucket sorted by second face."""
    m = len(pairs)
    start = np.zeros(n_faces + 1, np.int64)
    for e in range(m):
        start[pairs[e, 0] + 1] += 1
    for f in range(n_faces):
        start[f + 1] += start[f]
    fill = start[:-1].copy()
    bucket = np.empty(m, np.int64)  # edge ids by first face, each face's in edge order
    for e in range(m):
        bucket[fill[pairs[e, 0]]] = e
        fill[pairs[e, 0]] += 1
    out_pairs = np.empty((m, 2), np.int64)
    out_len = np.zeros(m)
    out = 0
    for f in range(n_faces):
        lo, hi = start[f], start[f + 1]
        for i in range(lo + 1, hi):  # insertion sort by second face, stable
            e, j = bucket[i], i
            while j > lo and pairs[bucket[j - 1], 1] > pairs[e, 1]:
                bucket[j] = bucket[j - 1]
                j -= 1
            bucket[j] = e
        for i in range(lo, hi):
            e = bucket[i]
            if i == lo or pairs[e, 1] != pairs[bucket[i - 1], 1]:
                out_pairs[out, 0], out_pairs[out, 1] = f, pairs[e, 1]
                out += 1
            out_len[out - 1] += length[e]
    return out_pairs[:out].copy(), out_len[:out].copy()
