"""Winding numbers of a cluster's projected boundary (docs/math.md §6, Eqs. 50, 51).

Project a cluster along ``ω`` onto the plane ⊥ ``ω`` with an orthonormal basis
``(u, v)``, ``u × v = ω``: a face whose normal points along ``+ω`` (front-facing,
it counts in the VPA) projects counter-clockwise, with signed area ``a_i·ω``.
The projected boundary cuts the plane into regions of constant winding number
``w``; Stokes gives ``S·ω = Σ_j w_j α_j`` (Eq. 51), and SUPA > VPA is only
possible where some region has ``w ≥ 2``.

What is exact and what is approximated
--------------------------------------
* The boundary is the *algebraic* boundary of the faces as a 2-chain: each
  directed edge counted (faces using it ``a→b``) − (faces using it ``b→a``)
  times. On a consistently oriented manifold cluster that is exactly the set
  of edges used by one face of the cluster, oriented with the faces (the
  surface on the left, so outer loops run counter-clockwise seen from the
  front and hole loops clockwise); on inconsistent or non-manifold input it
  is still the chain whose winding numbers satisfy Eq. 51.
* Winding numbers of points (:func:`winding_numbers`) are exact signed
  crossing counts (floating-point orientation tests; a point exactly on a
  projected edge gets one of the two adjacent values).
* The areas ``α_k`` of the regions of each winding number ``k`` come from an
  exact trapezoidal decomposition of the projected boundary's arrangement
  (vertical slabs between all vertex and crossing abscissae); only rounding
  is approximated, so ``Σ k α_k`` equals ``S·ω`` to ~1e-12 of the cluster area.
  This costs O(E²) for E boundary edges.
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

Refinement of the thesis's rule. Per point, SUPA counts ``w`` and VPA counts
1 if the nearest layer is front-facing, else 0. Where ``w ≤ 0`` SUPA counts
no more than VPA; where ``w = 1`` they agree unless a back face is nearest.
So ``S·ω − VPA ≤ Σ_{w≥2} (w − 1) α_j + area{w ≥ 1, nearest face back-facing}``:
besides regions of ``w ≥ 2`` (the thesis's condition), a front-facing sheet
covered by a back-facing one can also make SUPA exceed VPA. (Exactly,
``S·ω − VPA = Σ_{w≥2} (w − 1) α_j + covered − ∫_{w≤0} (−w + [front nearest])``.)

Many pairs at once. :func:`diagnose_exceptions` runs the same computation
compiled and threaded over (cluster, direction) pairs, without chaining the
boundary into loops (the region areas need only its directed edges; the
winding of a sample point is taken as front − back layers, Stokes), and adds
the VPA of the cluster alone from the same sample points: a front face counts
``a_f·ω / n²`` for each of its points on which it is the nearest layer (the
stratified estimator with deterministic points; no ray offsets).
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np
import pandas as pd

from harness.errors import HarnessError
from harness.mesh import Mesh
from harness.tree import ClusterTree

log = logging.getLogger(__name__)

#: Regions whose area is below this fraction of the cluster's area are rounding slivers.
AREA_TOL = 1e-12


# ---------------------------------------------------------------------------
# Boundary loops
# ---------------------------------------------------------------------------


def _boundary_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directed edges of the algebraic boundary, with multiplicity, sorted by (src, dst).

    Returns
    -------
    src, dst : (B,) int64
    face_row : (B,) int64
        A row of ``faces`` that uses the directed edge ``src → dst``.
    """
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        e = np.zeros(0, np.int64)
        return e, e, e
    a = f.ravel()
    b = f[:, [1, 2, 0]].ravel()
    rows = np.repeat(np.arange(len(f)), 3)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    sign = np.where(a < b, 1, -1)
    n = int(f.max()) + 1
    key = lo * n + hi
    uniq, inv = np.unique(key, return_inverse=True)
    net = np.bincount(inv, weights=sign, minlength=len(uniq)).astype(np.int64)
    keep = np.flatnonzero(net != 0)
    mult = np.abs(net[keep])
    elo, ehi = uniq[keep] // n, uniq[keep] % n
    src = np.where(net[keep] > 0, elo, ehi)
    dst = np.where(net[keep] > 0, ehi, elo)
    # A face using each directed boundary edge (the first such row).
    dkey = a * n + b
    order = np.argsort(dkey, kind="stable")
    pos = np.searchsorted(dkey[order], src * n + dst)
    face_row = rows[order[pos]]
    srt = np.lexsort((dst, src))
    src, dst, face_row, mult = src[srt], dst[srt], face_row[srt], mult[srt]
    src, dst, face_row = (np.repeat(x, mult) for x in (src, dst, face_row))
    return src, dst, face_row


