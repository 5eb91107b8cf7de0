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


@numba.njit(cache=True, nogil=True)
def _contract(mom, eu, ev, elen, w_fit, w_orient, w_shape):
    """Greedy dual-edge contraction, then Huffman joining of the remaining roots.

    Clusters live in *slots* (the id of one of their faces); the merged cluster
    keeps the slot of the contracted edge's first endpoint. Each slot has a
    singly linked list of half-edge entries ``2e`` (endpoint ``eu[e]``) or
    ``2e + 1`` (``ev[e]``); entries of dead edges are dropped when their list
    is next walked. ``mom``, ``eu``, ``ev`` and ``elen`` are overwritten.

    Returns
    -------
    left, right : (F-1,) int64 child node ids of internal node F + k
    joined : (F-1,) bool
    """
    n_faces = mom.shape[0]
    n_edges = len(eu)
    left = np.empty(max(n_faces - 1, 0), np.int64)
    right = np.empty(max(n_faces - 1, 0), np.int64)
    joined = np.zeros(max(n_faces - 1, 0), np.bool_)
    node = np.arange(n_faces)  # node id of the cluster in each slot
    live = np.ones(n_faces, np.bool_)
    head = np.full(n_faces, -1, np.int64)
    nxt = np.empty(2 * n_edges, np.int64)
    for e in range(n_edges - 1, -1, -1):
        nxt[2 * e] = head[eu[e]]
        head[eu[e]] = 2 * e
        nxt[2 * e + 1] = head[ev[e]]
        head[ev[e]] = 2 * e + 1
    alive = np.ones(n_edges, np.bool_)
    mark = np.full(n_faces, -1, np.int64)
    mark_edge = np.empty(n_faces, np.int64)
    tmp = np.empty(K)
    hk = _initial_costs(mom, eu, ev, elen, w_fit, w_orient, w_shape)
    hi = np.arange(n_edges)
    pos = np.empty(n_edges, np.int64)
    size = n_edges
    heapify(hk, hi, pos, size)

    k = 0
    while size > 0:
        e = hi[0]
        size = heap_remove(hk, hi, pos, e, size)
        alive[e] = False
        a, b = eu[e], ev[e]
        left[k] = node[a]
        right[k] = node[b]
        node[a] = n_faces + k
        live[b] = False
        k += 1
        perim = mom[a, PERIMETER] + mom[b, PERIMETER] - 2.0 * elen[e]
        for j in range(PERIMETER):
            mom[a, j] += mom[b, j]
        mom[a, PERIMETER] = max(perim, 0.0)
        # Rebuild a's list from both lists: drop dead entries, combine parallel edges.
        new_head = -1
        for src in (a, b):
            s = head[src]
            while s != -1:
                s_next = nxt[s]
                d = s >> 1
                if alive[d]:
                    side = s & 1
                    other = ev[d] if side == 0 else eu[d]
                    if mark[other] == e:
                        keep = mark_edge[other]
                        elen[keep] += elen[d]
                        alive[d] = False
                        size = heap_remove(hk, hi, pos, d, size)
                    else:
                        mark[other] = e
                        mark_edge[other] = d
                        if side == 0:
                            eu[d] = a
                        else:
                            ev[d] = a
                        nxt[s] = new_head
                        new_head = s
                s = s_next
        head[a] = new_head
        head[b] = -1
        s = new_head
        while s != -1:
            d = s >> 1
            other = ev[d] if (s & 1) == 0 else eu[d]
            c = pair_cost(mom, tmp, a, other, elen[d], w_fit, w_orient, w_shape)
            heap_set(hk, hi, pos, d, c, size)
            s = nxt[s]

    _join_roots(mom, node, live, k, left, right, joined)
    return left, right, joined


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
def _initial_costs(mom, eu, ev, elen, w_fit, w_orient, w_shape):
    """(E,) cost of every dual edge before any merge (each on its own, so in parallel)."""
    n_edges = len(eu)
    hk = np.empty(n_edges)
    chunks = min(n_edges, 64)
    for i in numba.prange(chunks):
        tmp = np.empty(K)
        for e in range(i * n_edges // chunks, (i + 1) * n_edges // chunks):
            hk[e] = pair_cost(mom, tmp, eu[e], ev[e], elen[e], w_fit, w_orient, w_shape)
    return hk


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
