"""The reference's gather rays: stratified ray sets on every face and their first hits.

For every face ``i`` of positive area, ``N_i`` rays leave stratified, area-uniform points
on the face (:mod:`harness.sampling`) in stratified cosine-weighted directions about its
front normal. Each ray's first hit is recorded once (flat int32, face ``i``'s rays at
``offsets[i]:offsets[i + 1]``):

* ``j >= 0`` — the ray reaches the *front* of face ``j`` (``d · n_j < 0``);
* :data:`ESCAPED` (-1) — the ray leaves the scene;
* :data:`BACK` (-2) — the ray reaches the back of a face: faces are one-sided, so the
  light is absorbed there and the ray gathers nothing.

With cosine-weighted directions the fraction of rays from ``i`` reaching ``j`` is an
unbiased estimate of ``F_ij`` (:mod:`harness.radiosity.reference` solves on these sets).

Ray counts: ``N_i = N k_i`` gather rays and ``M k_i`` light samples with the integer boost
``k_i = clip(round((A_i / Ā)^(2/3)), 1, area_boost)`` (``Ā`` the mean face area). The
comparison norms weight faces by area, and ``Σ_i A_i σ_i`` with ``σ_i ∝ 1/√N_i`` at a fixed
total of rays is smallest for ``N_i ∝ A_i^(2/3)``; the floor of ``N`` keeps small faces (a
detailed model in a room) as well sampled as without the boost. In a room with a 100k-face
model the room's 768 large faces take 16 times the rays for ~15% more rays in all.

Rays start :func:`harness.rays.normal_offset` (4 float32 ulps at the largest coordinate,
~2.4e-7) off their face *along the face normal* (:func:`harness.rays.offset_origins`, the
policy of :mod:`harness.rays`), and a gather ray hitting its own face is re-cast from
just past it (:func:`harness.radiosity.walk.walk`). Not :func:`harness.rays.launch_distance`,
which is along the ray: a grazing ray would start (almost) in its face's plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.mesh import Mesh
from harness.radiosity.coincident import coincident_faces, coincident_tol, on_faces
from harness.radiosity.scene import Scene
from harness.radiosity.walk import walk
from harness.rays import RayScene, normal_offset, offset_origins, step_distance
from harness.sampling import paired_strata, triangle_points

ESCAPED = -1
"""Hit code of a ray that leaves the scene."""
BACK = -2
"""Hit code of a ray that reaches the back of a face (absorbed there)."""
RAYS_PER_BLOCK = 1 << 20
"""Rays traced per batch (whole faces per batch; results do not depend on it)."""
MAX_RECASTS = 4
"""Re-casts of a ray that hit its own face (float32 rounding) before it counts as escaped."""
AREA_BOOST = 16
"""Default cap on the per-face ray multiplier ``k_i`` (module docstring)."""
FAR = float(np.finfo(np.float32).max)
"""Far end of a gather ray (unbounded)."""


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
    :mod:`harness.radiosity.coincident` (rays cannot order faces that close): a hit on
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
    """A scene's coincident faces (:func:`harness.radiosity.coincident.coincident_faces`)."""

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


def waterfill(
    weight: np.ndarray, floor: np.ndarray, budget: float, unit: int, cap: int | None = None
) -> np.ndarray:
    """Samples per item ``N_i = max(floor_i, λ x_i^(2/3))`` with ``Σ N_i ≈ budget``.

    The comparison norms weight faces by area: with ``x_i = A_i ρ_i σ_i`` (``σ_i`` an
    item's per-sample standard deviation, ``ρ_i`` its reflectance, its error in ``B``
    being ``ρ`` times its irradiance's) the area-weighted standard error is
    ``Σ_i x_i / √N_i``, and at a total ``budget`` with at least ``floor_i`` each it is
    smallest for these ``N_i`` (Lagrange; ``λ`` from the total, the items with
    ``λ x_i^(2/3) < floor_i`` kept at their floor). ``N_i`` is rounded to a multiple of
    ``unit`` and is at most ``cap · unit`` beyond the floor's reach.

    Parameters
    ----------
    weight : (k,) float64
        ``x_i >= 0``; items of zero weight keep their floor.
    floor : (k,) int64
    budget : float
    unit : int
    cap : int, optional

    Returns
    -------
    (k,) int64
    """
    floor = np.asarray(floor, np.int64)
    y = np.maximum(weight, 0.0) ** (2.0 / 3.0)
    f = np.maximum(floor, 1).astype(np.float64)
    r = y / f
    order = np.argsort(-r, kind="stable")
    ys = y[order]
    # the j items of largest y/f unfloored: λ_j = (budget − Σ_rest f) / Σ_{<j} y, valid
    # while the j-th stays above its floor, λ_j r_(j) >= 1
    lam = (budget - (f.sum() - np.cumsum(f[order]))) / np.maximum(np.cumsum(ys), 1e-300)
    ok = np.flatnonzero((lam * r[order] >= 1.0) & (ys > 0))
    if not len(ok):
        return floor.copy()
    k = np.rint(lam[ok[-1]] * y / unit)
    if cap is not None:
        k = np.minimum(k, cap)
    return np.maximum(floor, k.astype(np.int64) * int(unit))


def count_groups(counts: np.ndarray, block_rays: int):
    """Yield ``(faces, c)``: blocks of faces sharing the positive count ``c``, in a fixed order."""
    for c in np.unique(counts[counts > 0]):
        faces = np.flatnonzero(counts == c)
        block = max(1, block_rays // int(c))
        for start in range(0, len(faces), block):
            yield faces[start : start + block], int(c)


def gather_hits(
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
    for faces, n in count_groups(counts, RAYS_PER_BLOCK):
        points, dirs = sample_rays(tri[faces], normals[faces], n, rng)
        own = np.repeat(faces, n)
        dirs = dirs.reshape(-1, 3)
        origins = offset_origins(points.reshape(-1, 3), normals[own], dirs, launch)
        h, cast = trace_first_hits(rays, normals, origins, dirs, own, step, coincident)
        hits[offsets[faces, None] + np.arange(n)] = h.reshape(-1, n)
        total += cast
    return hits, offsets, total
