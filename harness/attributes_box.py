"""The box pass of the attributes (:func:`harness.attributes.compute_attributes`): every
cluster's box extents in its frame and its box-axis NUPA samples.

Its cost is ``O(Σ_c n_faces[c]) = O(F · mean leaf depth)`` for the NUPA samples (each
cluster's sum over its faces in row order, fixed bit for bit); the extents of a large
cluster need only the vertices first used inside its rows and the corners of its rows first
used before them (:func:`_owned_vertices`), read in cache-sized tiles. Each kernel keeps
its frame and running extents in scalars (registers), so the corner projection is written
out in each rather than shared as a helper on array rows (CHANGELOG.md).
"""

from __future__ import annotations

import numba
import numpy as np

from harness.mesh import Mesh
from harness.tree import ClusterTree


def box_rows(mesh: Mesh, tree: ClusterTree) -> tuple[np.ndarray, ...]:
    """What :func:`box_pass` reads, in the tree order (it needs neither frames nor means):
    the (F, 3, 3) corners and (F, 3) area normals by row, the (V', 3) vertices by first
    row, ``first`` (F + 1,) and ``owner`` (F, 4) (:func:`_owned_vertices`)."""
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    owned, first, owner = _owned_vertices(faces, tree.order, len(mesh.vertices))
    tris, an = mesh.triangles[tree.order], mesh.area_normals[tree.order]
    return tris, an, mesh.vertices[owned], first, owner


