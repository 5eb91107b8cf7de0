"""Exact visible projected area of every cluster in every direction (estimator ``exact``).

The same quantity as the ray estimators (:mod:`harness.vpa`): ``VPA_C(ω)`` is the
projected area of the points of ``C``'s front-facing faces (``a_f·ω > 0``) whose
nearest face of ``C`` towards the viewer (along ``+ω``, the way the rays go) is their
own; here computed to float64 rounding instead of sampled, after Auzinger, Wimmer
and Jeschke, "Analytic Visibility on the GPU" (Eurographics 2013).

Per direction, every face is projected onto the plane ⊥ ``ω`` (basis of
:func:`harness.winding.projection_basis`, ``u × v = ω``, so front faces project
counter-clockwise). For a front face ``f`` and any other face ``g`` whose projected
box overlaps ``f``'s (a uniform grid of the projected boxes finds them), the part
of ``f`` that ``g`` hides is

    H = proj(f) ∩ proj(g) ∩ {z_g − z_f > DEPTH_TOL},

with ``z`` the depth along ``ω`` of each face's plane: a depth difference is
linear over the plane, so ``H`` is convex, and faces that cut through each other
are exact too. ``g`` lies in exactly the ancestors of ``f`` at depths ≤
``depth(LCA(f, g))`` (the O(1) range minimum of :mod:`harness.vpa`), so a point
of ``f`` is visible in the ancestor at depth ``d`` iff no piece with LCA depth
≥ ``d`` covers it. The pieces are therefore subtracted from ``f``'s visible
region (disjoint convex polygons, :func:`harness.exact_clip.subtract`) in
decreasing LCA depth; after each level the drop of the visible area is a ``−Δ``
at that LCA, and ``+a_f·ω`` goes to the leaf: the same pre-order subtree sums as
the ray engine turn these into every cluster's VPA. A face's visible area is
``a_f·ω`` times its visible fraction of the projected triangle, so an unhidden
face counts exactly ``a_f·ω``. A cluster none of whose faces keeps visible area
has VPA exactly 0 (a visible-face count is carried like the ray engine's
visible-sample count).

Conventions, in normalised mesh units (meshes are normalised, so these are scale-,
translation- and rotation-invariant):

* ``g`` hides only where it is nearer by more than ``DEPTH_TOL`` (coincident
  faces do not hide each other, as the rays' launch offset also ensures);
* faces with ``|a·ω| <= EDGE_ON·|a|`` are edge-on: they hide a region of no area
  and are skipped as occluders; an edge-on front face counts its ``a_f·ω``;
* pieces of area at most ``TINY`` of the face's projected area are dropped.

Each direction is computed by one thread, sequentially, so results do not
depend on the thread count.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator

import numba
import numpy as np

from harness.errors import HarnessError
from harness.exact_clip import area, clip_keep, subtract
from harness.mesh import Mesh
from harness.tree import ClusterTree

log = logging.getLogger(__name__)

DEPTH_TOL = 1e-12
"""A face hides another only where it is nearer by more than this (normalised units)."""
EDGE_ON = 1e-12
"""Faces with ``|a·ω| <= EDGE_ON·|a|`` are edge-on."""
TINY = 1e-13
"""Pieces with at most this fraction of the face's projected area are dropped."""
STATS = ("pairs", "pieces", "front_faces")
"""Per-direction counters: (face, occluder) pairs clipped, hiding pieces kept, front faces."""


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
            faces = np.empty(count[g * g], np.int64)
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


@numba.njit(cache=True, nogil=True)
def _cells(xs, ys, x0, y0, hx, hy, g):
    i0 = min(g - 1, max(0, int((xs.min() - x0) / hx)))
    i1 = min(g - 1, max(0, int((xs.max() - x0) / hx)))
    k0 = min(g - 1, max(0, int((ys.min() - y0) / hy)))
    k1 = min(g - 1, max(0, int((ys.max() - y0) / hy)))
    return i0, i1, k0, k1


