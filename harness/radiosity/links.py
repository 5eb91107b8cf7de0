"""Making links: sampled transfer, its bounds (docs/math.md §8) and which end to split (§9).

A link joins two face clusters ``a < b`` (global node ids, disjoint subtrees)
and carries both directions. It is evaluated from ``M`` sample pairs:

* points ``y_k`` on ``a`` and ``x_k`` on ``b``, area-uniform on the clusters'
  faces, from a randomly shifted R2 low-discrepancy sequence ``(u1, u2)`` per
  end: the face by ``u1`` over the cumulative area of the cluster's contiguous
  face range, the position in the face by ``u1``'s remainder and ``u2``
  (``√``-map of the unit square onto the triangle), so a single face is
  evenly covered too; ``b``'s sequence is visited in a random permutation so
  the pairs are not aligned. Points on the surfaces, not in the boxes: a
  closed object's box is full of interior points that would see nothing;
* ``ω_k = (x_k − y_k)/r_k`` from ``a`` to ``b``;
* every random number is a hash of (seed, a, b, k, dimension), so a link's
  samples do not depend on when or in which batch it is made: results are
  identical across runs, thread counts and refinement orders, and a link
  made twice (e.g. with emission swapped) is made identically;
* external visibility ``V_k`` by a ray ``y_k → x_k`` that ignores hits on the
  faces of ``a`` and ``b`` themselves (their self-occlusion is the visible
  projected areas' business, Eq. 63, below) and hits within the re-cast step
  (``1e-7`` of the scene diagonal, :func:`harness.rays.step_distance`) of either
  end; a sample whose upper projected areas vanish at either end needs no ray.
  The ray records whether it crossed a face of ``a`` (``b``) more than
  ``HIDE_STEPS`` (:mod:`harness.rays`) steps off the plane of ``y_k``'s (``x_k``'s)
  face: that end is hidden by its own cluster along the ray. What lies at an
  end point, within that distance, is decided in float64 by the coincidence rule
  of :mod:`harness.radiosity.coincident`: a sample point that a later object's
  coincident face covers (:func:`~harness.radiosity.coincident.on_faces`) receives
  nothing, but still sends.
  Rays cannot order surfaces that close (float32 rounding picks one of them at
  random, differently for a ray that ends at the pair and one that leaves it), so
  coincident surfaces all lost part of the light, or all took it; with the rule
  exactly one takes it. A covered point sends: the face's radiosity is uniform
  over the face, and its power ``B A`` leaves it whole (the cover's back
  absorbs nothing the face did not receive). So ``T_ab`` uses ``V_k`` times
  "``x_k`` uncovered" and ``T_ba`` ``V_k`` times "``y_k`` uncovered"; they differ
  only at coincident faces.

Per sample, with ``g_k = 1/(π r_k²)``, the projected areas are bounded by
SUPA below, ``lo_a = (S_a·ω_k)⁺``, ``lo_b = (S_b·(−ω_k))⁺``, and by the Eq. 52
interpolation of the six box-capped samples above (``up``, at least ``lo``).

* Flux (Eq. 63): ``K_ab = (1/M) Σ_k P_a,k V_k g_k P_b,k`` is the flux into ``b``
  per unit radiosity of ``a`` (``K_ba`` the reverse), with the *visible* projected
  areas estimated at the samples themselves: ``P_a,k = A_a (n(y_k)·ω_k)⁺`` unless
  ``y_k`` is hidden by ``a``'s own faces along the ray (then 0), ``n(y_k)`` the
  unit normal of ``y_k``'s face; ``P_b,k`` likewise at ``x_k`` with ``−ω_k``. For
  area-uniform points this is an unbiased estimate of the VPA, ``∫ (n·ω)⁺ V_self dA``,
  and of the face-level form factor: light that reaches a face is taken by its
  cluster, light that leaves a face leaves its cluster. SUPA in its place (the
  lower bound) loses what a curved cluster's faces receive and send from behind
  their mean plane (README, Design). Between two single faces the flux
  comes from Lambert's formula (:func:`finish_links`).
* Direction (vector radiosity, Eq. 39/42): the irradiance vector at ``b`` per
  unit radiosity of ``a``, ``T_ab = (1/M) Σ_k lo_a V_k g_k (−ω_k)`` (``T_ba``
  likewise with ``lo_b`` and ``+ω_k``), tells the solver how to share ``b``'s
  flux between its children and faces (:mod:`harness.radiosity.solver`); it is
  zero where the flux is. The kernel is capped per
  sample, ``g_k ≤ M / A_a`` in ``T_ab`` and ``K_ab`` (``M / A_b`` in the reverse),
  so one sample's share of the point form factor is bounded: a sample pair
  a hair apart on two adjacent clusters otherwise gives a tiny receiver many
  times the source's radiosity (a large L∞ error). The cap costs ~10% of the
  transfer between two unit squares meeting at an edge when linked whole with 16
  samples.
* Bounds (Eq. 62, min/max over the Monte-Carlo samples, as §8 says for the
  range of directions): ``Ḡ = max_k up_a up_b V̄_k g_k``, ``G̲ = min_k lo_a lo_b V̲_k g_k``;
  ``V̲ = V̄ = V_k`` when all the link's rays agree, else ``[0, 1]`` for every
  sample (a partly visible link). ``Ḡ − G̲`` (scene units²) is stored on the
  link; ``B̃ (Ḡ − G̲)`` is the flux error of Eq. 61. Distances come from the
  samples, not from nearest/farthest box points: with box distances every
  pair of adjacent clusters (distance 0) has an infinite bound and would be
  refined to single faces along every cluster boundary.
* Attribution (Eqs. 64–65): ``e_a = (1/M) Σ_k (up_a − lo_a) ½(up_b + lo_b) V̄_k g_k``
  and ``e_b`` likewise; the mean upper projected areas ``p_a, p_b`` serve the
  "larger projected area" rule.
"""

