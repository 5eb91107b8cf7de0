"""Exact visible projected area of every cluster in every direction (estimator ``exact``).

The same quantity as the ray estimators (:mod:`harness.vpa`): ``VPA_C(ω)`` is the
projected area of the points of ``C``'s front-facing faces (``a_f·ω > 0``) whose
nearest face of ``C`` towards the viewer (along ``+ω``, the way the rays go) is their
own; here computed to float64 rounding instead of sampled, after Auzinger, Wimmer
and Jeschke, "Analytic Visibility on the GPU" (Eurographics 2013).

Per direction, every face is projected onto the plane ⊥ ``ω`` (basis of
:func:`harness.winding.projection_basis`, ``u × v = ω``, so front faces project
counter-clockwise). For a front face ``f`` and any other face ``g`` whose projected
box overlaps ``f``'s (a uniform grid of the projected boxes finds them,
:mod:`harness.exact_candidates`), the part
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
from harness.exact_candidates import (
    DEPTH_TOL,
    _boxes,
    _candidates,
    _grid,
    _project,
    frames,
)
from harness.exact_clip import area, box_of, clip_keep, subtract
from harness.mesh import Mesh
from harness.tree import ClusterTree

log = logging.getLogger(__name__)

TINY = 1e-13
"""Pieces with at most this fraction of the face's projected area are dropped."""
STATS = ("pairs", "pieces", "front_faces", "candidates")
"""Per-direction counters: (face, occluder) pairs clipped, hiding pieces kept, front faces,
candidate occluders (those a face's early stop spares are not clipped)."""


@numba.njit(cache=True, nogil=True, inline="always")
def _outside(px, py, nrm, f, g, ox, oy):
    """True if ``proj(g)`` lies outside an edge of ``proj(f)`` (coordinates relative to
    ``(ox, oy)``)."""
    for e in range(3):
        k0 = e if nrm[f, 2] > 0.0 else 2 - e
        k1 = (e + 1) % 3 if nrm[f, 2] > 0.0 else (4 - e) % 3
        x0, y0 = px[f, k0] - ox, py[f, k0] - oy
        ex, ey = px[f, k1] - ox - x0, py[f, k1] - oy - y0
        hi = -np.inf
        for k in range(3):
            hi = max(hi, ex * (py[g, k] - oy - y0) - ey * (px[g, k] - ox - x0))
        if hi <= 0.0:
            return True
    return False


@numba.njit(cache=True, nogil=True, inline="always")
def _piece(proj, f, g, buf, lines, hp):
    """Hiding piece ``H = proj(f) ∩ proj(g) ∩ {z_g − z_f > DEPTH_TOL}`` of the projected faces
    ``proj = (px, py, pz, nrm, slope)``, in coordinates relative to ``f``'s first corner: of
    its four lines (g's edges, counter-clockwise, and
    the depth line; rows ``(A, B, C)``, inside ``A x + B y + C >= 0``) the ``hn`` that cut
    ``proj(f)`` into ``hp[:hn]`` (the others hold on all of it, so within ``proj(f)`` they
    change nothing), and its vertices in ``buf[0], buf[1]`` (``buf`` (5, 8), ``buf[4]``
    scratch; ``lines`` (4, 3) scratch). Returns ``(n, hn)``: the vertex count (0 if empty)
    and the lines kept (0: ``H`` is all of ``proj(f)``)."""
    px, py, pz, nrm, slope = proj
    ox, oy, oz = px[f, 0], py[f, 0], pz[f, 0]
    for e in range(3):
        k0 = e if nrm[g, 2] > 0.0 else 2 - e  # counter-clockwise
        k1 = (e + 1) % 3 if nrm[g, 2] > 0.0 else (4 - e) % 3
        x0, y0 = px[g, k0] - ox, py[g, k0] - oy
        x1, y1 = px[g, k1] - ox, py[g, k1] - oy
        lines[e, 0], lines[e, 1] = -(y1 - y0), x1 - x0
        lines[e, 2] = (y1 - y0) * x0 - (x1 - x0) * y0
        hi = -np.inf
        for k in range(3):
            hi = max(
                hi, lines[e, 0] * (px[f, k] - ox) + lines[e, 1] * (py[f, k] - oy) + lines[e, 2]
            )
        if hi <= 0.0:  # proj(f) outside this edge of proj(g)
            return 0, 0
    if _outside(px, py, nrm, f, g, ox, oy):
        return 0, 0
    # depth planes z(x, y) = z0 − (su (x − x0) + sv (y − y0)); f's through the origin
    gx0, gy0 = px[g, 0] - ox, py[g, 0] - oy
    au, av = slope[g, 0], slope[g, 1]
    lines[3, 0], lines[3, 1] = slope[f, 0] - au, slope[f, 1] - av
    lines[3, 2] = (pz[g, 0] - oz) + au * gx0 + av * gy0 - DEPTH_TOL
    for k in range(3):
        buf[0, k], buf[1, k] = px[f, k] - ox, py[f, k] - oy
    n = 3
    hn = 0
    for e in range(4):
        lo = 0.0
        for i in range(n):
            buf[4, i] = lines[e, 0] * buf[0, i] + lines[e, 1] * buf[1, i] + lines[e, 2]
            lo = min(lo, buf[4, i])
        if lo >= 0.0:
            continue
        hp[hn, 0], hp[hn, 1], hp[hn, 2] = lines[e, 0], lines[e, 1], lines[e, 2]
        hn += 1
        n = clip_keep(buf, n)
        if n < 3:
            return 0, 0
        for i in range(n):
            buf[0, i], buf[1, i] = buf[2, i], buf[3, i]
    return n, hn