@numba.njit(cache=True, nogil=True)
def _piece(px, py, pz, nrm, f, g, buf, hp):
    """Hiding piece ``H = proj(f) ∩ proj(g) ∩ {z_g − z_f > DEPTH_TOL}``, in coordinates
    relative to ``f``'s first corner: its four lines (g's edges, counter-clockwise, and the
    depth line) as rows ``(A, B, C)`` of ``hp`` (inside: ``A x + B y + C >= 0``), and its
    vertices in ``buf[0], buf[1]`` (``buf`` (5, 8)). Returns the vertex count
    (0 if empty); ``buf[4]`` is scratch."""
    ox, oy, oz = px[f, 0], py[f, 0], pz[f, 0]
    for e in range(3):
        k0 = e if nrm[g, 2] > 0.0 else 2 - e  # counter-clockwise
        k1 = (e + 1) % 3 if nrm[g, 2] > 0.0 else (4 - e) % 3
        x0, y0 = px[g, k0] - ox, py[g, k0] - oy
        x1, y1 = px[g, k1] - ox, py[g, k1] - oy
        hp[e, 0], hp[e, 1] = -(y1 - y0), x1 - x0
        hp[e, 2] = (y1 - y0) * x0 - (x1 - x0) * y0
    # depth planes z(x, y) = z0 − (nu (x − x0) + nv (y − y0)) / nw; f's through the origin
    gx0, gy0 = px[g, 0] - ox, py[g, 0] - oy
    au, av = nrm[g, 0] / nrm[g, 2], nrm[g, 1] / nrm[g, 2]
    bu, bv = nrm[f, 0] / nrm[f, 2], nrm[f, 1] / nrm[f, 2]
    hp[3, 0], hp[3, 1] = bu - au, bv - av
    hp[3, 2] = (pz[g, 0] - oz) + au * gx0 + av * gy0 - DEPTH_TOL
    ax, ay = buf[0], buf[1]
    bx, by = buf[2], buf[3]
    for k in range(3):
        ax[k], ay[k] = px[f, k] - ox, py[f, k] - oy
    n = 3
    vals = buf[4]
    for e in range(4):
        for i in range(n):
            vals[i] = hp[e, 0] * ax[i] + hp[e, 1] * ay[i] + hp[e, 2]
        n = clip_keep(ax, ay, n, vals, bx, by)
        if n < 3:
            return 0
        for i in range(n):
            ax[i], ay[i] = bx[i], by[i]
    return n


@numba.njit(cache=True, nogil=True)
def _lca(st, lg, i, j):
    """Depth and split of ``LCA`` of the leaves at distinct DFS positions ``i``, ``j``."""
    if i > j:
        i, j = j, i
    k = lg[j - i]
    m = min(st[k, i], st[k, j - (1 << k)])
    return m >> 32, m & 0xFFFFFFFF


