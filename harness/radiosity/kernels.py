"""The one point-to-triangle kernel: Lambert's formula for the unoccluded form factor.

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
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _edge(ax, ay, az, bx, by, bz, acc):
    """Add ``β ĉ`` of the edge from ``a`` to ``b`` (both relative to x) to ``acc``."""
    cx = ay * bz - az * by
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    sn = np.sqrt(cx * cx + cy * cy + cz * cz)
    if sn > 0.0:
        beta = np.arctan2(sn, ax * bx + ay * by + az * bz)
        acc[0] += beta * cx / sn
        acc[1] += beta * cy / sn
        acc[2] += beta * cz / sn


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
    m = 0
    fx = fy = fz = 0.0  # first corner of the clipped polygon (relative to x)
    px = py = pz = 0.0  # previous corner
    for i in range(3):
        j = (i + 1) % 3
        ax, ay, az = t[i, 0] - x[0], t[i, 1] - x[1], t[i, 2] - x[2]
        bx, by, bz = t[j, 0] - x[0], t[j, 1] - x[1], t[j, 2] - x[2]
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
                _edge(px, py, pz, qx, qy, qz, out)
            px, py, pz = qx, qy, qz
            m += 1
    if m < 3:
        out[0] = out[1] = out[2] = 0.0
        return
    _edge(px, py, pz, fx, fy, fz, out)
    sgn = 1.0 if out[0] * n_src[0] + out[1] * n_src[1] + out[2] * n_src[2] <= 0.0 else -1.0
    c = sgn / (2.0 * np.pi)
    out[0] *= c
    out[1] *= c
    out[2] *= c


@numba.njit(cache=True)
def point_form_factor(t, n_src, x, n_rcv, phi):
    """Unoccluded form factor ``F(x ← t) = max(Φ · n_rcv, 0)`` (:func:`lambert_vector`).

    ``phi`` (3,) float64 is scratch for ``Φ`` (no allocation per call).
    """
    lambert_vector(t, n_src, x, n_rcv, phi)
    f = phi[0] * n_rcv[0] + phi[1] * n_rcv[1] + phi[2] * n_rcv[2]
    return f if f > 0.0 else 0.0