def cluster_boundary_loops(mesh: Mesh, face_ids: np.ndarray) -> list[np.ndarray]:
    """The boundary of the surface formed by some faces, chained into closed loops.

    Parameters
    ----------
    mesh : Mesh
    face_ids : (n,) int
        Faces of the cluster (duplicates are ignored).

    Returns
    -------
    list of (L,) int64
        Vertex ids of each closed loop (the last vertex joins the first), in the
        faces' orientation: the surface lies to the left, so an outer boundary
        runs counter-clockwise seen from the front and a hole clockwise. Loops
        are ordered by their smallest directed edge; each starts at it.

    Notes
    -----
    The edges are those of the algebraic boundary (see the module docstring).
    Where several boundary edges leave one vertex (a corner where the surface
    pinches, e.g. two triangles touching at a vertex), the loop continues with
    the edge reached by turning through the faces around that vertex starting
    from the face of the incoming edge, so each sheet's boundary closes on
    itself; if that walk fails (non-manifold fan), the unused outgoing edge
    with the smallest destination id is taken. The result is deterministic.
    """
    ids = np.unique(np.asarray(face_ids, dtype=np.int64))
    if len(ids) and (ids[0] < 0 or ids[-1] >= mesh.n_faces):
        raise HarnessError(f"{mesh.name}: face ids outside 0..{mesh.n_faces - 1}")
    faces = mesh.faces[ids]
    src, dst, face_row = _boundary_edges(faces)
    if len(src) == 0:
        return []
    n_v = int(faces.max()) + 1
    # Directed half-edges of the cluster, for walking around a vertex's fan.
    he_key = (faces.ravel() * n_v + faces[:, [1, 2, 0]].ravel()).astype(np.int64)
    he_order = np.argsort(he_key, kind="stable")
    he_sorted = he_key[he_order]

    # Outgoing boundary edges per vertex (edges are sorted by src, then dst).
    first = np.searchsorted(src, np.arange(n_v))
    last = np.searchsorted(src, np.arange(n_v), side="right")
    used = np.zeros(len(src), dtype=bool)
    next_free = first.copy()  # lowest possibly-unused edge index per vertex

    def unused_out(v: int) -> list[int]:
        return [k for k in range(next_free[v], last[v]) if not used[k]]

    def faces_with(x: int, y: int) -> np.ndarray:
        k = x * n_v + y
        lo = np.searchsorted(he_sorted, k)
        hi = np.searchsorted(he_sorted, k, side="right")
        return he_order[lo:hi] // 3

    def fan_choice(edge: int, cands: list[int]) -> int:
        b = int(dst[edge])
        row = int(face_row[edge])
        by_dst = {int(dst[k]): k for k in reversed(cands)}
        seen: set[int] = set()
        while row not in seen:
            seen.add(row)
            tri = faces[row]
            c = int(tri[(int(np.flatnonzero(tri == b)[0]) + 1) % 3])
            if c in by_dst:
                return by_dst[c]
            across = faces_with(c, b)
            if len(across) != 1:
                break
            row = int(across[0])
        return cands[0]

    loops = []
    start_edge = 0
    while True:
        while start_edge < len(src) and used[start_edge]:
            start_edge += 1
        if start_edge == len(src):
            break
        e = start_edge
        v0 = int(src[e])
        loop = [v0]
        while True:
            used[e] = True
            b = int(dst[e])
            while next_free[b] < last[b] and used[next_free[b]]:
                next_free[b] += 1
            cands = unused_out(b)
            if b == v0:
                cands = sorted([*cands, start_edge])
            if not cands:
                break  # in-degree = out-degree on a boundary chain: cannot happen
            e = cands[0] if len(cands) == 1 else fan_choice(e, cands)
            if e == start_edge:
                break
            loop.append(b)
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