def box_pass(
    mesh: Mesh, tree: ClusterTree, frame: np.ndarray, mean: np.ndarray,
    tile: int | None = None, small: int | None = None, rows: tuple | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Box extents ``lo``, ``hi`` (C, 3) about ``mean`` in ``frame`` and box-axis NUPA (C, 6)
    of every cluster (:func:`_extents_and_samples`; ``tile``, ``small``: default
    :data:`TILE`, :data:`SMALL`; ``rows``: :func:`box_rows`, computed if not given)."""
    tris, an, pts, first, owner = box_rows(mesh, tree) if rows is None else rows
    return _extents_and_samples(
        tris, an, pts, first, owner, tree.start, tree.end, frame, mean,
        numba.get_num_threads(), TILE if tile is None else tile,
        SMALL if small is None else small,
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _owned_vertices(faces, order, n_vertices):
    """The vertices in the order of their first use along the tree order ``order`` (F,).

    Returns
    -------
    owned : (V',) int64
        Vertex ids (each used vertex once), by the row that first uses it.
    first : (F + 1,) int64
        Row ``r`` first uses ``owned[first[r]:first[r + 1]]``.
    owner : (F, 4) int32
        The row that first uses each corner of row ``r``, and (column 3) the least of them.
    """
    n_rows = len(order)
    row_of = np.full(n_vertices, -1, np.int64)
    owned = np.empty(n_vertices, np.int64)
    first = np.empty(n_rows + 1, np.int64)
    owner = np.empty((n_rows, 4), np.int32)
    n = 0
    for r in range(n_rows):
        first[r] = n
        f = order[r]
        for j in range(3):
            v = faces[f, j]
            if row_of[v] < 0:
                row_of[v] = r
                owned[n] = v
                n += 1
            owner[r, j] = row_of[v]
        owner[r, 3] = min(owner[r, 0], owner[r, 1], owner[r, 2])
    first[n_rows] = n
    return owned[:n], first, owner


#: Rows of the tree order the box pass reads at a time (about 70 bytes each: a tile stays in
#: a core's L2 cache while the nested clusters over it read it).
TILE = 2048
#: Clusters of at most this many faces project every corner of their faces instead (most of
#: their corners are first used outside them).
SMALL = 64


@numba.njit(cache=True)
def _tile_clusters(start, end, n_rows, tile, small):
    """The clusters of more than ``small`` faces overlapping each tile of ``tile`` rows: tile
    t's are ``clusters[offset[t]:offset[t + 1]]`` (increasing ids)."""
    n_tiles = (n_rows + tile - 1) // tile
    offset = np.zeros(n_tiles + 1, np.int64)
    for c in range(len(start)):
        if end[c] - start[c] > small:
            for t in range(start[c] // tile, (end[c] - 1) // tile + 1):
                offset[t + 1] += 1
    for t in range(n_tiles):
        offset[t + 1] += offset[t]
    fill = offset[:-1].copy()
    clusters = np.empty(offset[-1], np.int64)
    for c in range(len(start)):
        if end[c] - start[c] > small:
            for t in range(start[c] // tile, (end[c] - 1) // tile + 1):
                clusters[fill[t]] = c
                fill[t] += 1
    return offset, clusters


@numba.njit(cache=True, parallel=True)
def _extents_and_samples(  # noqa: PLR0913 (kernel on flat arrays)
    tris_ord, an_ord, pts, first, owner, start, end, frame, mean, parts, tile, small
):
    """Per cluster: min/max of corner coordinates in its frame (about its mean) and box-axis NUPA.

    ``tris_ord`` (F, 3, 3), ``an_ord`` (F, 3) and ``owner`` (F, 4) are in tree order, so each
    cluster's faces are the contiguous rows ``start[c]:end[c]``; ``pts`` (V', 3) are the
    vertices by their first row and ``first`` (F + 1,) where each row's start
    (:func:`_owned_vertices`). A cluster of at most ``small`` faces projects every corner of
    its rows (:func:`_cluster_box`, clusters dealt to the parallel chunks round-robin, as
    their sizes grow with the id). A larger cluster's corners are the vertices first used
    inside its rows (contiguous in ``pts``) and the corners of its rows first used before
    them: its extents project those, the same values as every corner, so the same minima
    and maxima; its NUPA samples are summed over its rows in order, as in
    :func:`_cluster_box`. The large clusters are dealt to ``parts`` parallel parts
    round-robin; each part sweeps the rows once in tiles of ``tile`` rows, and each of its
    clusters over a tile continues its running minima, maxima and sums there, so the nested
    clusters of the deep trees read a tile from memory once. Every cluster is computed by
    one thread over its rows in order: the results depend on neither ``tile``, ``small``
    nor the threads.
    """
    n = len(start)
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    P = np.zeros((n, 6))
    chunks = min(n, 64)
    for i in numba.prange(chunks):
        for c in range(i, n, chunks):
            if end[c] - start[c] <= small:
                _cluster_box(
                    tris_ord, an_ord, start[c], end[c], frame[c], mean[c], lo[c], hi[c], P[c]
                )
    offset, clusters = _tile_clusters(start, end, len(an_ord), tile, small)
    for i in numba.prange(parts):
        for t in range(len(offset) - 1):
            for q in range(offset[t], offset[t + 1]):
                c = clusters[q]
                if c % parts != i:
                    continue
                r0 = max(start[c], t * tile)
                r1 = min(end[c], (t + 1) * tile)
                _extents(pts, first[r0], first[r1], frame, mean, lo, hi, c)
                _rows(tris_ord, an_ord, owner, r0, r1, start[c], frame, mean, lo, hi, P, c)
    return lo, hi, P


@numba.njit(cache=True)
def _extents(pts, i0, i1, frame, mean, lo, hi, c):
    """Widen cluster c's ``lo[c]``, ``hi[c]`` to the points ``pts[i0:i1]`` (V', 3) in its
    frame about its mean."""
    x0, x1, x2 = frame[c, 0, 0], frame[c, 0, 1], frame[c, 0, 2]
    y0, y1, y2 = frame[c, 1, 0], frame[c, 1, 1], frame[c, 1, 2]
    z0, z1, z2 = frame[c, 2, 0], frame[c, 2, 1], frame[c, 2, 2]
    m0, m1, m2 = mean[c, 0], mean[c, 1], mean[c, 2]
    l0, l1, l2 = lo[c, 0], lo[c, 1], lo[c, 2]
    h0, h1, h2 = hi[c, 0], hi[c, 1], hi[c, 2]
    for i in range(i0, i1):
        q0 = pts[i, 0] - m0
        q1 = pts[i, 1] - m1
        q2 = pts[i, 2] - m2
        u = x0 * q0 + x1 * q1 + x2 * q2
        v = y0 * q0 + y1 * q1 + y2 * q2
        w = z0 * q0 + z1 * q1 + z2 * q2
        l0 = min(l0, u)
        h0 = max(h0, u)
        l1 = min(l1, v)
        h1 = max(h1, v)
        l2 = min(l2, w)
        h2 = max(h2, w)
    lo[c, 0], lo[c, 1], lo[c, 2] = l0, l1, l2
    hi[c, 0], hi[c, 1], hi[c, 2] = h0, h1, h2


@numba.njit(cache=True)
def _rows(tris_ord, an_ord, owner, r0, r1, first_row, frame, mean, lo, hi, P, c):  # noqa: PLR0913
    """Continue cluster c (its rows from ``first_row``) over rows ``r0:r1``: the NUPA sums
    ``P[c]`` in row order, and ``lo[c]``, ``hi[c]`` over the corners first used before it."""
    x0, x1, x2 = frame[c, 0, 0], frame[c, 0, 1], frame[c, 0, 2]
    y0, y1, y2 = frame[c, 1, 0], frame[c, 1, 1], frame[c, 1, 2]
    z0, z1, z2 = frame[c, 2, 0], frame[c, 2, 1], frame[c, 2, 2]
    m0, m1, m2 = mean[c, 0], mean[c, 1], mean[c, 2]
    px, nx, py, ny, pz, nz = P[c, 0], P[c, 1], P[c, 2], P[c, 3], P[c, 4], P[c, 5]
    for r in range(r0, r1):
        if owner[r, 3] < first_row:
            for j in range(3):
                if owner[r, j] < first_row:
                    q0 = tris_ord[r, j, 0] - m0
                    q1 = tris_ord[r, j, 1] - m1
                    q2 = tris_ord[r, j, 2] - m2
                    u = x0 * q0 + x1 * q1 + x2 * q2
                    v = y0 * q0 + y1 * q1 + y2 * q2
                    w = z0 * q0 + z1 * q1 + z2 * q2
                    lo[c, 0] = min(lo[c, 0], u)
                    hi[c, 0] = max(hi[c, 0], u)
                    lo[c, 1] = min(lo[c, 1], v)
                    hi[c, 1] = max(hi[c, 1], v)
                    lo[c, 2] = min(lo[c, 2], w)
                    hi[c, 2] = max(hi[c, 2], w)
        a0, a1, a2 = an_ord[r, 0], an_ord[r, 1], an_ord[r, 2]
        s = x0 * a0 + x1 * a1 + x2 * a2
        px += s if s > 0 else 0.0
        nx -= 0.0 if s > 0 else s
        s = y0 * a0 + y1 * a1 + y2 * a2
        py += s if s > 0 else 0.0
        ny -= 0.0 if s > 0 else s
        s = z0 * a0 + z1 * a1 + z2 * a2
        pz += s if s > 0 else 0.0
        nz -= 0.0 if s > 0 else s
    P[c, 0], P[c, 1], P[c, 2], P[c, 3], P[c, 4], P[c, 5] = px, nx, py, ny, pz, nz


@numba.njit(cache=True)
def _cluster_box(tris_ord, an_ord, r0, r1, ax, mean, lo, hi, p):
    x0, x1, x2 = ax[0, 0], ax[0, 1], ax[0, 2]
    y0, y1, y2 = ax[1, 0], ax[1, 1], ax[1, 2]
    z0, z1, z2 = ax[2, 0], ax[2, 1], ax[2, 2]
    m0, m1, m2 = mean[0], mean[1], mean[2]
    l0 = l1 = l2 = np.inf
    h0 = h1 = h2 = -np.inf
    px = nx = py = ny = pz = nz = 0.0
    for r in range(r0, r1):
        for j in range(3):
            q0 = tris_ord[r, j, 0] - m0
            q1 = tris_ord[r, j, 1] - m1
            q2 = tris_ord[r, j, 2] - m2
            u = x0 * q0 + x1 * q1 + x2 * q2
            v = y0 * q0 + y1 * q1 + y2 * q2
            w = z0 * q0 + z1 * q1 + z2 * q2
            l0 = min(l0, u)
            h0 = max(h0, u)
            l1 = min(l1, v)
            h1 = max(h1, v)
            l2 = min(l2, w)
            h2 = max(h2, w)
        a0, a1, a2 = an_ord[r, 0], an_ord[r, 1], an_ord[r, 2]
        s = x0 * a0 + x1 * a1 + x2 * a2
        px += s if s > 0 else 0.0
        nx -= 0.0 if s > 0 else s
        s = y0 * a0 + y1 * a1 + y2 * a2
        py += s if s > 0 else 0.0
        ny -= 0.0 if s > 0 else s
        s = z0 * a0 + z1 * a1 + z2 * a2
        pz += s if s > 0 else 0.0
        nz -= 0.0 if s > 0 else s
    lo[0], lo[1], lo[2] = l0, l1, l2
    hi[0], hi[1], hi[2] = h0, h1, h2
    p[0], p[1], p[2], p[3], p[4], p[5] = px, nx, py, ny, pz, nz
