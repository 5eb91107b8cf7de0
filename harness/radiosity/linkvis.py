"""Visibility of link sample segments: external blockers, and an end hidden by its own cluster.

Used by :func:`harness.radiosity.links.make_links` (the rules are in that module's
docstring) and by the final gather.
"""

from __future__ import annotations

import numba
import numpy as np

from harness.radiosity.volume import SceneNodes
from harness.radiosity.walk import walk
from harness.rays import HIDE_STEPS, RayScene

MAX_CASTS = 64
"""Casts per visibility ray (re-casts past the linked clusters' own faces) before it counts as
visible."""


@numba.njit(cache=True)
def _advance(active, face, t, ra, rb, gpos, gstart, gend, t_base, dist, step, vis, self_a,
             self_b, p, d, py, px, ny, nx, casts, last, cap):  # fmt: skip
    """One visibility round: hits on the linked clusters' faces re-cast, others block.

    A hit on ``ra``'s (``rb``'s) faces more than ``HIDE_STEPS`` steps off the plane of the
    ray's start (end) face is recorded in ``self_a`` (``self_b``): that end is hidden by
    its own cluster (a hit nearer the end's plane is a coplanar neighbour, or the end's own
    face found early by float32 rounding of the hit distance).

    A repeated hit on the same face (a ray grazing it: float32 rounding keeps finding
    it) doubles the step each time.
    """
    keep = np.empty(len(active), np.int64)
    n_keep = 0
    n_capped = 0
    for j in range(len(active)):
        i = active[j]
        casts[i] += 1
        f = face[j]
        if f < 0:
            vis[i] = True
            continue
        q = gpos[f]
        a, b = ra[i], rb[i]
        in_a = gstart[a] <= q < gend[a]
        in_b = gstart[b] <= q < gend[b]
        if not (in_a or in_b):
            vis[i] = False
            continue
        th = t_base[i] + t[j]
        off_a = 0.0
        off_b = 0.0
        for k in range(3):
            h = p[i, k] + th * d[i, k]
            off_a += (h - py[i, k]) * ny[i, k]
            off_b += (h - px[i, k]) * nx[i, k]
        if in_a and abs(off_a) > HIDE_STEPS * step:
            self_a[i] = True
        if in_b and abs(off_b) > HIDE_STEPS * step:
            self_b[i] = True
        if f == last[i]:
            t_base[i] = t_base[i] + t[j] + step * 2.0 ** min(casts[i], 40)
        else:
            t_base[i] = t_base[i] + t[j] + step
        last[i] = f
        if t_base[i] >= dist[i]:
            vis[i] = True
            continue
        if casts[i] >= cap:
            vis[i] = True
            n_capped += 1
            continue
        keep[n_keep] = i
        n_keep += 1
    return keep[:n_keep], n_capped


def visibility(
    rays: RayScene,
    nodes: SceneNodes,
    to_unit: tuple[np.ndarray, float],
    y: np.ndarray,
    x: np.ndarray,
    ra: np.ndarray,
    rb: np.ndarray,
    step: float,
    ny: np.ndarray,
    nx: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """External visibility of segments y → x between clusters ra and rb.

    Hits within ``step`` of either end do not count (module docstring): a ray runs from
    ``step`` past ``y`` to ``step`` short of ``x``; a segment of at most ``2 step`` is
    visible.

    Parameters
    ----------
    rays : RayScene
        Over the scene's normalised mesh (primitive ids = combined face ids).
    to_unit : (offset (3,), scale)
        Scene units → normalised: ``(p − offset) / scale``.
    y, x : (n, 3) float64
        Segment ends, scene units.
    ra, rb : (n,) int64
        The linked clusters (their own faces never block).
    step : float
        Re-cast step past an ignored hit and end tolerance, normalised units.
    ny, nx : (n, 3) float64
        Unit normals of the faces ``y`` and ``x`` lie on.

    Returns
    -------
    vis : (n,) bool
    self_a, self_b : (n,) bool
        The ray crossed a face of ``ra`` (``rb``) on its way: the end on that cluster is
        hidden by its own cluster's faces from the other end.
    cast : int
        Rays traced (re-casts included).
    capped : int
        Rays cut off after :data:`MAX_CASTS` casts (counted visible).
    """
    off, sc = to_unit
    p = (y - off) / sc
    q = (x - off) / sc
    d = q - p
    dist = np.linalg.norm(d, axis=1)
    n = len(p)
    vis = np.ones(n, bool)
    self_a = np.zeros(n, bool)
    self_b = np.zeros(n, bool)
    ok = dist > 0
    d[ok] /= dist[ok, None]
    end = dist - step
    t_base = np.full(n, float(step))
    casts = np.zeros(n, np.int64)
    last = np.full(n, -1, np.int64)
    capped = 0

    def advance(active: np.ndarray, face: np.ndarray, t: np.ndarray) -> np.ndarray:
        nonlocal capped
        keep, c = _advance(
            active, face, t, ra, rb, nodes.gpos, nodes.gstart, nodes.gend, t_base, end,
            float(step), vis, self_a, self_b, p, d, p, q, ny, nx, casts, last, MAX_CASTS,
        )  # fmt: skip
        capped += c
        return keep

    cast = walk(rays, p, d, t_base, end, advance, np.nonzero(end > t_base)[0])
    return vis, self_a, self_b, cast, capped
