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
    Cost: O(C) for the sums and frames, plus O(Σ_c n_faces[c]) = O(F · mean leaf
    depth) for the box extents and box-axis NUPA samples (compiled, parallel over
    clusters). That term grows faster than F: the greedy hierarchy is far from
    balanced, and its depth grows with F. Per face of a cluster the pass projects
    the vertices the face is the first in the tree order to use (half a vertex per
    face on a closed mesh) and the corners first used outside the cluster (its
    boundary), instead of all three corners (:func:`_extents_and_samples`).
    """
    if tree.n_faces != mesh.n_faces:
        raise ValueError(f"tree has {tree.n_faces} faces, mesh {mesh.n_faces}")
    an = np.ascontiguousarray(mesh.area_normals, dtype=np.float64)
    tris = np.ascontiguousarray(mesh.triangles, dtype=np.float64)
    left, right = tree.left, tree.right
    A, S, nupa_world, n_faces = _bottom_up_sums(mesh.areas.astype(np.float64), an, left, right)
    mean, m2 = _bottom_up_moments(tris, left, right)
    frame = _frames(m2, S)
    lo, hi, nupa_obb = _box_pass(mesh, tree, frame, mean)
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


def _box_pass(
    mesh: Mesh, tree: ClusterTree, frame: np.ndarray, mean: np.ndarray,
    tile: int | None = None, small: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Box extents ``lo``, ``hi`` (C, 3) about ``mean`` in ``frame`` and box-axis NUPA (C, 6)
    of every cluster (:func:`_extents_and_samples`; ``tile``, ``small``: default
    :data:`TILE`, :data:`SMALL`)."""
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    owned, first, owner = _owned_vertices(faces, tree.order, len(mesh.vertices))
    return _extents_and_samples(
        mesh.triangles[tree.order], mesh.area_normals[tree.order], mesh.vertices[owned], first,
        owner, tree.start, tree.end, frame, mean, numba.get_num_threads(),
        TILE if tile is None else tile, SMALL if small is None else small,
    )  # fmt: skip


@numba.njit(cache=True)
def _owned_vertices(faces, order, n_vertices):
    """The vertices in the order of their first use along the tree order ``order`` (F,).

    Returns
    -------
    owned : (V',) int64
        Vertex ids (each used vertex once), by the row that first uses it.
    first : (F + 1,) int64
        Row ``r`` first uses ``owned[first[r]:first[r + 1]]``.
    owner : (F, 4) int32
        The row that first uses each corner of row ``r``, and (column 3) the least of them.
    """
    n_rows = len(order)
    row_of = np.full(n_vertices, -1, np.int64)
    owned = np.empty(n_vertices, np.int64)
    first = np.empty(n_rows + 1, np.int64)
    owner = np.empty((n_rows, 4), np.int32)
    n = 0
    for r in range(n_rows):
        first[r] = n
        f = order[r]
        for j in range(3):
            v = faces[f, j]
            if row_of[v] < 0:
                row_of[v] = r
                owned[n] = v
                n += 1
            owner[r, j] = row_of[v]
        owner[r, 3] = min(owner[r, 0], owner[r, 1], owner[r, 2])
    first[n_rows] = n
    return owned[:n], first, owner


#: Rows of the tree order the box pass reads at a time (about 70 bytes each: a tile stays in
#: a core's L2 cache while the nested clusters over it read it).
TILE = 2048
#: Clusters of at most this many faces project every corner of their faces instead (most of
#: their corners are first used outside them).
SMALL = 64


