"""Coincident faces: the faces that lie on another face's plane, found once per scene.

Where faces of two objects lie in one plane within :data:`COINCIDENT` of the scene
diagonal, facing the same way, and overlap, the later object in the scene lies on top: it
*covers* the earlier one's faces there. Where two faces face each other's backs in one
plane (a two-sided sheet), each is the other's *twin*. Rays cannot order such faces
(float32 rounding picks one at random, differently for every ray), so the solver and the
reference decide by these rules instead (:mod:`harness.radiosity.links`,
:mod:`harness.radiosity.reference_rays`): :func:`coincident_faces` finds the candidate
pairs, :func:`on_faces` decides per point.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree

COINCIDENT = 1e-7
"""Faces whose planes agree within this fraction of the scene diagonal are coincident (the
ray re-cast step, :data:`harness.rays.STEP`, is the same fraction)."""


PARALLEL = 1e-4
"""Faces whose unit normals, and plane offsets over the scene diagonal, agree within this are
candidates for coincident faces (then checked by the distance of their corners)."""


_MIX = np.array([1, 1 << 13, 1 << 26, 1 << 39], np.int64)
"""Weights of a 4-D grid cell's integer coordinates in its int64 code (wrapping: equal cells
have equal codes; two cells sharing a code only add candidates)."""


def _code(c: np.ndarray) -> np.ndarray:
    """(n,) int64 codes of (n, 4) integer-valued float cell coordinates."""
    c = np.clip(c, -(2.0**62), 2.0**62).astype(np.int64)
    return c[:, 0] * _MIX[0] + c[:, 1] * _MIX[1] + c[:, 2] * _MIX[2] + c[:, 3] * _MIX[3]


def _in(a: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Whether each of the int64 ``a`` is in the sorted ``table`` (fast when that is small)."""
    if not len(table):
        return np.zeros(len(a), bool)
    bits = np.zeros(1 << 16, bool)  # a pre-check by a Fibonacci hash: most of ``a`` misses
    bits[(table * -7046029254386353131).view(np.uint64) >> np.uint64(48)] = True
    out = bits[(a * -7046029254386353131).view(np.uint64) >> np.uint64(48)]
    i = np.flatnonzero(out)
    out[i] = table[np.minimum(np.searchsorted(table, a[i]), len(table) - 1)] == a[i]
    return out


def _unique(a: np.ndarray) -> np.ndarray:
    """The sorted distinct values of the int64 ``a`` (``np.unique`` hashes: slower here)."""
    a = np.sort(a)
    keep = np.ones(len(a), bool)
    keep[1:] = a[1:] != a[:-1]
    return a[keep]


_CELL = 16.0
"""Grid cell width of :func:`_close_pairs`, over its grown radius (at least 2)."""


def _margin(r: float, x: np.ndarray) -> float:
    """``r`` grown past the rounding of the trees' test and of ``(x -+ m) / s`` (x: all keys)."""
    return r * (1.0 + 1e-3) + 16.0 * np.finfo(float).eps * float(np.abs(x).max())


def _cells(x: np.ndarray, m: float) -> np.ndarray:
    """(n,) int64 codes of the grid cells of the (n, 4) points ``x`` (:func:`_close_pairs`)."""
    return _code(np.floor(x / (_CELL * m)))


