"""Final ray gather: cosine rays per gather patch, started from the converged solution.

The hierarchical solution shares a link's flux among a receiver node's faces by the
node's irradiance vector, so a face inside a cluster receives its cluster's light as if
nothing of the cluster shadowed it (a statue's crevices). The ray gather re-evaluates
the reflected irradiance of every face from what its gather patch sees
(:mod:`harness.radiosity.patches`: small, nearly flat face clusters, single faces where
none qualifies):

* ``N_g`` stratified cosine-weighted rays per patch about its mean normal (its own seed
  stream) and their first hits, found once: ``N`` pilot rays per patch, then
  :data:`GATHER_EXTRA` times as many again where ``A_g ρ_g σ_g`` is large (``σ_g`` the
  pilot's per-ray deviation, :func:`ray_std`, of the hierarchy's ``R`` at the hits;
  :func:`~harness.radiosity.reference_rays.waterfill`, the allocation that minimises
  the area-weighted standard error);
* ``H_f = D_f + h_f(R)``, ``h_f`` the patch's rays reweighted to face ``f``'s normal
  (:func:`~harness.radiosity.patches.patch_irradiance`; one-face patches: the mean of
  ``R`` at the hits, the reference's update) with the current per-face radiosity
  ``R = B − E`` at the hit faces (``R = B`` without the direct light at the faces), and
  ``B_f = E_f + ρ_f H_f``.

These are Jacobi passes on fixed hits, started from the solver's solution instead of
``E``. After ``p`` passes the solution's errors at the hits enter times ``ρ^p``, averaged
over the hits (one pass: Buddha bias −3.3%); by default the passes run until converged:
in a closed furnace, where every ray ends on a front face and ``B = E/(1 − ρ)`` is a
fixed point of the self-normalised estimate, exact at every face; the hierarchy gives the
start, so fewer passes. Its noise is that of the rays (and of the direct light),
``∝ 1/√N``; its cost is ``Σ N_g`` rays, following the patches rather than the faces.
"""

from __future__ import annotations

import numba
import numpy as np

from harness.radiosity.patches import (
    Patches,
    patch_hits,
    patch_irradiance,
    patch_weights,
)
from harness.radiosity.reference_rays import Coincident, coincident_of, waterfill
from harness.radiosity.scene import Scene
from harness.rays import RayScene

SALT = 0xF1A7
"""Mixed into the solve's seed for the gather rays (independent of the reference's)."""


MIN_RAYS = 1 << 16
"""Fewest gather rays in all: a scene of few faces gets more rays per face (they cost little
there, and its energy balance is the mean of few faces' estimates)."""
GATHER_EXTRA = 3.0
"""Rays beyond the pilot's ``N`` per patch, as a share of the pilot's: three quarters of the
rays then follow ``A ρ σ``. The pilot is only every patch's floor and the sample of its
``σ`` (16 rays estimate it to ~18%; the allocation depends on ``σ^(2/3)``): a larger share
of pilot rays would hold the small patches at their floor above the optimum (measurements:
CHANGELOG.md)."""
GATHER_BOOST = 2048
"""Most rays of a patch in pilot units ``N`` (32k at the default): it only bounds the memory
(28 bytes per ray) where one patch's ``A ρ σ`` dwarfs the others'."""
MAX_PASSES = 1000
"""Most Jacobi passes of a convergence-controlled gather (``passes=0``)."""


