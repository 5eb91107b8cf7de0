"""Binary cluster trees as flat arrays (MixKit's layout) with contiguous face ranges.

Node ids: leaf ``f`` (``0 <= f < F``) is the single face ``f``; internal nodes
``F .. C-1`` are numbered in creation order, so every child id is smaller than
its parent's and the root is ``C - 1`` (``C = 2F - 1``). A bottom-up pass is a
loop over increasing ids, a top-down pass over decreasing ids.

The face permutation ``order`` lists faces so that cluster ``c`` is exactly
``order[start[c]:end[c]]``; any additive per-face quantity ``q`` then gives
every cluster's sum as ``cumsum(q[order])[end] - cumsum(q[order])[start]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from harness.errors import HarnessError


@dataclass(frozen=True, eq=False)
class ClusterTree:
    """A full binary tree over the faces of one mesh.

    Attributes
    ----------
    parent : (C,) int64
        Parent id, -1 at the root.
    left, right : (C,) int64
        Child ids, -1 at leaves.
    depth : (C,) int64
        Root 0.
    order : (F,) int64
        Face permutation; cluster ``c`` is ``order[start[c]:end[c]]``.
    start, end : (C,) int64
    joined : (C,) bool
        True for nodes that join separate connected components (not a face
        cluster of one connected surface).
    """

    parent: np.ndarray
    left: np.ndarray
    right: np.ndarray
    depth: np.ndarray
    order: np.ndarray
    start: np.ndarray
    end: np.ndarray
    joined: np.ndarray

    @property
    def n_faces(self) -> int:
        return len(self.order)

    @property
    def n_nodes(self) -> int:
        return len(self.parent)

    @property
    def root(self) -> int:
        return self.n_nodes - 1

    @property
    def sizes(self) -> np.ndarray:
        """(C,) int64 number of faces in each cluster."""
        return self.end - self.start

    @property
    def position(self) -> np.ndarray:
        """(F,) int64 position of each face in ``order`` (the inverse permutation)."""
        pos = np.empty_like(self.order)
        pos[self.order] = np.arange(len(self.order))
        return pos

    def faces_of(self, c: int) -> np.ndarray:
        """Face ids of cluster ``c``."""
        return self.order[self.start[c] : self.end[c]]

    def range_sums(self, per_face: np.ndarray) -> np.ndarray:
        """Sum an additive per-face quantity over every cluster.

        Parameters
        ----------
        per_face : (F, ...) float
            Indexed by face id.

        Returns
        -------
        (C, ...) float64
        """
        q = np.asarray(per_face, dtype=np.float64)[self.order]
        csum = np.concatenate([np.zeros((1, *q.shape[1:])), np.cumsum(q, axis=0)])
        return csum[self.end] - csum[self.start]

    def save(self, path: str | Path, **extra: np.ndarray) -> None:
        """Write the tree (and extra arrays) to ``path`` as an uncompressed .npz (no zlib
        pass on saving or loading), atomically."""
        from harness.io import atomic_savez

        atomic_savez(path, False, **self.arrays(), **extra)

    def arrays(self) -> dict[str, np.ndarray]:
        """The tree's arrays by name."""
        return {k: getattr(self, k) for k in FIELDS}


FIELDS = ("parent", "left", "right", "depth", "order", "start", "end", "joined")


def load_tree(path: str | Path) -> ClusterTree:
    """Read a tree written by :meth:`ClusterTree.save`."""
    import zipfile

    try:
        with np.load(path) as z:
            return ClusterTree(**{k: z[k] for k in FIELDS})
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise HarnessError(f"{path}: not a cluster tree file ({exc})") from None


def from_merges(
    n_faces: int, left: np.ndarray, right: np.ndarray, joined: np.ndarray | None = None
) -> ClusterTree:
    """Build the tree from its merge sequence.

    Parameters
    ----------
    n_faces : int
        F; leaves are nodes ``0..F-1``.
    left, right : (F-1,) int
        Children of internal node ``F + k``; each must be an id below ``F + k``
        and every node but the last must be used exactly once.
    joined : (F-1,) bool, optional
        Marks merges that join connected components.
    """
    left = np.asarray(left, dtype=np.int64)
    right = np.asarray(right, dtype=np.int64)
    n_int = n_faces - 1
    if len(left) != n_int or len(right) != n_int:
        raise ValueError(f"need {n_int} merges for {n_faces} faces, got {len(left)}")
    ids = np.arange(n_faces, n_faces + n_int)
    if n_int and ((left >= ids).any() or (right >= ids).any() or (left < 0).any()):
        raise ValueError("merge children must be existing nodes with smaller ids")
    n = n_faces + n_int
    L = np.full(n, -1, np.int64)
    R = np.full(n, -1, np.int64)
    L[n_faces:], R[n_faces:] = left, right
    parent = np.full(n, -1, np.int64)
    parent[left], parent[right] = ids, ids
    used = np.bincount(np.concatenate([left, right]), minlength=n)
    if (used[:-1] != 1).any() or used[-1] != 0:
        raise ValueError("every node except the root must have exactly one parent")
    j = np.zeros(n, bool)
    if joined is not None:
        j[n_faces:] = np.asarray(joined, bool)
    depth, start, end, order = _layout(L, R, n_faces)
    return ClusterTree(parent, L, R, depth, order, start, end, j)


@numba.njit(cache=True)
def _layout(left, right, n_faces):
    n = len(left)
    size = np.ones(n, np.int64)
    for c in range(n_faces, n):
        size[c] = size[left[c]] + size[right[c]]
    depth = np.zeros(n, np.int64)
    start = np.zeros(n, np.int64)
    for c in range(n - 1, n_faces - 1, -1):
        a, b = left[c], right[c]
        depth[a] = depth[c] + 1
        depth[b] = depth[c] + 1
        start[a] = start[c]
        start[b] = start[c] + size[a]
    end = start + size
    order = np.empty(n_faces, np.int64)
    for f in range(n_faces):
        order[start[f]] = f
    return depth, start, end, order
