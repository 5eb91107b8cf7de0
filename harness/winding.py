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

Refinement of the thesis's rule. Per point, SUPA counts ``w`` and VPA counts
1 if the nearest layer is front-facing, else 0. Where ``w ≤ 0`` SUPA counts
no more than VPA; where ``w = 1`` they agree unless a back face is nearest.
So ``S·ω − VPA ≤ Σ_{w≥2} (w − 1) α_j + area{w ≥ 1, nearest face back-facing}``:
besides regions of ``w ≥ 2`` (the thesis's condition), a front-facing sheet
covered by a back-facing one can also make SUPA exceed VPA. (Exactly,
``S·ω − VPA = Σ_{w≥2} (w − 1) α_j + covered − ∫_{w≤0} (−w + [front nearest])``.)

The per-point layers and the one-pair diagnosis are in :mod:`harness.winding_layers`,
the compiled diagnosis of many pairs in :mod:`harness.winding_batch`.
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor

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
    walk = _LoopWalk(faces, src, dst, face_row)
    loops = []
    start_edge = 0
    while True:
        while start_edge < len(src) and walk.used[start_edge]:
            start_edge += 1
        if start_edge == len(src):
            break
        loops.append(walk.loop(start_edge))
    return loops


class _LoopWalk:
    """The boundary edges (sorted by src, then dst) of :func:`cluster_boundary_loops` and
    which are used, walked into loops one start edge at a time."""

    def __init__(self, faces, src, dst, face_row) -> None:
        self.faces, self.src, self.dst, self.face_row = faces, src, dst, face_row
        self.n_v = n_v = int(faces.max()) + 1
        # Directed half-edges of the cluster, for walking around a vertex's fan.
        he_key = (faces.ravel() * n_v + faces[:, [1, 2, 0]].ravel()).astype(np.int64)
        self.he_order = np.argsort(he_key, kind="stable")
        self.he_sorted = he_key[self.he_order]
        # Outgoing boundary edges per vertex.
        self.last = np.searchsorted(src, np.arange(n_v), side="right")
        self.used = np.zeros(len(src), dtype=bool)
        self.next_free = np.searchsorted(src, np.arange(n_v))  # lowest possibly-unused edge

    def unused_out(self, v: int) -> list[int]:
        """Unused boundary edges leaving vertex ``v``."""
        while self.next_free[v] < self.last[v] and self.used[self.next_free[v]]:
            self.next_free[v] += 1
        return [k for k in range(self.next_free[v], self.last[v]) if not self.used[k]]

    def faces_with(self, x: int, y: int) -> np.ndarray:
        """Rows of the faces with the directed half-edge x → y."""
        k = x * self.n_v + y
        lo = np.searchsorted(self.he_sorted, k)
        hi = np.searchsorted(self.he_sorted, k, side="right")
        return self.he_order[lo:hi] // 3

    def fan_choice(self, edge: int, cands: list[int]) -> int:
        """The candidate reached by turning through the faces around ``dst[edge]`` from the
        face of ``edge``; the first candidate if that walk fails."""
        b = int(self.dst[edge])
        row = int(self.face_row[edge])
        by_dst = {int(self.dst[k]): k for k in reversed(cands)}
        seen: set[int] = set()
        while row not in seen:
            seen.add(row)
            tri = self.faces[row]
            c = int(tri[(int(np.flatnonzero(tri == b)[0]) + 1) % 3])
            if c in by_dst:
                return by_dst[c]
            across = self.faces_with(c, b)
            if len(across) != 1:
                break
            row = int(across[0])
        return cands[0]

    def loop(self, start_edge: int) -> np.ndarray:
        """The loop from the unused edge ``start_edge`` back to it, marking its edges used."""
        e = start_edge
        v0 = int(self.src[e])
        loop = [v0]
        while True:
            self.used[e] = True
            b = int(self.dst[e])
            cands = self.unused_out(b)
            if b == v0:
                cands = sorted([*cands, start_edge])
            if not cands:
                break  # in-degree = out-degree on a boundary chain: cannot happen
            e = cands[0] if len(cands) == 1 else self.fan_choice(e, cands)
            if e == start_edge:
                break
            loop.append(b)
        return np.asarray(loop, dtype=np.int64)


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


@numba.njit(cache=True, inline="always")
def _crossing_abscissae(x0, y0, x1, y1, box):
    """Abscissae of the proper crossings between edges (x0, y0)→(x1, y1); ``box`` (4, E):
    xmin, xmax, ymin, ymax of each edge."""
    xmin, xmax, ymin, ymax = box[0], box[1], box[2], box[3]
    xs = [0.0]
    xs.pop()
    for i in range(x0.shape[0]):
        dxi, dyi = x1[i] - x0[i], y1[i] - y0[i]
        for j in range(i + 1, x0.shape[0]):
            if xmax[j] <= xmin[i] or xmin[j] >= xmax[i] or ymax[j] <= ymin[i] or ymin[j] >= ymax[i]:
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
    return np.array(xs)


@numba.njit(cache=True, inline="always")
def _add_slab(x0, y0, x1, y1, xl, xr, areas, ys, sg):
    """Add the slab xl < x < xr, cut by the edges that span it, to ``areas`` (index w + E);
    ``ys``, ``sg`` (E,) are scratch."""
    n_e = x0.shape[0]
    xm = 0.5 * (xl + xr)
    m = 0
    for e in range(n_e):
        if min(x0[e], x1[e]) < xm < max(x0[e], x1[e]):
            t = (xm - x0[e]) / (x1[e] - x0[e])
            ys[m] = y0[e] + t * (y1[e] - y0[e])
            sg[m] = 1 if x1[e] > x0[e] else -1
            m += 1
    order = np.argsort(ys[:m])
    w = 0
    for q in range(m - 1):
        w += sg[order[q]]
        areas[w + n_e] += (xr - xl) * (ys[order[q + 1]] - ys[order[q]])


@numba.njit(cache=True)
def _slab_areas(p0, p1):
    """Area of the plane at each winding number, by vertical slabs (index w + E)."""
    n_e = p0.shape[0]
    x0, y0, x1, y1 = p0[:, 0], p0[:, 1], p1[:, 0], p1[:, 1]
    box = np.empty((4, n_e))
    box[0], box[1] = np.minimum(x0, x1), np.maximum(x0, x1)
    box[2], box[3] = np.minimum(y0, y1), np.maximum(y0, y1)
    xs = _crossing_abscissae(x0, y0, x1, y1, box)
    events = np.unique(np.concatenate((x0, x1, xs)))
    areas = np.zeros(2 * n_e + 1)
    ys = np.empty(n_e)
    sg = np.empty(n_e, np.int64)
    for k in range(len(events) - 1):
        if events[k + 1] > events[k]:
            _add_slab(x0, y0, x1, y1, events[k], events[k + 1], areas, ys, sg)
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


@numba.njit(cache=True, nogil=True)
def projected_segments(vertices, src, dst, frame):
    """Start and end points (E, 2) of the edges ``src → dst`` projected on the rows ``u, v``
    of ``frame`` (3, 3)."""
    n_e = src.shape[0]
    p0 = np.empty((n_e, 2))
    p1 = np.empty((n_e, 2))
    for e in range(n_e):
        a, b = vertices[src[e]], vertices[dst[e]]
        for d in range(2):
            p0[e, d] = a[0] * frame[d, 0] + a[1] * frame[d, 1] + a[2] * frame[d, 2]
            p1[e, d] = b[0] * frame[d, 0] + b[1] * frame[d, 1] + b[2] * frame[d, 2]
    return p0, p1


def check_pairs(
    tree: ClusterTree, pairs: pd.DataFrame, n_dirs: int, direction_column: str, what: str
) -> tuple[np.ndarray, np.ndarray]:
    """The ``cluster`` and ``direction_column`` columns of ``pairs`` as int64 arrays, checked
    against the tree's nodes and ``n_dirs`` directions (errors name ``what``)."""
    missing = [c for c in ("cluster", direction_column) if c not in pairs.columns]
    if missing:
        raise HarnessError(
            f"{what}: missing column(s) {', '.join(missing)} "
            f"(have {', '.join(map(str, pairs.columns))})"
        )
    cl = pairs["cluster"].to_numpy(np.int64)
    di = pairs[direction_column].to_numpy(np.int64)
    if len(cl) and (cl.min() < 0 or cl.max() >= tree.n_nodes):
        raise HarnessError(f"{what}: cluster ids outside 0..{tree.n_nodes - 1}")
    if len(di) and (di.min() < 0 or di.max() >= n_dirs):
        raise HarnessError(f"{what}: direction indices outside 0..{n_dirs - 1}")
    return cl, di


def run_pairs(rows, tree: ClusterTree, cl: np.ndarray, threads: int, args: tuple) -> None:
    """``rows(*args, rows_of_thread)`` on threads sharing the pairs of clusters ``cl``:
    biggest clusters first, dealt round-robin (each pair is one sequential computation, so
    the results do not depend on the thread count). ``rows`` releases the GIL."""
    by_size = np.argsort(-(tree.end[cl] - tree.start[cl]), kind="stable")
    n_t = max(1, min(int(threads), len(cl)))
    with ThreadPoolExecutor(n_t) as pool:
        jobs = [pool.submit(rows, *args, np.ascontiguousarray(by_size[t::n_t])) for t in range(n_t)]
        for job in jobs:
            job.result()
