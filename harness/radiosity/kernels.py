"""The one point-to-polygon kernel: Lambert's formula for the unoccluded form factor.

The irradiance at a point ``x`` (unit normal ``n_x``) per unit radiosity of a
Lambertian polygon ``P`` with corners ``p_0 … p_{m−1}`` is (Lambert 1760; Baum,
Rushmeier and Winget 1989, Eq. 3)

    F(x ← P) = n_x · Φ,    Φ = (1/2π) Σ_e β_e ĉ_e,

over the edges ``e = (p_i, p_{i+1})`` with ``a = p_i − x``, ``b = p_{i+1} − x``,
``β_e = ∠(a, b)`` and ``ĉ_e`` the unit vector along ``a × b``; ``Φ`` is the
*irradiance vector* (vector radiosity, thesis Eqs. 39 and 42), so ``n · Φ`` is the form factor
for any receiver normal ``n`` that sees all of ``P``.

Clipping rule (the same for every caller):

* the source triangle emits from its front only: the result is zero unless ``x`` is
  strictly in front of its plane, ``n_src · (x − p_0) > 0``;
* the triangle is clipped to the receiver's closed upper half-space
  ``n_x · (p − x) >= 0`` (a corner on the plane is kept, an edge crossing it strictly
  is cut), since the cosine at the receiver is clamped at zero; fewer than three
  corners left give zero;
* ``Φ`` is signed to point from ``x`` towards the source (``Φ · n_src <= 0``), so
  ``Φ · n_x >= 0`` up to rounding, and :func:`point_form_factor` clamps that at 0.

No arrays are allocated: the clipped polygon's edges are summed as they are cut.

Coplanar triangles of one front normal summed as one polygon (:func:`polygon_form_factor`):
an edge shared by two of them is walked once each way, and its two terms ``β ĉ`` cancel
(``a × b = −(b × a)``), so the sum over the triangles equals the sum over the union's
boundary loops alone, and collinear boundary edges in a row add up to the one edge from
the first's start to the last's end (same ``ĉ``, angles adding). Clipped, too: the sum is
a contour integral, linear in its closed chain, and each loop clipped as a triangle is
(Sutherland–Hodgman, the cut closed along the receiver's plane) is the boundary of its
region's part in the half-space, so the clipped loops add up to the clipped triangles'
sum (cut edges met both ways cancel again).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _edge(ax, ay, az, bx, by, bz):
    """``β ĉ`` of the edge from ``a`` to ``b`` (both relative to x)."""
    cx = ay * bz - az * by
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    sn = np.sqrt(cx * cx + cy * cy + cz * cz)
    if sn > 0.0:
        beta = np.arctan2(sn, ax * bx + ay * by + az * bz)
        return beta * cx / sn, beta * cy / sn, beta * cz / sn
    return 0.0, 0.0, 0.0


@numba.njit(cache=True, inline="always")
def _clipped_loop(v, lo, hi, x, n_rcv, out):
    """Add ``Σ β ĉ`` of the closed loop ``v[lo:hi]`` clipped to the receiver's closed upper
    half-space (module rule) to ``out``; nothing if fewer than three corners are left."""
    sx = sy = sz = 0.0
    m = 0
    fx = fy = fz = 0.0  # first corner of the clipped polygon (relative to x)
    px = py = pz = 0.0  # previous corner
    for i in range(lo, hi):
        j = i + 1 if i + 1 < hi else lo
        ax, ay, az = v[i, 0] - x[0], v[i, 1] - x[1], v[i, 2] - x[2]
        bx, by, bz = v[j, 0] - x[0], v[j, 1] - x[1], v[j, 2] - x[2]
        di = ax * n_rcv[0] + ay * n_rcv[1] + az * n_rcv[2]
        dj = bx * n_rcv[0] + by * n_rcv[1] + bz * n_rcv[2]
        for q in range(2):
            if q == 0:
                if di < 0.0:
                    continue
                qx, qy, qz = ax, ay, az
            else:
                if not ((di > 0.0 and dj < 0.0) or (di < 0.0 and dj > 0.0)):
                    continue
                s = di / (di - dj)
                qx, qy, qz = ax + s * (bx - ax), ay + s * (by - ay), az + s * (bz - az)
            if m == 0:
                fx, fy, fz = qx, qy, qz
            else:
                ex, ey, ez = _edge(px, py, pz, qx, qy, qz)
                sx += ex
                sy += ey
                sz += ez
            px, py, pz = qx, qy, qz
            m += 1
    if m < 3:
        return
    ex, ey, ez = _edge(px, py, pz, fx, fy, fz)
    out[0] += sx + ex
    out[1] += sy + ey
    out[2] += sz + ez


@numba.njit(cache=True, inline="always")
def _signed(n_src, out):
    """Scale ``Σ β ĉ`` in ``out`` to ``Φ``, signed to point towards the source (module rule)."""
    sgn = 1.0 if out[0] * n_src[0] + out[1] * n_src[1] + out[2] * n_src[2] <= 0.0 else -1.0
    c = sgn / (2.0 * np.pi)
    out[0] *= c
    out[1] *= c
    out[2] *= c


@numba.njit(cache=True)
def lambert_vector(t, n_src, x, n_rcv, out):
    """Irradiance vector ``Φ`` at ``x`` per unit radiosity of triangle ``t`` (module rule).

    Parameters
    ----------
    t : (3, 3) float64
        Source triangle's corners (rows).
    n_src : (3,) float64
        Its unit front normal.
    x, n_rcv : (3,) float64
        Receiver point and its unit normal (the clipping plane).
    out : (3,) float64
        Written with ``Φ``; ``Φ · n_rcv`` is the point-to-triangle form factor.
    """
    out[0] = out[1] = out[2] = 0.0
    side = 0.0
    for k in range(3):
        side += (x[k] - t[0, k]) * n_src[k]
    if side <= 0.0:
        return
    _clipped_loop(t, 0, 3, x, n_rcv, out)
    _signed(n_src, out)


@numba.njit(cache=True)
def point_form_factor(t, n_src, x, n_rcv, phi):
    """Unoccluded form factor ``F(x ← t) = max(Φ · n_rcv, 0)`` (:func:`lambert_vector`).

    ``phi`` (3,) float64 is scratch for ``Φ`` (no allocation per call).
    """
    lambert_vector(t, n_src, x, n_rcv, phi)
    f = phi[0] * n_rcv[0] + phi[1] * n_rcv[1] + phi[2] * n_rcv[2]
    return f if f > 0.0 else 0.0


@numba.njit(cache=True)
def polygon_form_factor(loops, loop_ptr, lo, hi, x, n_rcv, phi):
    """Unoccluded form factor ``max(Φ · n_rcv, 0)`` of a planar polygon from its boundary loops.

    Each loop is clipped as a triangle is (module rule) and their sums add up: the sum of
    :func:`point_form_factor` over the polygon's triangles, to rounding, wherever ``x`` is
    in front of the plane (the caller's side test; the result ignores it). The loops wind
    counter-clockwise about the front normal, as a mesh's faces about theirs, so ``Φ`` is
    ``−1/2π`` times the sum, whose sign needs no test: near the plane, where ``Φ · n_src``
    is tiny, the triangles' sign test can fail.

    Parameters
    ----------
    loops : (V, 3) float64
        Corners of closed loops; loop ``k`` is ``loops[loop_ptr[k]:loop_ptr[k + 1]]`` and
        the polygon's loops are ``lo … hi − 1``.
    loop_ptr : (L + 1,) int64
    x, n_rcv : (3,) float64
        Receiver point and its unit normal.
    phi : (3,) float64
        Scratch, written with the irradiance vector ``Φ``.
    """
    phi[0] = phi[1] = phi[2] = 0.0
    for k in range(lo, hi):
        _clipped_loop(loops, loop_ptr[k], loop_ptr[k + 1], x, n_rcv, phi)
    c = -1.0 / (2.0 * np.pi)
    phi[0] *= c
    phi[1] *= c
    phi[2] *= c
    f = phi[0] * n_rcv[0] + phi[1] * n_rcv[1] + phi[2] * n_rcv[2]
    return f if f > 0.0 else 0.0
