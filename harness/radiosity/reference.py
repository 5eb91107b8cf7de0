"""Reference radiosity on the input faces by Monte-Carlo gathering with fixed rays.

For every face ``i`` of positive area, ``N`` rays leave stratified, area-uniform
points on the face in cosine-weighted directions about its front normal. Each ray's
first hit is recorded once (:attr:`ReferenceResult.hits`, ``(F, N)`` int32):

* ``j >= 0`` — the ray reaches the *front* of face ``j`` (``d · n_j < 0``);
* :data:`ESCAPED` (-1) — the ray leaves the scene;
* :data:`BACK` (-2) — the ray reaches the back of a face: faces are one-sided, so the
  light is absorbed there and the ray gathers nothing.

With cosine-weighted directions the fraction of rays from ``i`` reaching ``j`` is an
unbiased estimate of the form factor ``F_ij``, so the discrete radiosity equation
``B_i = E_i + ρ_i Σ_j F_ij B_j`` becomes ``B_i = E_i + ρ_i (1/N) Σ_k B[hit_ik]``,
solved per RGB channel by Jacobi iteration on the fixed hit sets until the largest
change is at most ``tol ×`` the largest radiosity. Zero-area faces cast no rays and
get ``B = E``.

Noise: the standard error of the mean of the gathered radiosities
``B[hit_ik]`` over the face's ``N`` rays (sample std with ddof = 1, over √N), times
``ρ_i``. It is the one-bounce noise of the final gather given the converged ``B``
(noise carried in from other faces' estimates is not included; stratification makes
the plain standard error conservative for the gather itself).

Rays are traced in the scene's normalised mesh (radiosity is scale-invariant) with
:class:`harness.rays.RayScene`. Each starts :func:`launch_offset` (4 float32 ulps
at the largest coordinate, ~2.4e-7) off its face *along the face normal*, and a hit
on the ray's own face is re-cast from just past it. Not :func:`harness.rays.launch_distance`
(1.8e-4 along the ray): in a 4 m room that is ~1.7 mm, and a teacup resting 1 mm above
the floor then sends its downward rays out under the floor.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numba
import numpy as np

from harness.mesh import Mesh
from harness.radiosity.scene import Scene
from harness.rays import RayScene, step_distance

log = logging.getLogger(__name__)

ESCAPED = -1
BACK = -2
RAYS_PER_BLOCK = 1 << 20
"""Rays traced per batch (whole faces per batch; results do not depend on it)."""
LAUNCH_ULPS = 4.0
"""Launch offset along the normal, in float32 ulps at the mesh's largest coordinate."""
MAX_RECASTS = 4
"""Re-casts of a ray that hit its own face (float32 rounding) before it counts as escaped."""


@dataclass(frozen=True, eq=False)
class ReferenceResult:
    """Converged reference radiosity and the fixed rays behind it.

    Attributes
    ----------
    B : (F, 3) float64
        Radiosity per face (combined scene order), RGB, W/m².
    noise : (F, 3) float64
        Standard error of ``B`` from the final gather (module docstring).
    gathered : (F, 3) float64
        Irradiance estimate ``H_i = (1/N) Σ_k B[hit_ik]`` (so ``B = E + ρ H``).
    hits : (F, N) int32
        First-hit face of each ray, or :data:`ESCAPED` / :data:`BACK`.
    iterations : int
        Jacobi iterations run.
    converged : bool
        Whether the change fell below ``tol`` within ``max_iter``.
    change : float
        Last iteration's largest change relative to the largest radiosity.
    rays : int
        Rays traced, re-casts included.
    seconds : float
        Wall time of the whole solve.
    """

    B: np.ndarray
    noise: np.ndarray
    gathered: np.ndarray
    hits: np.ndarray
    iterations: int
    converged: bool
    change: float
    rays: int
    seconds: float


def launch_offset(mesh: Mesh) -> float:
    """Normal offset of ray origins: ``LAUNCH_ULPS · eps32 · max|p|`` (normalised units)."""
    return LAUNCH_ULPS * float(np.finfo(np.float32).eps) * float(np.abs(mesh.vertices).max())


