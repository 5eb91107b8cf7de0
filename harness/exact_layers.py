"""Exact nearest-layer map of one cluster along one direction: every term of the winding identity.

For a (cluster, direction) pair, every face ``f`` of the cluster alone that is not
edge-on, front- or back-facing, gets its exact visible region ``R_f`` (the points
where ``f`` is the nearest face of the cluster towards the viewer), by the hiding
pieces of :mod:`harness.exact` subtracted from its projected triangle. Each region
is cut along the lines of the projected algebraic boundary segments
(:func:`harness.winding._boundary_segments`) that meet it, so the winding number
``w`` is constant on every piece; ``w`` is then the signed crossing count at an
interior point. Summing the pieces by ``w`` and the sign of ``f`` gives exactly

* ``vpa_exact``: Σ over front faces of their visible area (the VPA of the cluster
  alone, as :mod:`harness.exact` defines it),
* ``covered_exact``: the area where ``w ≥ 1`` and the nearest face is back-facing,
* ``front_w_le_0``: the area where ``w ≤ 0`` and the nearest face is front-facing,
* ``silhouette_exact``: the union of the projected faces (every nearest region),

and with the exact region areas ``α_w`` (:func:`harness.winding._slab_areas`)
``excess_w_ge_2_exact`` = Σ_{w≥2} (w − 1) α_w and ``neg_winding`` = Σ_{w<0} (−w) α_w,
so that, to rounding (docs/math.md §6)::

    S·ω − VPA = Σ_{w≥2} (w − 1) α + covered − (Σ_{w<0} (−w) α + front_w_le_0).

This needs one nearest face almost everywhere: faces within ``DEPTH_TOL`` of each other
(coincident) do not hide each other, so each counts where they overlap, in the VPA as
in :mod:`harness.exact`, and the identity is off by their overlap.
"""

from __future__ import annotations

import numba
import numpy as np
import pandas as pd

from harness.exact import TINY, _piece
from harness.exact_candidates import _boxes, _candidates, _cells, _grid, _project, frames
from harness.exact_clip import _append, _split, area, box_of, subtract
from harness.mesh import Mesh
from harness.tree import ClusterTree
from harness.winding import (
    _boundary_segments,
    _crossings,
    _slab_areas,
    check_pairs,
    projected_segments,
    run_pairs,
)

#: Per-pair results of :func:`exact_layers`, in column order.
LAYER_FLOATS = (
    "vpa_exact",
    "covered_exact",
    "front_w_le_0",
    "silhouette_exact",
    "excess_w_ge_2_exact",
    "neg_winding",
    "s_dot_w_exact",
)


@numba.njit(cache=True, nogil=True)
def _visible(proj, f, grid, box, stamp, tiny):
    """Visible region of face ``f`` (counter-clockwise) among the faces of the grid, as a flat
    polygon list ``(poly, start, n)`` in coordinates relative to ``f``'s first corner;
    ``proj = (px, py, pz, nrm, slope)`` are the projected faces (:mod:`harness.exact`)."""
    px, py = proj[0], proj[1]
    buf = np.empty((5, 8))
    lines = np.empty((4, 3))
    hp = np.empty((4, 3))
    hbox = np.empty(4)
    scratch = np.empty((8, 64))
    vis = (np.empty((2, 64)), np.zeros(16, np.int64), np.empty(15), np.empty((15, 4)))
    tmp = (np.empty((2, 64)), np.zeros(16, np.int64), np.empty(15), np.empty((15, 4)))
    poly, vs, va, vb = vis
    for k in range(3):
        poly[0, k], poly[1, k] = px[f, k] - px[f, 0], py[f, k] - py[f, 0]
    vs[1] = 3
    va[0] = area(poly[0], poly[1], 3)
    box_of(poly[0], poly[1], 3, vb[0])
    n_vis = 1
    no_lca = np.empty((0, 0), np.int64)
    cand, n_c = _candidates(f, proj, box, grid, stamp, (no_lca, np.empty(0, np.int8)),
                            np.empty((16, 3), np.int64))  # fmt: skip
    for r in range(n_c):
        m, hn = _piece(proj, f, cand[r, 0], buf, lines, hp)
        if m == 0:
            continue
        if hn == 0:
            return vis[0], vis[1], 0
        if area(buf[0], buf[1], m) <= tiny:
            continue
        box_of(buf[0], buf[1], m, hbox)
        tmp, n_vis, _ = subtract(vis, n_vis, (hp, hn, hbox), tmp, tiny, scratch)
        vis, tmp = tmp, vis
        if n_vis == 0:
            break
    return vis[0], vis[1], n_vis