def _close_pairs(
    a: np.ndarray, b: np.ndarray, r: float, m: float, cb: np.ndarray, same: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, j) with ``a[i]``, ``b[j]`` within ``r``, as the k-d tree tests it.

    Only the rows of ``a`` whose grid cell grown by ``m`` (:func:`_margin` of all keys)
    meets the cell of a row of ``b``, and those rows of ``b``, go into the two trees
    (cells ``_CELL · m`` wide: every pair within ``r`` has both). ``same``: ``b`` is
    ``-a``, whose pairs are symmetric (those rows of ``b`` serve for ``a``).

    Parameters
    ----------
    a, b : (n, 4), (k, 4) float
    cb : (k,) int64
        ``_cells(b, m)``.

    Returns
    -------
    i, j : (p,) int64
    """
    s = _CELL * m
    lo = np.floor((a - m) / s)
    up = (np.floor((a + m) / s) > lo).astype(np.int64)  # also the next cell in that axis
    base, bits = _code(lo), up[:, 0] | up[:, 1] << 1 | up[:, 2] << 2 | up[:, 3] << 3
    rows, codes, split = [np.arange(len(a))], [base], np.flatnonzero(bits)
    for step in range(1, 16):  # the 2-16 cells around each row, by the axes stepped
        i = split[bits[split] & step == step]
        rows.append(i)
        codes.append(base[i] + _MIX[[k for k in range(4) if step >> k & 1]].sum())
    row, code = np.concatenate(rows), np.concatenate(codes)
    ua = _unique(code)
    if 8 * len(ua) < len(cb):  # few cells around a: look b's cells up in them
        hit = _unique(cb[_in(cb, ua)])
    else:
        both = np.sort(np.concatenate([ua, _unique(cb)]), kind="stable")  # a merge
        hit = both[:-1][both[1:] == both[:-1]]
    jb = np.flatnonzero(_in(cb, hit))
    ia = jb if same else np.flatnonzero(np.bincount(row[_in(code, hit)], minlength=len(a)))
    if not len(ia) or not len(jb):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    h = cKDTree(a[ia]).sparse_distance_matrix(cKDTree(b[jb]), r, output_type="ndarray")
    return ia[h["i"]], jb[h["j"]]


def coincident_faces(
    tri: np.ndarray, normals: np.ndarray, face_object: np.ndarray, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Candidate coincident faces: covers (same facing, a later object) and twins (facing back).

    Two faces are candidates when their planes agree: ``(L n, n·c)`` within
    ``PARALLEL · L`` (Euclidean, 4-D; ``L`` the faces' bounding-box diagonal, ``c`` the
    centroid; opposite normals and offsets for twins), the three corners of one lie
    within ``tol`` of the other's plane, and their bounding boxes grown by ``tol``
    overlap. Whether a given point lies on a candidate is decided per point
    (:func:`on_faces`).

    * A *cover* of face ``f`` faces the same way and belongs to a later object
      than ``f``'s: where it lies on ``f``, it is on top (module docstring).
    * A *twin* of ``f`` faces the other way (any object, also ``f``'s own): the
      two are the front and back of one sheet; a ray reaching ``f``'s back there
      reaches the twin's front.

    The plane keys within ``PARALLEL · L`` are found by k-d trees of only the faces that
    a grid of cells admits (:func:`_close_pairs`).

    Parameters
    ----------
    tri : (F, 3, 3) float
    normals : (F, 3) float
        Unit normals (zero for degenerate faces, which are never candidates).
    face_object : (F,) int
    tol : float
        Coincidence distance, the units of ``tri``.

    Returns
    -------
    cover_ptr, cover_idx, twin_ptr, twin_idx : int64
        CSR lists: the covers of face ``f`` are ``cover_idx[cover_ptr[f]:cover_ptr[f + 1]]``
        in increasing face id, likewise the twins.
    """
    F = len(tri)
    t0, t1, t2 = tri[:, 0], tri[:, 1], tri[:, 2]
    lo, hi = np.minimum(np.minimum(t0, t1), t2), np.maximum(np.maximum(t0, t1), t2)
    L = float(np.linalg.norm(hi.max(axis=0) - lo.min(axis=0))) if F else 0.0
    live = np.flatnonzero(np.linalg.norm(normals, axis=1) > 0.5)
    nl = normals[live]
    centre = ((t0 + t1 + t2) / 3.0)[live]  # tri.mean(axis=1), the same sum order
    key = np.column_stack([L * nl, np.einsum("ij,ij->i", nl, centre)])
    obj = face_object[live]

    r = 2.0 * PARALLEL * L
    covers, twins = [], []
    if len(live) and L > 0:
        m = _margin(r, key)
        cells = _cells(key, m)
        for o in np.unique(obj)[:-1]:  # pairs (f in object o, g in a later object)
            mine, other = np.flatnonzero(obj == o), np.flatnonzero(obj > o)
            if len(mine) <= len(other):  # grow the cells of the smaller side
                i, j = _close_pairs(key[mine], key[other], r, m, cells[other])
            else:
                j, i = _close_pairs(key[other], key[mine], r, m, cells[mine])
            covers.append(np.stack([live[mine[i]], live[other[j]]], axis=1))
        i, j = _close_pairs(key, -key, r, m, _cells(-key, m), same=True)
        twins = [np.stack([live[i], live[j]], axis=1)]

    def csr(parts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        p = np.concatenate([np.zeros((0, 2), np.int64), *parts])
        f, g = p[:, 0], p[:, 1]
        keep = (f != g) & np.all((lo[f] <= hi[g] + tol) & (lo[g] <= hi[f] + tol), axis=1)
        p, f, g = p[keep], f[keep], g[keep]
        # Corners of one within tol of the other's plane (either way round).
        d_fg = np.abs(np.einsum("pkj,pj->pk", tri[f] - tri[g][:, None, 0], normals[g])).max(1)
        d_gf = np.abs(np.einsum("pkj,pj->pk", tri[g] - tri[f][:, None, 0], normals[f])).max(1)
        p = p[np.minimum(d_fg, d_gf) <= tol]
        p = p[np.lexsort((p[:, 1], p[:, 0]))]
        ptr = np.zeros(F + 1, np.int64)
        np.add.at(ptr, p[:, 0] + 1, 1)
        return np.cumsum(ptr), np.ascontiguousarray(p[:, 1], dtype=np.int64)

    return (*csr(covers), *csr(twins))


@numba.njit(cache=True)
def on_faces(points, faces, ptr, idx, tri, tol):
    """The last candidate face (highest id) that each point lies on, or -1.

    Parameters
    ----------
    points : (n, 3) float64
        Points on (or near) their faces.
    faces : (n,) int64
        The face of each point (-1: none, result -1).
    ptr, idx : int64
        CSR candidate lists per face (:func:`coincident_faces`).
    tri : (F, 3, 3) float64
        In the units of ``points``.
    tol : float
        A point lies on a candidate when within ``tol`` of its plane and inside it (edges
        included).

    Returns
    -------
    (n,) int64
    """
    n = len(faces)
    out = np.full(n, -1, np.int64)
    nrm = np.empty(3)
    for i in range(n):
        f = faces[i]
        if f < 0:
            continue
        for q in range(ptr[f], ptr[f + 1]):
            g = idx[q]
            e1 = tri[g, 1] - tri[g, 0]
            e2 = tri[g, 2] - tri[g, 0]
            nrm[0] = e1[1] * e2[2] - e1[2] * e2[1]
            nrm[1] = e1[2] * e2[0] - e1[0] * e2[2]
            nrm[2] = e1[0] * e2[1] - e1[1] * e2[0]
            ln = np.sqrt(nrm[0] ** 2 + nrm[1] ** 2 + nrm[2] ** 2)
            if ln <= 0.0:
                continue
            h = 0.0
            for k in range(3):
                h += (points[i, k] - tri[g, 0, k]) * nrm[k] / ln
            if abs(h) > tol:
                continue
            inside = True
            for j in range(3):
                a0 = tri[g, j]
                a1 = tri[g, (j + 1) % 3]
                ex, ey, ez = a1[0] - a0[0], a1[1] - a0[1], a1[2] - a0[2]
                px = points[i, 0] - a0[0]
                py = points[i, 1] - a0[1]
                pz = points[i, 2] - a0[2]
                cx = ey * pz - ez * py
                cy = ez * px - ex * pz
                cz = ex * py - ey * px
                if cx * nrm[0] + cy * nrm[1] + cz * nrm[2] < 0.0:
                    inside = False
                    break
            if inside:
                out[i] = g
    return out


def coincident_tol(vertices: np.ndarray) -> float:
    """:data:`COINCIDENT` times the diagonal of the vertices' bounding box."""
    if not len(vertices):
        return 0.0
    return COINCIDENT * float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