@numba.njit(cache=True)
def _tile_clusters(start, end, n_rows, tile, small):
    """The clusters of more than ``small`` faces overlapping each tile of ``tile`` rows: tile
    t's are ``clusters[offset[t]:offset[t + 1]]`` (increasing ids)."""
    n_tiles = (n_rows + tile - 1) // tile
    offset = np.zeros(n_tiles + 1, np.int64)
    for c in range(len(start)):
        if end[c] - start[c] > small:
            for t in range(start[c] // tile, (end[c] - 1) // tile + 1):
                offset[t + 1] += 1
    for t in range(n_tiles):
        offset[t + 1] += offset[t]
    fill = offset[:-1].copy()
    clusters = np.empty(offset[-1], np.int64)
    for c in range(len(start)):
        if end[c] - start[c] > small:
            for t in range(start[c] // tile, (end[c] - 1) // tile + 1):
                clusters[fill[t]] = c
                fill[t] += 1
    return offset, clusters


@numba.njit(cache=True, parallel=True)
def _extents_and_samples(  # noqa: PLR0913 (kernel on flat arrays)
    tris_ord, an_ord, pts, first, owner, start, end, frame, mean, parts, tile, small
):
    """Per cluster: min/max of corner coordinates in its frame (about its mean) and box-axis NUPA.

    ``tris_ord`` (F, 3, 3), ``an_ord`` (F, 3) and ``owner`` (F, 4) are in tree order, so each
    cluster's faces are the contiguous rows ``start[c]:end[c]``; ``pts`` (V', 3) are the
    vertices by their first row and ``first`` (F + 1,) where each row's start
    (:func:`_owned_vertices`). A cluster of at most ``small`` faces projects every corner of
    its rows (:func:`_cluster_box`, clusters dealt to the parallel chunks round-robin, as
    their sizes grow with the id). A larger cluster's corners are the vertices first used
    inside its rows (contiguous in ``pts``) and the corners of its rows first used before
    them: its extents project those, the same values as every corner, so the same minima
    and maxima; its NUPA samples are summed over its rows in order, as in
    :func:`_cluster_box`. The large clusters are dealt to ``parts`` parallel parts
    round-robin; each part sweeps the rows once in tiles of ``tile`` rows, and each of its
    clusters over a tile continues its running minima, maxima and sums there, so the nested
    clusters of the deep trees read a tile from memory once. Every cluster is computed by
    one thread over its rows in order: the results depend on neither ``tile``, ``small``
    nor the threads.
    """
    n = len(start)
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    P = np.zeros((n, 6))
    chunks = min(n, 64)
    for i in numba.prange(chunks):
        for c in range(i, n, chunks):
            if end[c] - start[c] <= small:
                _cluster_box(
                    tris_ord, an_ord, start[c], end[c], frame[c], mean[c], lo[c], hi[c], P[c]
                )
    offset, clusters = _tile_clusters(start, end, len(an_ord), tile, small)
    for i in numba.prange(parts):
        for t in range(len(offset) - 1):
            for q in range(offset[t], offset[t + 1]):
                c = clusters[q]
                if c % parts != i:
                    continue
                r0 = max(start[c], t * tile)
                r1 = min(end[c], (t + 1) * tile)
                _extents(pts, first[r0], first[r1], frame, mean, lo, hi, c)
                _rows(tris_ord, an_ord, owner, r0, r1, start[c], frame, mean, lo, hi, P, c)
    return lo, hi, P


@numba.njit(cache=True)
def _extents(pts, i0, i1, frame, mean, lo, hi, c):
    """Widen cluster c's ``lo[c]``, ``hi[c]`` to the points ``pts[i0:i1]`` (V', 3) in its
    frame about its mean."""
    x0, x1, x2 = frame[c, 0, 0], frame[c, 0, 1], frame[c, 0, 2]
    y0, y1, y2 = frame[c, 1, 0], frame[c, 1, 1], frame[c, 1, 2]
    z0, z1, z2 = frame[c, 2, 0], frame[c, 2, 1], frame[c, 2, 2]
    m0, m1, m2 = mean[c, 0], mean[c, 1], mean[c, 2]
    l0, l1, l2 = lo[c, 0], lo[c, 1], lo[c, 2]
    h0, h1, h2 = hi[c, 0], hi[c, 1], hi[c, 2]
    for i in range(i0, i1):
        q0 = pts[i, 0] - m0
        q1 = pts[i, 1] - m1
        q2 = pts[i, 2] - m2
        u = x0 * q0 + x1 * q1 + x2 * q2
        v = y0 * q0 + y1 * q1 + y2 * q2
        w = z0 * q0 + z1 * q1 + z2 * q2
        l0 = min(l0, u)
        h0 = max(h0, u)
        l1 = min(l1, v)
        h1 = max(h1, v)
        l2 = min(l2, w)
        h2 = max(h2, w)
    lo[c, 0], lo[c, 1], lo[c, 2] = l0, l1, l2
    hi[c, 0], hi[c, 1], hi[c, 2] = h0, h1, h2


@numba.njit(cache=True)
def _rows(tris_ord, an_ord, owner, r0, r1, first_row, frame, mean, lo, hi, P, c):  # noqa: PLR0913
    """Continue cluster c (its rows from ``first_row``) over rows ``r0:r1``: the NUPA sums
    ``P[c]`` in row order, and ``lo[c]``, ``hi[c]`` over the corners first used before it."""
    x0, x1, x2 = frame[c, 0, 0], frame[c, 0, 1], frame[c, 0, 2]
    y0, y1, y2 = frame[c, 1, 0], frame[c, 1, 1], frame[c, 1, 2]
    z0, z1, z2 = frame[c, 2, 0], frame[c, 2, 1], frame[c, 2, 2]
    m0, m1, m2 = mean[c, 0], mean[c, 1], mean[c, 2]
    px, nx, py, ny, pz, nz = P[c, 0], P[c, 1], P[c, 2], P[c, 3], P[c, 4], P[c, 5]
    for r in range(r0, r1):
        if owner[r, 3] < first_row:
            for j in range(3):
                if owner[r, j] < first_row:
                    q0 = tris_ord[r, j, 0] - m0
                    q1 = tris_ord[r, j, 1] - m1
                    q2 = tris_ord[r, j, 2] - m2
                    u = x0 * q0 + x1 * q1 + x2 * q2
                    v = y0 * q0 + y1 * q1 + y2 * q2
                    w = z0 * q0 + z1 * q1 + z2 * q2
                    lo[c, 0] = min(lo[c, 0], u)
                    hi[c, 0] = max(hi[c, 0], u)
                    lo[c, 1] = min(lo[c, 1], v)
                    hi[c, 1] = max(hi[c, 1], v)
                    lo[c, 2] = min(lo[c, 2], w)
                    hi[c, 2] = max(hi[c, 2], w)
        a0, a1, a2 = an_ord[r, 0], an_ord[r, 1], an_ord[r, 2]
        s = x0 * a0 + x1 * a1 + x2 * a2
        px += s if s > 0 else 0.0
        nx -= 0.0 if s > 0 else s
        s = y0 * a0 + y1 * a1 + y2 * a2
        py += s if s > 0 else 0.0
        ny -= 0.0 if s > 0 else s
        s = z0 * a0 + z1 * a1 + z2 * a2
        pz += s if s > 0 else 0.0
        nz -= 0.0 if s > 0 else s
    P[c, 0], P[c, 1], P[c, 2], P[c, 3], P[c, 4], P[c, 5] = px, nx, py, ny, pz, nz


@numba.njit(cache=True)
def _cluster_box(tris_ord, an_ord, r0, r1, ax, mean, lo, hi, p):
    x0, x1, x2 = ax[0, 0], ax[0, 1], ax[0, 2]
    y0, y1, y2 = ax[1, 0], ax[1, 1], ax[1, 2]
    z0, z1, z2 = ax[2, 0], ax[2, 1], ax[2, 2]
    m0, m1, m2 = mean[0], mean[1], mean[2]
    l0 = l1 = l2 = np.inf
    h0 = h1 = h2 = -np.inf
    px = nx = py = ny = pz = nz = 0.0
    for r in range(r0, r1):
        for j in range(3):
            q0 = tris_ord[r, j, 0] - m0
            q1 = tris_ord[r, j, 1] - m1
            q2 = tris_ord[r, j, 2] - m2
            u = x0 * q0 + x1 * q1 + x2 * q2
            v = y0 * q0 + y1 * q1 + y2 * q2
            w = z0 * q0 + z1 * q1 + z2 * q2
            l0 = min(l0, u)
            h0 = max(h0, u)
            l1 = min(l1, v)
            h1 = max(h1, v)
            l2 = min(l2, w)
            h2 = max(h2, w)
        a0, a1, a2 = an_ord[r, 0], an_ord[r, 1], an_ord[r, 2]
        s = x0 * a0 + x1 * a1 + x2 * a2
        px += s if s > 0 else 0.0
        nx -= 0.0 if s > 0 else s
        s = y0 * a0 + y1 * a1 + y2 * a2
        py += s if s > 0 else 0.0
        ny -= 0.0 if s > 0 else s
        s = z0 * a0 + z1 * a1 + z2 * a2
        pz += s if s > 0 else 0.0
        nz -= 0.0 if s > 0 else s
    lo[0], lo[1], lo[2] = l0, l1, l2
    hi[0], hi[1], hi[2] = h0, h1, h2
    p[0], p[1], p[2], p[3], p[4], p[5] = px, nx, py, ny, pz, nz