@numba.njit(cache=True, nogil=True)
def _cut(vis, origin, segs, grid, stamps, tiny):
    """The polygons of ``vis = (poly, start, n_poly)`` (offset by ``origin = (ox, oy)``) cut
    along the lines of the segments ``segs = (s0, s1)`` found in the segment grid near
    each (``stamps = (stamp, tag)`` marks the segments seen); returns them as a flat list
    and their count."""
    poly, start, n_poly = vis
    ox, oy = origin
    s0, s1 = segs
    stamp, tag = stamps
    x0, y0, hx, hy, g, sstart, sfaces = grid
    out = np.empty((2, 64))
    ostart = np.zeros(16, np.int64)
    n_out = 0
    cap = 64
    cx, cy = np.empty(cap), np.empty(cap)
    for p in range(n_poly):
        n = start[p + 1] - start[p]
        pcx = poly[0, start[p] : start[p + 1]] + ox
        pcy = poly[1, start[p] : start[p + 1]] + oy
        work = np.empty((2, 4 * n + 8))
        wstart = np.zeros(4, np.int64)
        work[0, :n], work[1, :n] = pcx, pcy
        wstart[1] = n
        n_work = 1
        bx = np.array([pcx.min(), pcx.max(), pcx.min(), pcx.max()])
        by = np.array([pcy.min(), pcy.min(), pcy.max(), pcy.max()])
        i0, i1, k0, k1 = _cells(bx, by, x0, y0, hx, hy, g)
        tag[0] += 1
        for i in range(i0, i1 + 1):
            for k in range(k0, k1 + 1):
                c = i * g + k
                for q in range(sstart[c], sstart[c + 1]):
                    e = sfaces[q]
                    if stamp[e] == tag[0]:
                        continue
                    stamp[e] = tag[0]
                    ax, ay, bx_, by_ = s0[e, 0], s0[e, 1], s1[e, 0], s1[e, 1]
                    hp = np.empty((1, 3))
                    hp[0, 0], hp[0, 1] = -(by_ - ay), bx_ - ax
                    hp[0, 2] = (by_ - ay) * ax - (bx_ - ax) * ay
                    work, wstart, n_work = _cut_line(work, wstart, n_work, hp, tiny)
        for w in range(n_work):
            m = wstart[w + 1] - wstart[w]
            if m > cap:
                cap = 2 * m
                cx, cy = np.empty(cap), np.empty(cap)
            cx[:m] = work[0, wstart[w] : wstart[w + 1]]
            cy[:m] = work[1, wstart[w] : wstart[w + 1]]
            out, ostart = _append(out, ostart, n_out, cx, cy, m)
            n_out += 1
    return out, ostart, n_out