from __future__ import annotations

import logging

import numba
import numpy as np

from harness.radiosity import linkvis
from harness.radiosity.coincident import on_faces
from harness.radiosity.kernels import lambert_vector
from harness.radiosity.linkvis import Segments, need_segments, visibility
from harness.radiosity.volume import SceneNodes
from harness.rays import RayScene
from harness.sampling import triangle_point

log = logging.getLogger(__name__)

_R2_1 = 0.7548776662466927
_R2_2 = 0.5698402909980532
"""The R2 low-discrepancy sequence's increments (Roberts 2018), 1/φ₂ and 1/φ₂²."""
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_G1 = np.uint64(0x9E3779B97F4A7C15)
_G2 = np.uint64(0xC2B2AE3D27D4EB4F)


@numba.njit(cache=True)
def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True)
def _u01(seed, a, b, k):
    """Uniform [0, 1) from a hash of (seed, a, b, k)."""
    h = _mix(np.uint64(seed) * _G1 + np.uint64(a))
    h = _mix(h ^ (np.uint64(b) * _G2))
    h = _mix(h + np.uint64(k))
    return float(h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True)
def upper_area(frame, caps, c, dx, dy, dz):
    """Upper projected area of node ``c`` towards ``(dx, dy, dz)`` times its length (Eq. 52).

    The six capped OBB-axis samples interpolated by the direction's components.
    """
    acc = 0.0
    for j in range(3):
        t = frame[c, j, 0] * dx + frame[c, j, 1] * dy + frame[c, j, 2] * dz
        if t > 0:
            acc += t * caps[c, 2 * j]
        elif t < 0:
            acc -= t * caps[c, 2 * j + 1]
    return acc


@numba.njit(cache=True)
def _point(c, u1, u2, gstart, gend, gorder, cum, tri, out):
    """Area-uniform point on cluster c from (u1 stratified, u2); returns the face id."""
    s0, e0 = gstart[c], gend[c]
    base = cum[s0]
    tot = cum[e0] - base
    if tot > 1e-12 * max(abs(cum[e0]), 1e-300):
        target = base + u1 * tot
        lo, hi = s0, e0 - 1
        while lo < hi:  # first p with cum[p + 1] > target
            mid = (lo + hi) // 2
            if cum[mid + 1] > target:
                hi = mid
            else:
                lo = mid + 1
        p = lo
        da = cum[p + 1] - cum[p]
        v = (target - cum[p]) / da if da > 0 else u2
    else:  # tiny cluster relative to the cumulative sum's precision: uniform over its faces
        x = u1 * (e0 - s0)
        p = min(s0 + int(x), e0 - 1)
        v = x - (p - s0)
    v = min(max(v, 0.0), 1.0)
    f = gorder[p]
    triangle_point(tri[f], v, u2, out)
    return f


