"""Per-cluster attributes (docs/math.md §1): sums, oriented boxes, six-axis NUPA samples.

Every array is indexed by cluster id (``C`` nodes of a :class:`~harness.tree.ClusterTree`).

Choices (docs/math.md §1 marks them as such):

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
so translating the model by 1e5 does not cancel digits. The 3×3
eigenproblems are solved in compiled code (closed-form eigenvalues of the
scatter scaled by its largest entry; the eigenvector of the best-separated
eigenvalue from the longest cross product of two rows of ``M − λI``, the
middle one from the 2×2 problem in its orthogonal complement, the third by a
cross product), so degenerate clusters (single face, flat, collinear,
zero-area, repeated eigenvalues) still get an orthonormal frame, the same on
every run; the frame is re-orthonormalised afterwards. Where eigenvalues tie
the in-plane axes are any orthonormal pair of the eigenspace (deterministic,
not canonical).
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np

from harness.attributes_box import box_pass, box_rows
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
    Cost: O(C) for the sums and frames, plus O(Σ_c n_faces[c]) = O(F · mean leaf
    depth) for the box extents and box-axis NUPA samples (compiled, parallel over
    clusters). That term grows faster than F: the greedy hierarchy is far from
    balanced, and its depth grows with F. Per face of a cluster the pass projects
    the vertices the face is the first in the tree order to use (half a vertex per
    face on a closed mesh) and the corners first used outside the cluster (its
    boundary), instead of all three corners (:func:`harness.attributes_box.box_pass`).
    """
    if tree.n_faces != mesh.n_faces:
        raise ValueError(f"tree has {tree.n_faces} faces, mesh {mesh.n_faces}")
    an = np.ascontiguousarray(mesh.area_normals, dtype=np.float64)
    tris = np.ascontiguousarray(mesh.triangles, dtype=np.float64)
    left, right = tree.left, tree.right
    # three serial passes, two cores: the moments on a thread of their own
    with ThreadPoolExecutor(1, "moments") as pool:
        moments = pool.submit(_bottom_up_moments, tris, left, right)
        areas = mesh.areas.astype(np.float64)
        A, S, nupa_world, n_faces = _bottom_up_sums(areas, an, left, right)
        rows = box_rows(mesh, tree)
        mean, m2 = moments.result()
    frame = _frames(m2, S)
    lo, hi, nupa_obb = box_pass(mesh, tree, frame, mean, rows=rows)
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


def cluster_areas(mesh: Mesh, tree: ClusterTree) -> tuple[np.ndarray, np.ndarray]:
    """Only ``A`` (C,) float64 and ``n_faces`` (C,) int64 of :func:`compute_attributes`
    (the same values), without the boxes and samples."""
    an = np.ascontiguousarray(mesh.area_normals, dtype=np.float64)
    A, _, _, n_faces = _bottom_up_sums(mesh.areas.astype(np.float64), an, tree.left, tree.right)
    return A, n_faces


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True)
def _eigen_frame(m, s, out):
    """Frame rows (x, y, z) of one symmetric 3x3 scatter ``m`` into ``out`` (3, 3).

    Eigenvalues in closed form (trigonometric) of ``m`` scaled by its largest
    entry; the eigenvector of the best separated one (largest or smallest)
    from cross products of rows of ``M − λI``, the other two by one Jacobi
    rotation in its orthogonal complement, so the frame is orthonormal even
    for repeated eigenvalues; a diagonal scatter gives world axes. z =
    smallest-eigenvalue vector, x = largest.
    """
    big = 0.0
    for i in range(3):
        for k in range(3):
            big = max(big, abs(m[i, k]))
    x = (1.0, 0.0, 0.0)
    z = (0.0, 0.0, 1.0)
    if big > 0.0:
        inv = 1.0 / big
        a00, a01, a02 = m[0, 0] * inv, m[0, 1] * inv, m[0, 2] * inv
        a11, a12, a22 = m[1, 1] * inv, m[1, 2] * inv, m[2, 2] * inv
        a = (a00, a01, a02, a11, a12, a22)
        off = a01 * a01 + a02 * a02 + a12 * a12
        if off == 0.0:
            x, z = _diagonal_axes(a00, a11, a22)
        else:
            q = (a00 + a11 + a22) / 3.0
            b00, b11, b22 = a00 - q, a11 - q, a22 - q
            p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0)
            c00 = b11 * b22 - a12 * a12
            c01 = a01 * b22 - a12 * a02
            c02 = a01 * a12 - b11 * a02
            half_det = 0.5 * (b00 * c00 - a01 * c01 + a02 * c02) / (p * p * p)
            half_det = min(max(half_det, -1.0), 1.0)
            angle = np.arccos(half_det) / 3.0
            if half_det >= 0.0:  # the largest eigenvalue is the best separated
                x = _simple_vector(a, q + p * 2.0 * np.cos(angle))
                _, z = _complement_pair(a, x)
            else:
                z = _simple_vector(a, q + p * 2.0 * np.cos(angle + 2.0 * np.pi / 3.0))
                x, _ = _complement_pair(a, z)
    # orientation: z·S >= 0; x's largest-magnitude component positive
    if z[0] * s[0] + z[1] * s[1] + z[2] * s[2] < 0:
        z = (-z[0], -z[1], -z[2])
    j = 0
    for k in range(1, 3):
        if abs(x[k]) > abs(x[j]):
            j = k
    if x[j] < 0:
        x = (-x[0], -x[1], -x[2])
    # re-orthonormalise (Gram-Schmidt of x against z, y = z × x)
    z = _unit(z)
    xz = x[0] * z[0] + x[1] * z[1] + x[2] * z[2]
    x = _unit((x[0] - xz * z[0], x[1] - xz * z[1], x[2] - xz * z[2]))
    y = _unit(_cross(z, x))
    for k in range(3):
        out[0, k] = x[k]
        out[1, k] = y[k]
        out[2, k] = z[k]


