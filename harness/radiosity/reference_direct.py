"""The reference's direct term: exact unoccluded light minus a shadow-ray control variate.

For receiver face ``i``, ``M`` stratified area-uniform points ``x_s`` on the face are
paired at random with ``M`` stratified points ``y_s`` on the union of emitter faces
(emitters chosen in proportion to area, pdf ``1 / A_L`` over the total emitter area
``A_L``). Per pair, a control-variate estimate of the point irradiance::

    D̂_s = Σ_j E_j F(x_s, j)  −  [y_s occluded] · E(y_s) k(x_s, y_s) A_L,
    k(x, y) = cos⁺θ_x cos⁺θ_y / (π r²),

where ``F(x, j)`` is the exact, unoccluded point-to-triangle form factor
(:func:`harness.radiosity.kernels.point_form_factor`: Lambert's formula on the emitter
triangle clipped to the receiver's upper half-space, zero unless ``x`` is in front of the
emitter; summed over :mod:`harness.radiosity.emitters`' polygons where none is clipped). The
second term is an unbiased estimate of the occluded part of the first, so
``D̂_s`` is unbiased for the point irradiance; it is exact (no noise at all) wherever the
emitters are wholly visible or wholly hidden behind their own back sides, so noise is
confined to partial shadow, and the near-singular kernel next to an emitter costs nothing
unless it is also occluded. ``D_i`` is the mean of ``D̂_s``, clipped at 0: the control
variate can overshoot on a face in partial shadow, and the true ``D_i`` is never negative,
so the clipped mean is never farther from it. Visibility is one shadow ray per pair with
positive kernel, from ``x + ε n_x`` towards ``y + ε n_y`` stopping at ``1 −``
:data:`SHADOW_EPSILON` of the segment (pbrt style); any hit except on the two end faces
occludes (a back side blocks light too). The analytic sum costs ``M`` Lambert evaluations
per receiver face and emitter polygon (or face, where the polygon is clipped), fine for
lights of up to a few thousand faces. In a
closed convex furnace every face sees all others, so ``D_i = E`` to rounding.
"""

from __future__ import annotations

import logging

import numba
import numpy as np

from harness.radiosity.coincident import on_faces
from harness.radiosity.emitters import Emitters, emitters_of, unoccluded_light
from harness.radiosity.reference_rays import (
    RAYS_PER_BLOCK,
    Coincident,
    count_groups,
)
from harness.radiosity.scene import Scene
from harness.radiosity.walk import segment_hits
from harness.rays import RayScene, normal_offset
from harness.sampling import paired_strata, triangle_point, triangle_points

log = logging.getLogger(__name__)

SHADOW_EPSILON = 1e-4
"""Shadow rays stop at ``1 − SHADOW_EPSILON`` of the way to the offset emitter point."""
COS_EPSILON = 1e-9
"""Cosines at most this count as zero in the kernel (coplanar faces up to rounding)."""
LAMBERT_WARN = 1e10
"""Log a warning above this many point-to-triangle form factor evaluations."""


@numba.njit(cache=True)
def _shadow_pairs(  # noqa: PLR0913 (kernel on flat arrays)
    xp, xn, own, st, cdf, earea, etri, enorm, eface, eE, eps, ke, test, origins, dirs, jy
):
    """Per pair: its emitter point and ``ke = E(y) k(x, y) A_L``, and the shadow segments.

    ``st[i]`` picks the emitter in proportion to area (``cdf``, ``earea`` (m,) its
    faces' areas) and the point ``y`` on it (:func:`~harness.sampling.triangle_point`);
    ``ke`` is 0 if a cosine is at most :data:`COS_EPSILON` or ``y`` is on ``x``'s face.
    The pairs with ``ke > 0``, in order, get ``test`` (their index), ``jy`` (their
    emitter), ``origins`` ``x ± eps n_x`` and ``dirs`` to ``y ± eps n_y``, each end off its
    face on the segment's side (:func:`harness.rays.offset_origins`). Returns their count.
    """
    m = len(cdf)
    a_tot = cdf[m - 1]
    top = np.nextafter(1.0, 0.0)
    y = np.empty(3)
    cnt = 0
    for i in range(len(xp)):
        t = st[i, 0] * a_tot
        j = min(np.searchsorted(cdf, t, side="right"), m - 1)
        u = min(max((t - (cdf[j] - earea[j])) / earea[j], 0.0), top)
        triangle_point(etri[j], u, st[i, 1], y)
        d0 = y[0] - xp[i, 0]
        d1 = y[1] - xp[i, 1]
        d2 = y[2] - xp[i, 2]
        r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        sx = xn[i, 0] * d0 + xn[i, 1] * d1 + xn[i, 2] * d2
        sy = enorm[j, 0] * d0 + enorm[j, 1] * d1 + enorm[j, 2] * d2
        cx = sx / r
        cy = -sy / r
        k = 0.0
        if eface[j] != own[i] and cx > COS_EPSILON and cy > COS_EPSILON:
            k = cx * cy / (np.pi * r * r) * a_tot
        for c in range(3):
            ke[i, c] = k * eE[j, c]
        if max(ke[i, 0], ke[i, 1], ke[i, 2]) > 0.0:
            ox = -eps if sx < 0.0 else eps
            oy = -eps if -sy < 0.0 else eps
            for c in range(3):
                origins[cnt, c] = xp[i, c] + ox * xn[i, c]
                dirs[cnt, c] = (y[c] + oy * enorm[j, c]) - origins[cnt, c]
            test[cnt] = i
            jy[cnt] = j
            cnt += 1
    return cnt