@numba.njit(cache=True, nogil=True)
def _cut_line(work, wstart, n_work, hp, tiny):
    """Every polygon of the flat list split in two by the line ``hp`` (1, 3) where it
    crosses them: the part inside and the part outside, both kept."""
    new = np.empty((2, work.shape[1] + 16))
    nstart = np.zeros(2 * n_work + 2, np.int64)
    n_new = 0
    for w in range(n_work):
        s, e = wstart[w], wstart[w + 1]
        n = e - s
        xs, ys = work[0, s:e].copy(), work[1, s:e].copy()
        vals = np.empty(n)
        lo = hi = 0.0
        for i in range(n):
            vals[i] = hp[0, 0] * xs[i] + hp[0, 1] * ys[i] + hp[0, 2]
            lo, hi = min(lo, vals[i]), max(hi, vals[i])
        if lo >= 0.0 or hi <= 0.0:
            new, nstart = _append(new, nstart, n_new, xs, ys, n)
            n_new += 1
            continue
        ix, iy, qx, qy = np.empty(n + 2), np.empty(n + 2), np.empty(n + 2), np.empty(n + 2)
        m_in, m_out = _split(xs, ys, n, vals, ix, iy, qx, qy)
        for xx, yy, m in ((ix, iy, m_in), (qx, qy, m_out)):
            if area(xx, yy, m) > tiny:
                new, nstart = _append(new, nstart, n_new, xx, yy, m)
                n_new += 1
    return new, nstart, n_new


@numba.njit(cache=True, nogil=True)
def _prepare(vertices, faces, area_normals, areas, ids, frame):
    """The faces ``ids`` projected in ``frame`` (:func:`harness.exact_candidates._project`),
    back faces turned counter-clockwise (corners 1, 2 swapped, normal negated) so that every
    face hides as one; also their corner indices ``fv`` (n, 3) and signs (+1 front, −1 back, 0)."""
    n = len(ids)
    tri = np.empty((n, 3, 3))
    an = np.empty((n, 3))
    mag = np.empty(n)
    fv = np.empty((n, 3), np.int64)
    for i in range(n):
        fv[i] = faces[ids[i]]
        for k in range(3):
            tri[i, k] = vertices[fv[i, k]]
        an[i] = area_normals[ids[i]]
        mag[i] = areas[ids[i]]
    px, py, pz, nrm, live = _project(tri, an, mag, frame)
    sign = np.zeros(n, np.int64)
    for i in range(n):
        if nrm[i, 2] > 0.0:
            sign[i] = 1
        elif nrm[i, 2] < 0.0:
            sign[i] = -1
            px[i, 1], px[i, 2] = px[i, 2], px[i, 1]
            py[i, 1], py[i, 2] = py[i, 2], py[i, 1]
            pz[i, 1], pz[i, 2] = pz[i, 2], pz[i, 1]
            nrm[i] = -nrm[i]
    return fv, px, py, pz, nrm, live, sign


@numba.njit(cache=True, nogil=True)
def _visible_fractions(vertices, faces, area_normals, areas, ids, frame):
    """Visible fraction of each face's projection among the faces ``ids`` (0 for faces that
    do not face ω, 1 for edge-on front faces, as :mod:`harness.exact` counts them)."""
    _fv, px, py, pz, nrm, live, sign = _prepare(vertices, faces, area_normals, areas, ids, frame)
    grid = _grid(px, py, live)
    box, slope = _boxes(px, py, pz, nrm, live)
    stamp = np.full(len(ids), -1, np.int64)
    out = np.zeros(len(ids))
    tx, ty = np.empty(3), np.empty(3)
    for f in range(len(ids)):
        if sign[f] <= 0:
            continue
        out[f] = 1.0
        for k in range(3):
            tx[k], ty[k] = px[f, k] - px[f, 0], py[f, k] - py[f, 0]
        a_full = area(tx, ty, 3)
        if not live[f] or not a_full > 0.0:
            continue
        vis, vs, n_vis = _visible((px, py, pz, nrm, slope), f, grid, box, stamp, TINY * a_full)
        left = 0.0
        for p in range(n_vis):
            left += area(vis[0, vs[p] : vs[p + 1]], vis[1, vs[p] : vs[p + 1]], vs[p + 1] - vs[p])
        out[f] = left / a_full
    return out


