"""Visible projected area (VPA) of every cluster in every direction, from one set of rays.

``VPA_C(ω)`` is the projected area ``∫ (n·ω)⁺ dA`` of the part of cluster ``C``
that ``C`` itself does not hide, seen from infinitely far away along ``ω``
(``docs/math.md`` §2). ``exact`` computes it analytically (:mod:`harness.exact`);
two sampling estimators share one ray engine:

* ``centroid`` (the thesis's): one ray per face from its centre; a face that
  reaches no other face of ``C`` counts with its clipped projected area ``(a_f·ω)⁺``.
* ``stratified``: ``K`` area-uniform points per face, one per cell of an
  ``a × b`` grid (``a·b = K``) of the unit square mapped to the triangle by the
  area-preserving square-root warp, jittered deterministically from ``seed``;
  each carries ``(a_f·ω)⁺ / K``.

Shared rays. The clusters containing face ``f`` form its chain leaf → root. A
ray from a sample on ``f`` is blocked inside ``C`` exactly when it hits a face
of ``C``, so with ``d*`` the deepest depth of ``LCA(f, g)`` over the faces
``g`` it hits, the sample is visible in the ancestors of ``f`` deeper than
``d*`` and hidden in the others. One ray per (sample, direction) therefore
serves the whole chain. It is one embree traversal (in coherent packets of 16
neighbouring rays) whose filter callback sees every candidate hit along the ray
and keeps ``d*``, never a re-cast: no ray for faces with ``a_f·ω <= 0``; a hit
counts only if it lies in the subtree of the ancestor at depth ``d* + 1``;
each such hit shortens the ray to the exit of the new ancestor's axis-aligned
box (no hit beyond it can be inside it), so the rest is never traversed; and
traversal ends once ``d* = depth(f) − 1``. The scene holds the faces in DFS
order, so a hit's primitive id is its DFS position. The ray starts
:func:`harness.rays.launch_distance` past the sample and skips its own face by
id; no step past a hit is needed, so surfaces closer than any step still count.

Nothing costs O(depth) per (sample, direction): faces lie in DFS order, so
``LCA(f, g)`` and its depth are a range minimum over the splits between
neighbouring leaves (sparse table, O(1)), and the ancestor of ``f`` at depth
``d* + 1`` is the LCA's child on ``f``'s side; a sample adds ``+w`` at its leaf
and ``−w`` at the LCA, and one bottom-up pass per direction (over accumulators
in pre-order) turns these into subtree sums. An integer visible-sample count is
carried the same way and VPA is set to exactly 0 where it is 0 (otherwise the
``±1e-18`` residue of ``+w − w`` reads as a false exception). Sums run in a
fixed order (rays in (direction, DFS position, sample) order, each direction by
one thread), so results do not depend on the thread count.

The rays are traced from compiled, GIL-free loops that call embree directly
(:mod:`harness.embree`), split into ranges over the scene's threads.

:func:`vpa_naive` is the deliberately naive oracle: one ray per (cluster,
sample, direction) against the whole mesh, an occlusion query up to the
cluster's box whose filter accepts only the cluster's other faces. With the
same samples and launch points it makes the same visibility decisions as the
shared engine, sample by sample.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable, Iterator

import numba
import numpy as np

from harness.embree import (
    CONTEXT_HEADER,
    PACKET,
    aligned,
    filter_arguments,
    intersect16,
    occluded1,
    occlusion_buffer,
    packet_buffer,
    ptr_f64,
    ptr_i8,
    ptr_i64,
    set_lane,
)
from harness.errors import HarnessError
from harness.mesh import Mesh
from harness.rays import RayScene, launch_distance
from harness.sampling import triangle_points
from harness.tree import ClusterTree

log = logging.getLogger(__name__)

ESTIMATORS = ("centroid", "stratified", "exact")
BOX_PAD = 1e-6
"""Padding of cluster boxes and of each ray's pruning limit and ``tfar`` (normalised units):
float32 hit distances are within ~1e-7 of the float64 geometry, so a hit beyond the padded
exit is certainly outside the box."""
MAX_RAYS = 2_000_000
"""Rays traced at once (bounds memory: the pair lists and one int64 result per ray)."""


# ---------------------------------------------------------------------------- preparation


def sample_points(mesh: Mesh, estimator: str = "centroid", samples: int = 1, seed: int = 0):
    """Sample points on every face.

    Parameters
    ----------
    mesh : Mesh
    estimator : {"centroid", "stratified"}
    samples : int
        K points per face (1 for ``centroid``).
    seed : int
        Jitter seed for ``stratified``.

    Returns
    -------
    (F, K, 3) float64
    """
    _check_estimator(estimator, samples)
    if estimator == "exact":
        raise HarnessError("vpa: the exact estimator takes no sample points")
    if estimator == "centroid":
        return mesh.centroids[:, None, :].copy()
    k = int(samples)
    a = max(d for d in range(1, math.isqrt(k) + 1) if k % d == 0)
    b = k // a
    jitter = np.random.default_rng(seed).random((mesh.n_faces, k, 2))
    cell = np.arange(k)
    u = (cell % a + jitter[..., 0]) / a
    v = (cell // a + jitter[..., 1]) / b
    return triangle_points(mesh.triangles, np.stack([u, v], -1))


def _check_estimator(estimator: str, samples: int) -> None:
    if estimator not in ESTIMATORS:
        raise HarnessError(f"vpa: unknown estimator {estimator!r} (one of {', '.join(ESTIMATORS)})")
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
        raise HarnessError(f"vpa: samples must be a positive integer, got {samples!r}")
    if estimator in ("centroid", "exact") and samples != 1:
        raise HarnessError(f"vpa: the {estimator} estimator takes samples=1, got {samples}")


def _check_dirs(dirs: np.ndarray) -> np.ndarray:
    from harness.directions import snap_directions

    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3 or len(d) == 0:
        raise HarnessError(f"vpa: dirs must be a (D, 3) array, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise HarnessError("vpa: dirs contain NaN or infinite values")
    if np.abs(np.linalg.norm(d, axis=1) - 1.0).max() > 1e-9:
        raise HarnessError("vpa: dirs must be unit vectors")
    return snap_directions(d)


@numba.njit(cache=True)
def _boxes(tri, left, right, start, end, n_faces, pad):
    n = len(left)
    box = np.empty((n, 8))
    for f in range(n_faces):
        for k in range(3):
            box[f, k] = min(tri[f, 0, k], tri[f, 1, k], tri[f, 2, k]) - pad
            box[f, 3 + k] = max(tri[f, 0, k], tri[f, 1, k], tri[f, 2, k]) + pad
    for c in range(n_faces, n):
        a, b = left[c], right[c]
        for k in range(3):
            box[c, k] = min(box[a, k], box[b, k])
            box[c, 3 + k] = max(box[a, 3 + k], box[b, 3 + k])
    for c in range(n):
        box[c, 6] = start[c]
        box[c, 7] = end[c]
    return box


def cluster_boxes(mesh: Mesh, tree: ClusterTree, pad: float = BOX_PAD) -> np.ndarray:
    """World axis-aligned box of every cluster, padded, with its DFS range.

    One 64-byte row per cluster, so a walk reads everything it needs about a cluster from
    one cache line.

    Returns
    -------
    (C, 8) float64
        ``lo`` (3), ``hi`` (3), then ``start``, ``end`` (the DFS range, exact in float64).
    """
    return _boxes(
        mesh.triangles, tree.left, tree.right, tree.start, tree.end, mesh.n_faces, float(pad)
    )


@numba.njit(cache=True)
def _lca_table(left, right, end, depth, n_faces):
    """Sparse table for range minima over the DFS-neighbour splits, packed ``depth << 32 | m``.

    Split ``m`` (0 <= m < F - 1) lies between the leaves at DFS positions ``m`` and
    ``m + 1``; it belongs to the internal node whose left child ends there and carries
    that node's depth. The minimum over splits ``i..j-1`` is the LCA of the leaves at
    ``i < j``: the packed value gives its depth and, as only one split of the range has
    that depth, the node itself.

    Returns
    -------
    st : (K, max(F - 1, 1)) int64
    lg : (F + 1,) int8
        ``floor(log2)`` table (small enough to stay in cache).
    node : (max(F - 1, 1),) int64
        The internal node owning each split.
    """
    m = max(n_faces - 1, 1)
    adj = np.zeros(m, np.int64)
    node = np.zeros(m, np.int64)
    for c in range(n_faces, len(left)):
        split = end[left[c]] - 1
        adj[split] = (depth[c] << 32) | split
        node[split] = c
    levels = 1
    while (1 << levels) <= m:
        levels += 1
    st = np.empty((levels, m), np.int64)
    st[0] = adj
    for k in range(1, levels):
        h = 1 << (k - 1)
        for i in range(m):
            j = i + h
            st[k, i] = min(st[k - 1, i], st[k - 1, j]) if j < m else st[k - 1, i]
    lg = np.zeros(n_faces + 1, np.int8)
    for i in range(2, n_faces + 1):
        lg[i] = lg[i // 2] + 1
    return st, lg, node


@numba.njit(cache=True)
def _kid_boxes(box, left, right, split_node, n_faces):
    """Rows ``2m`` and ``2m + 1``: the :func:`cluster_boxes` rows of the left and right child
    of the node owning split ``m``, so a walk finds the child on its side in the cache line
    after the LCA's. Returns (2 · max(F − 1, 1), 8) float64."""
    kid_box = np.zeros((2 * len(split_node), 8))
    for m in range(len(split_node)):
        c = split_node[m]
        if c >= n_faces:  # (a one-face mesh has no split: its dummy row stays 0)
            kid_box[2 * m] = box[left[c]]
            kid_box[2 * m + 1] = box[right[c]]
    return kid_box