@numba.njit(cache=True)
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@numba.njit(cache=True)
def _unit(v):
    n = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n)


@numba.njit(cache=True)
def _diagonal_axes(d0, d1, d2):
    """World axes (x, z) of a diagonal matrix: x the largest entry's, z the smallest's."""
    d = (d0, d1, d2)
    lo, hi = 0, 0
    for k in range(1, 3):
        if d[k] < d[lo]:
            lo = k
        if d[k] > d[hi]:
            hi = k
    if lo == hi:  # all equal
        lo, hi = 2, 0
    x = (1.0 if hi == 0 else 0.0, 1.0 if hi == 1 else 0.0, 1.0 if hi == 2 else 0.0)
    z = (1.0 if lo == 0 else 0.0, 1.0 if lo == 1 else 0.0, 1.0 if lo == 2 else 0.0)
    return x, z


@numba.njit(cache=True)
def _simple_vector(a, lam):
    """Unit eigenvector of a simple eigenvalue: the longest cross product of rows of M − λI.

    ``a`` = (a00, a01, a02, a11, a12, a22).
    """
    r0 = (a[0] - lam, a[1], a[2])
    r1 = (a[1], a[3] - lam, a[4])
    r2 = (a[2], a[4], a[5] - lam)
    best = (0.0, 0.0, 0.0)
    n2best = 0.0
    for c in (_cross(r0, r1), _cross(r0, r2), _cross(r1, r2)):
        n2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
        if n2 > n2best:
            n2best = n2
            best = c
    if n2best > 0.0:
        n = np.sqrt(n2best)
        return (best[0] / n, best[1] / n, best[2] / n)
    return (0.0, 0.0, 1.0)  # M − λI of rank < 2: cannot happen for a simple eigenvalue


@numba.njit(cache=True)
def _complement_pair(a, w):
    """The other two unit eigenvectors (larger eigenvalue's first), given the unit eigenvector w.

    The matrix restricted to the plane orthogonal to ``w`` (basis u, v) is a
    2x2 symmetric matrix; one Jacobi rotation diagonalises it. Its angle comes
    from the matrix entries alone (not from the eigenvalues), so the pair is
    accurate even when the two eigenvalues are close; when they are equal the
    rotation is the identity.
    """
    a00, a01, a02, a11, a12, a22 = a
    if abs(w[0]) > abs(w[1]):
        inv = 1.0 / np.sqrt(w[0] * w[0] + w[2] * w[2])
        u = (-w[2] * inv, 0.0, w[0] * inv)
    else:
        inv = 1.0 / np.sqrt(w[1] * w[1] + w[2] * w[2])
        u = (0.0, w[2] * inv, -w[1] * inv)
    v = _cross(w, u)
    au = (
        a00 * u[0] + a01 * u[1] + a02 * u[2],
        a01 * u[0] + a11 * u[1] + a12 * u[2],
        a02 * u[0] + a12 * u[1] + a22 * u[2],
    )
    av = (
        a00 * v[0] + a01 * v[1] + a02 * v[2],
        a01 * v[0] + a11 * v[1] + a12 * v[2],
        a02 * v[0] + a12 * v[1] + a22 * v[2],
    )
    r00 = u[0] * au[0] + u[1] * au[1] + u[2] * au[2]
    r01 = u[0] * av[0] + u[1] * av[1] + u[2] * av[2]
    r11 = v[0] * av[0] + v[1] * av[1] + v[2] * av[2]
    theta = 0.5 * np.arctan2(2.0 * r01, r00 - r11)  # (cos, sin): the larger eigenvalue's
    ct, st = np.cos(theta), np.sin(theta)
    big = (ct * u[0] + st * v[0], ct * u[1] + st * v[1], ct * u[2] + st * v[2])
    small = (ct * v[0] - st * u[0], ct * v[1] - st * u[1], ct * v[2] - st * u[2])
    return big, small


@numba.njit(cache=True, parallel=True)
def _frames(m2, S):
    """(C, 3, 3) orthonormal right-handed frames (rows x, y, z) from the corner scatter."""
    n = m2.shape[0]
    frame = np.empty((n, 3, 3))
    for c in numba.prange(n):
        _eigen_frame(m2[c], S[c], frame[c])
    return frame