@numba.njit(cache=True)
def sample_links(a, b, M, seed, ends, groups):
    """Sample points, directions and projected-area bounds of links (a[i], b[i]).

    ``ends = (S, A, frame, caps, is_face)`` the scene nodes' vector areas, areas, frames,
    box caps (:func:`upper_area`) and face flags; ``groups = (gstart, gend, gorder, cum,
    tri)`` their face ranges, cumulative face areas and the triangles.

    Returns
    -------
    y, x : (n, M, 3) float64
        Sample points on a and b (scene units).
    inv_pr2 : (n, M) float64
        ``1/(π r²)``.
    w : (n, M, 3) float64
        Unit ``ω`` from a to b.
    lo_a, up_a, lo_b, up_b : (n, M) float64
    need : (n, M) bool
        The sample's upper bound is non-zero at both ends (at either end for a link of two
        single faces): it needs a ray.
    fy, fx : (n, M) int64
        Combined face id of each sample point.
    """
    S, A, frame, caps, is_face = ends
    gstart, gend, gorder, cum, tri = groups
    n = len(a)
    y = np.empty((n, M, 3))
    x = np.empty((n, M, 3))
    w = np.empty((n, M, 3))
    inv_pr2 = np.zeros((n, M))
    lo_a = np.zeros((n, M))
    up_a = np.zeros((n, M))
    lo_b = np.zeros((n, M))
    up_b = np.zeros((n, M))
    need = np.zeros((n, M), np.bool_)
    fy = np.zeros((n, M), np.int64)
    fx = np.zeros((n, M), np.int64)
    perm = np.empty(M, np.int64)
    for i in range(n):
        ca, cb = a[i], b[i]
        for k in range(M):
            perm[k] = k
        for k in range(M - 1, 0, -1):
            j = int(_u01(seed, ca, cb, 4 * M + k) * (k + 1))
            perm[k], perm[j] = perm[j], perm[k]
        face_pair = is_face[ca] and is_face[cb]
        tiny_a = 1e-12 * A[ca]
        tiny_b = 1e-12 * A[cb]
        sa1, sa2 = _u01(seed, ca, cb, 0), _u01(seed, ca, cb, 1)
        sb1, sb2 = _u01(seed, ca, cb, 2), _u01(seed, ca, cb, 3)
        for k in range(M):
            u1 = (sa1 + k * _R2_1) % 1.0
            u2 = (sa2 + k * _R2_2) % 1.0
            v1 = (sb1 + perm[k] * _R2_1) % 1.0
            v2 = (sb2 + perm[k] * _R2_2) % 1.0
            fy[i, k] = _point(ca, u1, u2, gstart, gend, gorder, cum, tri, y[i, k])
            fx[i, k] = _point(cb, v1, v2, gstart, gend, gorder, cum, tri, x[i, k])
            dx = x[i, k, 0] - y[i, k, 0]
            dy = x[i, k, 1] - y[i, k, 1]
            dz = x[i, k, 2] - y[i, k, 2]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 <= 0.0:
                w[i, k, 0] = w[i, k, 1] = w[i, k, 2] = 0.0
                continue
            r = np.sqrt(r2)
            dx, dy, dz = dx / r, dy / r, dz / r
            w[i, k, 0], w[i, k, 1], w[i, k, 2] = dx, dy, dz
            inv_pr2[i, k] = 1.0 / (np.pi * r2)
            la = S[ca, 0] * dx + S[ca, 1] * dy + S[ca, 2] * dz
            lb = -(S[cb, 0] * dx + S[cb, 1] * dy + S[cb, 2] * dz)
            la = la if la > tiny_a else 0.0
            lb = lb if lb > tiny_b else 0.0
            ua = upper_area(frame, caps, ca, dx, dy, dz)
            ub = upper_area(frame, caps, cb, -dx, -dy, -dz)
            ua = max(ua if ua > tiny_a else 0.0, la)
            ub = max(ub if ub > tiny_b else 0.0, lb)
            lo_a[i, k], up_a[i, k], lo_b[i, k], up_b[i, k] = la, ua, lb, ub
            if face_pair:  # Lambert's formula may see a part even when one end faces away
                need[i, k] = ua > 0.0 or ub > 0.0
            else:
                need[i, k] = ua > 0.0 and ub > 0.0
    return y, x, inv_pr2, w, lo_a, up_a, lo_b, up_b, need, fy, fx


