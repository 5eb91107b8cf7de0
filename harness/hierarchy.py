"""Face cluster hierarchy by greedy dual-edge contraction (Garland, Willmott & Heckbert 2001).

The dual graph has a node per face and a dual edge per mesh edge shared by
exactly two faces (:func:`harness.merge_costs.dual_graph`); boundary and
non-manifold edges give none. A dual edge carries the length of the mesh edges
it stands for. Contracting the cheapest dual edge merges its two clusters;
parallel dual edges to a common neighbour then combine (their lengths add) and
every dual edge of the merged cluster is re-costed with the fit, orientation
and shape terms of :mod:`harness.merge_costs`. The heap
(:mod:`harness.heap`) is keyed by (cost, dual-edge id) and addressable: a
re-costed edge moves in place, so it never holds stale entries and stays at
most as large as the dual graph (instead of lazy deletion with version
stamps, which grows the heap by one entry per re-cost).

**Forests.** Clusters never merge across a boundary or non-manifold edge, so
a mesh with several connected components (or one cut by non-manifold edges)
ends with several roots. They are joined Huffman-style: repeatedly the two
roots of smallest total area merge (ties by smaller node id first; the
smaller-area root becomes the left child), and these nodes have
``joined = True``. Each component's faces therefore stay one subtree.

Internal node ``F + k`` is the ``k``-th merge (:func:`harness.tree.from_merges`).

**Ties and invariance.** Costs depend only on rotation-invariant quantities
of the normalised mesh, but symmetric meshes (surfaces of revolution, regular
grids) have many costs that are equal in exact arithmetic and differ only by
rounding, which changes with a rotation, a translation or a scale of the
input. The heap therefore compares keys with a tolerance (:data:`harness.heap.RTOL`,
:data:`harness.heap.ATOL`): keys within it tie, and ties go to the lower dual-edge id,
which depends only on the face order (dual edges are sorted by face pair).
So the tree of a symmetric model is the same after a one-ulp nudge, a
translation by 1e6 or a scale by 1e±6 (tests/test_hierarchy.py); on an
exactly regular flat grid the ties grow long two-cell-wide strips, because
the shape cost compares with ``max(γ₁, γ₂)`` and so makes absorbing a small
piece into an elongated cluster cheap. The root joins compare areas the same way.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from harness.config import HierarchyConfig
from harness.heap import heap_push, heap_remove, heap_set, heapify
from harness.merge_costs import (
    AREA,
    DEFAULT_WEIGHTS,
    PERIMETER,
    K,
    dual_graph,
    face_moments,
    pair_cost,
)
from harness.mesh import Mesh
from harness.tree import ClusterTree, from_merges

log = logging.getLogger(__name__)

#: Bump when the clustering result for the same input changes (cache key part).
CODE_VERSION = "hierarchy-2"


#: Columns of the contraction's edge table: the endpoints' slots, the next entries of their
#: slot lists (``_NEXT + side``) and the heap position (-1 once the edge is gone).
_U, _V, _NEXT, _POS = 0, 1, 2, 4
#: Columns of its slot table: list head, the last merge that marked the slot, the edge it
#: marked, the slot's node (-1 once merged away).
_HEAD, _MARK, _MARK_EDGE, _NODE = 0, 1, 2, 3


def _contract(mom, eu, ev, elen, w_fit, w_orient, w_shape, index_dtype=None):
    """Greedy dual-edge contraction (:func:`_contract_edges`), then Huffman joining of the
    remaining roots (:func:`_join_roots`). ``mom``, ``elen`` are overwritten.

    The contraction reads and writes an edge's five fields (or a slot's four) in one row of
    a table, not in five arrays, and in ``int32`` below 2³¹ half-edges (``index_dtype``
    overrides: the trees are the same). A merge of the 1.6M-face statue walks ~12 list
    entries of edges in random places of arrays far larger than the caches: one row per
    edge is one cache miss instead of up to five, and the re-costs prefetch the neighbours'
    moment rows and heap entries before they read them (CHANGELOG.md).

    Returns
    -------
    left, right : (F-1,) int64 child node ids of internal node F + k
    joined : (F-1,) bool
    """
    n_faces, n_edges = mom.shape[0], len(eu)
    if index_dtype is None:
        index_dtype = np.int32 if 2 * max(n_edges, n_faces) < 2**31 else np.int64
    edges = np.empty((n_edges, 5), index_dtype)
    edges[:, _U], edges[:, _V] = eu, ev
    hk = np.empty(n_edges)
    _initial_costs(mom, eu, ev, elen, w_fit, w_orient, w_shape, hk)
    left = np.empty(max(n_faces - 1, 0), np.int64)
    right = np.empty_like(left)
    joined = np.zeros(len(left), np.bool_)
    slots = np.empty((n_faces, 4), index_dtype)
    k = _contract_edges(
        mom, edges, elen, hk, np.arange(n_edges, dtype=index_dtype), slots, left, right,
        w_fit, w_orient, w_shape,
    )  # fmt: skip
    node = slots[:, _NODE].astype(np.int64)
    _join_roots(mom, node, node >= 0, k, left, right, joined)
    return left, right, joined


@numba.njit(cache=True, nogil=True)
def _contract_edges(  # noqa: PLR0913 (kernel on flat arrays)
    mom, edges, elen, hk, hi, slots, left, right, w_fit, w_orient, w_shape
):
    """The greedy contraction on the (E, 5) ``edges`` and (F, 4) ``slots`` tables (columns
    ``_U`` … ``_POS``, ``_HEAD`` … ``_NODE``; only ``_U``, ``_V`` filled), the (E,) initial
    costs ``hk`` and heap items ``hi`` (``0..E-1``): merges ``0..k-1`` into ``left``,
    ``right``; returns ``k``.

    Clusters live in *slots* (the id of one of their faces); the merged cluster
    keeps the slot of the contracted edge's first endpoint. Each slot has a
    singly linked list of half-edge entries ``2e`` (endpoint ``_U``) or
    ``2e + 1`` (``_V``); entries of dead edges are dropped when their list
    is next walked.
    """
    n_faces = mom.shape[0]
    n_edges = edges.shape[0]
    for f in range(n_faces):
        slots[f, _HEAD] = -1
        slots[f, _MARK] = -1
        slots[f, _NODE] = f
    for e in range(n_edges - 1, -1, -1):
        for side in range(2):
            f = edges[e, side]
            edges[e, _NEXT + side] = slots[f, _HEAD]
            slots[f, _HEAD] = 2 * e + side
    pos = edges[:, _POS]
    tmp = np.empty(K)
    size = n_edges
    heapify(hk, hi, pos, size)

    k = 0
    while size > 0:
        e = hi[0]
        size = heap_remove(hk, hi, pos, e, size)
        a, b = edges[e, _U], edges[e, _V]
        left[k] = slots[a, _NODE]
        right[k] = slots[b, _NODE]
        slots[a, _NODE] = n_faces + k
        slots[b, _NODE] = -1
        k += 1
        perim = mom[a, PERIMETER] + mom[b, PERIMETER] - 2.0 * elen[e]
        for j in range(PERIMETER):
            mom[a, j] += mom[b, j]
        mom[a, PERIMETER] = max(perim, 0.0)
        # Rebuild a's list from both lists: drop dead entries, combine parallel edges.
        new_head = -1
        for src in (a, b):
            s = slots[src, _HEAD]
            while s != -1:
                d, side = s >> 1, s & 1
                s_next = edges[d, _NEXT + side]
                if edges[d, _POS] >= 0:
                    other = edges[d, 1 - side]
                    if slots[other, _MARK] == e:
                        keep = slots[other, _MARK_EDGE]
                        elen[keep] += elen[d]
                        size = heap_remove(hk, hi, pos, d, size)
                    else:
                        slots[other, _MARK] = e
                        slots[other, _MARK_EDGE] = d
                        edges[d, side] = a
                        edges[d, _NEXT + side] = new_head
                        new_head = s
                s = s_next
        slots[a, _HEAD] = new_head
        slots[b, _HEAD] = -1
        _recost(mom, edges, elen, hk, hi, pos, tmp, a, new_head, size, w_fit, w_orient, w_shape)
    return k


@numba.njit(cache=True, nogil=True)
def _recost(mom, edges, elen, hk, hi, pos, tmp, a, head, size, w_fit, w_orient, w_shape):  # noqa: PLR0913
    """Re-cost every edge of slot ``a``'s list from ``head`` (:func:`_contract_edges`) and move
    it in the heap, in list order. Each re-cost reads the neighbour's moment row and the
    edge's heap entry, in random places: all are prefetched first."""
    s = head
    while s != -1:
        d, side = s >> 1, s & 1
        other, h = edges[d, 1 - side], edges[d, _POS]
        for j in range(0, K, 8):
            _prefetch(mom, other, j)
        _prefetch(hk, h, 0)
        _prefetch(hi, h, 0)
        s = edges[d, _NEXT + side]
    s = head
    while s != -1:
        d, side = s >> 1, s & 1
        c = pair_cost(mom, tmp, a, edges[d, 1 - side], elen[d], w_fit, w_orient, w_shape)
        heap_set(hk, hi, pos, d, c, size)
        s = edges[d, _NEXT + side]


