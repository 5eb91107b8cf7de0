"""Test helpers: legitimate cluster trees built without the clustering code, and a small crop
of a real scan."""

from __future__ import annotations

import numpy as np

from harness.mesh import Mesh, from_arrays, load_mesh
from harness.tree import ClusterTree, from_merges


def median_split_tree(mesh: Mesh) -> ClusterTree:
    """Recursive median split of the faces along the longest axis of their centroids' box."""
    cent = mesh.centroids
    left: list[int] = []
    right: list[int] = []
    n = mesh.n_faces

    def build(ids: np.ndarray) -> int:
        if len(ids) == 1:
            return int(ids[0])
        c = cent[ids]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        ids = ids[np.argsort(c[:, axis], kind="stable")]
        half = len(ids) // 2
        a, b = build(ids[:half]), build(ids[half:])
        left.append(a)
        right.append(b)
        return n + len(left) - 1

    build(np.arange(n))
    return from_merges(n, np.array(left, np.int64), np.array(right, np.int64))


def chain_tree(n_faces: int, rng: np.random.Generator | int = 0) -> ClusterTree:
    """A maximally deep tree: faces added one at a time, in random order, to one growing cluster."""
    perm = np.random.default_rng(rng).permutation(n_faces)
    left = [int(perm[0])]
    right = [int(perm[1])]
    for k in range(2, n_faces):
        left.append(n_faces + k - 2)
        right.append(int(perm[k]))
    return from_merges(n_faces, np.array(left, np.int64), np.array(right, np.int64))


def scan_crop(path: str, radius: float = 0.12) -> Mesh:
    """The faces of a scan whose centroids lie within ``radius`` of its topmost vertex (on the
    Stanford bunny, ~2,500 faces of the ear region)."""
    full = load_mesh(path)
    top = full.vertices[np.argmax(full.vertices[:, 1])]
    keep = np.linalg.norm(full.centroids - top, axis=1) < radius
    return from_arrays(full.vertices, full.faces[keep], name="bunny_crop")
