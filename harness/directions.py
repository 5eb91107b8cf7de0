"""Direction sets over the unit sphere for sweeping estimators (Table 4 uses 484).

* ``stratified``: a k × k equal-area stratification of (cos θ, φ): cell
  centres ``cos θ_i = −1 + (i + ½)·2/k``, ``φ_j = (j + ½)·2π/k``. Every cell
  has solid angle 4π/k², so the set integrates exactly the functions that
  are linear in cos θ within each cell. ``n`` must be a perfect square
  (484 = 22²); other counts are refused (use ``fibonacci``).
* ``fibonacci``: the spherical Fibonacci lattice, ``cos θ_i = 1 − (2i + 1)/n``,
  ``φ_i = i · π(3 − √5)``; any ``n``, near equal-area.

Components with ``|c| < 1e-12`` are snapped to exactly 0 and the direction
renormalised: ``cos(π/2)`` is ~6e-17, which would make faces in a plane
``x = const`` count as front-facing and rays slide along them.
"""

from __future__ import annotations

import math

import numpy as np

from harness.errors import HarnessError

METHODS = ("stratified", "fibonacci")
SNAP = 1e-12


def sphere_directions(n: int = 484, method: str = "stratified") -> np.ndarray:
    """Deterministic, (near) equal-area unit directions.

    Parameters
    ----------
    n : int
        Number of directions (a perfect square for ``stratified``).
    method : {"stratified", "fibonacci"}

    Returns
    -------
    (n, 3) float64 unit vectors.

    Raises
    ------
    HarnessError
        Unknown method, n < 1, or a non-square n with ``stratified``.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise HarnessError(f"directions: count must be a positive integer, got {n!r}")
    if method == "stratified":
        k = math.isqrt(int(n))
        if k * k != n:
            raise HarnessError(
                f"directions: stratified needs a square count (k*k, e.g. 484 = 22^2), got {n}; "
                "use method 'fibonacci' for other counts"
            )
        u = -1.0 + (np.arange(k) + 0.5) * (2.0 / k)
        phi = (np.arange(k) + 0.5) * (2.0 * np.pi / k)
        u, phi = (a.ravel() for a in np.meshgrid(u, phi, indexing="ij"))
    elif method == "fibonacci":
        i = np.arange(n, dtype=np.float64)
        u = 1.0 - (2.0 * i + 1.0) / n
        phi = np.mod(i * (np.pi * (3.0 - np.sqrt(5.0))), 2.0 * np.pi)
    else:
        raise HarnessError(f"directions: unknown method {method!r} (one of {', '.join(METHODS)})")
    s = np.sqrt(np.maximum(0.0, 1.0 - u * u))
    d = np.stack([s * np.cos(phi), s * np.sin(phi), u], axis=1)
    return snap_directions(d)


def snap_directions(dirs: np.ndarray) -> np.ndarray:
    """Set components with ``|c| < 1e-12`` to exactly 0 and renormalise.

    Parameters
    ----------
    dirs : (D, 3) float

    Returns
    -------
    (D, 3) float64 unit vectors.
    """
    d = np.array(dirs, dtype=np.float64, copy=True)
    d[np.abs(d) < SNAP] = 0.0
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    if (norm == 0).any():
        raise HarnessError("directions: zero-length direction")
    return d / norm


def direction_weights(n: int) -> np.ndarray:
    """Solid-angle weight of each of ``n`` equal-area directions: ``4π / n`` each.

    ``Σ_k w_k f(ω_k)`` approximates ``∮ f(ω) dω``.
    """
    return np.full(n, 4.0 * np.pi / n)
