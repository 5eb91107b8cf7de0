"""Layers over sample points and the winding diagnosis of one (cluster, direction) pair.

With the exact region areas of :mod:`harness.winding`:

* The silhouette area (union of the projected faces, which includes regions
  of winding 0 covered by cancelling front and back layers, e.g. a closed
  surface) is *estimated*: each projected face is split into ``n²`` equal
  sub-triangles, one point near each centroid weighted by ``area / n² / c(p)``,
  with ``c(p)`` the number of projected faces covering ``p`` (a one-point
  quadrature of the covering indicator per sub-triangle; exact when the
  layer count is constant over every sub-triangle, as on a height field
  seen from above). The same points give an independent
  check of the winding numbers (``w(p) = front layers − back layers``) and,
  with each point's nearest layer, the visible projected area as the
  estimators define it (the nearest face is front-facing), which differs
  from the silhouette where a back face is nearest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from harness.errors import HarnessError
from harness.mesh import Mesh
from harness.winding import (
    AREA_TOL,
    cluster_boundary_loops,
    projection_basis,
    region_areas,
    winding_numbers,
)


@numba.njit(cache=True, inline="always")
def _bin_triangles(tri, sign, g, lo, cell):
    """Bin the triangles not edge-on by bounding box into a g × g grid of cells ``cell``
    (2,) from ``lo`` (2,): CSR ``(ptr (g² + 1,), items)``."""
    n_t = tri.shape[0]
    c0 = np.empty((n_t, 4), np.int64)
    count = np.zeros(g * g + 1, np.int64)
    for t in range(n_t):
        for d in range(2):
            c0[t, 2 * d] = min(g - 1, int((tri[t, :, d].min() - lo[d]) / cell[d]))
            c0[t, 2 * d + 1] = min(g - 1, int((tri[t, :, d].max() - lo[d]) / cell[d]))
        if sign[t] == 0:
            continue
        for ix in range(c0[t, 0], c0[t, 1] + 1):
            for iy in range(c0[t, 2], c0[t, 3] + 1):
                count[ix * g + iy + 1] += 1
    ptr = np.cumsum(count)
    fill = ptr[:-1].copy()
    items = np.empty(ptr[-1], np.int64)
    for t in range(n_t):
        if sign[t] == 0:
            continue
        for ix in range(c0[t, 0], c0[t, 1] + 1):
            for iy in range(c0[t, 2], c0[t, 3] + 1):
                items[fill[ix * g + iy]] = t
                fill[ix * g + iy] += 1
    return ptr, items


@numba.njit(cache=True, inline="always")
def _depth_inside(tri, depth, t, s, px, py, ef):
    """Depth of triangle ``t`` (facing sign ``s``) at (px, py) if it strictly contains the
    point, else -inf; ``ef`` (3,) is scratch."""
    for k in range(3):
        ax, ay = tri[t, k, 0], tri[t, k, 1]
        bx, by = tri[t, (k + 1) % 3, 0], tri[t, (k + 1) % 3, 1]
        ef[k] = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
        if s * ef[k] <= 0.0:
            return -np.inf
    # Edge k's function is proportional to the barycentric of corner k + 2.
    return (ef[0] * depth[t, 2] + ef[1] * depth[t, 0] + ef[2] * depth[t, 1]) / (
        ef[0] + ef[1] + ef[2]
    )


@numba.njit(cache=True)
def _layer_counts(tri, sign, depth, pts):
    """Front (sign > 0) and back (sign < 0) projected triangles strictly containing each point,
    and the one nearest the viewer (largest interpolated depth; -1 if none)."""
    n_t = tri.shape[0]
    n_p = pts.shape[0]
    front = np.zeros(n_p, np.int64)
    back = np.zeros(n_p, np.int64)
    top = np.full(n_p, -1, np.int64)
    if n_t == 0 or n_p == 0:
        return front, back, top
    lo = np.array([tri[:, :, 0].min(), tri[:, :, 1].min()])
    g = max(1, min(512, int(np.sqrt(n_t))))
    cell = np.array([max((tri[:, :, d].max() - lo[d]) / g, 1e-300) for d in range(2)])
    ptr, items = _bin_triangles(tri, sign, g, lo, cell)
    ef = np.empty(3)
    for p in range(n_p):
        px, py = pts[p, 0], pts[p, 1]
        best = -np.inf
        ix = int((px - lo[0]) / cell[0])
        iy = int((py - lo[1]) / cell[1])
        if ix < 0 or iy < 0 or ix > g or iy > g:
            continue
        ix, iy = min(ix, g - 1), min(iy, g - 1)
        for q in range(ptr[ix * g + iy], ptr[ix * g + iy + 1]):
            t = items[q]
            h = _depth_inside(tri, depth, t, sign[t], px, py, ef)
            if h == -np.inf:
                continue
            if sign[t] > 0:
                front[p] += 1
            else:
                back[p] += 1
            if h > best:
                best = h
                top[p] = t
    return front, back, top


def layer_counts(
    triangles_2d: np.ndarray, signs: np.ndarray, depths: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Front- and back-facing projected faces over each point, and which one is on top.

    Parameters
    ----------
    triangles_2d : (T, 3, 2) float
        Projected faces.
    signs : (T,) int
        +1 front-facing (counter-clockwise), −1 back-facing, 0 ignored (edge-on).
    depths : (T, 3) float
        ``x·ω`` at each corner (larger is nearer the viewer).
    points : (P, 2) float

    Returns
    -------
    front, back : (P,) int64
        Faces strictly containing each point. By Stokes, ``front − back`` is
        the winding number of the faces' projected boundary around the point.
    top : (P,) int64
        Sign of the nearest face over each point (0 where none): the point
        counts in the VPA exactly when it is +1.
    """
    tri = np.ascontiguousarray(np.asarray(triangles_2d, dtype=np.float64).reshape(-1, 3, 2))
    dep = np.ascontiguousarray(np.asarray(depths, dtype=np.float64).reshape(-1, 3))
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 2))
    sg = np.asarray(signs, dtype=np.int64)
    front, back, top = _layer_counts(tri, sg, dep, pts)
    return front, back, np.where(top >= 0, sg[np.maximum(top, 0)], 0)