@numba.njit(cache=True, nogil=True)
def _direction(tri, an, mag, frame, st, lg, leaf_slot, split_slot, val, cnt, stats):
    """One direction: every front face's ``+a_f·ω`` at its leaf slot and ``−Δ`` at the LCA
    slots of its hiders, into the pre-order rows ``val``, ``cnt``; ``stats`` (STATS)."""
    px, py, pz, nrm, live = _project(tri, an, mag, frame)
    x0, y0, hx, hy, g, cstart, cfaces = _grid(px, py, live)
    n_f = len(tri)
    stamp = np.full(n_f, -1, np.int64)
    zlo, zhi = np.empty(n_f), np.empty(n_f)
    bx0, bx1, by0, by1 = np.empty(n_f), np.empty(n_f), np.empty(n_f), np.empty(n_f)
    for f in range(n_f):
        zlo[f], zhi[f] = pz[f].min(), pz[f].max()
        bx0[f], bx1[f], by0[f], by1[f] = px[f].min(), px[f].max(), py[f].min(), py[f].max()
    buf = np.empty((5, 8))
    hp = np.empty((4, 3))
    scratch = np.empty((7, 64))
    pcap = 64
    php = np.empty((pcap, 4, 3))
    pbox = np.empty((pcap, 4))
    plev = np.empty(pcap, np.int64)
    psplit = np.empty(pcap, np.int64)
    vis = np.empty((2, 64))
    vstart = np.zeros(16, np.int64)
    tmp = np.empty((2, 64))
    tstart = np.zeros(16, np.int64)
    tx, ty = np.empty(3), np.empty(3)
    for f in range(n_f):
        w_f = nrm[f, 2]
        if not w_f > 0.0:
            continue
        stats[2] += 1
        x = leaf_slot[f]
        val[x] += w_f
        cnt[x] += 1
        if not live[f]:
            continue
        i0, i1, k0, k1 = _cells(px[f], py[f], x0, y0, hx, hy, g)
        fx0, fx1, fy0, fy1 = bx0[f], bx1[f], by0[f], by1[f]
        for k in range(3):
            tx[k], ty[k] = px[f, k] - px[f, 0], py[f, k] - py[f, 0]
        a_full = area(tx, ty, 3)
        if not a_full > 0.0:
            continue
        tiny = TINY * a_full
        n_p = 0
        for i in range(i0, i1 + 1):
            for k in range(k0, k1 + 1):
                c = i * g + k
                for q in range(cstart[c], cstart[c + 1]):
                    h = cfaces[q]
                    if h == f or stamp[h] == f:
                        continue
                    stamp[h] = f
                    if (
                        bx1[h] <= fx0 or bx0[h] >= fx1 or by1[h] <= fy0 or by0[h] >= fy1
                        or zhi[h] <= zlo[f] + DEPTH_TOL
                    ):  # fmt: skip
                        continue
                    stats[0] += 1
                    m = _piece(px, py, pz, nrm, f, h, buf, hp)
                    if m == 0 or area(buf[0], buf[1], m) <= tiny:
                        continue
                    if n_p == pcap:
                        pcap *= 2
                        php, pbox, plev, psplit = _grow(php, pbox, plev, psplit, pcap)
                    php[n_p] = hp
                    pbox[n_p, 0], pbox[n_p, 1] = buf[0, :m].min(), buf[0, :m].max()
                    pbox[n_p, 2], pbox[n_p, 3] = buf[1, :m].min(), buf[1, :m].max()
                    plev[n_p], psplit[n_p] = _lca(st, lg, f, h)
                    n_p += 1
        if n_p == 0:
            continue
        stats[1] += n_p
        order = np.argsort(-plev[:n_p], kind="mergesort")
        vis[0, :3], vis[1, :3] = tx, ty
        vstart[0], vstart[1] = 0, 3
        n_vis = 1
        scale = w_f / a_full
        before = w_f
        r = 0
        while r < n_p:
            lev = plev[order[r]]
            node = split_slot[psplit[order[r]]]
            left = a_full
            while r < n_p and plev[order[r]] == lev:
                p = order[r]
                r += 1
                if n_vis == 0:
                    continue
                tmp, tstart, n_vis, left = subtract(
                    vis, vstart, n_vis, php[p], 4, pbox[p], tmp, tstart, tiny, scratch
                )
                vis, tmp = tmp, vis
                vstart, tstart = tstart, vstart
            after = left * scale if n_vis else 0.0
            val[node] -= before - after
            if n_vis == 0:
                cnt[node] -= 1
                break
            before = after


@numba.njit(cache=True, nogil=True)
def _grow(php, pbox, plev, psplit, cap):
    n = len(plev)
    a, b = np.empty((cap, 4, 3)), np.empty((cap, 4))
    a[:n], b[:n] = php, pbox
    c, d = np.empty(cap, np.int64), np.empty(cap, np.int64)
    c[:n], d[:n] = plev, psplit
    return a, b, c, d