@numba.njit(cache=True, nogil=True, inline="always")
def _sort_desc(key, idx, n):
    """``idx[:n]`` reordered by decreasing ``key[idx]`` (insertion sort: the lists are short;
    stable, so the order is deterministic)."""
    for a in range(1, n):
        v = idx[a]
        kv = key[v]
        b = a - 1
        while b >= 0 and key[idx[b]] < kv:
            idx[b + 1] = idx[b]
            b -= 1
        idx[b + 1] = v


@numba.njit(cache=True, nogil=True, inline="always")
def _start(px, py, f, vis):
    """``f``'s projected triangle, relative to its first corner, as the only polygon of the
    flat list ``vis = (poly, start, area, box)``; returns its area."""
    poly, start, parea, pbox = vis
    for k in range(3):
        poly[0, k], poly[1, k] = px[f, k] - px[f, 0], py[f, k] - py[f, 0]
    start[0], start[1] = 0, 3
    parea[0] = area(poly[0], poly[1], 3)
    box_of(poly[0], poly[1], 3, pbox[0])
    return parea[0]


@numba.njit(cache=True, nogil=True, inline="always")
def _level(proj, f, cand, cidx, n_c, r, work, pieces, tiny):
    """The hiding pieces (:func:`_piece`) of ``f``'s candidates ``cand[cidx[r:n_c]]`` at the
    LCA depth of ``cand[cidx[r]]``, those of area above ``tiny``, as lines and box into
    ``pieces = (php (P, 4, 3), phn (P,), pbox (P, 4))``; ``work = (buf, lines, hp)`` scratch.
    Returns the next ``r``, the piece count and whether a piece hides all of ``f`` (then
    the level's remaining candidates are not clipped)."""
    buf, lines, hp = work
    php, phn, pbox = pieces
    lev = cand[cidx[r], 1]
    n_p = 0
    while r < n_c and cand[cidx[r], 1] == lev:
        h = cand[cidx[r], 0]
        r += 1
        m, hn = _piece(proj, f, h, buf, lines, hp)
        if m == 0:
            continue
        if hn == 0:  # hides all of f
            return r, n_p, True
        if area(buf[0], buf[1], m) <= tiny:
            continue
        for e in range(hn):
            php[n_p, e, 0], php[n_p, e, 1], php[n_p, e, 2] = hp[e, 0], hp[e, 1], hp[e, 2]
        phn[n_p] = hn
        box_of(buf[0], buf[1], m, pbox[n_p])
        n_p += 1
    return r, n_p, False


@numba.njit(cache=True, nogil=True, inline="always")
def _cut(vis, tmp, n_vis, pieces, n_p, tiny, scratch):
    """The flat polygon list ``vis`` (``n_vis`` polygons) minus the first ``n_p`` of
    ``pieces`` (:func:`_level`), ``tmp`` the other list (:func:`harness.exact_clip.subtract`
    swaps them). Returns both lists, the polygon count and area left."""
    php, phn, pbox = pieces
    left = 0.0
    for p in range(n_p):
        if n_vis == 0:
            break
        tmp, n_vis, left = subtract(vis, n_vis, (php[p], phn[p], pbox[p]), tmp, tiny, scratch)
        vis, tmp = tmp, vis
    return vis, tmp, n_vis, left


