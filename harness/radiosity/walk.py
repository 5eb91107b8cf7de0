"""The one ray walk through Embree of the radiosity solver and the reference.

A walk follows rays ``p + t d`` (float64 ``p``, ``d``) from ``t_base`` towards
``t_end``: each round casts the active rays from their current origin
``p + t_base d`` (computed in float64, cast to float32 at the call with
:func:`harness.rays.ray_origins`) with ``tfar = t_end − t_base``, and hands the hits
to the caller's ``advance``, which decides per ray what a hit means (re-cast past it:
move ``t_base``; stop: record it) and returns the rays still walking. So every
re-cast policy (past the ray's own face, past the faces of two linked clusters, none
for a shadow ray) lives in its caller's ``advance``, and only one loop talks to Embree.
"""

from __future__ import annotations

from collections.abc import Callable

import numba
import numpy as np

from harness.rays import RayScene

Advance = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``advance(active, face, t) -> still_active``: ``active`` (n,) int64 ray indices cast
this round, ``face`` (n,) int64 their hit face or -1, ``t`` (n,) float64 the hit
distance from the round's origin (``tfar`` on a miss)."""


def walk(
    rays: RayScene,
    p: np.ndarray,
    d: np.ndarray,
    t_base: np.ndarray,
    t_end: np.ndarray,
    advance: Advance,
    active: np.ndarray | None = None,
) -> int:
    """Cast rounds of rays until ``advance`` stops them all (module docstring).

    Parameters
    ----------
    rays : RayScene
    p, d : (n, 3) float64
        Ray start points and directions (``t`` is in units of ``|d|``).
    t_base : (n,) float64
        Current origin of each ray along it; ``advance`` moves it for a re-cast.
    t_end : (n,) float64
        Far end of each ray (``np.finfo(np.float32).max`` for unbounded).
    advance : Advance
    active : (m,) int64, optional
        Rays to walk (default: all).

    Returns
    -------
    int
        Rays cast, re-casts included.
    """
    active = np.arange(len(p)) if active is None else active
    p = np.ascontiguousarray(p, dtype=np.float64)
    d = np.ascontiguousarray(d, dtype=np.float64)
    cast = 0
    while len(active):
        o = np.empty((len(active), 3), np.float32)
        dd = np.empty((len(active), 3), np.float32)
        tf = np.empty(len(active), np.float32)
        _round(p, d, t_base, t_end, active, o, dd, tf)
        face, t = rays.cast32(o, dd, tf)
        cast += len(active)
        active = advance(active, face.astype(np.int64), t.astype(np.float64))
    return cast


@numba.njit(cache=True)
def _round(p, d, t_base, t_end, active, o, dd, tf):
    """One round's float32 rays of the ``active`` walks: origins ``p + t_base d`` (float64,
    then cast), directions and ``tfar = t_end − t_base`` (as :func:`harness.rays.ray_origins`)."""
    for j in range(len(active)):
        i = active[j]
        for k in range(3):
            o[j, k] = p[i, k] + t_base[i] * d[i, k]
            dd[j, k] = d[i, k]
        tf[j] = t_end[i] - t_base[i]


def segment_hits(rays: RayScene, p: np.ndarray, d: np.ndarray, t_end: float) -> np.ndarray:
    """Closest hit of each ray ``p + t d``, ``0 <= t <= t_end`` (one cast each, no re-cast).

    Returns
    -------
    (n,) int64
        Hit face, -1 for none.
    """
    hit = np.full(len(p), -1, np.int64)

    def record(active: np.ndarray, face: np.ndarray, t: np.ndarray) -> np.ndarray:
        hit[active] = face
        return active[:0]

    walk(rays, p, d, np.zeros(len(p)), np.full(len(p), float(t_end)), record)
    return hit
