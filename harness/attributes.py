"""Per-cluster attributes (chapter4-math.md §1): sums, oriented boxes, six-axis NUPA samples.

Every array is indexed by cluster id (``C`` nodes of a :class:`~harness.tree.ClusterTree`).

Choices (chapter4-math.md §1 marks them as such):

* **Box z axis**: the normal of the least-squares plane through the cluster's
  *face corners* (every face adds its three corners, so a vertex shared by k
  faces of the cluster counts k times; this is MixKit's ``MxFitFrame``
  convention). It is the eigenvector of the corner covariance with the
  smallest eigenvalue, oriented so that ``z · S >= 0``.
* **Box x, y axes**: the other two covariance eigenvectors (PCA of the corners):
  x the largest-eigenvalue one, with its largest-magnitude component made
  positive; ``y = z × x`` (right-handed).
* **Box extents**: the tightest box in that frame containing every corner of
  the cluster's faces (= every vertex it uses).

Numerics: additive quantities (A, S, world-axis NUPA samples, corner moments)
are accumulated bottom-up over the tree (each node = left + right) rather
than as prefix-sum differences, so a small cluster's sum has a rounding error
relative to its *own* magnitude, not to the whole model's; the moments are
merged with the parallel-axis (Chan) formula about each cluster's own mean,
so translating the model by 1e5 does not cancel digits. Degenerate
eigenproblems (single face, flat, collinear, zero-area clusters) still give
an orthonormal frame: ``numpy.linalg.eigh`` always returns orthonormal
eigenvectors and the frame is re-orthonormalised afterwards.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np

from harness.mesh import Mesh
from harness.tree import ClusterTree

log = logging.getLogger(__name__)

#: Order of the six axis samples in ``nupa_obb`` / ``nupa_world``.
AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


@dataclass(frozen=True, eq=False)
class ClusterAttrs:
    """What every estimator needs about every cluster.

    Attributes
    ----------
    S : (C, 3) float64
        Sum-area normal Σ a_i (Eq. 40).
    A : (C,) float64
        Area Σ A_i (Eq. 41).
    n_faces : (C,) int64
        Faces in the cluster.
    frame : (C, 3, 3) float64
        Box axes as rows: ``frame[c, 0]`` = x, ``[c, 1]`` = y, ``[c, 2]`` = z
        (best-fit plane normal); orthonormal and right-handed.
    center : (C, 3) float64
        Box centre (world coordinates).
    half_extents : (C, 3) float64
        Box half sizes along x, y, z (>= 0).
    side_areas : (C, 3) float64
        Areas of the box faces perpendicular to x, y, z:
        ``(4 hy hz, 4 hx hz, 4 hx hy)``.
    nupa_obb : (C, 6) float64
        Exact NUPA Σ_i (a_i·ω)⁺ along +x, −x, +y, −y, +z, −z of the cluster's own box.
    nupa_world : (C, 6) float64
        Exact NUPA along the world axes +x, −x, +y, −y, +z, −z.
    face_area_normals : (F, 3) float64
        Area normals by face id (= leaf node id), for the exact NUPA of any direction.
    left, right : (C,) int64
        Children (-1 at leaves); children ids are below their parent's.
    order : (F,) int64
        Tree face order; cluster c is faces ``order[start[c]:end[c]]``.
    start, end : (C,) int64
    """

    S: np.ndarray
    A: np.ndarray
    n_faces: np.ndarray
    frame: np.ndarray
    center: np.ndarray
    half_extents: np.ndarray
    side_areas: np.ndarray
    nupa_obb: np.ndarray
    nupa_world: np.ndarray
    face_area_normals: np.ndarray
    left: np.ndarray
    right: np.ndarray
    order: np.ndarray
    start: np.ndarray
    end: np.ndarray

    @property
    def n_clusters(self) -> int:
        return len(self.A)

    @property
    def n_leaves(self) -> int:
        return len(self.face_area_normals)


def compute_attributes(mesh: Mesh, tree: ClusterTree) -> ClusterAttrs:
    """Compute every cluster's :class:`ClusterAttrs`.

    Parameters
    ----------
    mesh : Mesh
        F faces.
    tree : ClusterTree
        Over the same F faces (C = 2F − 1 nodes).

    Returns
    -------
    ClusterAttrs

    Notes
    -----
    Cost: O(C) for the sums and frames, plus O(Σ_c n_faces[c]) = O(Σ leaf
    depths) for the box extents and box-axis NUPA samples (one pass over each
    cluster's faces, compiled, parallel over clusters).
    """
    if tree.n_faces != mesh.n_faces:
        raise ValueError(f"tree has {tree.n_faces} faces, mesh {mesh.n_faces}")
    an = np.ascontiguousarray(mesh.area_normals, dtype=np.float64)
    tris = np.ascontiguousarray(mesh.triangles, dtype=np.float64)
    left, right = tree.left, tree.right
    A, S, nupa_world, n_faces = _bottom_up_sums(mesh.areas.astype(np.float64), an, left, right)
    mean, m2 = _bottom_up_moments(tris, left, right)
    frame = _frames(m2, S)
    lo, hi, nupa_obb = _extents_and_samples(
        tris[tree.order], an[tree.order], tree.start, tree.end, frame, mean
    )
    half = 0.5 * (hi - lo)
    center = mean + np.einsum("cij,ci->cj", frame, 0.5 * (hi + lo))
    side = 4.0 * np.stack(
        [half[:, 1] * half[:, 2], half[:, 0] * half[:, 2], half[:, 0] * half[:, 1]], axis=1
    )
    log.info("attributes: %d clusters over %d faces", len(A), mesh.n_faces)
    return ClusterAttrs(
        S=S,
        A=A,
        n_faces=n_faces,
        frame=frame,
        center=center,
        half_extents=half,
        side_areas=side,
        nupa_obb=nupa_obb,
        nupa_world=nupa_world,
        face_area_normals=an,
        left=left,
        right=right,
        order=tree.order,
        start=tree.start,
        end=tree.end,
    )


@numba.njit(cache=True)
def _bottom_up_sums(areas, an, left, right):
    """A, S, world-axis NUPA samples and face counts, each node = left + right."""
    n_leaves = len(areas)
    n = len(left)
    A = np.zeros(n)
    S = np.zeros((n, 3))
    P = np.zeros((n, 6))
    cnt = np.zeros(n, np.int64)
    for f in range(n_leaves):
        A[f] = areas[f]
        cnt[f] = 1
        for k in range(3):
            v = an[f, k]
            S[f, k] = v
            if v > 0:
                P[f, 2 * k] = v
            else:
                P[f, 2 * k + 1] = -v
    for c in range(n_leaves, n):
        a, b = left[c], right[c]
        A[c] = A[a] + A[b]
        cnt[c] = cnt[a] + cnt[b]
        for k in range(3):
            S[c, k] = S[a, k] + S[b, k]
        for k in range(6):
            P[c, k] = P[a, k] + P[b, k]
    return A, S, P, cnt


@numba.njit(cache=True)
def _bottom_up_moments(tris, left, right):
    """Mean (C, 3) and centred scatter Σ (p − mean)(p − mean)ᵀ (C, 3, 3) of face corners."""
    n_leaves = tris.shape[0]
    n = len(left)
    mean = np.zeros((n, 3))
    m2 = np.zeros((n, 3, 3))
    cnt = np.zeros(n)
    for f in range(n_leaves):
        for k in range(3):
            mean[f, k] = (tris[f, 0, k] + tris[f, 1, k] + tris[f, 2, k]) / 3.0
        for j in range(3):
            for i in range(3):
                for k in range(3):
                    m2[f, i, k] += (tris[f, j, i] - mean[f, i]) * (tris[f, j, k] - mean[f, k])
        cnt[f] = 3.0
    d = np.empty(3)
    for c in range(n_leaves, n):
        a, b = left[c], right[c]
        na, nb = cnt[a], cnt[b]
        nc = na + nb
        cnt[c] = nc
        for k in range(3):
            d[k] = mean[b, k] - mean[a, k]
            mean[c, k] = mean[a, k] + d[k] * (nb / nc)
        w = na * nb / nc
        for i in range(3):
            for k in range(3):
                m2[c, i, k] = m2[a, i, k] + m2[b, i, k] + d[i] * d[k] * w
    return mean, m2


def _frames(m2: np.ndarray, S: np.ndarray) -> np.ndarray:
    """(C, 3, 3) orthonormal right-handed frames (rows x, y, z) from the corner scatter."""
    scale = np.abs(m2).max(axis=(1, 2))
    scale[scale == 0] = 1.0
    # eigh on the scaled matrix: the eigenvectors do not change, tiny clusters stay well scaled.
    _, vec = np.linalg.eigh(m2 / scale[:, None, None])
    z = vec[:, :, 0]
    x = vec[:, :, 2]
    flip = np.einsum("ij,ij->i", z, S) < 0
    z[flip] *= -1.0
    # Canonical sign of x: its largest-magnitude component positive.
    big = np.take_along_axis(x, np.abs(x).argmax(axis=1)[:, None], axis=1)
    x *= np.where(big < 0, -1.0, 1.0)
    # Re-orthonormalise (eigh is orthonormal to rounding; keep it exactly so for the bounds).
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x -= np.einsum("ij,ij->i", x, z)[:, None] * z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    return np.ascontiguousarray(np.stack([x, y, z], axis=1))


@numba.njit(cache=True, parallel=True)
def _extents_and_samples(tris_ord, an_ord, start, end, frame, mean):
    """Per cluster: min/max of corner coordinates in its frame (about its mean) and box-axis NUPA.

    ``tris_ord`` (F, 3, 3) and ``an_ord`` (F, 3) are in tree order, so each
    cluster's faces are the contiguous rows ``start[c]:end[c]``.
    """
    n = len(start)
    lo = np.empty((n, 3))
    hi = np.empty((n, 3))
    P = np.zeros((n, 6))
    for c in numba.prange(n):
        ax = frame[c]
        l0 = np.inf
        l1 = np.inf
        l2 = np.inf
        h0 = -np.inf
        h1 = -np.inf
        h2 = -np.inf
        p = np.zeros(6)
        m0, m1, m2 = mean[c, 0], mean[c, 1], mean[c, 2]
        for r in range(start[c], end[c]):
            for j in range(3):
                q0 = tris_ord[r, j, 0] - m0
                q1 = tris_ord[r, j, 1] - m1
                q2 = tris_ord[r, j, 2] - m2
                u = ax[0, 0] * q0 + ax[0, 1] * q1 + ax[0, 2] * q2
                v = ax[1, 0] * q0 + ax[1, 1] * q1 + ax[1, 2] * q2
                w = ax[2, 0] * q0 + ax[2, 1] * q1 + ax[2, 2] * q2
                l0 = min(l0, u)
                h0 = max(h0, u)
                l1 = min(l1, v)
                h1 = max(h1, v)
                l2 = min(l2, w)
                h2 = max(h2, w)
            for k in range(3):
                s = ax[k, 0] * an_ord[r, 0] + ax[k, 1] * an_ord[r, 1] + ax[k, 2] * an_ord[r, 2]
                if s > 0:
                    p[2 * k] += s
                else:
                    p[2 * k + 1] -= s
        lo[c, 0], lo[c, 1], lo[c, 2] = l0, l1, l2
        hi[c, 0], hi[c, 1], hi[c, 2] = h0, h1, h2
        for k in range(6):
            P[c, k] = p[k]
    return lo, hi, P