@numba.njit(cache=True)
def _deciding(st, lg, i, j):
    """The LCA of the leaves at distinct DFS positions ``i`` and ``j``, in O(1): its depth,
    its split, and which of its children holds ``i`` (0 left, 1 right)."""
    side = 0
    if i > j:
        i, j = j, i
        side = 1
    k = lg[j - i]
    lca = min(st[k, i], st[k, j - (1 << k)])
    return lca >> 32, lca & 0xFFFFFFFF, side


def lca_and_child(tree: ClusterTree, f: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth of the lowest common ancestor of face pairs (distinct faces), and the ancestor of
    ``f`` one level deeper (the LCA's child containing ``f``), in O(1) each.

    Parameters
    ----------
    f, g : (n,) int

    Returns
    -------
    depth : (n,) int64
    child : (n,) int64
    """
    st, lg, node = _lca_table(tree.left, tree.right, tree.end, tree.depth, tree.n_faces)
    pos = tree.position
    f, g = np.asarray(f, np.int64), np.asarray(g, np.int64)
    depth, split, side = _lca_many(st, lg, pos[f], pos[g])
    lca = node[split]
    return depth, np.where(side == 0, tree.left[lca], tree.right[lca])


@numba.njit(cache=True)
def _lca_many(st, lg, i, j):
    depth = np.empty(len(i), np.int64)
    split = np.empty(len(i), np.int64)
    side = np.empty(len(i), np.int64)
    for r in range(len(i)):
        depth[r], split[r], side[r] = _deciding(st, lg, i[r], j[r])
    return depth, split, side


@numba.njit(cache=True)
def _dot(a, f, w):
    return a[f, 0] * w[0] + a[f, 1] * w[1] + a[f, 2] * w[2]


@numba.njit(cache=True)
def _box_exit(p, d, box):
    """Distance along ``d`` from ``p`` (inside the box) to the far side of a
    :func:`cluster_boxes` row."""
    t = np.inf
    for k in range(3):
        if d[k] > 0.0:
            t = min(t, (box[3 + k] - p[k]) / d[k])
        elif d[k] < 0.0:
            t = min(t, (box[k] - p[k]) / d[k])
    return t


class _Setup:
    """Everything both walks need, in flat arrays; per-face arrays in DFS order, so walks
    over neighbouring faces read neighbouring memory."""

    def __init__(self, mesh, tree, dirs, estimator, samples, seed):
        if tree.n_faces != mesh.n_faces:
            raise HarnessError(
                f"vpa: tree has {tree.n_faces} faces but mesh {mesh.name} has {mesh.n_faces}"
            )
        _check_estimator(estimator, samples)
        self.dirs = _check_dirs(dirs)
        # Rays travel along the float32 directions; float64 arithmetic uses those exact values.
        self.rdirs = self.dirs.astype(np.float32).astype(np.float64)
        self.k = int(samples)
        self.pts = np.ascontiguousarray(
            sample_points(mesh, estimator, samples, seed)[tree.order].reshape(-1, 3)
        )
        self.af = np.ascontiguousarray(mesh.area_normals[tree.order])
        self.box = cluster_boxes(mesh, tree)
        self.launch = launch_distance(mesh)


@numba.njit(cache=True)
def _front(af, dirs):
    out = np.zeros((len(af), len(dirs)), np.bool_)
    for j in range(len(dirs)):
        w = dirs[j]
        for f in range(len(af)):
            out[f, j] = _dot(af, f, w) > 0.0
    return out


def naive_ray_count(mesh: Mesh, tree: ClusterTree, dirs: np.ndarray, samples: int = 1) -> int:
    """Rays the per-cluster method casts: Σ over clusters of front-facing samples × directions.

    Each front-facing (face, direction) pair counts once per cluster containing the face
    (``depth + 1`` clusters), times ``samples``.
    """
    front = _front(np.ascontiguousarray(mesh.area_normals), _check_dirs(dirs))
    per_face = front.sum(axis=1) * (tree.depth[: mesh.n_faces] + 1)
    return int(per_face.sum()) * int(samples)


# ---------------------------------------------------------------------------- shared walk


@numba.njit(cache=True, nogil=True)
def _front_pairs(af, dirs, j0, j1):
    """(direction, DFS position) pairs with ``a_f·ω > 0`` for directions j0..j1-1,
    direction-major (``af`` in DFS order), as two int32 arrays."""
    n = 0
    for j in range(j0, j1):
        for i in range(len(af)):
            if _dot(af, i, dirs[j]) > 0.0:
                n += 1
    pj = np.empty(n, np.int32)  # (half the bytes of int64: the block's largest list)
    pp = np.empty(n, np.int32)
    n = 0
    for j in range(j0, j1):
        for i in range(len(af)):
            if _dot(af, i, dirs[j]) > 0.0:
                pj[n] = j
                pp[n] = i
                n += 1
    return pj, pp


# Filter context of the shared walk, in int64 / float64 words after embree's part: the
# tables (addresses and sizes), then per packet lane the walk's state.
_T_ST, _T_M, _T_LEVELS, _T_LG, _T_KID_BOX, _T_F, _T_PAD, _T_LAUNCH, _T_SEEN = range(8, 17)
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
    m = c[_T_M]
    st = numba.carray(ptr_i64(c[_T_ST]), (c[_T_LEVELS], m))
    lg = numba.carray(ptr_i8(c[_T_LG]), c[_T_F] + 1)
    kid_box = numba.carray(ptr_f64(c[_T_KID_BOX]), (2 * m, 8))
    for i in range(n):
        if valid[i] != -1:
            continue
        c[_T_SEEN] += 1
        b = _LANES + _LANE * np.int64(ray_u[10 * n + i])
        fpos = c[b + _L_POS]
        g = np.int64(hit_u[5 * n + i])  # the hit face's DFS position
        if g == fpos or not c[b + _L_FIRST] <= g < c[b + _L_STOP]:
            valid[i] = 0
            continue
        _, split, side = _deciding(st, lg, fpos, g)
        c[b + _L_SPLIT] = split
        row = kid_box[2 * split + side]
        if row[7] - row[6] == 1.0:  # the child on f's side is f
            ray_f[8 * n + i] = 0.0
            continue
        c[b + _L_FIRST], c[b + _L_STOP] = np.int64(row[6]), np.int64(row[7])
        exit_p = _box_exit(cf[b + _L_P : b + _L_P + 3], cf[b + _L_W : b + _L_W + 3], row)
        ray_f[8 * n + i] = exit_p - cf[_T_LAUNCH] + cf[_T_PAD]


@numba.njit(cache=True, nogil=True)
def _shared_walk(
    fn16, scene, filter_fn, tables, pj, pp, k, split, pts, rdirs, launch, pad, r0, r1,
):  # fmt: skip
    """Trace rays r0..r1-1 of the (pair, sample) list; ``split[r]`` gets the split of the
    LCA of the ray's face and its deciding hit (-1 if nothing is hit): that LCA is the
    deepest cluster hiding the sample. Returns the number of candidate hits the filter
    examined.

    One traversal per ray, in coherent packets of 16 neighbouring rays (same direction,
    neighbouring faces in DFS order); :func:`_shared_filter` sees every hit along the ray
    and keeps d*, so no ray is re-cast. Ray ``r`` is sample ``r % k`` of pair ``r // k``;
    ``pts`` and the scene's primitive ids are in DFS order.
    """
    c, context = aligned(_SHARED_WORDS, np.int64, 64)
    cf = c.view(np.float64)
    c[0] = -1  # embree's instance ids: none
    c[_T_ST : _T_F + 1] = tables
    cf[_T_PAD], cf[_T_LAUNCH] = pad, launch
    pk, pu, valid, addr = packet_buffer(filter_fn, np.int64(context))
    pair, sample = r0 // k, r0 % k
    for q in range(r0, r1, PACKET):
        m = min(PACKET, r1 - q)
        for lane in range(m):
            fpos = pp[pair]
            w = rdirs[pj[pair]]
            p = pts[fpos * k + sample]
            sample += 1
            if sample == k:
                pair, sample = pair + 1, 0
            b = _LANES + _LANE * lane
            c[b + _L_POS], c[b + _L_SPLIT] = fpos, -1
            c[b + _L_FIRST], c[b + _L_STOP] = 0, c[_T_F]
            for j in range(3):
                cf[b + _L_P + j] = p[j]
                cf[b + _L_W + j] = w[j]
            o0, o1, o2 = p[0] + launch * w[0], p[1] + launch * w[1], p[2] + launch * w[2]
            set_lane(pk, pu, valid, lane, o0, o1, o2, w[0], w[1], w[2], np.inf)
        intersect16(fn16, scene, valid, addr, m)
        for lane in range(m):
            split[q + lane] = c[_LANES + _LANE * lane + _L_SPLIT]
    return c[_T_SEEN]


@numba.njit(cache=True)
def _preorder(left, right, root, n_faces, split_node):
    """Pre-order slots of the nodes, for accumulators laid out so that a bottom-up pass and
    the additions of neighbouring rays touch neighbouring memory.

    Returns
    -------
    node_at : (C,) int64
        The node in each slot (a node's left child is in the next slot).
    right_at : (C,) int64
        Slot of the right child of the node in each slot, -1 for leaves.
    leaf_slot : (F,) int64
        Slot of the leaf at each DFS position (increasing).
    split_slot : (max(F - 1, 1),) int64
        Slot of the node owning each split.
    """
    n = len(left)
    node_at = np.empty(n, np.int64)
    right_at = np.full(n, -1, np.int64)
    slot = np.empty(n, np.int64)
    leaf_slot = np.empty(n_faces, np.int64)
    stack = np.empty(n, np.int64)
    stack[0], top, x, leaves = root, 1, 0, 0
    while top:
        top -= 1
        c = stack[top]
        node_at[x], slot[c] = c, x
        if c < n_faces:
            leaf_slot[leaves] = x
            leaves += 1
        else:
            stack[top], stack[top + 1] = right[c], left[c]
            top += 2
        x += 1
    for c in range(n_faces, n):
        right_at[slot[c]] = slot[right[c]]
    split_slot = np.empty(len(split_node), np.int64)
    for m in range(len(split_node)):
        split_slot[m] = slot[split_node[m]]
    return node_at, right_at, leaf_slot, split_slot


@numba.njit(cache=True, nogil=True)
def _accumulate(pj, pp, k, split, leaf_slot, split_slot, af, dirs, val_t, cnt_t, j0, j1):
    """Add each ray's ``+w`` at its leaf and ``−w`` at its deepest hiding cluster (the
    node of its ``split``), directions j0..j1-1 (``pp``, ``af`` in DFS order).

    ``val_t``, ``cnt_t`` are (d, C), one row per direction, in pre-order slots
    (:func:`_preorder`): rays of neighbouring faces add to neighbouring slots. Pairs are
    direction-major, rays summed in ray order.
    """
    r = np.searchsorted(pj, j0) * k
    while r < len(pj) * k and pj[r // k] < j1:
        i = r // k
        j, x = pj[i], leaf_slot[pp[i]]
        w = _dot(af, pp[i], dirs[j]) / k
        val_t[j, x] += w
        cnt_t[j, x] += 1
        s = split[r]
        if s >= 0:
            val_t[j, split_slot[s]] -= w
            cnt_t[j, split_slot[s]] -= 1
        r += 1


@numba.njit(cache=True, nogil=True)
def _subtree_sums(val_t, cnt_t, right_at, j0, j1):
    """Subtree sums, in place, of rows j0..j1-1 of the pre-order (d, C) accumulators."""
    for j in range(j0, j1):
        v, n = val_t[j], cnt_t[j]
        for x in range(len(right_at) - 1, -1, -1):  # children (later slots) before parents
            b = right_at[x]
            if b >= 0:
                v[x] += v[x + 1] + v[b]
                n[x] += n[x + 1] + n[b]


@numba.njit(cache=True, nogil=True)
def _write_out(val_t, cnt_t, node_at, val, cnt, with_counts, x0, x1):
    """Slots x0..x1-1 of the summed (d, C) accumulators into the (C, d) results by node id
    (each node's whole row, so threads never share a cache line); VPA set to exactly 0
    where no sample is visible (and clipped at 0), counts copied if ``with_counts``. The
    slots are zeroed for the next block."""
    d = val.shape[1]
    for x in range(x0, x1):
        c = node_at[x]
        for j in range(d):
            y, m = val_t[j, x], cnt_t[j, x]
            val[c, j] = 0.0 if m == 0 or y < 0.0 else y
            if with_counts:
                cnt[c, j] = m
            val_t[j, x] = 0.0
            cnt_t[j, x] = 0


def _split(n: int, parts: int, align: int = 1) -> list[tuple[int, int]]:
    """Up to ``parts`` contiguous ranges covering 0..n-1, cut at multiples of ``align``."""
    units = -(-n // align)
    cuts = np.linspace(0, units, max(1, min(parts, units)) + 1).astype(np.int64) * align
    cuts[-1] = n
    return [(int(a), int(b)) for a, b in itertools.pairwise(cuts) if b > a]


def _pmap(scene, kernel, ranges, *args):
    """``kernel(*args, lo, hi)`` for each range, on the scene's threads; results in order."""
    return scene.map(lambda r: kernel(*args, *r), ranges)


def _ray_ranges(scene, n: int) -> list[tuple[int, int]]:
    """Ray ranges for the threads: 16 per thread (at least 4096 rays each), so walks of uneven
    length balance (a thread idles at most one range's time at the end of a block)."""
    return _split(n, max(1, min(16 * scene.threads, n // 4096)))


def vpa_blocks(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str = "centroid",
    samples: int = 1,
    seed: int = 0,
    threads: int = 2,
    block: int = 32,
    *,
    with_counts: bool = False,
    reuse: Callable[[], None] | None = None,
) -> Iterator[tuple[slice, np.ndarray, np.ndarray | None, int]]:
    """VPA of every cluster, one block of directions at a time (one shared ray per sample).

    Parameters
    ----------
    mesh : Mesh
    tree : ClusterTree
        Over ``mesh``'s faces.
    dirs : (D, 3) float
        Unit directions (components below 1e-12 are snapped to 0).
    estimator : {"centroid", "stratified", "exact"}
        ``exact``: :func:`harness.exact.exact_blocks` (counts are visible faces, the last
        item is the number of (face, occluder) pairs clipped).
    samples : int
        Points per face (``stratified``); 1 for ``centroid`` and ``exact``.
    seed : int
        Sample jitter seed.
    threads : int
        Ray-casting threads; results do not depend on it.
    block : int
        Directions per yielded block (memory is O(C · block)).
    with_counts : bool
        Also yield the visible-sample counts (otherwise ``None``: writing them costs about as
        much as writing the VPA).
    reuse : callable, optional
        Write every block into the same arrays (memory: one block's result less for a caller
        that works on block j while block j + 1 is traced): ``reuse()`` is called before a
        block's results overwrite the previous one's and must return only once the caller
        is done with them.

    Yields
    ------
    dir_slice : slice
        The block's directions within ``dirs``.
    vpa : (C, d) float64
        Exactly 0 where no sample is visible.
    n_visible : (C, d) int32 or None
        Visible samples per cluster and direction (with ``with_counts``).
    rays_cast : int
        Rays traced for the block (one traversal each).
    """
    if estimator == "exact":
        from harness.exact import exact_blocks

        _check_estimator(estimator, samples)
        yield from exact_blocks(mesh, tree, dirs, threads, block, with_counts=with_counts)
        return
    setup = _Setup(mesh, tree, dirs, estimator, samples, seed)
    if tree.n_faces * setup.k >= 2**31:
        raise HarnessError(f"vpa: {tree.n_faces} faces × {setup.k} samples overflow the counts")
    tr = tree
    st, lg, split_node = _lca_table(tr.left, tr.right, tr.end, tr.depth, tr.n_faces)
    kid_box = _kid_boxes(setup.box, tr.left, tr.right, split_node, tr.n_faces)
    node_at, right_at, leaf_slot, split_slot = _preorder(
        tr.left, tr.right, tr.root, tr.n_faces, split_node
    )
    tables = np.array(
        [st.ctypes.data, st.shape[1], st.shape[0], lg.ctypes.data, kid_box.ctypes.data,
         tr.n_faces],
        np.int64,
    )  # fmt: skip
    block = max(1, int(block))
    pairs_per_chunk = max(1, MAX_RAYS // setup.k)
    val_t = np.zeros((min(block, len(setup.dirs)), tr.n_nodes))
    cnt_t = np.zeros(val_t.shape, np.int32)
    val = cnt = None
    with RayScene(mesh, threads, order=tr.order) as scene:
        for j0 in range(0, len(setup.dirs), block):
            t0 = time.perf_counter()
            sl = slice(j0, min(j0 + block, len(setup.dirs)))
            dblk = np.ascontiguousarray(setup.dirs[sl])
            rblk = np.ascontiguousarray(setup.rdirs[sl])
            if reuse is None or val is None or len(dblk) != val.shape[1]:
                val = np.empty((tr.n_nodes, len(dblk)))
                cnt = np.empty((tr.n_nodes, len(dblk)) if with_counts else (0, 0), np.int32)
            # column ranges per thread, 8 columns (one cache line of val) apart
            jparts = _split(len(dblk), scene.threads, align=8)
            found = _pmap(scene, _front_pairs, jparts, setup.af, dblk)
            pj = np.concatenate([x[0] for x in found])
            pf = np.concatenate([x[1] for x in found])
            before = scene.rays_cast
            seen = 0
            for p0 in range(0, len(pj), pairs_per_chunk):
                cj, cf = pj[p0 : p0 + pairs_per_chunk], pf[p0 : p0 + pairs_per_chunk]
                n = len(cj) * setup.k
                split = np.empty(n, np.int64)
                walked = _pmap(
                    scene, _shared_walk, _ray_ranges(scene, n), scene.fn16, scene.handle,
                    _shared_filter.address, tables, cj, cf, setup.k, split, setup.pts, rblk,
                    setup.launch, BOX_PAD,
                )  # fmt: skip
                seen += sum(walked)
                scene.count(n)
                _pmap(
                    scene, _accumulate, jparts, cj, cf, setup.k, split, leaf_slot, split_slot,
                    setup.af, dblk, val_t, cnt_t,
                )  # fmt: skip
            _pmap(scene, _subtree_sums, jparts, val_t, cnt_t, right_at)
            if reuse is not None:
                reuse()
            _pmap(
                scene, _write_out, _split(tr.n_nodes, scene.threads), val_t[: len(dblk)],
                cnt_t[: len(dblk)], node_at, val, cnt, with_counts,
            )  # fmt: skip
            cast = scene.rays_cast - before
            log.debug(
                "%s: directions %d..%d, %d rays, %d candidate hits in %.2f s",
                mesh.name, sl.start, sl.stop - 1, cast, seen, time.perf_counter() - t0,
            )  # fmt: skip
            yield sl, val, cnt if with_counts else None, cast


def vpa(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str = "centroid",
    samples: int = 1,
    seed: int = 0,
    threads: int = 2,
    block: int = 32,
) -> np.ndarray:
    """VPA of every cluster in every direction, ``(C, D)`` float64 (see :func:`vpa_blocks`)."""
    blocks = vpa_blocks(mesh, tree, dirs, estimator, samples, seed, threads, block)
    return np.concatenate([v for _, v, _, _ in blocks], axis=1)


# ---------------------------------------------------------------------------- naive walk


@numba.njit(cache=True)
def _naive_rays(c0, c1, start, end, af, dirs, k):
    """Rays of clusters c0..c1-1: cluster, direction and sample (DFS position · k + index)."""
    n = 0
    for c in range(c0, c1):
        for j in range(len(dirs)):
            for i in range(start[c], end[c]):
                if _dot(af, i, dirs[j]) > 0.0:
                    n += k
    rclus = np.empty(n, np.int64)
    rdir = np.empty(n, np.int64)
    rsamp = np.empty(n, np.int64)
    r = 0
    for c in range(c0, c1):
        for j in range(len(dirs)):
            for i in range(start[c], end[c]):
                if _dot(af, i, dirs[j]) > 0.0:
                    for s in range(k):
                        rclus[r] = c
                        rdir[r] = j
                        rsamp[r] = i * k + s
                        r += 1
    return rclus, rdir, rsamp


_N_POS, _N_FIRST, _N_STOP = range(8, 11)
"""Filter context of the naive walk (int64 words after embree's part)."""


@numba.cfunc(numba.types.void(numba.types.int64), cache=True)
def _naive_filter(args):
    """Accept exactly the candidate hits on the cluster's faces other than the ray's own
    (primitive ids are DFS positions)."""
    valid, context, _, _, hit_u, n = filter_arguments(args)
    c = numba.carray(ptr_i64(context), 16)
    for i in range(n):
        g = np.int64(hit_u[5 * n + i])
        if valid[i] == -1 and (g == c[_N_POS] or not c[_N_FIRST] <= g < c[_N_STOP]):
            valid[i] = 0


@numba.njit(cache=True, nogil=True)
def _naive_walk(
    fn, scene, filter_fn, rclus, rdir, rsamp, hidden, pts, k, rdirs, box, start, end, launch, pad,
    r0, r1,
):  # fmt: skip
    """For rays r0..r1-1, one occlusion query each against the whole mesh (primitive ids
    are DFS positions), up to the cluster's box exit, accepting only hits on the cluster's
    other faces (``hidden[r]``)."""
    c, context = aligned(16, np.int64, 64)
    c[0] = -1  # embree's instance ids: none
    f32, u32, addr = occlusion_buffer(filter_fn, np.int64(context))
    for r in range(r0, r1):
        c[_N_POS], c[_N_FIRST], c[_N_STOP] = rsamp[r] // k, start[rclus[r]], end[rclus[r]]
        p = pts[rsamp[r]]
        w = rdirs[rdir[r]]
        tfar = _box_exit(p, w, box[rclus[r]]) - launch + pad
        o0, o1, o2 = p[0] + launch * w[0], p[1] + launch * w[1], p[2] + launch * w[2]
        hidden[r] = occluded1(fn, scene, f32, u32, addr, o0, o1, o2, w[0], w[1], w[2], tfar)


@numba.njit(cache=True)
def _naive_sum(rclus, rdir, rsamp, hidden, af, dirs, k, val, cnt):
    for r in range(len(rclus)):
        if not hidden[r]:
            c, j = rclus[r], rdir[r]
            val[c, j] += _dot(af, rsamp[r] // k, dirs[j]) / k
            cnt[c, j] += 1


def vpa_naive(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str = "centroid",
    samples: int = 1,
    seed: int = 0,
    threads: int = 2,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The per-cluster oracle: one ray per (cluster, sample, direction).

    Each ray is an occlusion query against the whole mesh from the same launch
    point as the shared engine's, up to the cluster's box exit, whose filter
    accepts only the cluster's faces other than the ray's own: the sample is
    hidden in the cluster exactly when the query is occluded. VPA sums the
    visible samples' ``(a_f·ω)⁺ / K`` cluster by cluster, faces in DFS order.

    Returns
    -------
    vpa : (C, D) float64
    n_visible : (C, D) int64
    rays_cast : int
    """
    setup = _Setup(mesh, tree, dirs, estimator, samples, seed)
    tr = tree
    n_dirs = len(setup.dirs)
    val = np.zeros((tr.n_nodes, n_dirs))
    cnt = np.zeros((tr.n_nodes, n_dirs), np.int64)
    front = _front(np.ascontiguousarray(mesh.area_normals), setup.dirs)
    per_cluster = tr.range_sums(front.astype(np.float64)).sum(axis=1) * setup.k
    chunk = (np.cumsum(per_cluster) - 1) // MAX_RAYS
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(chunk)) + 1, [tr.n_nodes]])
    with RayScene(mesh, threads, order=tr.order) as scene:
        for c0, c1 in itertools.pairwise(cuts):
            rclus, rdir, rsamp = _naive_rays(
                int(c0), int(c1), tr.start, tr.end, setup.af, setup.dirs, setup.k
            )
            n = len(rclus)
            hidden = np.zeros(n, np.bool_)
            _pmap(
                scene, _naive_walk, _ray_ranges(scene, n), scene.occluded, scene.handle,
                _naive_filter.address, rclus, rdir, rsamp, hidden, setup.pts, setup.k,
                setup.rdirs, setup.box, tr.start, tr.end, setup.launch, BOX_PAD,
            )  # fmt: skip
            scene.count(n)
            _naive_sum(rclus, rdir, rsamp, hidden, setup.af, setup.dirs, setup.k, val, cnt)
        rays = scene.rays_cast
    return val, cnt, rays
