"""Which faces may hide which, per direction: the stage before the exact VPA clips anything.

:func:`frames` gives each direction's projection frame (rows ``u, v, ω``, ``u × v = ω``, of
:func:`harness.winding.projection_basis`); :func:`_project` projects the faces into it and
marks the edge-on ones (``|a·ω| <= EDGE_ON·|a|``). :func:`_grid` is a uniform grid of the
live faces' projected boxes and :func:`_candidates` reads from it, for one face ``f``, the
faces whose box overlaps ``f``'s and that are nearer than ``f`` by more than ``DEPTH_TOL``
somewhere (:func:`_may_hide`), each with the depth of its LCA with ``f`` (the sparse table
of :func:`harness.vpa.tree_queries.lca_table`). :mod:`harness.exact` clips these candidates
into hiding pieces; :mod:`harness.exact_layers` reuses the same stage per cluster.
"""

from __future__ import annotations

import numba
import numpy as np

DEPTH_TOL = 1e-12
"""A face hides another only where it is nearer by more than this (normalised units)."""
EDGE_ON = 1e-12
"""Faces with ``|a·ω| <= EDGE_ON·|a|`` are edge-on."""


def frames(dirs: np.ndarray) -> np.ndarray:
    """Rows ``u, v, ω`` of the projection frame of every direction, (D, 3, 3) float64."""
    from harness.winding import projection_basis

    out = np.empty((len(dirs), 3, 3))
    for j, w in enumerate(dirs):
        uv = projection_basis(w)
        out[j, :2] = uv
        out[j, 2] = w
    return out


@numba.njit(cache=True, nogil=True)
def _project(tri, an, mag, frame):
    """Projected corners (F, 3) ``x, y, z`` and area normals ``nu, nv, nw`` in the frame."""
    n = len(tri)
    px, py, pz = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    nrm = np.empty((n, 3))
    live = np.empty(n, np.bool_)
    for f in range(n):
        for k in range(3):
            p = tri[f, k]
            px[f, k] = p[0] * frame[0, 0] + p[1] * frame[0, 1] + p[2] * frame[0, 2]
            py[f, k] = p[0] * frame[1, 0] + p[1] * frame[1, 1] + p[2] * frame[1, 2]
            pz[f, k] = p[0] * frame[2, 0] + p[1] * frame[2, 1] + p[2] * frame[2, 2]
        for r in range(3):
            nrm[f, r] = an[f, 0] * frame[r, 0] + an[f, 1] * frame[r, 1] + an[f, 2] * frame[r, 2]
        live[f] = abs(nrm[f, 2]) > EDGE_ON * mag[f]
    return px, py, pz, nrm, live


@numba.njit(cache=True, nogil=True)
def _grid(px, py, live):
    """Uniform grid of the live faces' projected boxes: ``(x0, y0, hx, hy, g, start, faces)``
    with the faces of cell ``(i, k)`` at ``faces[start[i*g+k] : start[i*g+k+1]]``."""
    n_live = 0
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    for f in range(len(px)):
        if live[f]:
            n_live += 1
            x0, x1 = min(x0, px[f].min()), max(x1, px[f].max())
            y0, y1 = min(y0, py[f].min()), max(y1, py[f].max())
    g = max(1, int(np.sqrt(n_live)))
    hx = (x1 - x0) / g if x1 > x0 else 1.0
    hy = (y1 - y0) / g if y1 > y0 else 1.0
    count = np.zeros(g * g + 1, np.int64)
    for rep in range(2):
        if rep == 1:
            for c in range(g * g):
                count[c + 1] += count[c]
            faces = np.empty(count[g * g], np.int32)
            fill = count[:-1].copy()
        for f in range(len(px)):
            if not live[f]:
                continue
            i0, i1, k0, k1 = _cells(px[f], py[f], x0, y0, hx, hy, g)
            for i in range(i0, i1 + 1):
                for k in range(k0, k1 + 1):
                    if rep == 0:
                        count[i * g + k + 1] += 1
                    else:
                        faces[fill[i * g + k]] = f
                        fill[i * g + k] += 1
    return x0, y0, hx, hy, g, count, faces


@numba.njit(cache=True, nogil=True, inline="always")
def _cells(xs, ys, x0, y0, hx, hy, g):
    i0 = min(g - 1, max(0, int((xs.min() - x0) / hx)))
    i1 = min(g - 1, max(0, int((xs.max() - x0) / hx)))
    k0 = min(g - 1, max(0, int((ys.min() - y0) / hy)))
    k1 = min(g - 1, max(0, int((ys.max() - y0) / hy)))
    return i0, i1, k0, k1