def ray_gather(  # noqa: PLR0913 (the solution, its patches and the gather settings)
    rays: RayScene,
    scene: Scene,
    patches: Patches,
    B: np.ndarray,
    H: np.ndarray,
    direct: np.ndarray | None,
    rays_per_patch: int,
    seed: int,
    passes: int = 1,
    tol: float = 1e-4,
    coincident: Coincident | None = None,
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Gather passes of cosine rays per patch from a converged solution (module docstring).

    Parameters
    ----------
    rays : RayScene
        Of ``scene.mesh`` (normalised units).
    scene : Scene
    patches : Patches
        Gather patches (:func:`harness.radiosity.patches.make_patches`; one per face: the
        per-face gather).
    B, H : (F, 3) float64
        Converged per-face radiosity and total irradiance.
    direct : (F, 3) float64 or None
        Direct irradiance per face (the solver's ``direct_samples > 0``); the rays then
        gather ``B − E`` only. None: they gather all of ``B``.
    rays_per_patch : int
        Pilot gather rays ``N`` >= 1 of every patch (at least ``MIN_RAYS / G``:
        :data:`MIN_RAYS`); more where ``A ρ σ`` is large (module docstring).
    seed : int
    passes : int
        Jacobi passes >= 1 on the fixed hits; 0: until the largest change of a face's
        radiosity is at most ``tol`` times the largest radiosity (at most
        :data:`MAX_PASSES`).
    tol : float
    coincident : Coincident, optional
        The scene's coincident faces (:func:`~harness.radiosity.reference_rays.coincident_of`,
        computed if not given).

    Returns
    -------
    B, H : (F, 3) float64
        Radiosity and total irradiance after the passes (``B = E + ρ H``); faces of zero
        area, or in a patch without rays, keep theirs.
    rays_cast : int
    passes_made : int
    """
    G = len(patches.node)
    n = max(int(rays_per_patch), -(-MIN_RAYS // max(1, G)))
    coincident = coincident_of(scene) if coincident is None else coincident
    E = scene.emission
    pilot = np.where(patches.area > 0, n, 0).astype(np.int64)
    rng = np.random.default_rng([int(seed), SALT])
    hits, offsets, u, cast = patch_hits(rays, scene.mesh, patches, pilot, rng, coincident)
    R0 = (B - E if direct is not None else B).mean(axis=1)
    rho = scene.reflectance.mean(axis=1)[patches.order[patches.start]]
    weight = patches.area * rho * ray_std(hits, pilot, u, R0)
    budget = (1.0 + GATHER_EXTRA) * pilot.sum()
    extra = np.where(pilot > 0, waterfill(weight, pilot, budget, n, GATHER_BOOST), 0) - pilot
    if extra.any():
        rng = np.random.default_rng([int(seed), SALT, 1])
        h2, _, u2, cast2 = patch_hits(rays, scene.mesh, patches, extra, rng, coincident)
        hits, offsets, u = _merge(hits, u, pilot, h2, u2, extra)
        cast += cast2
    counts = pilot + extra
    normals = scene.mesh.normals
    live = ((counts[patches.of_face] > 0) & (scene.areas > 0))[:, None]
    G_ = np.zeros_like(B)
    w = np.zeros(len(B))
    patch_weights(offsets, u, patches.start, patches.end, patches.order, normals, w)
    limit = int(passes) if int(passes) > 0 else MAX_PASSES
    made = 0
    while made < limit:
        R = B - E if direct is not None else B
        patch_irradiance(
            hits, offsets, u, w, np.ascontiguousarray(R, dtype=np.float64), patches.start,
            patches.end, patches.order, normals, G_,
        )  # fmt: skip
        Hn = G_ + (direct if direct is not None else 0.0)
        Bn = np.where(live, E + scene.reflectance * Hn, B)
        H = np.where(live, Hn, H)
        made += 1
        scale = float(np.abs(Bn).max())
        change = float(np.abs(Bn - B).max()) / scale if scale > 0 else 0.0
        B = Bn
        if int(passes) <= 0 and change <= tol:
            break
    return B, H, int(cast), made


def ray_std(hits: np.ndarray, counts: np.ndarray, u: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(G,) standard deviation ``σ_g`` of ``R`` at a patch's rays' hits (0 where they miss).

    ``hits``, ``u`` as :func:`~harness.radiosity.patches.patch_hits` returns them for
    ``counts`` rays per patch; rays dropped below their origin face (``u_r = 0``) are left
    out. ``R`` (F,): the radiosity the rays gather, channel mean. The one-face estimate's
    ``h = mean R``, so ``σ_g / √N_g`` is its standard error.
    """
    G = len(counts)
    pid = np.repeat(np.arange(G), counts)
    kept = (u != 0.0).any(axis=1)
    L = np.where(hits >= 0, R[np.maximum(hits, 0)], 0.0)
    m = np.bincount(pid, kept, G)
    s1 = np.bincount(pid, np.where(kept, L, 0.0), G)
    s2 = np.bincount(pid, np.where(kept, L * L, 0.0), G)
    mean = s1 / np.maximum(m, 1)
    var = np.maximum(s2 / np.maximum(m, 1) - mean * mean, 0.0) * m / np.maximum(m - 1, 1)
    return np.sqrt(var)


def _merge(h1, u1, c1, h2, u2, c2):
    """Two ray sets per patch (``c1``, ``c2`` rays each) as one: patch ``g``'s first set,
    then its second, at ``offsets[g]:offsets[g + 1]``."""
    offsets = np.concatenate([[0], np.cumsum(c1 + c2)]).astype(np.int64)
    o1 = np.concatenate([[0], np.cumsum(c1)]).astype(np.int64)
    o2 = np.concatenate([[0], np.cumsum(c2)]).astype(np.int64)
    hits = np.empty(offsets[-1], h1.dtype)
    u = np.empty((offsets[-1], 3))
    _interleave(h1, u1, o1, h2, u2, o2, offsets, hits, u)
    return hits, offsets, u


@numba.njit(cache=True)
def _interleave(h1, u1, o1, h2, u2, o2, offsets, hits, u):
    """:func:`_merge`'s copy: per patch, its rows of the first set, then of the second."""
    for g in range(len(offsets) - 1):
        p = offsets[g]
        for k in range(o1[g], o1[g + 1]):
            hits[p] = h1[k]
            u[p, 0], u[p, 1], u[p, 2] = u1[k, 0], u1[k, 1], u1[k, 2]
            p += 1
        for k in range(o2[g], o2[g + 1]):
            hits[p] = h2[k]
            u[p, 0], u[p, 1], u[p, 2] = u2[k, 0], u2[k, 1], u2[k, 2]
            p += 1