@numba.njit(cache=True)
def _partial(need, vis_ab, vis_ba):
    """A link's samples that need a ray disagree on visibility (``[0, 1]`` for all)."""
    n_need = 0
    n_any = 0
    n_all = 0
    for k in range(len(need)):
        if need[k]:
            n_need += 1
            if vis_ab[k] or vis_ba[k]:
                n_any += 1
            if vis_ab[k] and vis_ba[k]:
                n_all += 1
    return n_any > 0 and n_all < n_need


@numba.njit(cache=True)
def _visible_areas(an, fyk, fxk, wk, areas, hidden):
    """Visible projected areas ``(P_a, P_b)`` at one sample pair (module docstring).

    ``wk`` (3,) the unit direction from ``a`` to ``b``; ``areas = (A_a, A_b)``;
    ``hidden = (hid_a, hid_b)`` that the ray crossed the end's own cluster.
    """
    Aa, Ab = areas
    hid_a, hid_b = hidden
    cx = -(an[fxk, 0] * wk[0] + an[fxk, 1] * wk[1] + an[fxk, 2] * wk[2])
    cy = an[fyk, 0] * wk[0] + an[fyk, 1] * wk[1] + an[fyk, 2] * wk[2]
    nx = np.sqrt(an[fxk, 0] ** 2 + an[fxk, 1] ** 2 + an[fxk, 2] ** 2)
    ny = np.sqrt(an[fyk, 0] ** 2 + an[fyk, 1] ** 2 + an[fyk, 2] ** 2)
    pa = Aa * cy / ny if (cy > 0.0 and ny > 0.0 and not hid_a) else 0.0
    pb = Ab * cx / nx if (cx > 0.0 and nx > 0.0 and not hid_b) else 0.0
    return pa, pb


@numba.njit(cache=True)
def _lambert_sums(tris, normals, pts, seen, out):
    """Sums over a single-face link's visible samples of Lambert's irradiance vectors.

    ``tris = (tri_a, tri_b)`` (3, 3); ``normals = (n_a, n_b)`` unit; ``pts = (x, y)``
    (M, 3) the samples on ``b`` and ``a``; ``seen = (need, vis_ab, vis_ba)`` (M,);
    ``out = (T_ab, T_ba, vec)`` (3,) each, the sums overwritten (``vec`` scratch).
    """
    tri_a, tri_b = tris
    na, nb = normals
    x, y = pts
    need, vis_ab, vis_ba = seen
    tab, tba, vec = out
    for j in range(3):
        tab[j] = 0.0
        tba[j] = 0.0
    for k in range(len(need)):
        if need[k] and vis_ab[k]:
            lambert_vector(tri_a, na, x[k], nb, vec)
            for j in range(3):
                tab[j] += vec[j]
        if need[k] and vis_ba[k]:
            lambert_vector(tri_b, nb, y[k], na, vec)
            for j in range(3):
                tba[j] += vec[j]