@numba.njit(cache=True)
def pair_stderr(x, out):
    """Collapsed-strata standard error of the mean over axis 1 of ``x`` (F, n, 3).

    Consecutive samples (0, 1), (2, 3), … are in neighbouring strata:
    ``var = (1/n²) Σ_pairs (x_a − x_b)²``, scaled by ``n / (2 · pairs)`` for odd ``n``.
    """
    F, n, _ = x.shape
    pairs = n // 2
    scale = n / (2.0 * pairs) / (n * n)
    for i in range(F):
        for c in range(3):
            s = 0.0
            for p in range(pairs):
                d = x[i, 2 * p, c] - x[i, 2 * p + 1, c]
                s += d * d
            out[i, c] = np.sqrt(s * scale)


def direct_light(
    rays: RayScene,
    scene: Scene,
    counts: np.ndarray,
    rng: np.random.Generator,
    coincident: Coincident | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Direct irradiance ``D`` from the emitters and its standard error (module docstring).

    With ``coincident``, a receiver point that a later object's coincident face covers
    gets none (the cover takes the light; :mod:`harness.radiosity.coincident`).

    Parameters
    ----------
    rays : RayScene
        Over ``scene.mesh``.
    scene : Scene
    counts : (F,) int64
        Sample pairs per receiver face (0: none, ``D = 0``; else >= 2).
    rng : Generator
    coincident : Coincident, optional

    Returns
    -------
    D, stderr : (F, 3) float64
    shadow_rays : int
    """
    mesh = scene.mesh
    F = mesh.n_faces
    D = np.zeros((F, 3))
    err = np.zeros((F, 3))
    lights = emitters_of(scene)
    if lights is None or not counts.any():
        return D, err, 0
    if counts.sum() * len(lights.faces) > LAMBERT_WARN:
        log.warning(
            "reference: %d emitter faces × %d receiver points: the analytic direct term is slow",
            len(lights.faces),
            counts.sum(),
        )
    shadow = 0
    for faces, n in count_groups(counts, RAYS_PER_BLOCK):
        b = len(faces)
        xp = triangle_points(mesh.triangles[faces], paired_strata(rng, b, n))
        xp = xp.reshape(-1, 3)
        st = paired_strata(rng, b, n).reshape(-1, 2)
        unocc, cast = point_direct(rays, scene, lights, xp, np.repeat(faces, n), st, coincident)
        shadow += cast
        samples = unocc.reshape(b, n, 3)
        D[faces] = np.maximum(samples.mean(axis=1), 0.0)  # D >= 0: never farther from it
        e = np.empty((b, 3))
        pair_stderr(samples, e)
        err[faces] = e
    return D, err, shadow


def point_direct(
    rays: RayScene,
    scene: Scene,
    lights: Emitters,
    xp: np.ndarray,
    own: np.ndarray,
    st: np.ndarray,
    coincident: Coincident | None = None,
    unoccluded: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Per receiver point, the control-variate estimate ``D̂_s`` (module docstring).

    Parameters
    ----------
    rays : RayScene
    scene : Scene
    lights : Emitters
    xp : (n, 3) float64
        Receiver points on faces ``own`` (n,) int64.
    st : (n, 2) float64
        Unit-square samples choosing each point's emitter point.
    coincident : Coincident, optional
    unoccluded : (n, 3) float64, optional
        Written with the unoccluded irradiance ``Σ_j E_j F(x_s, j)`` of each point.

    Returns
    -------
    samples : (n, 3) float64
    shadow_rays : int
    """
    mesh = scene.mesh
    em = lights.faces
    xn = mesh.normals[own]
    unocc = np.empty((len(xp), 3))
    unoccluded_light(lights, xp, xn, own, unocc)
    if unoccluded is not None:
        unoccluded[:] = unocc
    n = len(xp)
    ke, origins, dirs = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    test, jy = np.empty(n, np.int64), np.empty(n, np.int64)
    cnt = _shadow_pairs(
        np.ascontiguousarray(xp), xn, own, np.ascontiguousarray(st), lights.cdf,
        mesh.areas[em], lights.tri, lights.normals, em, lights.emission, normal_offset(mesh),
        ke, test, origins, dirs, jy,
    )  # fmt: skip
    test, jy = test[:cnt], jy[:cnt]
    hit = segment_hits(rays, origins[:cnt], dirs[:cnt], 1.0 - SHADOW_EPSILON)
    blocked = (hit >= 0) & (hit != own[test]) & (hit != em[jy])
    unocc[test[blocked]] -= ke[test[blocked]]
    if coincident is not None:
        c = coincident
        under = on_faces(xp, own, c.cover_ptr, c.cover_idx, c.tri, c.tol) >= 0
        unocc[under] = 0.0
    return unocc, cnt
