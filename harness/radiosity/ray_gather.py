"""Final ray gather: one bounce of cosine rays per face, reading the converged solution.

The hierarchical solution shares a link's flux among a receiver node's faces by the
node's irradiance vector, so a face inside a cluster receives its cluster's light as if
nothing of the cluster shadowed it (a statue's crevices). The ray gather re-evaluates,
once, the reflected irradiance of every face from what it sees:

* ``N_i`` stratified cosine-weighted rays per face and their first hits, exactly the
  reference's ray sets (:func:`harness.radiosity.reference_rays.gather_hits`, area boost
  included, its own seed stream);
* ``H_i = D_i + (1/N_i) Σ_k R[hit_ik]`` with the solver's converged per-face radiosity
  ``R = B − E`` at the hit faces (``R = B`` without the direct light at the faces), and
  ``B_i = E_i + ρ_i H_i``.

It is ``passes`` Jacobi passes (default one) of :func:`harness.radiosity.reference.jacobi`
on fixed hits, started from the solver's solution instead of ``E``; the reference iterates
them to convergence. So a face's own shadowing comes from its own rays, while the light it
gathers is the hierarchy's (after ``p`` passes the solution's errors at the hits enter
times ``ρ^p``, averaged over the hits; further passes cost no rays but converge to the
reference at ``N`` rays, the solver's direct light aside). Its cost is ``Σ N_i`` rays,
linear in the faces, on top of the solve.
"""

from __future__ import annotations

import numpy as np

from harness.radiosity.reference import gather_mean
from harness.radiosity.reference_rays import coincident_of, gather_hits, ray_counts
from harness.radiosity.scene import Scene
from harness.rays import RayScene

SALT = 0xF1A7
"""Mixed into the solve's seed for the gather rays (independent of the reference's)."""


def ray_gather(
    rays: RayScene,
    scene: Scene,
    B: np.ndarray,
    H: np.ndarray,
    direct: np.ndarray | None,
    rays_per_face: int,
    seed: int,
    passes: int = 1,
) -> tuple[np.ndarray, np.ndarray, int]:
    """One gather pass of cosine rays per face from a converged solution (module docstring).

    Parameters
    ----------
    rays : RayScene
        Of ``scene.mesh`` (normalised units).
    scene : Scene
    B, H : (F, 3) float64
        Converged per-face radiosity and total irradiance.
    direct : (F, 3) float64 or None
        Direct irradiance per face (the solver's ``direct_samples > 0``); the rays then
        gather ``B − E`` only. None: they gather all of ``B``.
    rays_per_face : int
        Gather rays ``N`` >= 1 of a face of at most the mean area.
    seed : int
    passes : int
        Jacobi passes >= 1 on the fixed hits.

    Returns
    -------
    B, H : (F, 3) float64
        Radiosity and total irradiance after the pass (``B = E + ρ H``); faces of zero
        area cast no rays and keep theirs.
    rays_cast : int
    """
    counts = ray_counts(scene.areas, int(rays_per_face))
    rng = np.random.default_rng([int(seed), SALT])
    hits, offsets, cast = gather_hits(rays, scene.mesh, counts, rng, coincident_of(scene))
    E = scene.emission
    live = (counts > 0)[:, None]
    G = np.zeros_like(B)
    for _ in range(max(1, int(passes))):
        R = B - E if direct is not None else B
        gather_mean(hits, offsets, np.ascontiguousarray(R, dtype=np.float64), G)
        Hn = G + (direct if direct is not None else 0.0)
        B = np.where(live, E + scene.reflectance * Hn, B)
        H = np.where(live, Hn, H)
    return B, H, int(cast)
