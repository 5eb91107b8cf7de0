"""Area-uniform points on triangles: the one map from the unit square, and paired strata.

Every sampler of points on faces (the VPA's stratified estimator, the reference's
receiver and emitter points, the solver's link and gather points) draws ``(u, v)`` in
the unit square its own way (jittered grid, paired strata, hashed R2 sequence) and maps
it onto the triangle ``(p0, p1, p2)`` here, by the square-root map

    r = √u,    (b0, b1, b2) = (1 − r, r (1 − v), r v),    p = b0 p0 + b1 p1 + b2 p2,

which takes the uniform measure on ``[0, 1]²`` to the uniform area measure on the triangle
(Turk, Graphics Gems I; pbrt's ``SampleUniformTriangle`` is the same map up to the
order of the corners). It preserves strata: a cell of the square maps to a region of
the triangle of the same area fraction.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def square_to_triangle(u: float, v: float) -> tuple[float, float, float]:
    """Barycentric weights ``(b0, b1, b2)`` of the area-uniform point of ``(u, v) ∈ [0, 1]²``."""
    r = np.sqrt(u)
    return 1.0 - r, r * (1.0 - v), r * v


@numba.njit(cache=True)
def triangle_point(t, u, v, out):
    """Write the point of ``(u, v)`` (:func:`square_to_triangle`) on triangle ``t`` into ``out``.

    Parameters
    ----------
    t : (3, 3) float64
        Corners (rows).
    u, v : float
        In ``[0, 1]``.
    out : (3,) float64
    """
    b0, b1, b2 = square_to_triangle(u, v)
    for k in range(3):
        out[k] = b0 * t[0, k] + b1 * t[1, k] + b2 * t[2, k]


@numba.njit(cache=True)
def _triangle_points(tri, st, out):
    for i in range(st.shape[0]):
        for j in range(st.shape[1]):
            triangle_point(tri[i], st[i, j, 0], st[i, j, 1], out[i, j])


def triangle_points(triangles: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Points of unit-square samples on their triangles (:func:`square_to_triangle`).

    Parameters
    ----------
    triangles : (B, 3, 3) float64
    st : (B, n, 2) float64
        ``(u, v)`` samples in ``[0, 1]²``, ``n`` per triangle.

    Returns
    -------
    (B, n, 3) float64
    """
    tri = np.ascontiguousarray(triangles, dtype=np.float64)
    st = np.ascontiguousarray(st, dtype=np.float64)
    out = np.empty((*st.shape[:2], 3))
    _triangle_points(tri, st, out)
    return out


def paired_strata(rng: np.random.Generator, n_faces: int, n: int) -> np.ndarray:
    """(n_faces, n, 2) points in [0, 1)²: n jittered cells of an nx × ny grid per face, in pairs.

    ``nx = ⌊√n⌋``, ``ny = ⌈n / nx⌉``; each face uses n of the nx·ny cells (a random subset
    when ``nx·ny > n``), so every sample is still uniform on the square. Cell ``c`` is
    column ``c // ny``, row ``c % ny``. The cells in increasing order are cut into
    consecutive pairs (neighbouring cells); samples ``2p, 2p + 1`` are one pair, the pairs
    in random order and each pair's two cells in random order (an odd last cell comes
    last). Two streams drawn this way pair their samples at random, pair by pair, so
    samples ``2p`` and ``2p + 1`` are neighbours in both: the collapsed-strata noise
    estimate of :mod:`harness.radiosity.reference` relies on it.
    """
    nx = max(1, int(np.sqrt(n)))
    ny = -(-n // nx)
    if nx * ny == n:
        cells = np.broadcast_to(np.arange(n), (n_faces, n))
    else:
        cells = np.sort(rng.permuted(np.tile(np.arange(nx * ny), (n_faces, 1)), axis=1)[:, :n])
    pairs = n // 2
    first = 2 * rng.permuted(np.tile(np.arange(pairs), (n_faces, 1)), axis=1)
    flip = rng.integers(0, 2, (n_faces, pairs))
    jitter = rng.random((n_faces, n, 2))
    out = np.empty((n_faces, n, 2))
    _strata(np.ascontiguousarray(cells), first, flip, jitter, nx, ny, out)
    return out


@numba.njit(cache=True)
def _strata(cells, first, flip, jitter, nx, ny, out):
    """The jittered points of :func:`paired_strata`: sample ``2p`` (``2p + 1``) takes cell
    ``cells[first_p + flip_p]`` (``cells[first_p + 1 − flip_p]``), an odd last one the last."""
    b, n = jitter.shape[0], jitter.shape[1]
    pairs = n // 2
    for i in range(b):
        for q in range(n):
            o = n - 1
            if q < 2 * pairs:
                f = flip[i, q // 2]
                o = first[i, q // 2] + (f if q % 2 == 0 else 1 - f)
            c = cells[i, o]
            out[i, q, 0] = (c // ny + jitter[i, q, 0]) / nx
            out[i, q, 1] = (c % ny + jitter[i, q, 1]) / ny
