"""Reference radiosity on the input faces: explicit direct light plus gathering of reflected light.

The discrete radiosity equation ``B_i = E_i + ρ_i Σ_j F_ij B_j`` is split as
``B_i = E_i + ρ_i (D_i + Σ_j F_ij (B_j − E_j))`` with the *direct* irradiance
``D_i = Σ_j F_ij E_j`` from the emitters and the reflected rest, and each part gets
its own low-noise estimator. Everything is traced in the scene's normalised mesh
(radiosity is scale-invariant) with :class:`harness.rays.RayScene`.

Direct term (``light_samples = M > 0``)
---------------------------------------
For receiver face ``i``, ``M`` stratified area-uniform points ``x_s`` on the face are
paired at random with ``M`` stratified points ``y_s`` on the union of emitter faces
(emitters chosen in proportion to area, pdf ``1 / A_L`` over the total emitter area
``A_L``). Per pair, a control-variate estimate of the point irradiance::

    D̂_s = Σ_j E_j F(x_s, j)  −  [y_s occluded] · E(y_s) k(x_s, y_s) A_L,
    k(x, y) = cos⁺θ_x cos⁺θ_y / (π r²),

where ``F(x, j)`` is the exact, unoccluded point-to-triangle form factor (Lambert's
formula, ``(1/2π) Σ_edges γ_e n_x · ĉ_e``, on the emitter triangle clipped to the
receiver's upper half-space, zero unless ``x`` is in front of the emitter). The second
term is an unbiased estimate of the occluded part of the first, so ``D̂_s`` is unbiased
for the point irradiance; it is exact (no noise at all) wherever the emitters are
wholly visible or wholly hidden behind their own back sides, so noise is confined to
partial shadow, and the near-singular kernel next to an emitter costs nothing unless it
is also occluded. ``D_i`` is the mean of ``D̂_s``, clipped at 0: the control variate
can overshoot on a face in partial shadow (on room_buddha at 64 samples it made ~150 faces
negative by more than three times their noise estimate), and the true ``D_i`` is never
negative, so the clipped mean is never farther from it. Visibility is one shadow ray per pair
with positive kernel, from ``x + ε n_x`` towards ``y + ε n_y`` stopping at ``1 −``
:data:`SHADOW_EPSILON` of the segment (pbrt style); any hit except on the two end faces
occludes (a back side blocks light too). The analytic sum costs ``M`` Lambert
evaluations per receiver face and emitter face, fine for lights of up to a few thousand
faces. In a closed convex furnace every face sees all others, so ``D_i = E`` to rounding.

With ``light_samples = 0`` there is no direct term: the gather rays below gather the
whole ``B`` of what they hit (plain Monte-Carlo gathering, far noisier with small lights).

Reflected term (gathering on fixed hit sets)
--------------------------------------------
For every face ``i`` of positive area, ``N_i`` rays leave stratified, area-uniform points
on the face in stratified cosine-weighted directions about its front normal. Each ray's
first hit is recorded once (:attr:`ReferenceResult.hits`, flat int32, face ``i``'s rays at
``offsets[i]:offsets[i + 1]``):

* ``j >= 0`` — the ray reaches the *front* of face ``j`` (``d · n_j < 0``);
* :data:`ESCAPED` (-1) — the ray leaves the scene;
* :data:`BACK` (-2) — the ray reaches the back of a face: faces are one-sided, so the
  light is absorbed there and the ray gathers nothing.

With cosine-weighted directions the fraction of rays from ``i`` reaching ``j`` is an
unbiased estimate of ``F_ij``, so ``B_i = E_i + ρ_i (D_i + (1/N_i) Σ_k R[hit_ik])`` with
``R = B − E`` (``R = B`` when ``light_samples = 0``), solved per RGB channel by Jacobi
iteration on the fixed hit sets until the largest change is at most ``tol ×`` the largest
radiosity. Zero-area faces cast no rays and get ``B = E``.

Ray counts: ``N_i = N k_i`` gather rays and ``M k_i`` light samples with the integer boost
``k_i = clip(round((A_i / Ā)^(2/3)), 1, area_boost)`` (``Ā`` the mean face area). The
comparison norms weight faces by area, and ``Σ_i A_i σ_i`` with ``σ_i ∝ 1/√N_i`` at a fixed
total of rays is smallest for ``N_i ∝ A_i^(2/3)``; the floor of ``N`` keeps small faces (a
detailed model in a room) as well sampled as without the boost. In a room with a 100k-face
model the room's 768 large faces take 16 times the rays for ~15% more rays in all.

Noise
-----
Per face, ``ρ_i √(σ_D² + σ_R²)``: ``σ_D`` is the standard error of ``D_i`` and ``σ_R``
that of the gather mean of ``R[hit_ik]`` given the converged ``B``, both from the
*collapsed-strata* estimator: every stratified stream (receiver points and emitter
points; ray origins and directions) is drawn so that samples ``2p, 2p + 1`` lie in
neighbouring strata of each, and ``var = (1/n²) Σ_p (f_2p − f_2p+1)²``. Unlike the
plain sample variance, which ignores stratification and overstates smooth integrands many
times, this stays near the observed spread over seeds (median ratio ~1.4, conservative in
expectation; a face whose samples all agree in one run, e.g. wholly lit, reports zero).
Noise carried in from other faces' estimates through the gather is not included (it
averages over the many faces a face's rays hit).

Rays start :func:`harness.rays.normal_offset` (4 float32 ulps at the largest coordinate,
~2.4e-7) off their face *along the face normal*, and a gather ray hitting its own face is
re-cast from just past it (the policy of :mod:`harness.rays`). Not
:func:`harness.rays.launch_distance`, which is along the ray: a grazing ray would start
(almost) in its face's plane.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numba
import numpy as np

from harness.mesh import Mesh
from harness.radiosity.kernels import point_form_factor
from harness.radiosity.scene import Scene
from harness.radiosity.volume import coincident_faces, coincident_tol, on_faces
from harness.radiosity.walk import segment_hits, walk
from harness.rays import RayScene, normal_offset, step_distance
from harness.sampling import paired_strata, triangle_points

log = logging.getLogger(__name__)

ESCAPED = -1
BACK = -2
RAYS_PER_BLOCK = 1 << 20
"""Rays traced per batch (whole faces per batch; results do not depend on it)."""
MAX_RECASTS = 4
"""Re-casts of a ray that hit its own face (float32 rounding) before it counts as escaped."""
SHADOW_EPSILON = 1e-4
"""Shadow rays stop at ``1 − SHADOW_EPSILON`` of the way to the offset emitter point."""
COS_EPSILON = 1e-9
"""Cosines at most this count as zero in the kernel (coplanar faces up to rounding)."""
LAMBERT_WARN = 1e10
"""Log a warning above this many point-to-triangle form factor evaluations."""
AREA_BOOST = 16
"""Default cap on the per-face ray multiplier ``k_i`` (module docstring)."""
FAR = float(np.finfo(np.float32).max)
"""Far end of a gather ray (unbounded)."""


@dataclass(frozen=True, eq=False)
class ReferenceResult:
    """Converged reference radiosity and the fixed rays behind it.

    Attributes
    ----------
    B : (F, 3) float64
        Radiosity per face (combined scene order), RGB, W/m².
    noise : (F, 3) float64
        Standard error of ``B`` (module docstring).
    gathered : (F, 3) float64
        Irradiance estimate ``H_i = D_i + (1/N_i) Σ_k R[hit_ik]`` (so ``B = E + ρ H``).
    direct : (F, 3) float64
        Direct irradiance ``D_i`` from the emitters (zero when ``light_samples = 0``).
    hits : (R,) int32
        First-hit face of each gather ray, or :data:`ESCAPED` / :data:`BACK`.
    offsets : (F + 1,) int64
        Face ``i``'s rays are ``hits[offsets[i]:offsets[i + 1]]``.
    iterations : int
        Jacobi iterations run.
    converged : bool
        Whether the change fell below ``tol`` within ``max_iter``.
    change : float
        Last iteration's largest change relative to the largest radiosity.
    rays : int
        Rays traced: gather rays (re-casts included) and shadow rays.
    light_samples : int
        Direct-light samples per face ``M`` (before the area boost).
    seconds : float
        Wall time of the whole solve.
    """

    B: np.ndarray
    noise: np.ndarray
    gathered: np.ndarray
    direct: np.ndarray
    hits: np.ndarray
    offsets: np.ndarray
    iterations: int
    converged: bool
    change: float
    rays: int
    light_samples: int
    seconds: float

    @property
    def counts(self) -> np.ndarray:
        """(F,) int64 gather rays of each face."""
        return np.diff(self.offsets)


def sample_rays(
    triangles: np.ndarray, normals: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Stratified area-uniform points and cosine-weighted directions on the front of faces.

    Parameters
    ----------
    triangles : (B, 3, 3) float64
    normals : (B, 3) float64
        Unit front normals.
    n : int
        Rays per face.
    rng : Generator

    Returns
    -------
    points : (B, n, 3) float64
    dirs : (B, n, 3) float64
        Unit vectors with ``d · n > 0``, density ``cos θ / π``. Rays ``2p, 2p + 1`` start
        in neighbouring point strata and leave in neighbouring direction strata.
    """
    points = triangle_points(triangles, paired_strata(rng, len(triangles), n))
    uv = paired_strata(rng, len(triangles), n)
    rad, phi = np.sqrt(uv[..., 0]), 2.0 * np.pi * uv[..., 1]
    up = np.sqrt(np.maximum(0.0, 1.0 - uv[..., 0]))
    t = triangles
    e1 = t[:, 1] - t[:, 0]
    e1 = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(normals, e1)
    dirs = (
        (rad * np.cos(phi))[..., None] * e1[:, None]
        + (rad * np.sin(phi))[..., None] * e2[:, None]
        + up[..., None] * normals[:, None]
    )
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    return points, dirs