@numba.njit(cache=True, nogil=True)
def _direction(faces, frame, lca, slots, out):
    """One direction (``frame`` (3, 3)) of the faces ``(tri, an, mag)``: every front face's
    ``+a_f·ω`` at its leaf slot and ``−Δ`` at the LCA slots of its hiders into the
    pre-order rows ``val``, ``cnt`` of ``out = (val, cnt, stats)``, ``stats`` (STATS);
    ``lca = (st, lg)``, ``slots = (leaf_slot, split_slot)`` (:mod:`harness.vpa.tree_queries`).

    A face's candidate occluders are ordered by decreasing LCA depth and clipped one
    level at a time; once nothing of the face is left, the shallower levels are not
    clipped (it is hidden in every ancestor above)."""
    tri, an, mag = faces
    leaf_slot, split_slot = slots
    val, cnt, stats = out
    px, py, pz, nrm, live = _project(tri, an, mag, frame)
    grid = _grid(px, py, live)
    box, slope = _boxes(px, py, pz, nrm, live)
    proj = (px, py, pz, nrm, slope)
    n_f = len(tri)
    stamp = np.full(n_f, -1, np.int64)
    work = (np.empty((5, 8)), np.empty((4, 3)), np.empty((4, 3)))
    scratch = np.empty((8, 64))
    cand = np.empty((64, 3), np.int64)
    cidx = np.empty(64, np.int64)
    pieces = (np.empty((64, 4, 3)), np.empty(64, np.int64), np.empty((64, 4)))
    vis = (np.empty((2, 64)), np.zeros(16, np.int64), np.empty(15), np.empty((15, 4)))
    tmp = (np.empty((2, 64)), np.zeros(16, np.int64), np.empty(15), np.empty((15, 4)))
    for f in range(n_f):
        w_f = nrm[f, 2]
        if not w_f > 0.0:
            continue
        stats[2] += 1
        val[leaf_slot[f]] += w_f
        cnt[leaf_slot[f]] += 1
        if not live[f]:
            continue
        a_full = _start(px, py, f, vis)
        if not a_full > 0.0:
            continue
        cand, n_c = _candidates(f, proj, box, grid, stamp, lca, cand)
        if n_c == 0:
            continue
        stats[3] += n_c
        if n_c > len(cidx):
            n = len(cand)
            cidx = np.empty(n, np.int64)
            pieces = (np.empty((n, 4, 3)), np.empty(n, np.int64), np.empty((n, 4)))
        for r in range(n_c):
            cidx[r] = r
        _sort_desc(cand[:, 1], cidx, n_c)
        tiny = TINY * a_full
        scale = w_f / a_full
        n_vis = 1
        before = w_f
        r = 0
        while r < n_c:
            node = split_slot[cand[cidx[r], 2]]
            r0 = r
            r, n_p, whole = _level(proj, f, cand, cidx, n_c, r, work, pieces, tiny)
            stats[0] += r - r0
            if whole:
                n_vis = 0
            elif n_p == 0:
                continue
            stats[1] += n_p + whole
            vis, tmp, n_vis, left = _cut(vis, tmp, n_vis, pieces, n_p, tiny, scratch)
            after = left * scale if n_vis else 0.0
            val[node] -= before - after
            if n_vis == 0:
                cnt[node] -= 1
                break
            before = after


@numba.njit(cache=True, parallel=True)
def _block(faces, frames, lca, slots, right_at, out):
    """Directions of ``frames`` (d, 3, 3) in parallel, one thread each, into the pre-order
    rows of ``out = (val_t, cnt_t, stats)`` (d, C), (d, C), (d, STATS), then their subtree
    sums; ``faces``, ``lca``, ``slots`` as :func:`_direction`."""
    val_t, cnt_t, stats = out
    for j in numba.prange(len(frames)):
        _direction(faces, frames[j], lca, slots, (val_t[j], cnt_t[j], stats[j]))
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
            _block((tri, an, mag), np.ascontiguousarray(fr[sl]), (st, lg),
                   (leaf_slot, split_slot), right_at, (val_t, cnt_t, stats))  # fmt: skip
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
