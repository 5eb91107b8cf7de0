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

from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
import pandas as pd

from harness.errors import HarnessError
from harness.exact import TINY, _cells, _grid, _piece, _project, frames
from harness.exact_clip import _append, _split, area, subtract
from harness.mesh import Mesh
from harness.tree import ClusterTree
from harness.winding import _boundary_segments, _crossings, _slab_areas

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
def _visible(px, py, pz, nrm, f, grid, stamp, tiny):
    """Visible region of face ``f`` (counter-clockwise) among the faces of the grid, as a flat
    polygon list ``(poly, start, n)`` in coordinates relative to ``f``'s first corner."""
    buf = np.empty((5, 8))
    hp = np.empty((4, 3))
    scratch = np.empty((7, 64))
    vis = np.empty((2, 64))
    vs = np.zeros(16, np.int64)
    tmp = np.empty((2, 64))
    ts = np.zeros(16, np.int64)
    for k in range(3):
        vis[0, k], vis[1, k] = px[f, k] - px[f, 0], py[f, k] - py[f, 0]
    vs[1] = 3
    n_vis = 1
    x0, y0, hx, hy, g, cstart, cfaces = grid
    i0, i1, k0, k1 = _cells(px[f], py[f], x0, y0, hx, hy, g)
    fx0, fx1, fy0, fy1 = px[f].min(), px[f].max(), py[f].min(), py[f].max()
    zlo = pz[f].min()
    for i in range(i0, i1 + 1):
        for k in range(k0, k1 + 1):
            c = i * g + k
            for q in range(cstart[c], cstart[c + 1]):
                h = cfaces[q]
                if h == f or stamp[h] == f or n_vis == 0:
                    continue
                stamp[h] = f
                if (
                    px[h].max() <= fx0 or px[h].min() >= fx1
                    or py[h].max() <= fy0 or py[h].min() >= fy1 or pz[h].max() <= zlo
                ):  # fmt: skip
                    continue
                m = _piece(px, py, pz, nrm, f, h, buf, hp)
                if m == 0 or area(buf[0], buf[1], m) <= tiny:
                    continue
                box = np.array([buf[0, :m].min(), buf[0, :m].max(), buf[1, :m].min(),
                                buf[1, :m].max()])  # fmt: skip
                tmp, ts, n_vis, _ = subtract(vis, vs, n_vis, hp, 4, box, tmp, ts, tiny, scratch)
                vis, tmp = tmp, vis
                vs, ts = ts, vs
    return vis, vs, n_vis