def face_visible_fraction(mesh: Mesh, face_ids: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Exact visible fraction of each face among ``face_ids`` along ``direction`` (n,): the
    share of its projection where it is the nearest of these faces (0 if it does not face
    ω); ``Σ a_f·ω · fraction`` over the front faces is their exact VPA."""
    from harness.vpa import check_dirs

    ids = np.ascontiguousarray(face_ids, np.int64)
    fr = frames(check_dirs(np.asarray(direction, np.float64).reshape(1, 3)))[0]
    return _visible_fractions(mesh.vertices, mesh.faces, mesh.area_normals, mesh.areas, ids, fr)


@numba.njit(cache=True, nogil=True)
def _winding_terms(s0, s1):
    """``Σ_{w≥2} (w − 1) α`` and ``∫_{w<0} −w`` of the projected boundary segments."""
    n_e = len(s0)
    over = neg = 0.0
    if n_e:
        reg = _slab_areas(s0, s1)
        for k in range(reg.shape[0]):
            wk = k - n_e
            if wk >= 2:
                over += (wk - 1) * reg[k]
            elif wk < 0:
                neg += -wk * reg[k]
    return over, neg


@numba.njit(cache=True, nogil=True)
def _segment_grid(s0, s1):
    """Grid (:func:`harness.exact_candidates._grid`) of the segments ``s0 → s1`` as degenerate
    triangles."""
    n_e = len(s0)
    sx, sy = np.empty((n_e, 3)), np.empty((n_e, 3))
    for e in range(n_e):
        sx[e, 0], sx[e, 1], sx[e, 2] = s0[e, 0], s1[e, 0], s1[e, 0]
        sy[e, 0], sy[e, 1], sy[e, 2] = s0[e, 1], s1[e, 1], s1[e, 1]
    return _grid(sx, sy, np.ones(n_e, np.bool_))


@numba.njit(cache=True, nogil=True)
def _polys_area(poly, start, n_poly):
    """Total area of the flat polygon list's first ``n_poly`` polygons."""
    total = 0.0
    for p in range(n_poly):
        s0, s1 = start[p], start[p + 1]
        total += area(poly[0, s0:s1], poly[1, s0:s1], s1 - s0)
    return total


@numba.njit(cache=True, nogil=True)
def _add_pieces(cut, sign_f, pieces, n_pts):
    """Append the pieces of constant w ``cut = (poly, start, n)`` of a face of sign ``sign_f``
    to ``pieces = (pts, wt, who)`` (interior point, area, sign; grown as needed) after
    ``n_pts`` rows; returns them and the new count."""
    poly, cs, n_cut = cut
    pts, wt, who = pieces
    for p in range(n_cut):
        a = area(poly[0, cs[p] : cs[p + 1]], poly[1, cs[p] : cs[p + 1]], cs[p + 1] - cs[p])
        if not a > 0.0:
            continue
        if n_pts == len(wt):
            pts2, wt2, who2 = (
                np.empty((2 * n_pts, 2)),
                np.empty(2 * n_pts),
                np.empty(2 * n_pts, np.int64),
            )
            pts2[:n_pts], wt2[:n_pts], who2[:n_pts] = pts, wt, who
            pts, wt, who = pts2, wt2, who2
        pts[n_pts, 0] = poly[0, cs[p] : cs[p + 1]].mean()
        pts[n_pts, 1] = poly[1, cs[p] : cs[p + 1]].mean()
        wt[n_pts], who[n_pts] = a, sign_f
        n_pts += 1
    return (pts, wt, who), n_pts


@numba.njit(cache=True, nogil=True)
def _pair(vertices, faces, area_normals, areas, ids, frame, out):
    """One (cluster, direction) pair into ``out`` (LAYER_FLOATS)."""
    n = len(ids)
    fv, px, py, pz, nrm, live, sign = _prepare(vertices, faces, area_normals, areas, ids, frame)
    s_dot_w = 0.0
    vpa = 0.0
    for i in range(n):
        s_dot_w += sign[i] * nrm[i, 2]
        if sign[i] > 0 and not live[i]:
            vpa += nrm[i, 2]  # edge-on front face: counts its a·ω, as harness.exact
    face_grid = _grid(px, py, live)
    box, slope = _boxes(px, py, pz, nrm, live)
    # the projected algebraic boundary: region areas and a grid of its segments
    src, dst = _boundary_segments(fv, vertices.shape[0])
    s0, s1 = projected_segments(vertices, src, dst, frame)
    over, neg = _winding_terms(s0, s1)
    seg_grid = _segment_grid(s0, s1)
    stamp = np.full(n, -1, np.int64)
    estamp = np.zeros(len(src), np.int64)
    tag = np.zeros(1, np.int64)
    # pieces of constant w: interior points and areas, per sign of their face
    pieces = (np.empty((64, 2)), np.empty(64), np.empty(64, np.int64))
    n_pts = 0
    tx, ty = np.empty(3), np.empty(3)
    for f in range(n):
        if not live[f]:
            continue
        for k in range(3):
            tx[k], ty[k] = px[f, k] - px[f, 0], py[f, k] - py[f, 0]
        a_full = area(tx, ty, 3)
        if not a_full > 0.0:
            continue
        tiny = TINY * a_full
        vis, vs, n_vis = _visible((px, py, pz, nrm, slope), f, face_grid, box, stamp, tiny)
        if n_vis == 0:
            continue
        if sign[f] > 0:
            vpa += nrm[f, 2] * (_polys_area(vis, vs, n_vis) / a_full)
        cut = _cut((vis, vs, n_vis), (px[f, 0], py[f, 0]), (s0, s1), seg_grid, (estamp, tag),
                   tiny)  # fmt: skip
        pieces, n_pts = _add_pieces(cut, sign[f], pieces, n_pts)
    pts, wt, who = pieces
    w = _crossings(s0, s1, pts[:n_pts]) if len(src) else np.zeros(n_pts, np.int64)
    cov = fle0 = sil = 0.0
    for q in range(n_pts):
        sil += wt[q]
        if who[q] < 0 and w[q] >= 1:
            cov += wt[q]
        elif who[q] > 0 and w[q] <= 0:
            fle0 += wt[q]
    out[0], out[1], out[2], out[3] = vpa, cov, fle0, sil
    out[4], out[5], out[6] = over, neg, s_dot_w


@numba.njit(cache=True, nogil=True)
def _rows(mesh_arrays, tree_arrays, nodes, frames_, out, rows):
    """Pairs ``rows`` of :func:`exact_layers` into their rows of ``out``; ``mesh_arrays =
    (vertices, faces, area_normals, areas)``, ``tree_arrays = (order, start, end)``."""
    vertices, faces, area_normals, areas = mesh_arrays
    order, start, end = tree_arrays
    for p in rows:
        c = nodes[p]
        _pair(vertices, faces, area_normals, areas, order[start[c] : end[c]], frames_[p], out[p])


def exact_layers(
    mesh: Mesh,
    tree: ClusterTree,
    pairs: pd.DataFrame,
    dirs: np.ndarray,
    threads: int = 2,
    direction_column: str = "direction",
) -> pd.DataFrame:
    """The exact layer terms (LAYER_FLOATS) of (cluster, direction) pairs, threaded.

    Parameters
    ----------
    mesh, tree
    pairs : DataFrame
        Columns ``cluster`` (node id) and ``direction_column`` (row of ``dirs``).
    dirs : (D, 3) float
        Unit directions.
    threads : int
        Threads sharing the pairs (each pair is one sequential computation).

    Returns
    -------
    DataFrame
        ``pairs`` with the LAYER_FLOATS columns added (normalised mesh units).
    """
    from harness.vpa import check_dirs

    d = check_dirs(dirs)
    cl, di = check_pairs(tree, pairs, len(d), direction_column, "exact layers")
    fr = np.ascontiguousarray(frames(d)[di]) if len(di) else np.zeros((0, 3, 3))
    out = np.full((len(cl), len(LAYER_FLOATS)), np.nan)
    mesh_arrays = (mesh.vertices, mesh.faces, mesh.area_normals, mesh.areas)
    run_pairs(
        _rows, tree, cl, threads, (mesh_arrays, (tree.order, tree.start, tree.end), cl, fr, out)
    )
    res = pairs.copy()
    for j, name in enumerate(LAYER_FLOATS):
        res[name] = out[:, j]
    return res
