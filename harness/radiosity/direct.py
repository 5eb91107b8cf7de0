"""Direct light at the faces for the solver: the emitters' light is not sent through links.

The solver splits the radiosity equation as the reference does,
``B_f = E_f + ρ_f (D_f + H^R_f)``: the *direct* irradiance ``D_f`` of every face from the
emitters is estimated once, face by face, by :func:`harness.radiosity.reference_direct.direct_light`
(the exact unoccluded point-to-triangle form factor minus a shadow-ray control variate, so it
is exact wherever the emitters are wholly visible or wholly hidden and noisy only in partial
shadow), and the links carry only the reflected radiosity ``B − E``. A cluster then no longer
spreads the light it receives from a lamp over its faces by its irradiance vector alone:
its faces' own shadows (the statue's crevices, the floor under it) come from their own rays.
What the hierarchy adds is the reflected light, which is smooth where the direct light is
not.
"""

from __future__ import annotations

import numpy as np

from harness.radiosity.emitters import Emitters, emitters_of, unoccluded_light
from harness.radiosity.patches import PATCH_BOOST, Patches, one_face_patches, patch_points
from harness.radiosity.reference_direct import pair_stderr, point_direct
from harness.radiosity.reference_rays import (
    RAYS_PER_BLOCK,
    Coincident,
    coincident_of,
    count_groups,
    ray_counts,
    waterfill,
)
from harness.radiosity.scene import Scene
from harness.radiosity.volume import SceneNodes
from harness.rays import RayScene
from harness.sampling import paired_strata

SALT = 0xD1EC7
"""Mixed into the solve's seed for the direct-light samples (independent of the reference's)."""
RESAMPLE = 4
"""Factor by which a noisy face's light samples grow each round."""
LIGHT_EXTRA = 0.5
"""Light samples spread over the faces in penumbra by ``A ρ σ`` (:func:`face_direct`), as a
share of the first passes' (measured at 400k, 0.5 / 1: CHANGELOG.md)."""
MAX_EMITTER_SHARE = 0.25
"""Largest share of the scene's area that emits for the direct light to be taken at the
faces (:func:`light_sampled`)."""


def light_sampled(scene: Scene) -> bool:
    """Whether the emitters are small enough for the direct light at the faces.

    Light sampling pays where the emitters are small: a receiver's few samples then find
    them, and its control variate removes the unoccluded part exactly. Where a large share
    of the scene emits (a furnace: every face), near emitters fill a receiver's hemisphere
    and the shadow-ray control variate, scaled by the whole emitting area, dominates the
    estimate (per-face ``D/E`` from 0 to 1.59 with 16 samples in the closed room with a
    statue); the links and the gather rays carry that light better. Both are unbiased.
    """
    lit = scene.emission.max(axis=1) > 0
    total = float(scene.areas.sum())
    return total > 0 and float(scene.areas[lit].sum()) <= MAX_EMITTER_SHARE * total


def face_direct(
    rays: RayScene,
    scene: Scene,
    patches: Patches,
    samples: int,
    seed: int,
    flux_tol: float,
    max_samples: int = 1024,
    coincident: Coincident | None = None,
) -> tuple[np.ndarray, int]:
    """Direct irradiance per face from light samples per gather patch, per face in penumbra.

    Each patch (:mod:`harness.radiosity.patches`) starts with ``samples`` light samples
    (area-boosted over the patches up to :data:`~harness.radiosity.patches.PATCH_BOOST`,
    :func:`~harness.radiosity.reference_rays.ray_counts`) at
    area-uniform points on its faces, each estimated with the normal of its own face
    (:func:`~harness.radiosity.reference_direct.point_direct`), resampled where noisy
    (:func:`_sample`). A one-face patch's ``D_f`` is the mean of its samples (the
    reference's estimator). A face ``f`` of a larger patch whose shadow rays were all
    blocked or all free takes its own exact unoccluded irradiance at its centroid times the
    patch's visible share ``Σ_s D̂_s / Σ_s U_s`` (``U_s`` the unoccluded irradiance of
    sample ``s``): exact where the patch sees the emitters wholly. A larger patch in
    penumbra (some shadow rays blocked, some free) is estimated again face by face, as the
    one-face patches are: its shadow edges are the faces' own. Then the faces in penumbra
    (the only ones with noise) get :data:`LIGHT_EXTRA` times the samples of those passes
    more, spread by ``A_f ρ_f σ_f`` (``σ_f`` their per-sample deviation,
    :func:`~harness.radiosity.reference_rays.waterfill`: the bright penumbrae of large
    faces), estimated independently and averaged with the first by sample counts. The cost
    then grows with the patches and the faces in penumbra. ``coincident``: the scene's
    (:func:`~harness.radiosity.reference_rays.coincident_of`, computed if not given).

    Returns
    -------
    D : (F, 3) float64
    shadow_rays : int
    """
    lights = emitters_of(scene)
    if lights is None:
        return np.zeros((scene.n_faces, 3)), 0
    coincident = coincident_of(scene) if coincident is None else coincident
    counts = ray_counts(patches.area, int(samples), PATCH_BOOST)
    d, u, mixed, shadow, n1, e1 = _sample(
        rays, scene, lights, coincident, patches, counts, (int(seed), SALT), flux_tol, max_samples
    )
    D = np.maximum(d[patches.of_face], 0.0)  # D >= 0: never farther from it
    many = (patches.end - patches.start)[patches.of_face] > 1
    shared = np.flatnonzero(many & ~mixed[patches.of_face])
    if len(shared):
        m = scene.mesh
        Uf = np.empty((len(shared), 3))
        unoccluded_light(lights, m.centroids[shared], m.normals[shared], shared, Uf)
        g = patches.of_face[shared]
        share = np.where(u[g] > 0, d[g] / np.where(u[g] > 0, u[g], 1.0), 0.0)
        D[shared] = np.maximum(Uf * share, 0.0)
    one = np.flatnonzero(~many & mixed[patches.of_face] & (scene.areas > 0))
    g1 = patches.of_face[one]
    own = np.flatnonzero(many & mixed[patches.of_face])
    faces = one_face_patches(patches, own, scene.areas, scene.mesh.normals)
    fc = ray_counts(scene.areas, int(samples))[own]
    df, _, _, cast, n2, e2 = _sample(
        rays, scene, lights, coincident, faces, fc, (int(seed), SALT, 1), flux_tol, max_samples
    )
    D[own] = np.maximum(df, 0.0)
    # the faces in penumbra, their last estimates' sample counts and standard errors
    pen = np.concatenate([one, own])
    cnt = np.concatenate([n1[g1], n2])
    mean = np.concatenate([d[g1], df])
    sigma = np.concatenate([e1[g1], e2]) * np.sqrt(cnt)[:, None]
    weight = scene.areas[pen] * (scene.reflectance[pen] * sigma).mean(axis=1)
    budget = cnt.sum() + LIGHT_EXTRA * (counts.sum() + fc.sum())
    more = waterfill(weight, cnt, budget, int(samples)) - cnt
    sel = np.flatnonzero(more > 0)
    if len(sel):
        faces = one_face_patches(patches, pen[sel], scene.areas, scene.mesh.normals)
        dm, _, _, cast_m, _, _ = _sample(
            rays, scene, lights, coincident, faces, more[sel], (int(seed), SALT, 2), np.inf,
            int(more.max()),
        )  # fmt: skip
        c, m = cnt[sel, None], more[sel, None]
        D[pen[sel]] = np.maximum((c * mean[sel] + m * dm) / (c + m), 0.0)
        cast += cast_m
    return D, shadow + cast