@numba.njit(cache=True, nogil=True, inline="always")
def _may_hide(px, py, pz, slope, f, h):
    """False if ``h`` cannot hide any of ``f``: ``z_h − z_f <= DEPTH_TOL`` at the corners of
    ``proj(h)`` or at those of ``proj(f)`` (the depth difference is linear, and the hiding
    piece lies in both triangles). Adjacent faces that do not overlap in projection all
    fail one of the two."""
    near = False
    for k in range(3):
        dz = pz[h, k] - pz[f, 0] + slope[f, 0] * (px[h, k] - px[f, 0])
        near = near or dz + slope[f, 1] * (py[h, k] - py[f, 0]) > DEPTH_TOL
    if not near:
        return False
    for k in range(3):
        dz = pz[h, 0] - pz[f, k] - slope[h, 0] * (px[f, k] - px[h, 0])
        if dz - slope[h, 1] * (py[f, k] - py[h, 0]) > DEPTH_TOL:
            return True
    return False


@numba.njit(cache=True, nogil=True, inline="always")
def _lca(st, lg, i, j):
    """Depth and split of ``LCA`` of the leaves at distinct DFS positions ``i``, ``j``."""
    if i > j:
        i, j = j, i
    k = lg[j - i]
    m = min(st[k, i], st[k, j - (1 << k)])
    return m >> 32, m & 0xFFFFFFFF


@numba.njit(cache=True, nogil=True)
def _boxes(px, py, pz, nrm, live):
    """Per face: projected box and depth range ``(x0, x1, y0, y1, z0, z1)`` (F, 6), and the
    depth slopes ``(nu/nw, nv/nw)`` of live faces (F, 2; 0 for edge-on ones)."""
    n_f = len(px)
    box = np.empty((n_f, 6))
    slope = np.zeros((n_f, 2))
    for f in range(n_f):
        box[f, 0], box[f, 1] = px[f].min(), px[f].max()
        box[f, 2], box[f, 3] = py[f].min(), py[f].max()
        box[f, 4], box[f, 5] = pz[f].min(), pz[f].max()
        if live[f]:
            slope[f, 0], slope[f, 1] = nrm[f, 0] / nrm[f, 2], nrm[f, 1] / nrm[f, 2]
    return box, slope


@numba.njit(cache=True, nogil=True)
def _candidates(f, proj, box, grid, stamp, lca, cand):
    """The faces that may hide some of ``f`` (projected boxes overlap, nearer somewhere,
    :func:`_may_hide`) with the depth and split of their LCA with ``f``: rows
    ``(h, depth, split)`` of ``cand`` (grown as needed). ``proj = (px, py, pz, nrm, slope)``,
    ``box`` as :func:`_boxes`, ``grid`` as :func:`_grid`, ``lca = (st, lg)`` the sparse
    table of :func:`harness.vpa.tree_queries.lca_table` (with ``st`` of size 0 the LCA is
    not looked up). Returns ``cand`` and the count."""
    px, py, pz, _, slope = proj
    st, lg = lca
    x0, y0, hx, hy, g, cstart, cfaces = grid
    i0, i1, k0, k1 = _cells(px[f], py[f], x0, y0, hx, hy, g)
    fx0, fx1, fy0, fy1, fz0 = box[f, 0], box[f, 1], box[f, 2], box[f, 3], box[f, 4] + DEPTH_TOL
    n_c = 0
    for i in range(i0, i1 + 1):
        for k in range(k0, k1 + 1):
            c = i * g + k
            for q in range(cstart[c], cstart[c + 1]):
                h = cfaces[q]
                if stamp[h] == f:
                    continue
                stamp[h] = f
                if (
                    box[h, 1] <= fx0 or box[h, 0] >= fx1 or box[h, 3] <= fy0
                    or box[h, 2] >= fy1 or box[h, 5] <= fz0 or h == f
                ):  # fmt: skip
                    continue
                if not _may_hide(px, py, pz, slope, f, h):
                    continue
                if n_c == len(cand):
                    grown = np.empty((2 * n_c, 3), np.int64)
                    grown[:n_c] = cand
                    cand = grown
                cand[n_c, 0] = h
                if st.size:
                    cand[n_c, 1], cand[n_c, 2] = _lca(st, lg, f, h)
                n_c += 1
    return cand, n_c