def _subtriangle_barycentrics(n: int) -> np.ndarray:
    """(n², 3) barycentric points, one inside each of a triangle's n² equal sub-triangles.

    Each is the sub-triangle's centroid moved by a small fixed asymmetric offset,
    so that on a mirror-symmetric mesh seen along its mirror plane no point lies
    on another face's projected edge (where the layer counts would be ambiguous).
    """
    du, dv = 0.0231 / n, -0.0137 / n
    out = []
    for i in range(n):
        for j in range(n - i):
            out.append(((i + 1 / 3) / n + du, (j + 1 / 3) / n + dv))
            if i + j <= n - 2:
                out.append(((i + 2 / 3) / n - du, (j + 2 / 3) / n - dv))
    b = np.array(out)
    return np.column_stack([1.0 - b.sum(axis=1), b])


# ---------------------------------------------------------------------------
# The diagnosis of one (cluster, direction) pair
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class WindingDiagnosis:
    """Winding-number regions of one cluster seen along one direction (Eqs. 50, 51).

    Attributes
    ----------
    direction : (3,) float64
        Unit ω (towards the viewer; front faces have n·ω > 0).
    n_loops, n_boundary_edges : int
    winding : (K,) int64
        Non-zero winding numbers of regions with area above the sliver tolerance.
    area : (K,) float64
        Σ α_j over the regions of each of those winding numbers (exact).
    max_winding, min_winding : int
        Over all regions including the unbounded one (w = 0).
    has_w_ge_2 : bool
        Some region of positive area has w ≥ 2 (where SUPA can exceed VPA).
    area_w_ge_2 : float
        Σ α_j over regions with w ≥ 2.
    signed_area : float
        Σ w_j α_j (exact up to rounding).
    s_dot_w : float
        S·ω from the faces' area normals; Eq. 51 says it equals ``signed_area``.
    nonzero_area : float
        Σ α_j over regions with w ≠ 0 (exact): the area inside the projected boundary.
    silhouette_area : float
        Area of the union of the projected faces (estimated, see module docstring);
        NaN when not estimated.
    visible_area : float
        Area where the face nearest the viewer is front-facing (estimated likewise):
        the VPA as the estimators define it, ``∫ over the visible part of (n·ω)⁺``.
        The thesis equates the VPA with the silhouette area, which also counts
        points whose nearest face is back-facing.
    covered_w_pos_area : float
        Area (estimated) where ``w ≥ 1`` but the nearest face is back-facing. Since
        ``S·ω − VPA ≤ Σ_{w≥2} (w − 1) α_j + covered_w_pos_area``, SUPA > VPA needs
        ``has_w_ge_2`` or a positive ``covered_w_pos_area``.
    n_samples : int
        Sample points used for ``silhouette_area``.
    samples_disagree : int
        Sample points where the boundary's winding number differs from front − back
        layers (0 unless points fall on projected edges or the input is broken).
    """

    direction: np.ndarray
    n_loops: int
    n_boundary_edges: int
    winding: np.ndarray
    area: np.ndarray
    max_winding: int
    min_winding: int
    has_w_ge_2: bool
    area_w_ge_2: float
    signed_area: float
    s_dot_w: float
    nonzero_area: float
    silhouette_area: float
    visible_area: float
    covered_w_pos_area: float
    n_samples: int
    samples_disagree: int