@numba.njit(cache=True, nogil=True)
def _cut(poly, start, n_poly, ox, oy, s0, s1, grid, stamp, tag, tiny):
    """The polygons (offset by ``ox, oy``) cut along the lines of the segments ``s0 → s1``
    found in the segment grid near each; returns them as a flat list and their count."""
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
def _pair(vertices, faces, area_normals, areas, ids, frame, out):
    """One (cluster, direction) pair into ``out`` (LAYER_FLOATS)."""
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
    s_dot_w = 0.0
    vpa = 0.0
    for i in range(n):
        s_dot_w += nrm[i, 2]
        if nrm[i, 2] > 0.0:
            sign[i] = 1
            if not live[i]:
                vpa += nrm[i, 2]  # edge-on front face: counts its a·ω, as harness.exact
        elif nrm[i, 2] < 0.0:
            sign[i] = -1
            # corners 1, 2 swapped and the normal negated: projected counter-clockwise
            px[i, 1], px[i, 2] = px[i, 2], px[i, 1]
            py[i, 1], py[i, 2] = py[i, 2], py[i, 1]
            pz[i, 1], pz[i, 2] = pz[i, 2], pz[i, 1]
            nrm[i] = -nrm[i]
    face_grid = _grid(px, py, live)
    # the projected algebraic boundary: region areas and a grid of its segments
    src, dst = _boundary_segments(fv, vertices.shape[0])
    n_e = len(src)
    s0, s1 = np.empty((n_e, 2)), np.empty((n_e, 2))
    for e in range(n_e):
        a, b = vertices[src[e]], vertices[dst[e]]
        for d in range(2):
            s0[e, d] = a[0] * frame[d, 0] + a[1] * frame[d, 1] + a[2] * frame[d, 2]
            s1[e, d] = b[0] * frame[d, 0] + b[1] * frame[d, 1] + b[2] * frame[d, 2]
    over = neg = 0.0
    if n_e:
        reg = _slab_areas(s0, s1)
        for k in range(reg.shape[0]):
            wk = k - n_e
            if wk >= 2:
                over += (wk - 1) * reg[k]
            elif wk < 0:
                neg += -wk * reg[k]
    sx, sy = np.empty((n_e, 3)), np.empty((n_e, 3))
    for e in range(n_e):
        sx[e, 0], sx[e, 1], sx[e, 2] = s0[e, 0], s1[e, 0], s1[e, 0]
        sy[e, 0], sy[e, 1], sy[e, 2] = s0[e, 1], s1[e, 1], s1[e, 1]
    seg_grid = _grid(sx, sy, np.ones(n_e, np.bool_))
    stamp = np.full(n, -1, np.int64)
    estamp = np.zeros(n_e, np.int64)
    tag = np.zeros(1, np.int64)
    # pieces of constant w: interior points and areas, per sign of their face
    pts = np.empty((64, 2))
    wt = np.empty(64)
    who = np.empty(64, np.int64)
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
        vis, vs, n_vis = _visible(px, py, pz, nrm, f, face_grid, stamp, tiny)
        if n_vis == 0:
            continue
        if sign[f] > 0:
            left = 0.0
            for p in range(n_vis):
                left += area(
                    vis[0, vs[p] : vs[p + 1]], vis[1, vs[p] : vs[p + 1]], vs[p + 1] - vs[p]
                )
            vpa += nrm[f, 2] * (left / a_full)
        cut, cs, n_cut = _cut(vis, vs, n_vis, px[f, 0], py[f, 0], s0, s1, seg_grid, estamp,
                              tag, tiny)  # fmt: skip
        for p in range(n_cut):
            m = cs[p + 1] - cs[p]
            a = area(cut[0, cs[p] : cs[p + 1]], cut[1, cs[p] : cs[p + 1]], m)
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
            pts[n_pts, 0] = cut[0, cs[p] : cs[p + 1]].mean()
            pts[n_pts, 1] = cut[1, cs[p] : cs[p + 1]].mean()
            wt[n_pts], who[n_pts] = a, sign[f]
            n_pts += 1
    w = _crossings(s0, s1, pts[:n_pts]) if n_e else np.zeros(n_pts, np.int64)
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
def _rows(vertices, faces, area_normals, areas, order, start, end, nodes, frames_, rows, out):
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
    cl = pairs["cluster"].to_numpy(np.int64)
    di = pairs[direction_column].to_numpy(np.int64)
    if len(cl) and (cl.min() < 0 or cl.max() >= tree.n_nodes):
        raise HarnessError(f"exact layers: cluster ids outside 0..{tree.n_nodes - 1}")
    if len(di) and (di.min() < 0 or di.max() >= len(d)):
        raise HarnessError(f"exact layers: direction indices outside 0..{len(d) - 1}")
    fr = np.ascontiguousarray(frames(d)[di]) if len(di) else np.zeros((0, 3, 3))
    out = np.full((len(cl), len(LAYER_FLOATS)), np.nan)
    by_size = np.argsort(-(tree.end[cl] - tree.start[cl]), kind="stable")
    n_t = max(1, min(int(threads), len(cl)))
    args = (mesh.vertices, mesh.faces, mesh.area_normals, mesh.areas, tree.order, tree.start,
            tree.end, cl, fr)  # fmt: skip
    with ThreadPoolExecutor(n_t) as pool:
        jobs = [
            pool.submit(_rows, *args, np.ascontiguousarray(by_size[t::n_t]), out)
            for t in range(n_t)
        ]
        for job in jobs:
            job.result()
    res = pairs.copy()
    for j, name in enumerate(LAYER_FLOATS):
        res[name] = out[:, j]
    return res