@intrinsic
def _prefetch(typingctx, arr, i, j):
    """Hint the CPU to fetch the cache line of ``arr[i, j]`` (2-D) or ``arr[i]`` (1-D, ``j``
    ignored) for reading (LLVM's ``prefetch``); no effect on any value."""

    def codegen(context, builder, sig, args):
        aryty = sig.args[0]
        index = [context.cast(builder, args[1], sig.args[1], types.intp)]
        if aryty.ndim == 2:
            index.append(context.cast(builder, args[2], sig.args[2], types.intp))
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, index, wraparound=False)
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
        # read, high temporal locality, data cache
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.void(arr, i, j), codegen


@numba.njit(cache=True)
def _join_roots(mom, node, live, k, left, right, joined):
    """Join the roots left by the contraction (slots ``live``) as merges ``k, k + 1, …``
    (into ``left``, ``right``, ``joined``): smallest total area first, ties by smaller
    node id."""
    n_faces = mom.shape[0]
    roots = np.flatnonzero(live)
    n_roots = len(roots)
    area = np.empty(n_roots)
    rnode = np.empty(n_roots, np.int64)
    for i in range(n_roots):
        area[i] = mom[roots[i], AREA]
        rnode[i] = node[roots[i]]
    order = np.argsort(rnode)  # heap items are ranks by node id, so ties break by id
    item_node = np.empty(2 * n_roots, np.int64)
    rk = np.empty(2 * n_roots)
    ri = np.empty(2 * n_roots, np.int64)
    rpos = np.empty(2 * n_roots, np.int64)
    for i in range(n_roots):
        item_node[i] = rnode[order[i]]
        rk[i] = area[order[i]]
        ri[i] = i
    rsize = n_roots
    heapify(rk, ri, rpos, rsize)
    n_items = n_roots
    while rsize > 1:
        i, ki = ri[0], rk[0]
        rsize = heap_remove(rk, ri, rpos, i, rsize)
        j, kj = ri[0], rk[0]
        rsize = heap_remove(rk, ri, rpos, j, rsize)
        left[k] = item_node[i]
        right[k] = item_node[j]
        joined[k] = True
        item_node[n_items] = n_faces + k
        rsize = heap_push(rk, ri, rpos, n_items, ki + kj, rsize)
        n_items += 1
        k += 1


