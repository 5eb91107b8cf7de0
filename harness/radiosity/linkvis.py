"""Visibility of link sample segments: external blockers, and an end hidden by its own cluster.

Used by :func:`harness.radiosity.links.make_links` (the rules are in that module's
docstring) and by the final gather.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from harness.radiosity.volume import SceneNodes
from harness.radiosity.walk import walk
from harness.rays import HIDE_STEPS, RayScene

MAX_CASTS = 64
"""Casts per visibility ray (re-casts past the linked clusters' own faces) before it counts as
visible."""


@numba.njit(cache=True)
def _advance(active, face, t, ends, groups, seg, state, cap):
    """One visibility round: hits on the linked clusters' faces re-cast, others block.

    ``ends = (ra, rb)`` the linked clusters; ``groups = (gpos, gstart, gend)`` the scene
    nodes' face ranges (:class:`SceneNodes`); ``seg = (p, d, q, ny, nx, dist, step)`` the
    segments (start, unit direction, end, the end faces' normals, cast range, step);
    ``state = (t_base, vis, self_a, self_b, casts, last)`` per-ray arrays updated in place;
    ``cap`` casts before a ray counts as visible.

    A hit on ``ra``'s (``rb``'s) faces more than ``HIDE_STEPS`` steps off the plane of the
    ray's start (end) face is recorded in ``self_a`` (``self_b``): that end is hidden by
    its own cluster (a hit nearer the end's plane is a coplanar neighbour, or the end's own
    face found early by float32 rounding of the hit distance).

    A repeated hit on the same face (a ray grazing it: float32 rounding keeps finding
    it) doubles the step each time.
    """
    ra, rb = ends
    gpos, gstart, gend = groups
    p, d, q, ny, nx, dist, step = seg
    t_base, vis, self_a, self_b, casts, last = state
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
        pos = gpos[f]
        a, b = ra[i], rb[i]
        in_a = gstart[a] <= pos < gend[a]
        in_b = gstart[b] <= pos < gend[b]
        if not (in_a or in_b):
            vis[i] = False
            continue
        th = t_base[i] + t[j]
        off_a = 0.0
        off_b = 0.0
        for k in range(3):
            h = p[i, k] + th * d[i, k]
            off_a += (h - p[i, k]) * ny[i, k]
            off_b += (h - q[i, k]) * nx[i, k]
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


@numba.njit(cache=True)
def _unit_segments(y, x, off, sc):
    """Segments ``y → x`` in normalised units: starts, ends, unit directions, lengths."""
    n = len(y)
    p = np.empty((n, 3))
    q = np.empty((n, 3))
    d = np.empty((n, 3))
    dist = np.empty(n)
    for i in range(n):
        r2 = 0.0
        for k in range(3):
            p[i, k] = (y[i, k] - off[k]) / sc
            q[i, k] = (x[i, k] - off[k]) / sc
            d[i, k] = q[i, k] - p[i, k]
            r2 += d[i, k] * d[i, k]
        dist[i] = np.sqrt(r2)
        if dist[i] > 0:
            for k in range(3):
                d[i, k] /= dist[i]
    return p, q, d, dist


@dataclass(frozen=True)
class Segments:
    """Sample segments ``y → x`` between linked clusters (the input of :func:`visibility`).

    Attributes
    ----------
    y, x : (n, 3) float64
        Segment ends, scene units.
    a, b : (n,) int64
        The linked clusters of ``y`` and ``x`` (their own faces never block).
    ny, nx : (n, 3) float64
        Unit normals of the faces ``y`` and ``x`` lie on.
    """

    y: np.ndarray
    x: np.ndarray
    a: np.ndarray
    b: np.ndarray
    ny: np.ndarray
    nx: np.ndarray


@numba.njit(cache=True)
def need_segments(need, pts, a, b, normals):
    """The samples that need a ray, ``(ii, kk)`` (row-major), and their segments'
    :class:`Segments` fields ``(y, x, a, b, ny, nx)``;
    ``pts = (y, x, fy, fx)`` as :func:`harness.radiosity.links.sample_links` returns them."""
    y, x, fy, fx = pts
    n, M = need.shape
    m = 0
    for i in range(n):
        for k in range(M):
            m += need[i, k]
    ii = np.empty(m, np.int64)
    kk = np.empty(m, np.int64)
    ys = np.empty((m, 3))
    xs = np.empty((m, 3))
    sa = np.empty(m, np.int64)
    sb = np.empty(m, np.int64)
    ny = np.empty((m, 3))
    nx = np.empty((m, 3))
    j = 0
    for i in range(n):
        for k in range(M):
            if not need[i, k]:
                continue
            ii[j], kk[j], sa[j], sb[j] = i, k, a[i], b[i]
            for c in range(3):
                ys[j, c] = y[i, k, c]
                xs[j, c] = x[i, k, c]
                ny[j, c] = normals[fy[i, k], c]
                nx[j, c] = normals[fx[i, k], c]
            j += 1
    return ii, kk, (ys, xs, sa, sb, ny, nx)


def visibility(
    rays: RayScene,
    nodes: SceneNodes,
    to_unit: tuple[np.ndarray, float],
    segments: Segments,
    step: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """External visibility of segments y → x between clusters a and b.

    Hits within ``step`` of either end do not count (module docstring): a ray runs from
    ``step`` past ``y`` to ``step`` short of ``x``; a segment of at most ``2 step`` is
    visible.

    Parameters
    ----------
    rays : RayScene
        Over the scene's normalised mesh (primitive ids = combined face ids).
    to_unit : (offset (3,), scale)
        Scene units → normalised: ``(p − offset) / scale``.
    segments : Segments
        ``n`` segments, scene units.
    step : float
        Re-cast step past an ignored hit and end tolerance, normalised units.

    Returns
    -------
    vis : (n,) bool
    self_a, self_b : (n,) bool
        The ray crossed a face of ``a`` (``b``) on its way: the end on that cluster is
        hidden by its own cluster's faces from the other end.
    cast : int
        Rays traced (re-casts included).
    capped : int
        Rays cut off after :data:`MAX_CASTS` casts (counted visible).
    """
    off, sc = to_unit
    p, q, d, dist = _unit_segments(segments.y, segments.x, np.asarray(off, np.float64), float(sc))
    n = len(p)
    vis = np.ones(n, bool)
    self_a = np.zeros(n, bool)
    self_b = np.zeros(n, bool)
    end = dist - step
    t_base = np.full(n, float(step))
    casts = np.zeros(n, np.int64)
    last = np.full(n, -1, np.int64)
    capped = 0
    ends = (segments.a, segments.b)
    groups = (nodes.gpos, nodes.gstart, nodes.gend)
    seg = (p, d, q, segments.ny, segments.nx, end, float(step))
    state = (t_base, vis, self_a, self_b, casts, last)

    def advance(active: np.ndarray, face: np.ndarray, t: np.ndarray) -> np.ndarray:
        nonlocal capped
        keep, c = _advance(active, face, t, ends, groups, seg, state, MAX_CASTS)
        capped += c
        return keep

    cast = walk(rays, p, d, t_base, end, advance, np.nonzero(end > t_base)[0])
    return vis, self_a, self_b, cast, capped
