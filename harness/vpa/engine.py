"""The shared-ray VPA engine: one ray per (sample, direction) serves every cluster on the
sample's face's chain (the method is described in :mod:`harness.vpa`).

Per block of directions: :func:`front_pairs` lists the front-facing (direction, face)
pairs; :func:`_shared_walk` traces their rays in packets of 8 through embree, whose filter
:func:`_shared_filter` keeps each ray's deepest hiding cluster; :func:`_rows` adds ``−w``
there and turns these and the leaves' ``+w`` (:func:`harness.vpa.leaves.leaf_vpa`) into
per-cluster sums, one row per direction over the internal nodes in pre-order
(:func:`internal_rows`), which :func:`_write_nodes` copies into (C, d) by node id unless
the caller reads the rows in place (``pre_order``). :class:`Setup` holds what the walks
read, also for the oracle (:mod:`harness.vpa.naive`).
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import Callable, Iterator

import numba
import numpy as np

from harness.embree import (
    CONTEXT_HEADER,
    HIT_PRIM_ID,
    PACKET,
    RAY_ID,
    RAY_TFAR,
    aligned,
    filter_arguments,
    intersect_packet,
    packet_buffer,
    ptr_f32,
    ptr_f64,
    ptr_i8,
    ptr_i32,
    ptr_i64,
    ptr_u32,
    set_lane,
)
from harness.errors import HarnessError
from harness.mesh import Mesh
from harness.rays import RayScene, launch_distance
from harness.tree import ClusterTree
from harness.vpa import VpaRows, check_dirs, check_estimator, sample_points
from harness.vpa.leaves import area_dot, leaf_vpa
from harness.vpa.tree_queries import (
    BOX_PAD,
    box_exit,
    cluster_boxes,
    deciding,
    kid_boxes,
    lca_table,
    preorder,
    table_shift,
)

log = logging.getLogger(__name__)

MAX_RAYS = 1 << 25
"""Rays traced at once (bounds memory: one int32 result per ray)."""
TRACE_DIRS = 8
"""Directions whose front-facing pairs and rays' splits are held at once (an int32 each:
about 16 bytes per face and direction)."""
TILE_FACES = 4096
"""Faces (consecutive DFS positions) per work item of the walk, at most: an item traces
the rays of its faces in every direction of a chunk, so the tables and the part of the
scene around those faces are read by each direction while they are in cache."""


class Setup:
    """Everything the shared walk and the oracle (:mod:`harness.vpa.naive`) need, in flat
    arrays; per-face arrays in DFS order, so walks over neighbouring faces read neighbouring
    memory."""

    def __init__(self, mesh, tree, dirs, estimator, samples, seed):
        if tree.n_faces != mesh.n_faces:
            raise HarnessError(
                f"vpa: tree has {tree.n_faces} faces but mesh {mesh.name} has {mesh.n_faces}"
            )
        check_estimator(estimator, samples)
        self.dirs = check_dirs(dirs)
        # Rays travel along the float32 directions; float64 arithmetic uses those exact values.
        self.rdirs = self.dirs.astype(np.float32).astype(np.float64)
        self.k = int(samples)
        self.pts = np.ascontiguousarray(
            sample_points(mesh, estimator, samples, seed)[tree.order].reshape(-1, 3)
        )
        self.af = np.ascontiguousarray(mesh.area_normals[tree.order])
        self.box = cluster_boxes(mesh, tree)
        self.launch = launch_distance(mesh)


# ---------------------------------------------------------------------------- shared walk


@numba.njit(cache=True, nogil=True)
def _count_front(af, dirs, counts, j0, j1):
    """``counts[j]``: the faces with ``a_f·ω_j > 0``, for directions j0..j1-1."""
    for j in range(j0, j1):
        n = 0
        for i in range(len(af)):
            if area_dot(af, i, dirs[j]) > 0.0:
                n += 1
        counts[j] = n


@numba.njit(cache=True, nogil=True)
def _fill_front(af, dirs, starts, pp, j0, j1):
    """The DFS positions of those faces, direction j's from ``starts[j]``, for j0..j1-1."""
    for j in range(j0, j1):
        n = starts[j]
        for i in range(len(af)):
            if area_dot(af, i, dirs[j]) > 0.0:
                pp[n] = i
                n += 1