@numba.njit(cache=True)
def finish_links(a, b, samples, bounds, seen, faces):
    """Transfers, bound widths and attribution of links from their samples and rays.

    A link between two single faces takes its transfers from Lambert's formula at
    each sample point instead of the point-source form: ``T_ab`` is the mean over
    ``x_k`` of the exact irradiance vector of triangle ``a`` (clipped to ``b``'s plane)
    times ``V_k``, and ``T_ba`` likewise over ``y_k``; the fluxes are ``(T_ab · S_b)⁺`` and
    ``(T_ba · S_a)⁺``. This removes the 1/r² spike of adjacent faces (the variance that
    dominates a corner), and needs no other change: such a link is never split.

    ``samples`` is ``(y, x, inv_pr2, w, fy, fx)`` and ``bounds`` ``(lo_a, up_a, lo_b, up_b,
    need)``, as :func:`sample_links` returns them (``fy`` / ``fx``: the sample points'
    faces). ``seen`` is ``(vis_ab, vis_ba, hid_a, hid_b)``, each (n, M) bool: ``vis_ab`` the
    visibility of the light from ``a`` to ``b``, ``vis_ba`` the reverse (they differ only at
    coincident faces, module docstring; the bounds take a sample as partly visible when the
    two differ), ``hid_a`` / ``hid_b`` that the ray crossed the end's own cluster. ``faces``
    is ``(S, A, an, is_face, gstart, gorder, tri)`` of the scene's nodes (``an`` (F, 3): the
    faces' area normals).

    Returns
    -------
    Tab, Tba : (n, 3) float64
        Irradiance vector at b per unit radiosity of a, and the reverse (zero where the
        flux is).
    Kab, Kba : (n,) float64
        Flux into b per unit radiosity of a, and the reverse (module docstring).
    gdiff : (n,) float64
        ``Ḡ − G̲``.
    e_a, e_b, p_a, p_b : (n,) float64
        Attributed errors (Eq. 65) and mean upper projected areas.
    s_ab, s_ba : (n,) float64
        Standard errors of ``K_ab`` and ``K_ba`` from their samples' spread (0 between two
        single faces).
    """
    y, x, inv_pr2, w, fy, fx = samples
    lo_a, up_a, lo_b, up_b, need = bounds
    vis_ab, vis_ba, hid_a, hid_b = seen
    S, A, an, is_face, gstart, gorder, tri = faces
    n, M = inv_pr2.shape
    Tab = np.zeros((n, 3))
    Tba = np.zeros((n, 3))
    Kab = np.zeros(n)
    s_ab = np.zeros(n)
    s_ba = np.zeros(n)
    Kba = np.zeros(n)
    gdiff = np.zeros(n)
    e_a = np.zeros(n)
    e_b = np.zeros(n)
    p_a = np.zeros(n)
    p_b = np.zeros(n)
    vec = np.zeros(3)
    for i in range(n):
        partial = _partial(need[i], vis_ab[i], vis_ba[i])
        cap_a = M / A[a[i]] if A[a[i]] > 0 else np.inf
        cap_b = M / A[b[i]] if A[b[i]] > 0 else np.inf
        qmax = 0.0
        qmin = np.inf
        for k in range(M):
            g = inv_pr2[i, k]
            vab = 1.0 if (need[i, k] and vis_ab[i, k]) else 0.0
            vba = 1.0 if (need[i, k] and vis_ba[i, k]) else 0.0
            vhi = 1.0 if partial else max(vab, vba)
            vlo = 0.0 if partial else min(vab, vba)
            la, ua, lb, ub = lo_a[i, k], up_a[i, k], lo_b[i, k], up_b[i, k]
            qmax = max(qmax, ua * ub * vhi * g)
            qmin = min(qmin, la * lb * vlo * g)
            e_a[i] += (ua - la) * 0.5 * (ub + lb) * vhi * g
            e_b[i] += (ub - lb) * 0.5 * (ua + la) * vhi * g
            p_a[i] += ua
            p_b[i] += ub
            ga = min(g, cap_a) * vab
            gb = min(g, cap_b) * vba
            for j in range(3):
                Tab[i, j] -= la * ga * w[i, k, j]
                Tba[i, j] += lb * gb * w[i, k, j]
            pa, pb = _visible_areas(
                an, fy[i, k], fx[i, k], w[i, k], (A[a[i]], A[b[i]]), (hid_a[i, k], hid_b[i, k])
            )
            kab = pa * ga * pb
            kba = pb * gb * pa
            Kab[i] += kab
            Kba[i] += kba
            s_ab[i] += kab * kab
            s_ba[i] += kba * kba
        gdiff[i] = max(qmax - qmin, 0.0)
        ca, cb = a[i], b[i]
        if is_face[ca] and is_face[cb] and A[ca] > 0 and A[cb] > 0:
            fa, fb = gorder[gstart[ca]], gorder[gstart[cb]]
            _lambert_sums(
                (tri[fa], tri[fb]), (S[ca] / A[ca], S[cb] / A[cb]), (x[i], y[i]),
                (need[i], vis_ab[i], vis_ba[i]), (Tab[i], Tba[i], vec),
            )  # fmt: skip
            Kab[i] = max(Tab[i, 0] * S[cb, 0] + Tab[i, 1] * S[cb, 1] + Tab[i, 2] * S[cb, 2], 0.0)
            Kba[i] = max(Tba[i, 0] * S[ca, 0] + Tba[i, 1] * S[ca, 1] + Tba[i, 2] * S[ca, 2], 0.0)
        Kab[i] /= M
        Kba[i] /= M
        if is_face[ca] and is_face[cb]:  # Lambert's formula: no point-kernel variance
            s_ab[i] = s_ba[i] = 0.0
        elif M > 1:
            s_ab[i] = np.sqrt(max(s_ab[i] / M - Kab[i] ** 2, 0.0) / (M - 1))
            s_ba[i] = np.sqrt(max(s_ba[i] / M - Kba[i] ** 2, 0.0) / (M - 1))
        for j in range(3):
            Tab[i, j] = Tab[i, j] / M if Kab[i] > 0 else 0.0
            Tba[i, j] = Tba[i, j] / M if Kba[i] > 0 else 0.0
        e_a[i] /= M
        e_b[i] /= M
        p_a[i] /= M
        p_b[i] /= M
    return Tab, Tba, Kab, Kba, gdiff, e_a, e_b, p_a, p_b, s_ab, s_ba