# ---------------------------------------------------------------------------
# Winding numbers of points
# ---------------------------------------------------------------------------


def _loop_edges(loops_2d: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points (E, 2) of every edge of closed 2D loops."""
    loops = [np.asarray(lp, dtype=np.float64).reshape(-1, 2) for lp in loops_2d]
    loops = [lp for lp in loops if len(lp)]
    if not loops:
        z = np.zeros((0, 2))
        return z, z
    p0 = np.concatenate(loops)
    p1 = np.concatenate([np.roll(lp, -1, axis=0) for lp in loops])
    return np.ascontiguousarray(p0), np.ascontiguousarray(p1)


@numba.njit(cache=True)
def _crossings(p0, p1, pts):
    """Signed crossing count of edges p0→p1 around each point (half-open in y)."""
    n = pts.shape[0]
    w = np.zeros(n, np.int64)
    order = np.argsort(pts[:, 1])
    ys = pts[order, 1]
    for e in range(p0.shape[0]):
        ax, ay, bx, by = p0[e, 0], p0[e, 1], p1[e, 0], p1[e, 1]
        if ay == by:
            continue
        up = ay < by
        ylo, yhi = (ay, by) if up else (by, ay)
        i = np.searchsorted(ys, ylo)  # ylo <= y < yhi
        j = np.searchsorted(ys, yhi)
        for k in range(i, j):
            q = order[k]
            cross = (bx - ax) * (pts[q, 1] - ay) - (by - ay) * (pts[q, 0] - ax)
            if up and cross > 0:
                w[q] += 1
            elif not up and cross < 0:
                w[q] -= 1
    return w


def winding_numbers(loops_2d: list[np.ndarray], points: np.ndarray) -> np.ndarray:
    """Winding numbers of closed 2D loops around points (Eq. 50), as signed crossing counts.

    Parameters
    ----------
    loops_2d : list of (L, 2) float
        Closed polylines (the last point joins the first).
    points : (P, 2) float

    Returns
    -------
    (P,) int64
        Σ over loops of the number of counter-clockwise turns around each
        point. A point exactly on an edge gets the value of one adjacent region.
    """
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 2))
    p0, p1 = _loop_edges(loops_2d)
    if len(p0) == 0 or len(pts) == 0:
        return np.zeros(len(pts), np.int64)
    return _crossings(p0, p1, pts)


# ---------------------------------------------------------------------------
# Exact region areas of the projected boundary's arrangement
# ---------------------------------------------------------------------------


@numba.njit(cache=True)
def _slab_areas(p0, p1):
    """Area of the plane at each winding number, by vertical slabs (index w + E)."""
    n_e = p0.shape[0]
    x0, y0, x1, y1 = p0[:, 0], p0[:, 1], p1[:, 0], p1[:, 1]
    xmin = np.minimum(x0, x1)
    xmax = np.maximum(x0, x1)
    ymin = np.minimum(y0, y1)
    ymax = np.maximum(y0, y1)
    # Abscissae of proper crossings between edges.
    xs = [0.0]
    xs.pop()
    for i in range(n_e):
        dxi, dyi = x1[i] - x0[i], y1[i] - y0[i]
        for j in range(i + 1, n_e):
            if xmax[j] <= xmin[i] or xmin[j] >= xmax[i]:
                continue
            if ymax[j] <= ymin[i] or ymin[j] >= ymax[i]:
                continue
            dxj, dyj = x1[j] - x0[j], y1[j] - y0[j]
            den = dxi * dyj - dyi * dxj
            if den == 0.0:
                continue
            qx, qy = x0[j] - x0[i], y0[j] - y0[i]
            t = (qx * dyj - qy * dxj) / den
            s = (qx * dyi - qy * dxi) / den
            if 0.0 < t < 1.0 and 0.0 < s < 1.0:
                xs.append(x0[i] + t * dxi)
    events = np.unique(np.concatenate((x0, x1, np.array(xs))))
    areas = np.zeros(2 * n_e + 1)
    ys = np.empty(n_e)
    sg = np.empty(n_e, np.int64)
    for k in range(len(events) - 1):
        xl, xr = events[k], events[k + 1]
        width = xr - xl
        if width <= 0.0:
            continue
        xm = 0.5 * (xl + xr)
        m = 0
        for e in range(n_e):
            if xmin[e] < xm < xmax[e]:
                t = (xm - x0[e]) / (x1[e] - x0[e])
                ys[m] = y0[e] + t * (y1[e] - y0[e])
                sg[m] = 1 if x1[e] > x0[e] else -1
                m += 1
        if m == 0:
            continue
        order = np.argsort(ys[:m])
        w = 0
        for q in range(m - 1):
            w += sg[order[q]]
            areas[w + n_e] += width * (ys[order[q + 1]] - ys[order[q]])
    return areas


def region_areas(loops_2d: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Total area of the regions of each non-zero winding number of closed 2D loops.

    Parameters
    ----------
    loops_2d : list of (L, 2) float

    Returns
    -------
    winding : (K,) int64
        Winding numbers present (non-zero, ascending; the unbounded region is 0).
    area : (K,) float64
        Σ α_j over the regions of that winding number (exact up to rounding;
        values may include rounding slivers, see :data:`AREA_TOL`).
    """
    p0, p1 = _loop_edges(loops_2d)
    if len(p0) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    areas = _slab_areas(p0, p1)
    w = np.arange(-len(p0), len(p0) + 1)
    keep = (areas != 0.0) & (w != 0)
    return w[keep].astype(np.int64), areas[keep]


# ---------------------------------------------------------------------------
# Layer counts of projected faces (for the silhouette and the Stokes check)
# ---------------------------------------------------------------------------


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
    lo_x, lo_y = tri[:, :, 0].min(), tri[:, :, 1].min()
    hi_x, hi_y = tri[:, :, 0].max(), tri[:, :, 1].max()
    g = max(1, min(512, int(np.sqrt(n_t))))
    cw = max((hi_x - lo_x) / g, 1e-300)
    ch = max((hi_y - lo_y) / g, 1e-300)
    # Bin triangles by bounding box into a g x g grid (CSR).
    c0 = np.empty((n_t, 4), np.int64)
    count = np.zeros(g * g + 1, np.int64)
    for t in range(n_t):
        ix0 = min(g - 1, int((tri[t, :, 0].min() - lo_x) / cw))
        ix1 = min(g - 1, int((tri[t, :, 0].max() - lo_x) / cw))
        iy0 = min(g - 1, int((tri[t, :, 1].min() - lo_y) / ch))
        iy1 = min(g - 1, int((tri[t, :, 1].max() - lo_y) / ch))
        c0[t, 0], c0[t, 1], c0[t, 2], c0[t, 3] = ix0, ix1, iy0, iy1
        if sign[t] == 0:
            continue
        for ix in range(ix0, ix1 + 1):
            for iy in range(iy0, iy1 + 1):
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
    ef = np.empty(3)
    for p in range(n_p):
        px, py = pts[p, 0], pts[p, 1]
        best = -np.inf
        ix = int((px - lo_x) / cw)
        iy = int((py - lo_y) / ch)
        if ix < 0 or iy < 0 or ix > g or iy > g:
            continue
        ix, iy = min(ix, g - 1), min(iy, g - 1)
        cell = ix * g + iy
        for q in range(ptr[cell], ptr[cell + 1]):
            t = items[q]
            s = sign[t]
            inside = True
            for k in range(3):
                ax, ay = tri[t, k, 0], tri[t, k, 1]
                bx, by = tri[t, (k + 1) % 3, 0], tri[t, (k + 1) % 3, 1]
                ef[k] = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
                if s * ef[k] <= 0.0:
                    inside = False
                    break
            if inside:
                if s > 0:
                    front[p] += 1
                else:
                    back[p] += 1
                # Edge k's function is proportional to the barycentric of corner k + 2.
                h = (ef[0] * depth[t, 2] + ef[1] * depth[t, 0] + ef[2] * depth[t, 1]) / (
                    ef[0] + ef[1] + ef[2]
                )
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


def projection_basis(direction: np.ndarray) -> np.ndarray:
    """Orthonormal ``(u, v)`` with ``u × v = ω``, as the rows of a (2, 3) float64 array.

    Raises
    ------
    HarnessError
        ``direction`` is not a non-zero, finite 3-vector.
    """
    w = np.asarray(direction, dtype=np.float64).reshape(-1)
    norm = float(np.linalg.norm(w)) if w.shape == (3,) else 0.0
    if not np.isfinite(norm) or norm == 0.0:
        raise HarnessError(f"direction must be a non-zero finite 3-vector, got {direction!r}")
    w = w / norm
    helper = np.eye(3)[int(np.argmin(np.abs(w)))]
    u = np.cross(helper, w)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    return np.stack([u, v])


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


#: Per-pair float results of :func:`_diagnose_batch`, in column order.
BATCH_FLOATS = (
    "s_dot_w",
    "signed_area",
    "nonzero_area",
    "area_w_ge_2",
    "excess_w_ge_2",
    "silhouette_area",
    "visible_area",
    "covered_w_pos_area",
    "vpa_layers",
)
#: Per-pair integer results of :func:`_diagnose_batch`, in column order.
BATCH_INTS = ("max_winding", "min_winding", "n_boundary_edges", "n_samples")


@numba.njit(cache=True)
def _boundary_segments(fv, n_v):
    """Directed edges (src, dst) of the algebraic boundary of faces ``fv`` (n, 3), with
    multiplicity, ordered by their undirected key (see :func:`_boundary_edges`)."""
    m = 3 * fv.shape[0]
    key = np.empty(m, np.int64)
    sgn = np.empty(m, np.int64)
    for i in range(fv.shape[0]):
        for k in range(3):
            a, b = fv[i, k], fv[i, (k + 1) % 3]
            lo, hi = min(a, b), max(a, b)
            key[3 * i + k] = lo * n_v + hi
            sgn[3 * i + k] = 1 if a < b else -1
    order = np.argsort(key, kind="mergesort")
    src = np.empty(m, np.int64)
    dst = np.empty(m, np.int64)
    n_out = 0
    j = 0
    while j < m:
        kk = key[order[j]]
        net = 0
        while j < m and key[order[j]] == kk:
            net += sgn[order[j]]
            j += 1
        lo, hi = kk // n_v, kk % n_v
        for _ in range(abs(net)):
            src[n_out], dst[n_out] = (lo, hi) if net > 0 else (hi, lo)
            n_out += 1
    return src[:n_out], dst[:n_out]


@numba.njit(cache=True)
def _diagnose_one(vertices, faces, area_normals, areas, ids, frame, bary, out_f, out_i):
    """One pair of :func:`_diagnose_batch`: fill ``out_f`` (BATCH_FLOATS) and ``out_i``."""
    u, v, w = frame[0], frame[1], frame[2]
    n = ids.shape[0]
    fv = np.empty((n, 3), np.int64)
    a_tot = 0.0
    s_dot_w = 0.0
    proj = np.empty(n)
    for i in range(n):
        f = ids[i]
        fv[i] = faces[f]
        a_tot += areas[f]
        proj[i] = area_normals[f, 0] * w[0] + area_normals[f, 1] * w[1] + area_normals[f, 2] * w[2]
        s_dot_w += proj[i]
    out_f[0] = s_dot_w
    # Exact region areas of the projected algebraic boundary.
    src, dst = _boundary_segments(fv, vertices.shape[0])
    n_e = src.shape[0]
    p0 = np.empty((n_e, 2))
    p1 = np.empty((n_e, 2))
    for e in range(n_e):
        for d, ax in ((0, u), (1, v)):
            p0[e, d] = vertices[src[e], 0] * ax[0] + vertices[src[e], 1] * ax[1]
            p0[e, d] += vertices[src[e], 2] * ax[2]
            p1[e, d] = vertices[dst[e], 0] * ax[0] + vertices[dst[e], 1] * ax[1]
            p1[e, d] += vertices[dst[e], 2] * ax[2]
    signed = nonzero = ge2 = over = 0.0
    w_max = w_min = 0
    if n_e:
        reg = _slab_areas(p0, p1)
        tol = AREA_TOL * max(a_tot, 1e-300)
        for k in range(reg.shape[0]):
            wk = k - n_e
            if wk == 0 or not reg[k] > tol:
                continue
            signed += wk * reg[k]
            nonzero += reg[k]
            w_max, w_min = max(w_max, wk), min(w_min, wk)
            if wk >= 2:
                ge2 += reg[k]
                over += (wk - 1) * reg[k]
    out_f[1], out_f[2], out_f[3], out_f[4] = signed, nonzero, ge2, over
    out_i[0], out_i[1], out_i[2] = w_max, w_min, n_e
    k_s = bary.shape[0]
    if k_s == 0 or n == 0:
        return
    # Layers over sample points (k_s per face, on every face that is not edge-on).
    tri = np.empty((n, 3, 2))
    depth = np.empty((n, 3))
    sign = np.zeros(n, np.int64)
    n_live = 0
    for i in range(n):
        for c in range(3):
            x = vertices[fv[i, c]]
            tri[i, c, 0] = x[0] * u[0] + x[1] * u[1] + x[2] * u[2]
            tri[i, c, 1] = x[0] * v[0] + x[1] * v[1] + x[2] * v[2]
            depth[i, c] = x[0] * w[0] + x[1] * w[1] + x[2] * w[2]
        if abs(proj[i]) > 1e-15 * areas[ids[i]]:
            sign[i] = 1 if proj[i] > 0 else -1
            n_live += 1
    pts = np.empty((n_live * k_s, 2))
    owner = np.empty(n_live * k_s, np.int64)
    q = 0
    for i in range(n):
        if sign[i] == 0:
            continue
        for s in range(k_s):
            for d in range(2):
                pts[q, d] = bary[s, 0] * tri[i, 0, d] + bary[s, 1] * tri[i, 1, d]
                pts[q, d] += bary[s, 2] * tri[i, 2, d]
            owner[q] = i
            q += 1
    front, back, top = _layer_counts(tri, sign, depth, pts)
    sil = vis = cov = vpa = 0.0
    for q in range(pts.shape[0]):
        i = owner[q]
        wt = abs(proj[i]) / k_s / max(front[q] + back[q], 1)
        ts = sign[top[q]] if top[q] >= 0 else 0
        sil += wt
        if ts > 0:
            vis += wt
        elif ts < 0 and front[q] - back[q] >= 1:
            cov += wt
        if sign[i] > 0 and top[q] == i:
            vpa += proj[i] / k_s
    out_f[5], out_f[6], out_f[7], out_f[8] = sil, vis, cov, vpa
    out_i[3] = pts.shape[0]


@numba.njit(cache=True, nogil=True)
def _diagnose_rows(
    vertices, faces, area_normals, areas, order, start, end, nodes, frames, bary, rows, out_f, out_i
):
    """Pairs ``rows`` of :func:`diagnose_exceptions` into their rows of ``out_f``, ``out_i``.

    Releases the GIL, so threads can share the pairs; each pair is computed by the
    same sequential code whichever thread runs it. ``frames`` (P, 3, 3): rows u, v, ω.
    """
    for p in rows:
        c = nodes[p]
        ids = order[start[c] : end[c]]
        _diagnose_one(vertices, faces, area_normals, areas, ids, frames[p], bary,
                      out_f[p], out_i[p])  # fmt: skip


def diagnose_exceptions(
    mesh: Mesh,
    tree: ClusterTree,
    exceptions: pd.DataFrame,
    dirs: np.ndarray,
    samples: int = 2,
    direction_column: str = "direction",
) -> pd.DataFrame:
    """Winding diagnosis of many (cluster, direction) pairs, compiled and threaded.

    The same quantities as :func:`diagnose` without chaining the boundary into
    loops (the region areas need only its directed edges), plus the VPA of
    the cluster alone estimated from the same sample points.

    Parameters
    ----------
    mesh : Mesh
    tree : ClusterTree
    exceptions : DataFrame
        Columns ``cluster`` (node id) and ``direction`` (row of ``dirs``); other
        columns (e.g. ``dx``) are kept.
    dirs : (D, 3) float
    samples : int
        Each projected face is split into ``samples²`` sub-triangles, one point
        in each (as in :func:`diagnose`); 0 skips the sampled columns (NaN).
    direction_column : str
        Name of the direction-index column (e.g. ``dx_argmax`` for the
        per-cluster table of :func:`harness.pipeline.run_exceptions`).

    Returns
    -------
    DataFrame
        ``exceptions`` with columns added: ``max_winding``, ``min_winding``,
        ``has_w_ge_2``, ``area_w_ge_2``, ``excess_w_ge_2`` (Σ_{w≥2} (w − 1) α_j,
        exact), ``signed_area``, ``s_dot_w``, ``nonzero_area``,
        ``silhouette_area``, ``visible_area``, ``covered_w_pos_area`` (as in
        :class:`WindingDiagnosis`), ``vpa_layers`` (the stratified VPA of the
        cluster alone: Σ over front faces of a_f·ω × the fraction of the face's
        sample points on which it is the nearest layer; converges to the VPA
        as ``samples`` grows), ``n_boundary_edges``, ``n_samples``. Areas are
        in normalised mesh units (divide by the cluster's area to compare with Δx).
    """
    missing = [c for c in ("cluster", direction_column) if c not in exceptions.columns]
    if missing:
        raise HarnessError(
            f"exceptions: missing column(s) {', '.join(missing)} "
            f"(have {', '.join(map(str, exceptions.columns))})"
        )
    if samples < 0:
        raise HarnessError(f"samples must be >= 0, got {samples}")
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    cl = exceptions["cluster"].to_numpy(np.int64)
    di = exceptions[direction_column].to_numpy(np.int64)
    if len(cl) and (cl.min() < 0 or cl.max() >= tree.n_nodes):
        raise HarnessError(f"exceptions: cluster ids outside 0..{tree.n_nodes - 1}")
    if len(di) and (di.min() < 0 or di.max() >= len(d)):
        raise HarnessError(f"exceptions: direction indices outside 0..{len(d) - 1}")
    frames = np.zeros((len(d), 3, 3))
    for k in np.unique(di):
        uv = projection_basis(d[k])
        frames[k] = [uv[0], uv[1], np.cross(uv[0], uv[1])]
    bary = _subtriangle_barycentrics(samples) if samples else np.zeros((0, 3))
    out_f = np.full((len(cl), len(BATCH_FLOATS)), np.nan)
    out_i = np.zeros((len(cl), len(BATCH_INTS)), np.int64)
    # biggest clusters first, dealt round-robin to the threads to balance them
    by_size = np.argsort(-(tree.end[cl] - tree.start[cl]), kind="stable")
    n_t = max(1, min(numba.get_num_threads(), len(cl)))
    args = (mesh.vertices, mesh.faces, mesh.area_normals, mesh.areas, tree.order, tree.start,
            tree.end, cl, np.ascontiguousarray(frames[di]), np.ascontiguousarray(bary))  # fmt: skip
    with ThreadPoolExecutor(n_t) as pool:
        jobs = [
            pool.submit(_diagnose_rows, *args, np.ascontiguousarray(by_size[t::n_t]), out_f, out_i)
            for t in range(n_t)
        ]
        for job in jobs:
            job.result()
    out = exceptions.copy()
    for j, name in enumerate(BATCH_INTS):
        out[name] = out_i[:, j]
    for j, name in enumerate(BATCH_FLOATS):
        out[name] = out_f[:, j]
    out["has_w_ge_2"] = out["max_winding"] >= 2
    if not samples:
        out["n_samples"] = 0
    log.info("diagnosed %d exceptions, %d with w >= 2", len(out), int(out["has_w_ge_2"].sum()))
    return out