def front_pairs(scene, af, dirs, jparts):
    """The front-facing (direction, face) pairs (``a_f·ω > 0``), direction-major: ``starts``
    ((d + 1,) int64, direction j's pairs are ``starts[j]..starts[j+1]-1``) and their DFS
    positions ``pp`` (int32; ``af`` in DFS order). The direction ranges ``jparts`` are counted
    and filled on the scene's threads."""
    counts = np.zeros(len(dirs), np.int64)
    pmap(scene, _count_front, jparts, af, dirs, counts)
    starts = np.concatenate([[0], np.cumsum(counts)])
    pp = np.empty(starts[-1], np.int32)
    pmap(scene, _fill_front, jparts, af, dirs, starts, pp)
    return starts, pp


# Filter context of the shared walk, in int64 / float64 words after embree's part: the
# tables (addresses and sizes), then per packet lane the walk's state.
_T_ST, _T_M, _T_LEVELS, _T_LG, _T_KID_BOX, _T_F, _T_SHIFT, _T_PAD, _T_LAUNCH, _T_SEEN = range(8, 18)
_LANES, _LANE = 24, 16
_L_POS, _L_SPLIT, _L_FIRST, _L_STOP, _L_P, _L_W = 0, 1, 2, 3, 4, 7
_SHARED_WORDS = _LANES + _LANE * PACKET
assert CONTEXT_HEADER == 8 * _T_ST


@numba.cfunc(numba.types.void(numba.types.int64), cache=True)
def _shared_filter(args):
    """Embree's callback for every candidate hit ``g`` of a shared ray from face ``f``
    (primitive ids are DFS positions).

    A hit inside ``nxt``'s subtree (DFS range ``first..stop-1``) raises d*: ``nxt`` becomes
    the LCA's child on ``f``'s side, and the hit is accepted with ``tfar`` set to the exit of
    ``nxt``'s box, so the rest of the ray is never traversed (no hit beyond it can be inside
    ``nxt``; nested boxes make each exit no farther than the last). Once ``nxt`` is ``f``
    itself nothing can change: ``tfar = 0`` ends the traversal. Every other candidate
    (``f`` itself, faces outside ``nxt``) is rejected.
    """
    valid, context, ray_f, ray_u, hit_u, n = filter_arguments(args)
    c = numba.carray(ptr_i64(context), _SHARED_WORDS)
    cf = numba.carray(ptr_f64(context), _SHARED_WORDS)
    m, shift = c[_T_M], c[_T_SHIFT]
    st = numba.carray(ptr_i64(c[_T_ST]), (c[_T_LEVELS], m))  # (shift 32)
    st32 = numba.carray(ptr_u32(c[_T_ST]), (c[_T_LEVELS], m))  # (the uint32 table)
    lg = numba.carray(ptr_i8(c[_T_LG]), c[_T_F] + 1)
    kid_box = numba.carray(ptr_f32(c[_T_KID_BOX]), (2 * m, 8))
    kid_range = numba.carray(ptr_i32(c[_T_KID_BOX]), (2 * m, 8))  # (columns 6, 7)
    for i in range(n):
        if valid[i] != -1:
            continue
        c[_T_SEEN] += 1
        b = _LANES + _LANE * np.int64(ray_u[RAY_ID * n + i])
        fpos = c[b + _L_POS]
        g = np.int64(hit_u[HIT_PRIM_ID * n + i])  # the hit face's DFS position
        if g == fpos or not c[b + _L_FIRST] <= g < c[b + _L_STOP]:
            valid[i] = 0
            continue
        if shift == 32:
            _, split, side = deciding(st, lg, fpos, g, shift)
        else:
            _, split, side = deciding(st32, lg, fpos, g, shift)
        c[b + _L_SPLIT] = split
        row, rng = kid_box[2 * split + side], kid_range[2 * split + side]
        if rng[7] - rng[6] == 1:  # the child on f's side is f
            ray_f[RAY_TFAR * n + i] = 0.0
            continue
        c[b + _L_FIRST], c[b + _L_STOP] = rng[6], rng[7]
        exit_p = box_exit(cf[b + _L_P : b + _L_P + 3], cf[b + _L_W : b + _L_W + 3], row)
        ray_f[RAY_TFAR * n + i] = exit_p - cf[_T_LAUNCH] + cf[_T_PAD]