def trace_first_hits(
    rays: RayScene,
    normals: np.ndarray,
    points: np.ndarray,
    dirs: np.ndarray,
    own: np.ndarray,
    step: float,
    coincident: Coincident | None = None,
) -> tuple[np.ndarray, int]:
    """First face each ray reaches, with front/back classification.

    With ``coincident``, the hit is resolved by the coincidence rule of
    :mod:`harness.radiosity.volume` (rays cannot order faces that close): a hit on
    a face's back where a twin (the same sheet's other side) lies is a front hit on
    the twin, and a front hit on a face where a later object's face covers it is a
    hit on the cover.

    Parameters
    ----------
    rays : RayScene
    normals : (F, 3) float64
        Unit normals of every scene face (for the front/back test).
    points, dirs : (n, 3) float64
        Ray origins (already offset off their faces) and unit directions.
    own : (n,) int64
        Face each ray leaves; a hit on it is re-cast from just past the hit.
    step : float
        Re-cast step, normalised units.
    coincident : Coincident, optional
        The scene's coincident faces, normalised units (:func:`coincident_of`).

    Returns
    -------
    hit : (n,) int32
        Front-hit face, :data:`ESCAPED` or :data:`BACK`.
    cast : int
        Rays traced, re-casts included.
    """
    n = len(points)
    t_base = np.zeros(n)
    t_hit = np.zeros(n)
    hit = np.full(n, ESCAPED, np.int64)
    casts = np.zeros(n, np.int64)

    def advance(active: np.ndarray, face: np.ndarray, t: np.ndarray) -> np.ndarray:
        casts[active] += 1
        mine = face == own[active]
        hit[active] = np.where(mine, ESCAPED, face)
        t_hit[active] = t_base[active] + t
        again = mine & (casts[active] <= MAX_RECASTS)
        t_base[active[again]] += t[again] + step
        return active[again]

    cast = walk(rays, points, dirs, t_base, np.full(n, FAR), advance)
    front = hit >= 0
    cosines = np.einsum("ij,ij->i", dirs[front], normals[hit[front]])
    back = np.flatnonzero(front)[cosines >= 0]
    if coincident is not None:
        c = coincident
        at = points + t_hit[:, None] * dirs
        twin = on_faces(at[back], hit[back], c.twin_ptr, c.twin_idx, c.tri, c.tol)
        hit[back[twin >= 0]] = twin[twin >= 0]
        back = back[twin < 0]
        fr = np.flatnonzero(hit >= 0)
        fr = np.setdiff1d(fr, back, assume_unique=True)
        top = on_faces(at[fr], hit[fr], c.cover_ptr, c.cover_idx, c.tri, c.tol)
        hit[fr[top >= 0]] = top[top >= 0]
    hit[back] = BACK
    return hit.astype(np.int32), cast


