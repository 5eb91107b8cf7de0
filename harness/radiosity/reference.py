"""Reference radiosity on the input faces: explicit direct light plus gathering of reflected light.

The discrete radiosity equation ``B_i = E_i + ρ_i Σ_j F_ij B_j`` is split as
``B_i = E_i + ρ_i (D_i + Σ_j F_ij (B_j − E_j))`` with the *direct* irradiance
``D_i = Σ_j F_ij E_j`` from the emitters and the reflected rest, and each part gets
its own low-noise estimator. Everything is traced in the scene's normalised mesh
(radiosity is scale-invariant) with :class:`harness.rays.RayScene`.

Stages
------
* gather rays (:mod:`harness.radiosity.reference_rays`): ``N_i`` stratified
  cosine-weighted rays per face and their first hits, fixed once
  (:attr:`ReferenceResult.hits`);
* direct light (:mod:`harness.radiosity.reference_direct`, ``light_samples = M > 0``):
  ``D_i`` from the exact point-to-triangle form factors of the emitters minus a
  shadow-ray control variate, clipped at 0. With ``light_samples = 0`` there is no
  direct term: the gather rays gather the whole ``B`` of what they hit (plain
  Monte-Carlo gathering, far noisier with small lights);
* the solve (here): with the fraction of face ``i``'s rays reaching face ``j`` as the
  estimate of ``F_ij``, ``B_i = E_i + ρ_i (D_i + (1/N_i) Σ_k R[hit_ik])`` with
  ``R = B − E`` (``R = B`` when ``light_samples = 0``), solved per RGB channel by Jacobi
  iteration on the fixed hit sets until the largest change is at most ``tol ×`` the
  largest radiosity. Zero-area faces cast no rays and get ``B = E``.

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
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numba
import numpy as np

from harness.radiosity.reference_direct import direct_light
from harness.radiosity.reference_rays import (
    AREA_BOOST,
    BACK,
    ESCAPED,
    coincident_of,
    gather_hits,
    ray_counts,
)
from harness.radiosity.scene import Scene
from harness.rays import RayScene

log = logging.getLogger(__name__)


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


@numba.njit(cache=True)
def gather_mean(hits, offsets, R, out):
    """``out[i]``: mean of ``R[hits[k]]`` over face ``i``'s rays (0 for negative hits or no rays).

    Parameters
    ----------
    hits : (R,) int32
    offsets : (F + 1,) int64
    R : (F, 3) float64
    out : (F, 3) float64
        Written in place.
    """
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
    """Collapsed-strata standard error of the gather mean of R[hits[k]] (as
    :func:`~harness.radiosity.reference_direct.pair_stderr`)."""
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
        gather_mean(hits, offsets, B - base, G)
        new = E + reflectance * (D + G)
        it += 1
        scale = float(np.abs(new).max())
        change = float(np.abs(new - B).max()) / scale if scale > 0 else 0.0
        B = new
        if change <= tol:
            break
    gather_mean(hits, offsets, B - base, G)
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
        hits, offsets, n_rays = gather_hits(rays, scene.mesh, counts, gather_rng, coincident)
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
        flat, _, total = gather_hits(rays, scene.mesh, counts, rng, coincident_of(scene))
    hits = np.full((scene.n_faces, n), BACK, np.int32)
    hits[counts > 0] = flat.reshape(-1, n)
    return hits, total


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