@numba.njit(cache=True, nogil=True)
def _shared_walk(  # noqa: PLR0913 (kernel on flat arrays)
    fn_packet, scene, filter_fn, tables, starts, pp, k, split, base, pts, rdirs, launch, pad,
    r0, r1,
):  # fmt: skip
    """Trace rays r0..r1-1 of the block's (pair, sample) list; ``split[r - base]`` gets the
    split of the LCA of the ray's face and its deciding hit (-1 if nothing is hit): that LCA
    is the deepest cluster hiding the sample. Returns the number of candidate hits the
    filter examined.

    One traversal per ray, in coherent packets of 8 neighbouring rays (same direction,
    neighbouring faces in DFS order); :func:`_shared_filter` sees every hit along the ray
    and keeps d*, so no ray is re-cast. Ray ``r`` is sample ``r % k`` of pair ``r // k``
    (:func:`front_pairs`); ``pts`` and the scene's primitive ids are in DFS order.
    """
    c, context = aligned(_SHARED_WORDS, np.int64, 64)
    cf = c.view(np.float64)
    c[0] = -1  # embree's instance ids: none
    c[_T_ST : _T_SHIFT + 1] = tables
    cf[_T_PAD], cf[_T_LAUNCH] = pad, launch
    pk, pu, valid, addr = packet_buffer(filter_fn, np.int64(context))
    pair, sample = r0 // k, r0 % k
    j = np.searchsorted(starts, pair, side="right") - 1
    for q in range(r0, r1, PACKET):
        m = min(PACKET, r1 - q)
        for lane in range(m):
            while pair >= starts[j + 1]:
                j += 1
            fpos = pp[pair]
            w = rdirs[j]
            p = pts[fpos * k + sample]
            sample += 1
            if sample == k:
                pair, sample = pair + 1, 0
            b = _LANES + _LANE * lane
            c[b + _L_POS], c[b + _L_SPLIT] = fpos, -1
            c[b + _L_FIRST], c[b + _L_STOP] = 0, c[_T_F]
            for i in range(3):
                cf[b + _L_P + i] = p[i]
                cf[b + _L_W + i] = w[i]
            o0, o1, o2 = p[0] + launch * w[0], p[1] + launch * w[1], p[2] + launch * w[2]
            set_lane(pk, pu, valid, lane, o0, o1, o2, w[0], w[1], w[2], np.inf)
        intersect_packet(fn_packet, scene, valid, addr, m)
        for lane in range(m):
            split[q + lane - base] = c[_LANES + _LANE * lane + _L_SPLIT]
    return c[_T_SEEN]


@numba.njit(cache=True, nogil=True)
def _walk_tile(  # noqa: PLR0913 (kernel on flat arrays)
    fn_packet, scene, filter_fn, tables, starts, pp, k, split, base, pts, rdirs, launch, pad,
    segs,
):  # fmt: skip
    """:func:`_shared_walk` of each ray range ``segs[i, 0]..segs[i, 1]-1`` in turn (one
    work item of :func:`tile_items`); returns the candidate hits the filter examined."""
    seen = 0
    for i in range(segs.shape[0]):
        seen += _shared_walk(
            fn_packet, scene, filter_fn, tables, starts, pp, k, split, base, pts, rdirs,
            launch, pad, segs[i, 0], segs[i, 1],
        )  # fmt: skip
    return seen