@numba.njit(cache=True, parallel=True)
def _block(tri, an, mag, frames, st, lg, leaf_slot, split_slot, right_at, val_t, cnt_t, stats):
    """Directions of ``frames`` (d, 3, 3) in parallel, one thread each, into the pre-order
    rows of ``val_t``, ``cnt_t`` (d, C), then their subtree sums."""
    for j in numba.prange(len(frames)):
        _direction(tri, an, mag, frames[j], st, lg, leaf_slot, split_slot, val_t[j], cnt_t[j],
                   stats[j])  # fmt: skip
        v, n = val_t[j], cnt_t[j]
        for x in range(len(right_at) - 1, -1, -1):
            b = right_at[x]
            if b >= 0:
                v[x] += v[x + 1] + v[b]
                n[x] += n[x + 1] + n[b]


def exact_blocks(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    threads: int = 2,
    block: int = 32,
    *,
    with_counts: bool = False,
) -> Iterator[tuple[slice, np.ndarray, np.ndarray | None, int]]:
    """Exact VPA of every cluster, one block of directions at a time.

    Parameters, yields: as :func:`harness.vpa.vpa_blocks`, except that the counts are
    visible faces (faces with visible area left in the cluster) and the last item is the
    number of (face, occluder) pairs clipped.
    """
    from harness.vpa import check_dirs
    from harness.vpa.engine import write_out
    from harness.vpa.tree_queries import lca_table, preorder

    if tree.n_faces != mesh.n_faces:
        raise HarnessError(
            f"vpa: tree has {tree.n_faces} faces but mesh {mesh.name} has {mesh.n_faces}"
        )
    d = check_dirs(dirs)
    tr = tree
    tri = np.ascontiguousarray(mesh.triangles[tr.order])
    an = np.ascontiguousarray(mesh.area_normals[tr.order])
    mag = np.ascontiguousarray(mesh.areas[tr.order])
    st, lg, split_node = lca_table(tr.left, tr.right, tr.end, tr.depth, tr.n_faces)
    node_at, right_at, leaf_slot, split_slot = preorder(
        tr.left, tr.right, tr.root, tr.n_faces, split_node
    )
    block = max(1, int(block))
    fr = frames(d)
    previous = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    try:
        for j0 in range(0, len(d), block):
            t0 = time.perf_counter()
            sl = slice(j0, min(j0 + block, len(d)))
            n_d = sl.stop - sl.start
            val_t = np.zeros((n_d, tr.n_nodes))
            cnt_t = np.zeros((n_d, tr.n_nodes), np.int32)
            stats = np.zeros((n_d, len(STATS)), np.int64)
            _block(tri, an, mag, np.ascontiguousarray(fr[sl]), st, lg, leaf_slot, split_slot,
                   right_at, val_t, cnt_t, stats)  # fmt: skip
            val = np.empty((tr.n_nodes, n_d))
            cnt = np.empty((tr.n_nodes, n_d) if with_counts else (0, 0), np.int32)
            write_out(val_t, cnt_t, node_at, val, cnt, with_counts, 0, tr.n_nodes)
            pairs = int(stats[:, 0].sum())
            log.debug(
                "%s: directions %d..%d exact, %d pairs clipped, %d pieces in %.2f s",
                mesh.name, sl.start, sl.stop - 1, pairs, int(stats[:, 1].sum()),
                time.perf_counter() - t0,
            )  # fmt: skip
            yield sl, val, cnt if with_counts else None, pairs
    finally:
        numba.set_num_threads(previous)


def exact_vpa(
    mesh: Mesh, tree: ClusterTree, dirs: np.ndarray, threads: int = 2, block: int = 32
) -> np.ndarray:
    """Exact VPA of every cluster in every direction, ``(C, D)`` float64."""
    return np.concatenate(
        [v for _, v, _, _ in exact_blocks(mesh, tree, dirs, threads, block)], axis=1
    )