@numba.njit(cache=True, parallel=True, nogil=True)
def _initial_costs(mom, eu, ev, elen, w_fit, w_orient, w_shape, hk):
    """(E,) cost of every dual edge before any merge into ``hk`` (each on its own, so in
    parallel)."""
    n_edges = len(eu)
    chunks = min(n_edges, 64)
    for i in numba.prange(chunks):
        tmp = np.empty(K)
        for e in range(i * n_edges // chunks, (i + 1) * n_edges // chunks):
            hk[e] = pair_cost(mom, tmp, eu[e], ev[e], elen[e], w_fit, w_orient, w_shape)


def tree_summary(tree: ClusterTree) -> dict[str, float]:
    """Shape of a hierarchy: node count, depths and a balance measure.

    ``balance`` is ``log2(F) / mean leaf depth``: 1 for a perfectly balanced
    tree (any F), about ``2 log2(F) / F`` for a chain; 1 for a single face.
    """
    n = tree.n_faces
    mean_leaf = float(tree.depth[:n].mean())
    return {
        "nodes": tree.n_nodes,
        "max_depth": int(tree.depth.max()),
        "mean_leaf_depth": mean_leaf,
        "balance": float(np.log2(n) / mean_leaf) if n > 1 else 1.0,
        "joins": int(tree.joined.sum()),
    }


def build_hierarchy(mesh: Mesh, weights: HierarchyConfig = DEFAULT_WEIGHTS) -> ClusterTree:
    """Build the face cluster hierarchy of ``mesh`` (see module docstring).

    Parameters
    ----------
    mesh : Mesh
        Normalised coordinates (costs depend on scale; a :class:`Mesh` always is).
    weights : HierarchyConfig
        Weights of the fit, orientation and shape terms.

    Returns
    -------
    ClusterTree
        ``2F - 1`` nodes; ``joined`` marks nodes that join separate components.
    """
    t0 = time.perf_counter()
    pairs, length = dual_graph(mesh)
    mom = face_moments(mesh)
    left, right, joined = _contract(
        mom,
        np.ascontiguousarray(pairs[:, 0]),
        np.ascontiguousarray(pairs[:, 1]),
        length,
        float(weights.fit),
        float(weights.orientation),
        float(weights.shape),
    )
    tree = from_merges(mesh.n_faces, left, right, joined)
    log.info(
        "%s: hierarchy of %d faces, %d dual edges, %d joins, max depth %d in %.2f s",
        mesh.name,
        mesh.n_faces,
        len(pairs),
        int(joined.sum()),
        int(tree.depth.max()),
        time.perf_counter() - t0,
    )
    return tree


def cached_hierarchy(
    mesh: Mesh, weights: HierarchyConfig = DEFAULT_WEIGHTS, cache_dir: str | Path | None = None
) -> tuple[ClusterTree, bool]:
    """:func:`build_hierarchy` behind the content-hash cache (:mod:`harness.cache`).

    Parameters
    ----------
    cache_dir : str or Path, optional
        Cache root (default ``$HARNESS_CACHE_DIR`` or ``.cache``).

    Returns
    -------
    tree : ClusterTree
    loaded : bool
        True when the tree came from the cache.
    """
    from harness.cache import cache_path, content_key
    from harness.errors import HarnessError
    from harness.tree import load_tree

    key = content_key(
        mesh.vertices,
        mesh.faces,
        float(weights.fit),
        float(weights.orientation),
        float(weights.shape),
        CODE_VERSION,
    )
    path = cache_path("hierarchy", key, ".npz", cache_dir)
    if path.is_file():
        try:
            tree = load_tree(path)
        except HarnessError as exc:
            log.warning("rebuilding unreadable cache entry: %s", exc)
        else:
            if tree.n_faces == mesh.n_faces:
                return tree, True
            log.warning("rebuilding cache entry %s: wrong face count", path)
    tree = build_hierarchy(mesh, weights)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tree.save(path)
    except OSError as exc:  # a read-only or misplaced cache must not fail the run
        log.warning("cache %s unusable (%s); hierarchy not cached", path.parent, exc)
    return tree, False