def _stratified_unit_square(rng: np.random.Generator, n_faces: int, n: int) -> np.ndarray:
    """(n_faces, n, 2) points in [0, 1)²: n jittered cells of an nx × ny grid per face.

    ``nx = ⌊√n⌋``, ``ny = ⌈n / nx⌉``; each face uses n of the nx·ny cells, chosen at
    random, so every sample is still uniform on the square.
    """
    nx = max(1, int(np.sqrt(n)))
    ny = -(-n // nx)
    cells = rng.permuted(np.tile(np.arange(nx * ny), (n_faces, 1)), axis=1)[:, :n]
    jitter = rng.random((n_faces, n, 2))
    return np.stack([(cells // ny + jitter[..., 0]) / nx, (cells % ny + jitter[..., 1]) / ny], -1)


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
        Unit vectors with ``d · n > 0``, density ``cos θ / π``.
    """
    st = _stratified_unit_square(rng, len(triangles), n)
    r = np.sqrt(st[..., 0])
    a, b, c = 1.0 - r, r * (1.0 - st[..., 1]), r * st[..., 1]
    t = triangles
    points = (
        a[..., None] * t[:, None, 0] + b[..., None] * t[:, None, 1] + c[..., None] * t[:, None, 2]
    )
    uv = _stratified_unit_square(rng, len(triangles), n)
    rad, phi = np.sqrt(uv[..., 0]), 2.0 * np.pi * uv[..., 1]
    up = np.sqrt(np.maximum(0.0, 1.0 - uv[..., 0]))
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
) -> tuple[np.ndarray, int]:
    """First face each ray reaches, with front/back classification.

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

    Returns
    -------
    hit : (n,) int32
        Front-hit face, :data:`ESCAPED` or :data:`BACK`.
    cast : int
        Rays traced, re-casts included.
    """
    n = len(points)
    t_base = np.zeros(n)
    hit = np.full(n, ESCAPED, np.int64)
    todo = np.arange(n)
    cast = 0
    for _ in range(1 + MAX_RECASTS):
        face, t = rays.intersect(points[todo] + t_base[todo, None] * dirs[todo], dirs[todo])
        cast += len(todo)
        hit[todo] = face
        again = face == own[todo]
        t_base[todo[again]] += t[again] + step
        hit[todo[again]] = ESCAPED
        todo = todo[again]
        if not len(todo):
            break
    front = hit >= 0
    cosines = np.einsum("ij,ij->i", dirs[front], normals[hit[front]])
    hit[np.flatnonzero(front)[cosines >= 0]] = BACK
    return hit.astype(np.int32), cast


def trace_scene(
    scene: Scene, rays_per_face: int = 256, seed: int | np.random.Generator = 0, threads: int = 2
) -> tuple[np.ndarray, int]:
    """The fixed hit sets of every face (module docstring).

    Returns
    -------
    hits : (F, N) int32
    rays : int
        Rays traced, re-casts included.
    """
    rng = np.random.default_rng(seed)
    mesh = scene.mesh
    n = int(rays_per_face)
    if n < 2:
        raise ValueError("rays_per_face must be >= 2 (the noise estimate needs two rays)")
    tri, normals = mesh.triangles, mesh.normals
    live = np.flatnonzero(scene.areas > 0)
    hits = np.full((mesh.n_faces, n), BACK, np.int32)
    launch, step = launch_offset(mesh), step_distance(mesh)
    block = max(1, RAYS_PER_BLOCK // n)
    total = 0
    with RayScene(mesh, threads=threads) as rays:
        for start in range(0, len(live), block):
            faces = live[start : start + block]
            points, dirs = sample_rays(tri[faces], normals[faces], n, rng)
            points += launch * normals[faces, None]
            own = np.repeat(faces, n)
            h, cast = trace_first_hits(
                rays, normals, points.reshape(-1, 3), dirs.reshape(-1, 3), own, step
            )
            hits[faces] = h.reshape(-1, n)
            total += cast
    return hits, total


@numba.njit(cache=True)
def _gather(hits, B, out):
    """out[i] = (1/N) Σ_k B[hits[i, k]] (0 for negative hits); B, out (F, 3)."""
    F, N = hits.shape
    for i in range(F):
        s0 = s1 = s2 = 0.0
        for k in range(N):
            j = hits[i, k]
            if j >= 0:
                s0 += B[j, 0]
                s1 += B[j, 1]
                s2 += B[j, 2]
        out[i, 0] = s0 / N
        out[i, 1] = s1 / N
        out[i, 2] = s2 / N


@numba.njit(cache=True)
def _gather_stderr(hits, B, out):
    """Standard error of the mean of B[hits[i, k]] over k (ddof = 1); out (F, 3)."""
    F, N = hits.shape
    for i in range(F):
        for c in range(3):
            s = 0.0
            ss = 0.0
            for k in range(N):
                j = hits[i, k]
                x = B[j, c] if j >= 0 else 0.0
                s += x
                ss += x * x
            mean = s / N
            var = max(0.0, (ss - N * mean * mean) / (N - 1))
            out[i, c] = np.sqrt(var / N)


def jacobi(
    hits: np.ndarray,
    emission: np.ndarray,
    reflectance: np.ndarray,
    tol: float = 1e-6,
    max_iter: int = 1000,
) -> tuple[np.ndarray, np.ndarray, int, bool, float]:
    """Solve ``B = E + ρ · gather(B)`` on fixed hit sets by Jacobi iteration.

    Parameters
    ----------
    hits : (F, N) int32
    emission, reflectance : (F, 3) float64
    tol : float
        Stop when ``max |B_new − B| <= tol · max B_new``.
    max_iter : int

    Returns
    -------
    B, gathered : (F, 3) float64
    iterations : int
    converged : bool
    change : float
        Last relative change.
    """
    B = emission.astype(np.float64).copy()
    H = np.zeros_like(B)
    change, it = np.inf, 0
    while it < max_iter:
        _gather(hits, B, H)
        new = emission + reflectance * H
        it += 1
        scale = float(np.abs(new).max())
        change = float(np.abs(new - B).max()) / scale if scale > 0 else 0.0
        B = new
        if change <= tol:
            break
    _gather(hits, B, H)
    return B, H, it, change <= tol, change


def reference_solve(
    scene: Scene,
    rays_per_face: int = 256,
    seed: int | np.random.Generator = 0,
    tol: float = 1e-6,
    max_iter: int = 1000,
    threads: int = 2,
) -> ReferenceResult:
    """Reference radiosity of every input face (module docstring).

    Parameters
    ----------
    scene : Scene
    rays_per_face : int
        ``N`` >= 2.
    seed : int or Generator
        Fixes every sample; results do not depend on ``threads``.
    tol, max_iter : see :func:`jacobi`.
    threads : int
        Ray-tracing threads.
    """
    t0 = time.perf_counter()
    hits, rays = trace_scene(scene, rays_per_face, seed, threads)
    B, H, iterations, converged, change = jacobi(
        hits, scene.emission, scene.reflectance, tol, max_iter
    )
    if not converged:
        log.warning(
            "reference: no convergence after %d iterations (change %.3g)", iterations, change
        )
    stderr = np.zeros_like(B)
    _gather_stderr(hits, B, stderr)
    seconds = time.perf_counter() - t0
    log.info(
        "reference: %d faces, %d rays, %d iterations, %.1f s", len(B), rays, iterations, seconds
    )
    return ReferenceResult(
        B=B,
        noise=scene.reflectance * stderr,
        gathered=H,
        hits=hits,
        iterations=iterations,
        converged=converged,
        change=change,
        rays=rays,
        seconds=seconds,
    )


def hit_fractions(hits: np.ndarray, face_group: np.ndarray, n_groups: int) -> np.ndarray:
    """Fraction of each face's rays ending in each group, plus escaped and back-hit columns.

    Parameters
    ----------
    hits : (F, N) int
    face_group : (F,) int
        Group of each face (e.g. ``scene.face_object``), in ``0..n_groups-1``.
    n_groups : int

    Returns
    -------
    (F, n_groups + 2) float64
        Columns ``0..n_groups-1``: front hits on the group's faces (form factor
        estimates ``F_i,group``); column ``n_groups``: escaped; ``n_groups + 1``: back hits.
    """
    F, N = hits.shape
    col = np.where(
        hits >= 0,
        face_group[np.maximum(hits, 0)],
        np.where(hits == ESCAPED, n_groups, n_groups + 1),
    )
    rows = np.repeat(np.arange(F), N)
    out = np.zeros((F, n_groups + 2))
    np.add.at(out, (rows, col.ravel()), 1.0)
    return out / N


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
    frac = hit_fractions(result.hits, np.zeros(scene.n_faces, np.int64), 1)
    return {
        "emitted": (A * scene.emission).sum(axis=0),
        "absorbed": (A * (1.0 - scene.reflectance) * result.gathered).sum(axis=0),
        "escaped": (A * result.B * frac[:, 1:2]).sum(axis=0),
        "back": (A * result.B * frac[:, 2:3]).sum(axis=0),
    }