def diagnose(
    mesh: Mesh,
    face_ids: np.ndarray,
    direction: np.ndarray,
    samples: int = 2,
    loops: list[np.ndarray] | None = None,
) -> WindingDiagnosis:
    """Winding numbers of a cluster's projected boundary along ω, and the Eq. 51 check.

    Parameters
    ----------
    mesh : Mesh
    face_ids : (n,) int
        Faces of the cluster.
    direction : (3,) float
        ω (normalised here).
    samples : int
        Each projected face is split into ``samples²`` sub-triangles whose
        centroids estimate the silhouette area; 0 skips the estimate.
    loops : list of (L,) int64, optional
        The cluster's boundary loops if already computed
        (:func:`cluster_boundary_loops`); they do not depend on ω.

    Returns
    -------
    WindingDiagnosis
    """
    if samples < 0:
        raise HarnessError(f"samples must be >= 0, got {samples}")
    ids = np.unique(np.asarray(face_ids, dtype=np.int64))
    if loops is None:
        loops = cluster_boundary_loops(mesh, ids)
    basis = projection_basis(direction)
    w = np.cross(basis[0], basis[1])
    corners = mesh.faces[ids]
    used = np.unique(corners)  # project only the cluster's vertices
    v2 = mesh.vertices[used] @ basis.T
    loops_2d = [v2[np.searchsorted(used, lp)] for lp in loops]
    values, areas = region_areas(loops_2d)
    a_tot = float(mesh.areas[ids].sum())
    real = areas > AREA_TOL * max(a_tot, 1e-300)
    values, areas = values[real], areas[real]
    s_dot_w = float(mesh.area_normals[ids].sum(axis=0) @ w)
    signed = float((values * areas).sum())
    ge2 = values >= 2

    silhouette = visible = hidden = float("nan")
    n_pts = disagree = 0
    if samples > 0 and len(ids):
        tri = v2[np.searchsorted(used, corners)]
        depth = mesh.vertices[corners] @ w
        proj = mesh.area_normals[ids] @ w  # signed projected areas
        sign = np.sign(np.where(np.abs(proj) > 1e-15 * mesh.areas[ids], proj, 0.0)).astype(np.int64)
        live = np.flatnonzero(sign != 0)
        bary = _subtriangle_barycentrics(samples)
        pts = np.einsum("sk,tkd->tsd", bary, tri[live]).reshape(-1, 2)
        front, back, top = layer_counts(tri, sign, depth, pts)
        wind = winding_numbers(loops_2d, pts)
        disagree = int((wind != front - back).sum())
        cover = np.maximum(front + back, 1)
        weight = np.repeat(np.abs(proj[live]) / len(bary), len(bary)) / cover
        silhouette = float(weight.sum())
        visible = float(weight[top > 0].sum())
        hidden = float(weight[(top < 0) & (wind >= 1)].sum())
        n_pts = len(pts)
    return WindingDiagnosis(
        direction=w,
        n_loops=len(loops),
        n_boundary_edges=int(sum(len(lp) for lp in loops)),
        winding=values,
        area=areas,
        max_winding=int(max(0, values.max(initial=0))),
        min_winding=int(min(0, values.min(initial=0))),
        has_w_ge_2=bool(ge2.any()),
        area_w_ge_2=float(areas[ge2].sum()),
        signed_area=signed,
        s_dot_w=s_dot_w,
        nonzero_area=float(areas.sum()),
        silhouette_area=silhouette,
        visible_area=visible,
        covered_w_pos_area=hidden,
        n_samples=n_pts,
        samples_disagree=disagree,
    )
