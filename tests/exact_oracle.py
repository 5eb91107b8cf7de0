"""Test oracle for the exact VPA: per cluster, GEOS (shapely) polygon booleans.

Independent of :mod:`harness.exact` except for its conventions (DEPTH_TOL, EDGE_ON):
the projection frame comes from :func:`harness.winding.projection_basis`, depth planes
are fitted through each projected triangle's corners (not taken from its normal), the
region where ``g`` is nearer is a large polygon cut by the line ``z_g − z_f = DEPTH_TOL``,
all clipping and unions are shapely's, and cluster membership is the DFS range (no LCA).

The booleans use GEOS's snap-rounding overlay on a grid of ``GRID`` (normalised units):
GEOS's floating overlay falls back to heuristic snapping on nearly coincident edges (the
fold's layers project onto each other) and can then return a wrong polygon; snap rounding
is robust and moves edges by at most ``GRID``.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon, box

from harness.exact_candidates import DEPTH_TOL, EDGE_ON
from harness.mesh import Mesh
from harness.tree import ClusterTree
from harness.winding import projection_basis

GRID = 1e-14
BIG = 10.0  # normalised meshes (and so every face's box) fit the unit box


def _op(fn, a, b):
    """``fn(a, b)`` snap-rounded, keeping only its polygons (snapping can collapse slivers to
    lines or points); None if nothing of positive area is left."""
    parts = [p for p in shapely.get_parts(fn(a, b, grid_size=GRID)) if p.geom_type == "Polygon"]
    parts = [p for p in parts if p.area > 0.0]
    return shapely.MultiPolygon(parts) if parts else None


def _plane(xy, z):
    """(a, b, c) with z = a + b x + c y through the three projected corners."""
    m = np.column_stack([np.ones(3), xy])
    return np.linalg.solve(m, z)


def _nearer(pf, pg, bounds):
    """Polygon of the points of ``bounds`` (a shapely box) where plane g − plane f > DEPTH_TOL."""
    a, b, c = pg - pf
    a -= DEPTH_TOL
    g = np.hypot(b, c)
    if g == 0.0:
        return bounds if a > 0.0 else None
    n = np.array([b, c]) / g
    c0 = np.array(bounds.centroid.coords[0])
    dist = (a + b * c0[0] + c * c0[1]) / g  # signed distance of the box centre from the line
    if abs(dist) > BIG:  # the line misses the box
        return bounds if dist > 0 else None
    p0 = c0 - dist * n  # on the line a + b x + c y = 0, across from the box centre
    t = np.array([-n[1], n[0]])
    far = 2 * BIG * n  # the quad reaches past the box on the positive side
    quad = Polygon([p0 - BIG * t, p0 + BIG * t, p0 + BIG * t + far, p0 - BIG * t + far])
    return _op(shapely.intersection, quad, bounds)


def oracle_vpa(mesh: Mesh, tree: ClusterTree, direction: np.ndarray) -> np.ndarray:
    """VPA of every cluster along one direction, (C,) float64."""
    w = np.asarray(direction, np.float64)
    uv = projection_basis(w)
    tri = mesh.triangles[tree.order]  # DFS order: cluster c is start[c]:end[c]
    an = mesh.area_normals[tree.order]
    xy = tri @ uv.T
    z = tri @ w
    nw = an @ w
    live = np.abs(nw) > EDGE_ON * np.linalg.norm(an, axis=1)
    n = len(tri)
    polys = [Polygon(xy[i]) if live[i] else None for i in range(n)]
    planes = [_plane(xy[i], z[i]) if live[i] else None for i in range(n)]
    lo, hi = xy.min(axis=1), xy.max(axis=1)
    # pieces[f]: list of (DFS position of g, hiding polygon)
    pieces: list[list[tuple[int, object]]] = [[] for _ in range(n)]
    for f in np.flatnonzero((nw > 0) & live):
        cand = np.flatnonzero(
            live
            & (lo[:, 0] < hi[f, 0]) & (hi[:, 0] > lo[f, 0])
            & (lo[:, 1] < hi[f, 1]) & (hi[:, 1] > lo[f, 1])
        )  # fmt: skip
        bounds = box(*lo[f], *hi[f])
        for g in cand:
            if g == f:
                continue
            ov = _op(shapely.intersection, polys[f], polys[g])
            if ov is None:
                continue
            near = _nearer(planes[f], planes[g], bounds)
            if near is None:
                continue
            h = _op(shapely.intersection, ov, near)
            if h is not None:
                pieces[f].append((int(g), h))
    out = np.zeros(tree.n_nodes)
    for c in range(tree.n_nodes):
        s, e = tree.start[c], tree.end[c]
        total = 0.0
        for f in range(s, e):
            if not nw[f] > 0:
                continue
            if not live[f]:
                total += nw[f]
                continue
            hid = [h for g, h in pieces[f] if s <= g < e]
            if not hid:
                total += nw[f]
                continue
            hidden = shapely.union_all(hid, grid_size=GRID)
            rest = _op(shapely.difference, polys[f], hidden)
            left = 0.0 if rest is None else rest.area
            total += nw[f] * left / polys[f].area
        out[c] = total
    return out
