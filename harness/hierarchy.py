"""Face cluster hierarchy by greedy dual-edge contraction (Garland, Willmott & Heckbert 2001).

The dual graph has a node per face and a dual edge per mesh edge shared by
exactly two faces (:func:`harness.mesh.dual_edges`); boundary and non-manifold
edges give none. A dual edge carries the length of the mesh edges it stands
for. Contracting the cheapest dual edge merges its two clusters; parallel dual
edges to a common neighbour then combine (their lengths add) and every dual
edge of the merged cluster is re-costed. Costs follow MixKit's ``MxDualSlim``
(docs/math.md §14), with a correct 3x3 eigenvalue and every component laid
out:

* **fit**: each face adds one homogeneous point per corner (``Σ p pᵀ``,
  ``Σ p``, ``N``); the cost is the smallest eigenvalue of
  ``Z = Σ p pᵀ − (Σ p)(Σ p)ᵀ / N`` divided by ``N`` (mean squared distance of
  the corners to the best-fit plane), by the closed-form trigonometric method.
* **orientation**: ``Σ_f √A_f (1 − n_f·n̄)² / Σ_f A_f`` with ``n̄`` the
  normalised sum of the face unit normals, expanded into additive moments
  (``Σ w``, ``Σ w n``, ``Σ w n nᵀ`` with ``w = √A``, ``Σ n``, ``Σ A``).
* **shape**: irregularity ``γ = P² / A``, merged perimeter
  ``P₁ + P₂ − 2 ℓ_shared``, cost ``(γ_new − max(γ₁, γ₂)) / γ_new``.

Total cost ``w_fit·fit + w_orient·orientation + w_shape·shape``
(:class:`harness.config.HierarchyConfig`). Degenerate input cannot put NaN or
inf in the heap: a cluster with ``N = 0``, zero area or a zero normal sum gets
a finite value (γ = 0 for zero area, so its shape term is 0; ``n̄ = 0`` when
the normals cancel; the fit and orientation terms are clamped at 0 against
rounding). The heap is keyed by (cost, dual-edge id) and addressable: a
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
input. The heap therefore compares keys with a tolerance (:data:`RTOL`,
:data:`ATOL`): keys within it tie, and ties go to the lower dual-edge id,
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
from harness.mesh import Mesh, dual_edges
from harness.tree import ClusterTree, from_merges

log = logging.getLogger(__name__)

#: Bump when the clustering result for the same input changes (cache key part).
CODE_VERSION = "hierarchy-2"

# Columns of the per-cluster moment table.
_N, _SP, _SPP, _SW, _SWN, _SWNN, _SN, _SA, _P = 0, 1, 4, 10, 11, 14, 20, 23, 24
_K = 25

DEFAULT_WEIGHTS = HierarchyConfig()


def face_moments(mesh: Mesh) -> np.ndarray:
    """Per-face additive moments of the three cost terms.

    Returns
    -------
    (F, 25) float64
        Columns: ``N`` (3 corners), ``Σp`` (3), ``Σppᵀ`` (xx, xy, xz, yy, yz,
        zz), ``Σw`` with ``w = √A``, ``Σ w n`` (3), ``Σ w n nᵀ`` (6, same
        order), ``Σ n`` (3), ``ΣA``, perimeter ``P``.
    """
    t = mesh.triangles
    n = mesh.normals
    a = mesh.areas
    w = np.sqrt(a)
    out = np.empty((mesh.n_faces, _K))
    out[:, _N] = 3.0
    out[:, _SP : _SP + 3] = t.sum(axis=1)
    out[:, _SPP : _SPP + 6] = _sym6(np.einsum("fki,fkj->fij", t, t))
    out[:, _SW] = w
    out[:, _SWN : _SWN + 3] = w[:, None] * n
    out[:, _SWNN : _SWNN + 6] = _sym6(w[:, None, None] * n[:, :, None] * n[:, None, :])
    out[:, _SN : _SN + 3] = n
    out[:, _SA] = a
    out[:, _P] = np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2).sum(axis=1)
    return out


def _sym6(m: np.ndarray) -> np.ndarray:
    """(n, 3, 3) symmetric -> (n, 6) upper triangle xx, xy, xz, yy, yz, zz."""
    return m[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]


@numba.njit(cache=True)
def smallest_eigenvalue_sym3(a00, a01, a02, a11, a12, a22):
    """Smallest eigenvalue of a symmetric 3x3 matrix (closed-form trigonometric method).

    Parameters
    ----------
    a00, a01, a02, a11, a12, a22 : float
        Upper triangle.

    Returns
    -------
    float
    """
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)
    if p2 <= 0.0:
        return q
    p = np.sqrt(p2 / 6.0)
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    r = det / (2.0 * p * p * p)
    r = min(max(r, -1.0), 1.0)
    phi = np.arccos(r) / 3.0
    return q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)


@numba.njit(cache=True)
def _fit_orient(m):
    """Fit and orientation terms of one moment row (length >= 24)."""
    n = m[_N]
    fit = 0.0
    if n > 0.0:
        sx, sy, sz = m[_SP], m[_SP + 1], m[_SP + 2]
        lam = smallest_eigenvalue_sym3(
            m[_SPP] - sx * sx / n,
            m[_SPP + 1] - sx * sy / n,
            m[_SPP + 2] - sx * sz / n,
            m[_SPP + 3] - sy * sy / n,
            m[_SPP + 4] - sy * sz / n,
            m[_SPP + 5] - sz * sz / n,
        )
        fit = max(lam / n, 0.0)
    orient = 0.0
    area = m[_SA]
    if area > 0.0:
        nx, ny, nz = m[_SN], m[_SN + 1], m[_SN + 2]
        ln = np.sqrt(nx * nx + ny * ny + nz * nz)
        if ln > 0.0:
            nx, ny, nz = nx / ln, ny / ln, nz / ln
        else:
            nx, ny, nz = 0.0, 0.0, 0.0
        lin = m[_SWN] * nx + m[_SWN + 1] * ny + m[_SWN + 2] * nz
        quad = (
            m[_SWNN] * nx * nx
            + m[_SWNN + 3] * ny * ny
            + m[_SWNN + 5] * nz * nz
            + 2.0 * (m[_SWNN + 1] * nx * ny + m[_SWNN + 2] * nx * nz + m[_SWNN + 4] * ny * nz)
        )
        orient = max((m[_SW] - 2.0 * lin + quad) / area, 0.0)
    return fit, orient


@numba.njit(cache=True)
def _irregularity(perimeter, area):
    """γ = P² / A, 0 for a zero-area cluster."""
    if area > 0.0:
        return perimeter * perimeter / area
    return 0.0


@numba.njit(cache=True)
def _shape(p1, a1, p2, a2, shared):
    """Shape term of merging two clusters with perimeters p, areas a and shared length."""
    g_new = _irregularity(max(p1 + p2 - 2.0 * shared, 0.0), a1 + a2)
    if g_new <= 0.0:
        return 0.0
    return (g_new - max(_irregularity(p1, a1), _irregularity(p2, a2))) / g_new


@numba.njit(cache=True)
def _pair_cost(mom, tmp, a, b, shared, w_fit, w_orient, w_shape):
    for j in range(_P):
        tmp[j] = mom[a, j] + mom[b, j]
    fit, orient = _fit_orient(tmp)
    shape = _shape(mom[a, _P], mom[a, _SA], mom[b, _P], mom[b, _SA], shared)
    return w_fit * fit + w_orient * orient + w_shape * shape


# ---- addressable binary min-heap of (key, item), keys stored inline ----------------------
# hk[h], hi[h]: key and item at heap position h; pos[item]: position of item (-1 if absent).


#: Keys closer than ``RTOL·max(|k1|, |k2|) + ATOL`` tie (then the smaller item wins), so that
#: costs equal in exact arithmetic (symmetric meshes) compare equal however they round. A
#: translation by 1e6 moves a normalised vertex by ~1e-10, which changes the costs of small
#: faces by up to ~1e-7 relative; 1e-6 covers that (measured on the procedural models).
RTOL = 1e-6
ATOL = 1e-9


@numba.njit(cache=True)
def _less(k1, i1, k2, i2):
    tol = RTOL * max(abs(k1), abs(k2)) + ATOL
    if k1 < k2 - tol:
        return True
    if k1 > k2 + tol:
        return False
    return i1 < i2


@numba.njit(cache=True)
def _sift_up(hk, hi, pos, h):
    k, item = hk[h], hi[h]
    while h > 0:
        up = (h - 1) >> 1
        if not _less(k, item, hk[up], hi[up]):
            break
        hk[h], hi[h] = hk[up], hi[up]
        pos[hi[h]] = h
        h = up
    hk[h], hi[h] = k, item
    pos[item] = h


@numba.njit(cache=True)
def _sift_down(hk, hi, pos, h, size):
    k, item = hk[h], hi[h]
    while True:
        c = 2 * h + 1
        if c >= size:
            break
        if c + 1 < size and _less(hk[c + 1], hi[c + 1], hk[c], hi[c]):
            c += 1
        if not _less(hk[c], hi[c], k, item):
            break
        hk[h], hi[h] = hk[c], hi[c]
        pos[hi[h]] = h
        h = c
    hk[h], hi[h] = k, item
    pos[item] = h


@numba.njit(cache=True)
def _heap_remove(hk, hi, pos, item, size):
    """Remove ``item``; returns the new size."""
    h = pos[item]
    pos[item] = -1
    size -= 1
    if h != size:
        k_old = hk[h]
        hk[h], hi[h] = hk[size], hi[size]
        if _less(hk[h], hi[h], k_old, item):
            _sift_up(hk, hi, pos, h)
        else:
            _sift_down(hk, hi, pos, h, size)
    return size


@numba.njit(cache=True)
def _heap_set(hk, hi, pos, item, key, size):
    """Change the key of ``item`` (in the heap) to ``key``."""
    h = pos[item]
    old = hk[h]
    hk[h] = key
    if _less(key, item, old, item):
        _sift_up(hk, hi, pos, h)
    else:
        _sift_down(hk, hi, pos, h, size)


@numba.njit(cache=True)
def _heap_push(hk, hi, pos, item, key, size):
    """Insert ``item``; returns the new size."""
    hk[size], hi[size] = key, item
    _sift_up(hk, hi, pos, size)
    return size + 1


@numba.njit(cache=True)
def _heapify(hk, hi, pos, size):
    for h in range(size):
        pos[hi[h]] = h
    for h in range(size // 2 - 1, -1, -1):
        _sift_down(hk, hi, pos, h, size)


# ---- greedy contraction ------------------------------------------------------------------


@numba.njit(cache=True)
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
    tmp = np.empty(_K)
    hk = np.empty(n_edges)
    for e in range(n_edges):
        hk[e] = _pair_cost(mom, tmp, eu[e], ev[e], elen[e], w_fit, w_orient, w_shape)
    hi = np.arange(n_edges)
    pos = np.empty(n_edges, np.int64)
    size = n_edges
    _heapify(hk, hi, pos, size)

    k = 0
    while size > 0:
        e = hi[0]
        size = _heap_remove(hk, hi, pos, e, size)
        alive[e] = False
        a, b = eu[e], ev[e]
        left[k] = node[a]
        right[k] = node[b]
        node[a] = n_faces + k
        live[b] = False
        k += 1
        perim = mom[a, _P] + mom[b, _P] - 2.0 * elen[e]
        for j in range(_P):
            mom[a, j] += mom[b, j]
        mom[a, _P] = max(perim, 0.0)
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
                        size = _heap_remove(hk, hi, pos, d, size)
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
            c = _pair_cost(mom, tmp, a, other, elen[d], w_fit, w_orient, w_shape)
            _heap_set(hk, hi, pos, d, c, size)
            s = nxt[s]

    # Join the remaining roots, smallest total area first (ties: smaller node id).
    roots = np.flatnonzero(live)
    n_roots = len(roots)
    area = np.empty(n_roots)
    rnode = np.empty(n_roots, np.int64)
    for i in range(n_roots):
        area[i] = mom[roots[i], _SA]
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
    _heapify(rk, ri, rpos, rsize)
    n_items = n_roots
    while rsize > 1:
        i, ki = ri[0], rk[0]
        rsize = _heap_remove(rk, ri, rpos, i, rsize)
        j, kj = ri[0], rk[0]
        rsize = _heap_remove(rk, ri, rpos, j, rsize)
        left[k] = item_node[i]
        right[k] = item_node[j]
        joined[k] = True
        item_node[n_items] = n_faces + k
        rsize = _heap_push(rk, ri, rpos, n_items, ki + kj, rsize)
        n_items += 1
        k += 1
    return left, right, joined


def merge_cost(
    m1: np.ndarray, m2: np.ndarray, shared: float, weights: HierarchyConfig = DEFAULT_WEIGHTS
) -> tuple[float, float, float, float]:
    """Cost of merging two clusters, from their moment rows (sums of :func:`face_moments` rows).

    Parameters
    ----------
    m1, m2 : (25,) float
        Moments of the two clusters; column 24 is the cluster's perimeter (not
        a sum over faces; :func:`cluster_moments` gives a face set's row).
    shared : float
        Length of the mesh edges the two clusters share.

    Returns
    -------
    total, fit, orientation, shape : float
        ``total`` is the weighted sum the greedy contraction uses.
    """
    m1 = np.asarray(m1, dtype=np.float64)
    m2 = np.asarray(m2, dtype=np.float64)
    fit, orient = _fit_orient(m1 + m2)
    shape = _shape(m1[_P], m1[_SA], m2[_P], m2[_SA], float(shared))
    total = weights.fit * fit + weights.orientation * orient + weights.shape * shape
    return float(total), float(fit), float(orient), float(shape)


def cluster_moments(mesh: Mesh, faces: np.ndarray) -> np.ndarray:
    """(25,) moment row of a face set: sums of :func:`face_moments`, its own perimeter.

    The perimeter counts every edge of the set that is not shared by exactly
    two of its faces through a dual edge (the same rule the contraction uses).
    """
    faces = np.asarray(faces, dtype=np.int64)
    row = face_moments(mesh)[faces].sum(axis=0)
    pairs, length = dual_graph(mesh)
    inside = np.zeros(mesh.n_faces, bool)
    inside[faces] = True
    internal = inside[pairs[:, 0]] & inside[pairs[:, 1]]
    row[_P] -= 2.0 * length[internal].sum()
    return row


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


def dual_graph(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Dual edges with parallel edges (face pairs sharing several edges) combined.

    Returns
    -------
    pairs : (M, 2) int64
        Face pairs, smaller id first, sorted.
    length : (M,) float64
        Total length of the mesh edges each pair shares (normalised units).
    """
    pairs, edge_vertices = dual_edges(mesh.faces)
    v = mesh.vertices
    length = np.linalg.norm(v[edge_vertices[:, 0]] - v[edge_vertices[:, 1]], axis=1)
    n = np.int64(mesh.n_faces)
    uniq, inv = np.unique(pairs[:, 0] * n + pairs[:, 1], return_inverse=True)
    pairs = np.stack([uniq // n, uniq % n], axis=1).reshape(-1, 2)
    return pairs, np.bincount(inv.ravel(), weights=length, minlength=len(uniq))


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
