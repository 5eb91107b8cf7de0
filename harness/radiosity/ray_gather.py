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

It is *one* Jacobi pass of :func:`harness.radiosity.reference.jacobi` started from the
solver's solution instead of ``E``; the reference iterates that pass to convergence on its
own hits. So a face's own shadowing comes from its own rays, while the light it gathers
is the hierarchy's (errors of the solution at the hits enter once, times ``ρ``, averaged
over the hits). Its cost is ``Σ N_i`` rays, linear in the faces, on top of the solve.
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
    R = B - E if direct is not None else B
    G = np.zeros_like(B)
    gather_mean(hits, offsets, np.ascontiguousarray(R, dtype=np.float64), G)
    Hn = G + (direct if direct is not None else 0.0)
    live = (counts > 0)[:, None]
    return (
        np.where(live, E + scene.reflectance * Hn, B),
        np.where(live, Hn, H),
        int(cast),
    )