def _sample(
    rays: RayScene,
    scene: Scene,
    lights: Emitters,
    coincident: Coincident,
    patches: Patches,
    counts: np.ndarray,
    stream: tuple[int, ...],
    flux_tol: float,
    max_samples: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Light samples per patch, re-estimated with more samples where noisy.

    A patch whose flux standard error ``A_g σ_g`` (channel mean) exceeds ``flux_tol`` is
    estimated afresh, independently, with :data:`RESAMPLE` times the samples, up to
    ``max_samples``. On a room of a few large faces 4 samples per face left the direct flux
    ±4% off in all; on a statue's small faces they are plenty.

    Returns
    -------
    mean_d, mean_u : (G, 3) float64
        Mean ``D̂_s`` and unoccluded ``U_s`` of each patch's last samples.
    mixed : (G,) bool
        Some of those samples blocked and some not.
    shadow_rays : int
    samples : (G,) int64
        Their count.
    stderr : (G, 3) float64
        Their mean's standard error (:func:`~harness.radiosity.reference_direct.pair_stderr`).
    """
    G = len(patches.area)
    mean_d = np.zeros((G, 3))
    mean_u = np.zeros((G, 3))
    mixed = np.zeros(G, bool)
    last_err = np.zeros((G, 3))
    last_n = np.zeros(G, np.int64)
    tri = scene.mesh.triangles
    todo = counts > 0
    shadow = 0
    step = 0
    while todo.any():
        rng = np.random.default_rng([*stream, step])
        err = np.zeros((G, 3))
        for g, n in count_groups(np.where(todo, counts, 0), RAYS_PER_BLOCK):
            b = len(g)
            xp, own = patch_points(tri, patches, g, paired_strata(rng, b, n))
            st = paired_strata(rng, b, n).reshape(-1, 2)
            U = np.empty((b * n, 3))
            d, cast = point_direct(rays, scene, lights, xp, own, st, coincident, U)
            shadow += cast
            blocked = (d != U).any(axis=1).reshape(b, n)
            free = ((d == U).all(axis=1) & (U.max(axis=1) > 0)).reshape(b, n)
            mixed[g] = blocked.any(axis=1) & free.any(axis=1)
            d = d.reshape(b, n, 3)
            mean_d[g] = d.mean(axis=1)
            mean_u[g] = U.reshape(b, n, 3).mean(axis=1)
            e = np.empty((b, 3))
            pair_stderr(d, e)
            err[g] = last_err[g] = e
            last_n[g] = n
        noisy = todo & (patches.area * err.mean(axis=1) > flux_tol)
        todo = noisy & (counts * RESAMPLE <= max_samples)
        counts = np.where(todo, counts * RESAMPLE, counts)
        step += 1
    return mean_d, mean_u, mixed, shadow, last_n, last_err


def node_flux(nodes: SceneNodes, areas: np.ndarray, D: np.ndarray) -> np.ndarray:
    """(N, 3) direct flux ``Σ_f A_f D_f`` over each face cluster's faces (0 at volume nodes)."""
    flux = (areas[:, None] * D)[nodes.gorder]
    cum = np.concatenate([np.zeros((1, 3)), np.cumsum(flux, axis=0)])
    out = cum[nodes.gend] - cum[nodes.gstart]
    out[nodes.is_volume] = 0.0
    return out