def tile_items(starts, pp, k: int, ja: int, jb: int, n_faces: int, threads: int) -> list:
    """Work items of the walk over directions ``ja..jb-1`` (:func:`front_pairs`'s
    ``starts``, ``pp``; ``k`` rays per pair): the faces cut into tiles of consecutive DFS
    positions, at most :data:`TILE_FACES` each and 16 per thread at least (so walks of
    uneven length balance), each item a tile's ray ranges, one per direction, as a
    ``((m, 2) int64,)`` tuple for :func:`_walk_tile`."""
    n_tiles = max(16 * threads, -(-n_faces // TILE_FACES))
    cuts = np.linspace(0, n_faces, n_tiles + 1).astype(np.int64)
    # per direction, the first pair of each tile (a direction's positions ascend)
    at = np.stack(
        [starts[j] + np.searchsorted(pp[starts[j] : starts[j + 1]], cuts) for j in range(ja, jb)]
    ) * k  # fmt: skip
    items = []
    for t in range(n_tiles):
        segs = np.stack([at[:, t], at[:, t + 1]], axis=1)
        segs = segs[segs[:, 1] > segs[:, 0]]
        if len(segs):
            items.append((segs,))
    return items


@numba.njit(cache=True)
def internal_rows(node_at, right_at, split_slot, n_faces):
    """The engine's rows: the internal nodes in pre-order (:func:`preorder`'s slots without
    the leaves, which :func:`harness.vpa.leaves.leaf_vpa` gives).

    Returns
    -------
    kids : (max(F - 1, 0), 2) int32
        Each internal row's left and right child: its row, or ``-1 - p`` for the leaf at DFS
        position ``p``.
    split_row : (max(F - 1, 1),) int32
        The row of the node owning each split.
    inner : (max(F - 1, 0),) int64
        The node id of each row.
    """
    C = len(node_at)
    rank = np.empty(C, np.int64)
    n_in, n_leaf = 0, 0
    for x in range(C):
        if node_at[x] >= n_faces:
            rank[x] = n_in
            n_in += 1
        else:  # (leaves come in DFS order)
            rank[x] = -1 - n_leaf
            n_leaf += 1
    kids = np.empty((n_in, 2), np.int32)  # (rows and positions < F < 2**31)
    inner = np.empty(n_in, np.int64)
    for x in range(C):
        y = rank[x]
        if y >= 0:
            kids[y, 0], kids[y, 1] = rank[x + 1], rank[right_at[x]]
            inner[y] = node_at[x]
    return kids, rank[split_slot].astype(np.int32), inner


@numba.njit(cache=True)
def _child(desc, v, n, af, w, k):
    """VPA and count of a child: row ``desc``, or the leaf at DFS position ``-1 - desc``."""
    if desc >= 0:
        return v[desc], n[desc]
    return leaf_vpa(af, -1 - desc, w, k)


@numba.njit(cache=True, nogil=True)
def _rows(starts, pp, k, split, base, slots, af, dirs, val_t, cnt_t, j0, j1):  # noqa: PLR0913 (kernel on flat arrays)
    """Rows j0..j1-1 of the (d, F − 1) VPA accumulators of the internal nodes in pre-order
    (:func:`internal_rows`), from the block's rays (ray ``r``'s split at ``split[r - base]``).

    Per direction, with its visible-sample counts in a scratch row: ``−w`` at each hidden
    ray's deepest hiding cluster (the node of its ``split``), rays in (DFS position, sample)
    order; then the subtree sums, children (later rows) before parents, a leaf child's
    ``+w`` by :func:`harness.vpa.leaves.leaf_vpa`; then the VPA set to exactly 0 where no
    sample is visible (and clipped at 0). ``slots = (kids, split_row)``; ``cnt_t`` gets the
    counts if it has rows.
    """
    kids, split_row = slots
    n = np.empty(val_t.shape[1], np.int32)
    for j in range(j0, j1):
        v, w = val_t[j], dirs[j]
        v[:] = 0.0
        n[:] = 0
        for i in range(starts[j], starts[j + 1]):
            x = area_dot(af, pp[i], w) / k
            for r in range(i * k - base, (i + 1) * k - base):
                s = split[r]
                if s >= 0:
                    v[split_row[s]] -= x
                    n[split_row[s]] -= 1
        for y in range(len(kids) - 1, -1, -1):
            a, na = _child(kids[y, 0], v, n, af, w, k)
            b, nb = _child(kids[y, 1], v, n, af, w, k)
            v[y] += a + b
            n[y] += na + nb
        for y in range(len(v)):
            if n[y] == 0 or v[y] < 0.0:
                v[y] = 0.0
        if cnt_t.shape[0] > 0:
            cnt_t[j] = n


@numba.njit(cache=True, nogil=True)
def _write_nodes(val_t, cnt_t, inner, leaves, val, cnt, u0, u1):
    """Units u0..u1-1 of the (C, d) results by node id: first the internal rows of ``val_t``
    (and ``cnt_t``) at their nodes ``inner``, then the leaves, ``leaves = (order, af, dirs,
    k)`` (the face at each DFS position, area normals in DFS order)."""
    order, af, dirs, k = leaves
    n_in = len(inner)
    for u in range(u0, u1):
        for j in range(val.shape[1]):
            if u < n_in:
                y, m = val_t[j, u], cnt_t[j, u] if cnt_t.shape[0] > 0 else 0
                c = inner[u]
            else:
                c = order[u - n_in]
                y, m = leaf_vpa(af, u - n_in, dirs[j], k)
            val[c, j] = y
            if cnt.shape[0] > 0:
                cnt[c, j] = m


@numba.njit(cache=True, nogil=True)
def write_out(val_t, cnt_t, node_at, val, cnt, with_counts, x0, x1):
    """Slots x0..x1-1 of summed (d, C) pre-order accumulators of every node into the (C, d)
    results by node id (each node's whole row, so threads never share a cache line); VPA
    set to exactly 0 where no sample is visible (and clipped at 0), counts copied if
    ``with_counts``."""
    d = val.shape[1]
    for x in range(x0, x1):
        c = node_at[x]
        for j in range(d):
            y, m = val_t[j, x], cnt_t[j, x]
            val[c, j] = 0.0 if m == 0 or y < 0.0 else y
            if with_counts:
                cnt[c, j] = m


def _split(n: int, parts: int, align: int = 1) -> list[tuple[int, int]]:
    """Up to ``parts`` contiguous ranges covering 0..n-1, cut at multiples of ``align``."""
    units = -(-n // align)
    cuts = np.linspace(0, units, max(1, min(parts, units)) + 1).astype(np.int64) * align
    cuts[-1] = n
    return [(int(a), int(b)) for a, b in itertools.pairwise(cuts) if b > a]


def pmap(scene, kernel, ranges, *args):
    """``kernel(*args, lo, hi)`` for each range, on the scene's threads; results in order."""
    return scene.map(lambda r: kernel(*args, *r), ranges)


def ray_ranges(scene, n: int, r0: int = 0) -> list[tuple[int, int]]:
    """Ranges of rays r0..r0+n-1 for the threads: 16 per thread (at least 4096 rays each), so
    walks of uneven length balance (a thread idles at most one range's time at the end)."""
    return [(r0 + a, r0 + b) for a, b in _split(n, max(1, min(16 * scene.threads, n // 4096)))]


def _chunks(starts: np.ndarray, k: int) -> list[tuple[int, int]]:
    """Ranges of whole directions of at most :data:`MAX_RAYS` rays each (one direction at
    least); direction j has ``(starts[j + 1] - starts[j]) · k`` rays."""
    out, ja = [], 0
    for j in range(1, len(starts)):
        if j - 1 > ja and (starts[j] - starts[ja]) * k > MAX_RAYS:
            out.append((ja, j - 1))
            ja = j - 1
    return [*out, (ja, len(starts) - 1)] if len(starts) > 1 else out


def _trace_block(scene, setup, tables, slots, dblk, rblk, val_t, cnt_t, reuse):
    """The rays of one block of directions into the rows of ``val_t`` (and ``cnt_t``, if it
    has rows; :func:`_rows`), :data:`TRACE_DIRS` directions at a time, each in chunks of
    whole directions (:func:`_chunks`), in tiles of faces (:func:`tile_items`); returns the
    candidate hits seen. ``reuse`` (if given)
    is called once the first chunk is traced, before any row is written: the walk runs while
    the caller still reads the previous block's rows. The pair lists live only while their
    directions are traced."""
    threads = scene.threads
    k = setup.k
    seen = 0
    for c0 in range(0, len(dblk), TRACE_DIRS):
        c1 = min(c0 + TRACE_DIRS, len(dblk))
        dirs, rdirs = dblk[c0:c1], rblk[c0:c1]
        rows = (val_t[c0:c1], cnt_t[c0:c1] if cnt_t.shape[0] else cnt_t)
        starts, pp = front_pairs(scene, setup.af, dirs, _split(c1 - c0, threads))
        for ja, jb in _chunks(starts, k):
            r0, r1 = int(starts[ja]) * k, int(starts[jb]) * k
            split = np.empty(r1 - r0, np.int32)  # (splits < F - 1 < 2**31)
            walked = pmap(
                scene, _walk_tile, tile_items(starts, pp, k, ja, jb, len(setup.af), threads),
                scene.fn_packet, scene.handle, _shared_filter.address, tables, starts, pp, k,
                split, r0, setup.pts, rdirs, setup.launch, BOX_PAD,
            )  # fmt: skip
            seen += sum(walked)
            scene.count(r1 - r0)
            if c0 == 0 and ja == 0 and reuse is not None:
                reuse()
            jparts = [(ja + a, ja + b) for a, b in _split(jb - ja, threads)]
            pmap(scene, _rows, jparts, starts, pp, k, split, r0, slots, setup.af, dirs, *rows)
            del split  # (before the next chunk's)
        del starts, pp  # (before the next directions')
    return seen


def shared_blocks(  # noqa: PLR0913 (vpa_blocks's arguments)
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str,
    samples: int,
    seed: int,
    threads: int,
    block: int,
    with_counts: bool,
    reuse: Callable[[], None] | None,
    pre_order: bool = False,
) -> Iterator[tuple[slice, np.ndarray, np.ndarray | None, int]]:
    """:func:`harness.vpa.vpa_blocks` for the sampling estimators (``centroid``,
    ``stratified``): one shared ray per (sample, direction)."""
    setup = Setup(mesh, tree, dirs, estimator, samples, seed)
    if tree.n_faces * setup.k >= 2**31:
        raise HarnessError(f"vpa: {tree.n_faces} faces × {setup.k} samples overflow the counts")
    tr = tree
    st, lg, split_node = lca_table(tr.left, tr.right, tr.end, tr.depth, tr.n_faces, True)
    kid_box = kid_boxes(setup.box, tr.left, tr.right, split_node, tr.n_faces)
    setup.box = None  # the walk reads the children's rows of kid_box only
    node_at, right_at, _, split_slot = preorder(tr.left, tr.right, tr.root, tr.n_faces, split_node)
    kids, split_row, inner = internal_rows(node_at, right_at, split_slot, tr.n_faces)
    del node_at, right_at, split_slot, split_node
    n_rows = len(inner)
    if pre_order:
        inner = None  # (only for the copy by node id)
    slots = (kids, split_row)
    tables = np.array(
        [st.ctypes.data, st.shape[1], st.shape[0], lg.ctypes.data, kid_box.ctypes.data,
         tr.n_faces, table_shift(st)],
        np.int64,
    )  # fmt: skip
    block = max(1, int(block))
    shape = (min(block, len(setup.dirs)), n_rows)
    val_t = cnt_t = val = cnt = None
    with RayScene(mesh, threads, order=tr.order) as scene:
        # the walk needs neither the mesh's corner coordinates nor its centres (the setup and
        # the scene have their own copies): the cached ones go (a Mesh recomputes them on
        # demand, the same values), 96 B/face less while the blocks are traced
        for name in ("triangles", "centroids"):
            vars(mesh).pop(name, None)
        for j0 in range(0, len(setup.dirs), block):
            t0 = time.perf_counter()
            sl = slice(j0, min(j0 + block, len(setup.dirs)))
            d = sl.stop - sl.start
            if val_t is None or (pre_order and reuse is None):  # (the caller may keep rows)
                val_t = np.empty(shape)
                cnt_t = np.empty(shape if with_counts else (0, 0), np.int32)
            before = scene.rays_cast
            seen = _trace_block(
                scene, setup, tables, slots, np.ascontiguousarray(setup.dirs[sl]),
                np.ascontiguousarray(setup.rdirs[sl]), val_t[:d], cnt_t[:d], reuse,
            )  # fmt: skip
            cast = scene.rays_cast - before
            log.debug(
                "%s: directions %d..%d, %d rays, %d candidate hits in %.2f s",
                mesh.name, sl.start, sl.stop - 1, cast, seen, time.perf_counter() - t0,
            )  # fmt: skip
            if pre_order:
                rows = VpaRows(val_t[:d], setup.dirs[sl], setup.k)
                yield sl, rows, cnt_t[:d] if with_counts else None, cast
                continue
            if reuse is None or val is None or d != val.shape[1]:
                val = np.empty((tr.n_nodes, d))
                cnt = np.empty((tr.n_nodes, d) if with_counts else (0, 0), np.int32)
            pmap(
                scene, _write_nodes, _split(tr.n_nodes, scene.threads), val_t[:d], cnt_t[:d],
                inner, (tr.order, setup.af, np.ascontiguousarray(setup.dirs[sl]), setup.k),
                val, cnt,
            )  # fmt: skip
            yield sl, val, cnt if with_counts else None, cast