@dataclass(frozen=True, eq=False)
class Coincident:
    """A scene's coincident faces (:func:`harness.radiosity.volume.coincident_faces`)."""

    tri: np.ndarray
    cover_ptr: np.ndarray
    cover_idx: np.ndarray
    twin_ptr: np.ndarray
    twin_idx: np.ndarray
    tol: float


def coincident_of(scene: Scene) -> Coincident:
    """Coincident faces of a scene in its normalised mesh's units (where rays are traced)."""
    m = scene.mesh
    tri = np.ascontiguousarray(m.triangles)
    tol = coincident_tol(m.vertices)
    return Coincident(tri, *coincident_faces(tri, m.normals, scene.face_object, tol), tol)


def ray_counts(areas: np.ndarray, n: int, area_boost: int = AREA_BOOST) -> np.ndarray:
    """Samples per face ``n k_i`` with the area boost ``k_i`` (module docstring).

    Parameters
    ----------
    areas : (F,) float
    n : int
        Samples of a face of at most the mean area.
    area_boost : int
        Largest ``k_i`` (1: ``n`` for every face).

    Returns
    -------
    (F,) int64
        0 for faces of zero area.
    """
    live = areas > 0
    out = np.zeros(len(areas), np.int64)
    if not live.any():
        return out
    k = np.rint((areas[live] / areas[live].mean()) ** (2.0 / 3.0))
    out[live] = int(n) * np.clip(k, 1, max(1, int(area_boost))).astype(np.int64)
    return out


