"""Queries on a cluster tree whose faces lie in DFS order, for the VPA walks (:mod:`harness.vpa`).

* :func:`cluster_boxes`: every cluster's padded world box and DFS range, one cache line each;
* :func:`lca_table`, :func:`deciding`: the lowest common ancestor of two leaves in O(1), a
  range minimum over the splits between neighbouring leaves (sparse table), and which of its
  children holds the first leaf; :func:`kid_boxes`: the box rows of those children, side by
  side; :func:`lca_and_child` is the vectorised query;
* :func:`preorder`: pre-order slots, so the accumulators of a bottom-up pass and of
  neighbouring rays sit in neighbouring memory;
* :func:`box_exit`: where a ray leaves a box.
"""

from __future__ import annotations

import numba
import numpy as np

from harness.mesh import Mesh
from harness.tree import ClusterTree

BOX_PAD = 1e-6
"""Padding of cluster boxes and of each ray's pruning limit and ``tfar`` (normalised units):
float32 hit distances are within ~1e-7 of the float64 geometry, so a hit beyond the padded
exit is certainly outside the box."""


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
def lca_table(left, right, end, depth, n_faces):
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
def _outward(x, up):
    """``x`` as a float32 rounded away from the box's inside (up for a maximum)."""
    f = np.float32(x)
    if up and np.float64(f) < x:
        f = np.nextafter(f, np.float32(np.inf))
    elif not up and np.float64(f) > x:
        f = np.nextafter(f, np.float32(-np.inf))
    return f


@numba.njit(cache=True)
def kid_boxes(box, left, right, split_node, n_faces):
    """Rows ``2m`` and ``2m + 1``: the :func:`cluster_boxes` rows of the left and right child
    of the node owning split ``m``, both in the cache line of the LCA's split, in float32: the
    box rounded outward (so it still holds the child's faces), then the DFS range as two
    int32 in the same bytes (read them through an int32 view). Returns
    (2 · max(F − 1, 1), 8) float32."""
    kid_box = np.zeros((2 * len(split_node), 8), np.float32)
    ranges = kid_box.view(np.int32)
    for m in range(len(split_node)):
        c = split_node[m]
        if c >= n_faces:  # (a one-face mesh has no split: its dummy row stays 0)
            for r, child in ((2 * m, left[c]), (2 * m + 1, right[c])):
                for k in range(3):
                    kid_box[r, k] = _outward(box[child, k], False)
                    kid_box[r, 3 + k] = _outward(box[child, 3 + k], True)
                ranges[r, 6], ranges[r, 7] = np.int32(box[child, 6]), np.int32(box[child, 7])
    return kid_box


@numba.njit(cache=True)
def deciding(st, lg, i, j):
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
    st, lg, node = lca_table(tree.left, tree.right, tree.end, tree.depth, tree.n_faces)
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
        depth[r], split[r], side[r] = deciding(st, lg, i[r], j[r])
    return depth, split, side


@numba.njit(cache=True)
def box_exit(p, d, box):
    """Distance along ``d`` from ``p`` (inside the box) to the far side of a
    :func:`cluster_boxes` row."""
    t = np.inf
    for k in range(3):
        if d[k] > 0.0:
            t = min(t, (box[3 + k] - p[k]) / d[k])
        elif d[k] < 0.0:
            t = min(t, (box[k] - p[k]) / d[k])
    return t


@numba.njit(cache=True)
def preorder(left, right, root, n_faces, split_node):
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