CHUNK_SAMPLES = 1 << 21
"""Most samples (links times ``M``) evaluated at once: bounds the memory of a wave of
millions of links (each link's samples are its own, so chunking changes no result)."""


def make_links(
    nodes: SceneNodes,
    rays: RayScene,
    to_unit: tuple[np.ndarray, float],
    step: float,
    a: np.ndarray,
    b: np.ndarray,
    M: int,
    seed: int,
) -> tuple[dict[str, np.ndarray], int]:
    """Evaluate links (a[i], b[i]) with ``M`` samples each (module docstring).

    Returns
    -------
    links : dict[str, numpy.ndarray]
        ``a, b`` (n,) int64; ``Tab, Tba`` (n, 3); ``Kab, Kba, gdiff, e_a, e_b, p_a, p_b,
        s_ab, s_ba`` (n,) float64 (module docstring).
    rays_cast : int
    """
    a = np.ascontiguousarray(a, dtype=np.int64)
    b = np.ascontiguousarray(b, dtype=np.int64)
    step_links = max(1, CHUNK_SAMPLES // max(int(M), 1))
    if len(a) <= step_links:
        return _make_links(nodes, rays, to_unit, step, a, b, M, seed)
    parts = [_make_links(nodes, rays, to_unit, step, a[i : i + step_links],
                         b[i : i + step_links], M, seed)
             for i in range(0, len(a), step_links)]  # fmt: skip
    out = {k: np.concatenate([p[k] for p, _ in parts]) for k in parts[0][0]}
    return out, sum(c for _, c in parts)


def _make_links(nodes, rays, to_unit, step, a, b, M, seed):
    """:func:`make_links` of one chunk."""
    ends = (nodes.S, nodes.A, nodes.frame, nodes.caps, nodes.is_face)
    groups = (nodes.gstart, nodes.gend, nodes.gorder, nodes.cum_area, nodes.tri)
    y, x, inv_pr2, w, lo_a, up_a, lo_b, up_b, need, fy, fx = sample_links(
        a, b, int(M), int(seed), ends, groups
    )
    vis = np.zeros(need.shape, bool)
    hid_a = np.zeros(need.shape, bool)
    hid_b = np.zeros(need.shape, bool)
    cast = 0
    if need.any():
        ii, kk, seg = need_segments(need, (y, x, fy, fx), a, b, nodes.normals)
        v, sa, sb, cast, capped = visibility(rays, nodes, to_unit, Segments(*seg), step)
        vis[ii, kk] = v
        hid_a[ii, kk] = sa
        hid_b[ii, kk] = sb
        if capped:
            log.warning("visibility: %d rays cut off after %d casts", capped, linkvis.MAX_CASTS)
    vis_ab, vis_ba = vis, vis
    if len(nodes.cover_idx):
        cov = (nodes.cover_ptr, nodes.cover_idx, nodes.tri, nodes.coincident_tol)
        cov_x = on_faces(x.reshape(-1, 3), fx.ravel(), *cov).reshape(vis.shape) >= 0
        cov_y = on_faces(y.reshape(-1, 3), fy.ravel(), *cov).reshape(vis.shape) >= 0
        vis_ab, vis_ba = vis & ~cov_x, vis & ~cov_y
    faces = (nodes.S, nodes.A, nodes.area_normals, nodes.is_face, nodes.gstart, nodes.gorder,
             nodes.tri)  # fmt: skip
    Tab, Tba, Kab, Kba, gdiff, e_a, e_b, p_a, p_b, s_ab, s_ba = finish_links(
        a, b, (y, x, inv_pr2, w, fy, fx), (lo_a, up_a, lo_b, up_b, need),
        (vis_ab, vis_ba, hid_a, hid_b), faces,
    )  # fmt: skip
    out = {"a": a, "b": b, "Tab": Tab, "Tba": Tba, "Kab": Kab, "Kba": Kba, "gdiff": gdiff}
    out.update(e_a=e_a, e_b=e_b, p_a=p_a, p_b=p_b, s_ab=s_ab, s_ba=s_ba)
    return out, cast