def _count_groups(counts: np.ndarray, block_rays: int):
    """Yield ``(faces, c)``: blocks of faces sharing the positive count ``c``, in a fixed order."""
    for c in np.unique(counts[counts > 0]):
        faces = np.flatnonzero(counts == c)
        block = max(1, block_rays // int(c))
        for start in range(0, len(faces), block):
            yield faces[start : start + block], int(c)


def _gather_hits(
    rays: RayScene,
    mesh: Mesh,
    counts: np.ndarray,
    rng: np.random.Generator,
    coincident: Coincident | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Fixed hit sets: flat hits ``(R,)`` int32, offsets ``(F + 1,)`` and rays cast."""
    tri, normals = mesh.triangles, mesh.normals
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    hits = np.empty(offsets[-1], np.int32)
    launch, step = normal_offset(mesh), step_distance(mesh)
    total = 0
    for faces, n in _count_groups(counts, RAYS_PER_BLOCK):
        points, dirs = sample_rays(tri[faces], normals[faces], n, rng)
        points += launch * normals[faces, None]
        own = np.repeat(faces, n)
        h, cast = trace_first_hits(
            rays, normals, points.reshape(-1, 3), dirs.reshape(-1, 3), own, step, coincident
        )
        hits[offsets[faces, None] + np.arange(n)] = h.reshape(-1, n)
        total += cast
    return hits, offsets, total


def trace_scene(
    scene: Scene, rays_per_face: int = 256, seed: int | np.random.Generator = 0, threads: int = 2
) -> tuple[np.ndarray, int]:
    """The fixed hit sets of every face with ``N`` rays each (no area boost).

    Returns
    -------
    hits : (F, N) int32
        Rows of zero-area faces are all :data:`BACK`.
    rays : int
        Rays traced, re-casts included.
    """
    n = int(rays_per_face)
    if n < 2:
        raise ValueError("rays_per_face must be >= 2 (the noise estimate needs two rays)")
    rng = np.random.default_rng(seed)
    counts = ray_counts(scene.areas, n, area_boost=1)
    with RayScene(scene.mesh, threads=threads) as rays:
        flat, _, total = _gather_hits(rays, scene.mesh, counts, rng, coincident_of(scene))
    hits = np.full((scene.n_faces, n), BACK, np.int32)
    hits[counts > 0] = flat.reshape(-1, n)
    return hits, total


@numba.njit(cache=True)
def point_form_factors(points, normals, own, etri, enorm, eface, emission, out):
    """Unoccluded direct irradiance ``Σ_j E_j F(x, j)`` at points, exact per emitter triangle.

    Parameters
    ----------
    points, normals : (n, 3) float64
        Receiver points and their unit normals.
    own : (n,) int64
        Face each point lies on (an emitter face equal to it is skipped), or -1.
    etri : (m, 3, 3) float64
        Emitter triangles; ``enorm`` (m, 3) their unit front normals, ``eface`` (m,) int64
        their face ids, ``emission`` (m, 3) their RGB exitance.
    out : (n, 3) float64
        Written with the irradiance; a point counts only in front of an emitter's plane.
    """
    phi = np.empty(3)
    for i in range(len(points)):
        s0 = s1 = s2 = 0.0
        for j in range(len(etri)):
            if eface[j] == own[i]:
                continue
            f = point_form_factor(etri[j], enorm[j], points[i], normals[i], phi)
            s0 += emission[j, 0] * f
            s1 += emission[j, 1] * f
            s2 += emission[j, 2] * f
        out[i, 0] = s0
        out[i, 1] = s1
        out[i, 2] = s2


@numba.njit(cache=True)
def _pair_kernels(xp, xn, own, yp, yn, yface, ye, area, eps, ke, origins, dirs):
    """Per pair: ``ke = E(y) k(x, y) A_L`` (0 if a cosine <= COS_EPSILON or y is on x's face)
    and the shadow segment from ``x + eps n_x`` to ``y + eps n_y`` (origins, dirs (n, 3))."""
    for i in range(len(xp)):
        d0 = yp[i, 0] - xp[i, 0]
        d1 = yp[i, 1] - xp[i, 1]
        d2 = yp[i, 2] - xp[i, 2]
        r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        cx = (xn[i, 0] * d0 + xn[i, 1] * d1 + xn[i, 2] * d2) / r
        cy = -(yn[i, 0] * d0 + yn[i, 1] * d1 + yn[i, 2] * d2) / r
        k = 0.0
        if yface[i] != own[i] and cx > COS_EPSILON and cy > COS_EPSILON:
            k = cx * cy / (np.pi * r * r) * area
        for c in range(3):
            ke[i, c] = k * ye[i, c]
            origins[i, c] = xp[i, c] + eps * xn[i, c]
            dirs[i, c] = yp[i, c] + eps * yn[i, c] - origins[i, c]


@numba.njit(cache=True)
def _pair_stderr(x, out):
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


def _emitters(scene: Scene) -> np.ndarray:
    """Faces of positive area and emission."""
    return np.flatnonzero((scene.emission.max(axis=1) > 0) & (scene.areas > 0))


def direct_light(
    rays: RayScene,
    scene: Scene,
    counts: np.ndarray,
    rng: np.random.Generator,
    coincident: Coincident | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Direct irradiance ``D`` from the emitters and its standard error (module docstring).

    With ``coincident``, a receiver point that a later object's coincident face covers
    gets none (the cover takes the light; :mod:`harness.radiosity.volume`).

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
    em = _emitters(scene)
    if not len(em) or not counts.any():
        return D, err, 0
    tri, normals, areas = mesh.triangles, mesh.normals, mesh.areas
    etri = np.ascontiguousarray(tri[em])
    enorm, eE = np.ascontiguousarray(normals[em]), np.ascontiguousarray(scene.emission[em])
    cdf = np.cumsum(areas[em])
    a_tot = float(cdf[-1])
    if counts.sum() * len(em) > LAMBERT_WARN:
        log.warning(
            "reference: %d emitter faces × %d receiver points: the analytic direct term is slow",
            len(em),
            counts.sum(),
        )
    eps = normal_offset(mesh)
    shadow = 0
    for faces, n in _count_groups(counts, RAYS_PER_BLOCK):
        b = len(faces)
        xp = triangle_points(tri[faces], paired_strata(rng, b, n))
        xp = xp.reshape(-1, 3)
        st = paired_strata(rng, b, n).reshape(-1, 2)
        t = st[:, 0] * a_tot
        j = np.minimum(np.searchsorted(cdf, t, side="right"), len(em) - 1)
        lo = cdf[j] - areas[em[j]]
        u = np.clip((t - lo) / areas[em[j]], 0.0, np.nextafter(1.0, 0.0))
        yp = triangle_points(etri[j], np.stack([u, st[:, 1]], -1)[:, None])[:, 0]
        own = np.repeat(faces, n)
        xn = normals[own]
        unocc = np.empty((b * n, 3))
        point_form_factors(xp, xn, own, etri, enorm, em, eE, unocc)
        ke = np.empty((b * n, 3))
        origins, dirs = np.empty((b * n, 3)), np.empty((b * n, 3))
        _pair_kernels(xp, xn, own, yp, enorm[j], em[j], eE[j], a_tot, eps, ke, origins, dirs)
        test = np.flatnonzero(ke.max(axis=1) > 0)
        hit = segment_hits(rays, origins[test], dirs[test], 1.0 - SHADOW_EPSILON)
        shadow += len(test)
        blocked = (hit >= 0) & (hit != own[test]) & (hit != em[j[test]])
        unocc[test[blocked]] -= ke[test[blocked]]
        if coincident is not None:
            c = coincident
            under = on_faces(xp, own, c.cover_ptr, c.cover_idx, c.tri, c.tol) >= 0
            unocc[under] = 0.0
        samples = unocc.reshape(b, n, 3)
        D[faces] = np.maximum(samples.mean(axis=1), 0.0)  # D >= 0: never farther from it
        e = np.empty((b, 3))
        _pair_stderr(samples, e)
        err[faces] = e
    return D, err, shadow


@numba.njit(cache=True)
def _gather(hits, offsets, R, out):
    """out[i] = mean of R[hits[k]] over face i's rays (0 for negative hits or no rays)."""
    for i in range(len(offsets) - 1):
        a, b = offsets[i], offsets[i + 1]
        s0 = s1 = s2 = 0.0
        for k in range(a, b):
            j = hits[k]
            if j >= 0:
                s0 += R[j, 0]
                s1 += R[j, 1]
                s2 += R[j, 2]
        n = max(1, b - a)
        out[i, 0] = s0 / n
        out[i, 1] = s1 / n
        out[i, 2] = s2 / n


@numba.njit(cache=True)
def _gather_stderr(hits, offsets, R, out):
    """Collapsed-strata standard error of the gather mean of R[hits[k]] (see _pair_stderr)."""
    for i in range(len(offsets) - 1):
        a, n = offsets[i], offsets[i + 1] - offsets[i]
        pairs = n // 2
        for c in range(3):
            s = 0.0
            for p in range(pairs):
                u = hits[a + 2 * p]
                v = hits[a + 2 * p + 1]
                d = (R[u, c] if u >= 0 else 0.0) - (R[v, c] if v >= 0 else 0.0)
                s += d * d
            out[i, c] = np.sqrt(s * n / (2.0 * pairs) / (n * n)) if pairs else 0.0


def jacobi(
    hits: np.ndarray,
    offsets: np.ndarray,
    emission: np.ndarray,
    reflectance: np.ndarray,
    tol: float = 1e-6,
    max_iter: int = 1000,
    direct: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, int, bool, float]:
    """Solve ``B = E + ρ (D + gather(B − E))`` (or ``B = E + ρ gather(B)``) on fixed hit sets.

    Parameters
    ----------
    hits : (R,) int32
    offsets : (F + 1,) int64
        Face ``i``'s rays are ``hits[offsets[i]:offsets[i + 1]]``.
    emission, reflectance : (F, 3) float64
    tol : float
        Stop when ``max |B_new − B| <= tol · max B_new``.
    max_iter : int
    direct : (F, 3) float64, optional
        Direct irradiance ``D``; then rays gather only the reflected part ``B − E``.
        Without it rays gather all of ``B``.

    Returns
    -------
    B, gathered : (F, 3) float64
        Radiosity and irradiance ``H`` (``B = E + ρ H``).
    iterations : int
    converged : bool
    change : float
        Last relative change.
    """
    E = emission.astype(np.float64)
    D = np.zeros_like(E) if direct is None else direct
    base = E if direct is not None else np.zeros_like(E)
    B = E.copy()
    G = np.zeros_like(B)
    change, it = np.inf, 0
    while it < max_iter:
        _gather(hits, offsets, B - base, G)
        new = E + reflectance * (D + G)
        it += 1
        scale = float(np.abs(new).max())
        change = float(np.abs(new - B).max()) / scale if scale > 0 else 0.0
        B = new
        if change <= tol:
            break
    _gather(hits, offsets, B - base, G)
    return B, D + G, it, change <= tol, change


def reference_solve(
    scene: Scene,
    rays_per_face: int = 256,
    seed: int | np.random.Generator = 0,
    tol: float = 1e-6,
    max_iter: int = 1000,
    threads: int = 2,
    light_samples: int = 64,
    area_boost: int = AREA_BOOST,
) -> ReferenceResult:
    """Reference radiosity of every input face (module docstring).

    Parameters
    ----------
    scene : Scene
    rays_per_face : int
        Gather rays ``N`` >= 2 of a face of at most the mean area.
    seed : int or Generator
        Fixes every sample; results do not depend on ``threads``. The gather rays and the
        light samples use independent streams spawned from it.
    tol, max_iter : see :func:`jacobi`.
    threads : int
        Ray-tracing threads.
    light_samples : int
        Direct-light sample pairs ``M`` of a face of at most the mean area (0: plain
        gathering, else >= 2).
    area_boost : int
        Largest per-face multiplier of ``N`` and ``M`` for large faces (1: none).
    """
    t0 = time.perf_counter()
    n, m = int(rays_per_face), int(light_samples)
    if n < 2:
        raise ValueError("rays_per_face must be >= 2 (the noise estimate needs two rays)")
    if m == 1 or m < 0:
        raise ValueError("light_samples must be 0 or >= 2 (the noise estimate needs two)")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    gather_rng, light_rng = rng.spawn(2)
    counts = ray_counts(scene.areas, n, area_boost)
    coincident = coincident_of(scene)
    with RayScene(scene.mesh, threads=threads) as rays:
        hits, offsets, n_rays = _gather_hits(rays, scene.mesh, counts, gather_rng, coincident)
        if m:
            light = ray_counts(scene.areas, m, area_boost)
            D, D_err, shadow = direct_light(rays, scene, light, light_rng, coincident)
        else:
            D, D_err, shadow = None, np.zeros((scene.n_faces, 3)), 0
    B, H, iterations, converged, change = jacobi(
        hits, offsets, scene.emission, scene.reflectance, tol, max_iter, direct=D
    )
    if not converged:
        log.warning(
            "reference: no convergence after %d iterations (change %.3g)", iterations, change
        )
    G_err = np.zeros_like(B)
    _gather_stderr(hits, offsets, B - scene.emission if m else B, G_err)
    seconds = time.perf_counter() - t0
    log.info(
        "reference: %d faces, %d gather + %d shadow rays, %d iterations, %.1f s",
        len(B),
        n_rays,
        shadow,
        iterations,
        seconds,
    )
    return ReferenceResult(
        B=B,
        noise=scene.reflectance * np.sqrt(D_err**2 + G_err**2),
        gathered=H,
        direct=np.zeros_like(B) if D is None else D,
        hits=hits,
        offsets=offsets,
        iterations=iterations,
        converged=converged,
        change=change,
        rays=n_rays + shadow,
        light_samples=m,
        seconds=seconds,
    )


def hit_fractions(
    hits: np.ndarray, face_group: np.ndarray, n_groups: int, offsets: np.ndarray | None = None
) -> np.ndarray:
    """Fraction of each face's rays ending in each group, plus escaped and back-hit columns.

    Parameters
    ----------
    hits : (F, N) int, or (R,) int with ``offsets``
    face_group : (F,) int
        Group of each face (e.g. ``scene.face_object``), in ``0..n_groups-1``.
    n_groups : int
    offsets : (F + 1,) int, optional
        For flat ``hits``: face ``i``'s rays are ``hits[offsets[i]:offsets[i + 1]]``.

    Returns
    -------
    (F, n_groups + 2) float64
        Columns ``0..n_groups-1``: front hits on the group's faces (form factor
        estimates ``F_i,group``); column ``n_groups``: escaped; ``n_groups + 1``: back hits.
        Faces without rays get zeros.
    """
    if offsets is None:
        F, N = hits.shape
        offsets = np.arange(F + 1) * N
    hits = np.ravel(hits)
    F = len(offsets) - 1
    counts = np.diff(offsets)
    col = np.where(
        hits >= 0,
        face_group[np.maximum(hits, 0)],
        np.where(hits == ESCAPED, n_groups, n_groups + 1),
    )
    rows = np.repeat(np.arange(F), counts)
    out = np.zeros((F, n_groups + 2))
    np.add.at(out, (rows, col), 1.0)
    return out / np.maximum(counts, 1)[:, None]


def group_form_factors(
    hits: np.ndarray, areas: np.ndarray, face_group: np.ndarray, n_groups: int
) -> np.ndarray:
    """Area-weighted group-to-group form factor estimates ``F_ab = Σ_{i∈a} A_i F_i,b / A_a``.

    Returns
    -------
    (n_groups, n_groups + 2) float64
        As :func:`hit_fractions`, per source group (escaped and back-hit columns last).
    """
    frac = hit_fractions(hits, face_group, n_groups)
    area = np.bincount(face_group, weights=areas, minlength=n_groups)
    out = np.zeros((n_groups, n_groups + 2))
    np.add.at(out, face_group, areas[:, None] * frac)
    return out / area[:, None]


def energy_balance(scene: Scene, result: ReferenceResult) -> dict[str, np.ndarray]:
    """Power budget of a reference solution, RGB, scene units (W).

    Returns
    -------
    dict of (3,) float64
        ``emitted = Σ A E``; ``absorbed`` at front sides, ``Σ A (1 − ρ) H``;
        ``escaped = Σ A B f_esc`` and ``back = Σ A B f_back`` (power leaving faces on rays
        that escape or end on a back side, where it is absorbed). For the exact discrete
        solution ``emitted = absorbed + escaped + back`` up to Monte-Carlo error
        (gathering and shooting estimates of the same form factors).
    """
    A = scene.areas[:, None]
    frac = hit_fractions(result.hits, np.zeros(scene.n_faces, np.int64), 1, result.offsets)
    return {
        "emitted": (A * scene.emission).sum(axis=0),
        "absorbed": (A * (1.0 - scene.reflectance) * result.gathered).sum(axis=0),
        "escaped": (A * result.B * frac[:, 1:2]).sum(axis=0),
        "back": (A * result.B * frac[:, 2:3]).sum(axis=0),
    }
