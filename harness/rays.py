"""One ray backend (Embree 4, as bundled with embreex) behind a small interface, with the
ray hygiene the VPA needs.

The scene is built once from a :class:`~harness.mesh.Mesh`'s normalised float64
triangles, cast to float32 (embree's only input type). Geometry stays float64
everywhere else: origins and distances are converted at the call. Rays go to
embree directly from compiled code (:mod:`harness.embree`): batches of closest
hits through :meth:`RayScene.cast32`, whole walks through kernels that take the
scene's function addresses and handle.

Facts this module relies on: ``tnear`` is 0 here (a ray must not start on a
surface: launch offsets below); on a hit embree writes the hit distance into the
ray's ``tfar`` (a miss leaves it unchanged) and the primitive id, which is the face
id; concurrent queries on one committed scene are safe, and the compiled loops
release the GIL, so a thread pool over both cores scales.

The ray-offset policy (the one place it is set; every ray caster uses it). All offsets
are in normalised units, from the float64 geometry, and are applied before the origin is
cast to float32 at the call:

* the unit is :func:`ray_epsilon`, ``2⁻²³ · max|p|``: the float32 spacing at the
  model's largest coordinate, which bounds the error of casting any vertex or origin;
  as a multiple of the normalised model's extent it does not depend on the model's
  units;
* a ray that may not hit its own face starts :func:`normal_offset` (``NORMAL_ULPS``
  units) off the face *along the face normal*, on the side it travels
  (:func:`offset_origins`, pbrt's ``OffsetRayOrigin``): in float32 it starts strictly
  on that side of the face's plane, so it cannot re-hit the face however grazing, and
  any surface farther than the offset is found (the reference's gather rays);
* a ray that skips its own face by id starts :func:`launch_distance` (``LAUNCH_ULPS``
  units) *along the ray* (the VPA engine, whose shared ray is also the pruning
  interval): enough to leave the surface, small against the faces of a 1M-face model.
  Hits closer than the offset are lost, so a larger one biases VPA upwards at concave
  creases (``tests/test_vpa.py`` checks a groove 1/300 of the model's size);
* a walk past a hit it ignores re-casts :func:`step_distance` (``1e-7`` of the
  bounding-box diagonal, the fraction of the radiosity coincidence rule,
  :data:`harness.radiosity.coincident.COINCIDENT`: a step longer than 6e-7 skips
  surfaces that close on the Buddha) past it and ignores a repeated hit on
  the face just hit; a hit on a linked cluster's own face counts as hiding only
  :data:`HIDE_STEPS` steps off its end's plane (:mod:`harness.radiosity.links`);
* casts per ray are capped (:data:`MAX_CASTS`) so a ray sliding along a plane
  terminates, and capped rays are counted.

(trimesh issues #48, #331, #2504, PR #2520 collect the failures this avoids.)
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import numba
import numpy as np

from harness.embree import RtcScene, intersect1, rayhit_buffer
from harness.mesh import Mesh

log = logging.getLogger(__name__)
T = TypeVar("T")
R = TypeVar("R")

FLOAT32_EPS = 2.0**-23
"""float32 machine epsilon (the spacing of float32 numbers in [1, 2))."""
NORMAL_ULPS = 4
"""Offset along the face normal of rays that may not hit their own face, in :func:`ray_epsilon`
units."""
LAUNCH_ULPS = 45
"""Launch distance along the ray of rays that skip their own face by id, in
:func:`ray_epsilon` units (about 2.5e-6 on a normalised model)."""
STEP = 1e-7
"""Re-cast step past an ignored hit, as a fraction of the bounding-box diagonal."""
HIDE_STEPS = 64
"""A hit on a linked cluster's own face hides an end point only this many re-cast steps off
the point's plane: float32 hit distances are good to a few ulps, so the point's own face,
or a coplanar neighbour, is often found just short of it."""
MAX_CASTS = 256
"""Casts per ray (first cast and re-casts) before a walk is cut off and counted as capped."""
MIN_CHUNK = 16384
"""Smallest number of rays handed to one thread."""


def ray_epsilon(mesh: Mesh) -> float:
    """The unit of the ray offsets: ``2⁻²³ · max|p|`` over the mesh's (normalised) vertices."""
    return FLOAT32_EPS * float(np.abs(mesh.vertices).max())


def normal_offset(mesh: Mesh) -> float:
    """Offset of a ray origin along its face's normal: ``NORMAL_ULPS · ray_epsilon``."""
    return NORMAL_ULPS * ray_epsilon(mesh)


def launch_distance(mesh: Mesh) -> float:
    """Start of a ray that skips its own face by id, along the ray:
    ``LAUNCH_ULPS · ray_epsilon``."""
    return LAUNCH_ULPS * ray_epsilon(mesh)


def step_distance(mesh: Mesh) -> float:
    """Re-cast step: ``1e-7 ×`` the diagonal of the mesh's (normalised) bounding box."""
    v = mesh.vertices
    return STEP * float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))


def offset_origins(
    points: np.ndarray, normals: np.ndarray, dirs: np.ndarray, offset: float
) -> np.ndarray:
    """Ray origins ``offset`` off their faces along the normal, on the side each ray travels.

    Parameters
    ----------
    points : (n, 3) float64
        Points on the faces.
    normals : (n, 3) float64
        Unit normals of the faces.
    dirs : (n, 3) float
        Ray directions (only the side ``sign(n·d)`` is used; ``n·d = 0`` goes to the front).
    offset : float
        :func:`normal_offset`.

    Returns
    -------
    (n, 3) float64
        ``p ± offset · n``, to be cast to float32 at the call.
    """
    side = np.where(np.einsum("ij,ij->i", normals, dirs) < 0.0, -offset, offset)
    return points + side[:, None] * normals


class RayScene:
    """An embree scene over a mesh's faces; closest-hit queries, threaded, counted.

    Parameters
    ----------
    mesh : Mesh
        Its normalised triangles are the scene.
    threads : int
        Worker threads for :meth:`intersect` and :meth:`map` (the compiled ray loops
        release the GIL).
    order : (F,) int, optional
        A permutation of the faces: primitive ``i`` is face ``order[i]``, and hits report
        ``i`` (the VPA passes the hierarchy's DFS order, so hits come as DFS positions).
        Default: primitive ids are face ids.

    Attributes
    ----------
    rays_cast : int
        Rays traced so far (:meth:`cast32` counts its own; walk kernels report theirs
        through :meth:`count`).
    fn, fn_packet, occluded, handle : int
        ``rtcIntersect1``'s, ``rtcIntersect8``'s and ``rtcOccluded1``'s addresses and the
        scene pointer, for the calls of :mod:`harness.embree` inside compiled walks.
    """

    def __init__(self, mesh: Mesh, threads: int = 2, order: np.ndarray | None = None) -> None:
        self.n_faces = mesh.n_faces
        self.threads = max(1, int(threads))
        self._scene = RtcScene(mesh.triangles if order is None else mesh.triangles[order])
        self.handle = self._scene.handle
        self.fn = self._scene.intersect
        self.fn_packet = self._scene.intersect_packet
        self.occluded = self._scene.occluded
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self._lock = threading.Lock()
        self.rays_cast = 0

    def count(self, n: int) -> None:
        """Add ``n`` rays cast by a walk kernel to :attr:`rays_cast` (thread-safe)."""
        with self._lock:
            self.rays_cast += int(n)

    def close(self) -> None:
        """Stop the worker threads and release the embree scene."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        self._scene.close()

    def __enter__(self) -> RayScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def map(self, fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
        """Run ``fn`` over ``items`` on the worker threads (in order, serially with one thread).

        ``fn`` may call :meth:`cast32` with ``threaded=False``; results come back in order.
        """
        if self._pool is None or len(items) < 2:
            return [fn(x) for x in items]
        return list(self._pool.map(fn, items))

    def cast32(
        self, origins: np.ndarray, dirs: np.ndarray, tfar: np.ndarray, threaded: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """Closest hits of float32 rays; ``tfar`` is overwritten with the hit distances.

        Parameters
        ----------
        origins, dirs : (n, 3) float32, C-contiguous
        tfar : (n,) float32, C-contiguous
            Largest accepted distance per ray; on return the hit distance (unchanged on a miss).
        threaded : bool
            Split the batch over the worker threads (False inside :meth:`map` workers).

        Returns
        -------
        face : (n,) int32
            Hit face id or -1.
        tfar : (n,) float32
            The same array as passed.
        """
        n = len(origins)
        face = np.empty(n, np.int32)
        self.count(n)
        if n == 0:
            return face, tfar

        def run(s: slice) -> None:
            _cast(self.fn, self.handle, origins[s], dirs[s], tfar[s], face[s])

        parts = min(2 * self.threads, max(1, n // MIN_CHUNK))
        if self._pool is None or parts == 1 or not threaded:
            run(slice(0, n))
        else:
            cuts = np.linspace(0, n, parts + 1).astype(np.int64)
            list(self._pool.map(run, [slice(a, b) for a, b in itertools.pairwise(cuts)]))
        return face, tfar

    def intersect(
        self, origins: np.ndarray, dirs: np.ndarray, tfar: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Closest hit of each ray.

        Parameters
        ----------
        origins, dirs : (n, 3) float
            Cast to float32 at the call; ``dirs`` need not be unit length (distances are
            then in units of ``|dir|``).
        tfar : (n,) float or float, optional
            Largest accepted distance (default: unbounded).

        Returns
        -------
        face : (n,) int64
            Hit face id, -1 for a miss.
        t : (n,) float64
            Hit distance, ``inf`` for a miss.
        """
        o = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
        d = np.ascontiguousarray(dirs, dtype=np.float32).reshape(-1, 3)
        if tfar is None:
            tf = np.full(len(o), np.finfo(np.float32).max, np.float32)
        else:
            tf = np.ascontiguousarray(np.broadcast_to(tfar, (len(o),)), dtype=np.float32).copy()
        face, t = self.cast32(o, d, tf)
        face = face.astype(np.int64)
        t = t.astype(np.float64)
        t[face < 0] = np.inf
        return face, t


@numba.njit(cache=True, nogil=True)
def _cast(fn, scene, origins, dirs, tfar, face):
    """Closest hit of each float32 ray: ``face[i]`` (-1 on a miss), ``tfar[i]`` in place."""
    f, u, addr = rayhit_buffer()
    for i in range(len(face)):
        o, d = origins[i], dirs[i]
        face[i], tfar[i] = intersect1(
            fn, scene, f, u, addr, o[0], o[1], o[2], d[0], d[1], d[2], tfar[i]
        )


@numba.njit(cache=True)
def ray_origins(points, dirs, t_base, out):
    """Float32 origins ``points + t_base · dirs`` (computed in float64).

    Parameters
    ----------
    points, dirs : (n, 3) float64
    t_base : (n,) float64
    out : (n, 3) float32
    """
    for i in range(len(t_base)):
        for k in range(3):
            out[i, k] = points[i, k] + t_base[i] * dirs[i, k]


@numba.njit(cache=True)
def _advance_all(  # noqa: PLR0913 (kernel on flat arrays)
    active, face, t, own, last, t_base, hits, dist, n_hits, casts, capped, step, max_casts
):
    """One round of the all-hits walk; returns the rays still walking."""
    keep = np.empty(len(active), np.int64)
    n_keep = 0
    max_hits = hits.shape[1]
    for a in range(len(active)):
        i = active[a]
        casts[i] += 1
        g = face[a]
        if g < 0:
            continue
        th = t_base[i] + t[a]
        if g != own[i] and g != last[i]:
            hits[i, n_hits[i]] = g
            dist[i, n_hits[i]] = th
            n_hits[i] += 1
            last[i] = g
        t_base[i] = th + step
        if n_hits[i] >= max_hits:
            continue
        if casts[i] >= max_casts:
            capped[i] = True
            continue
        keep[n_keep] = i
        n_keep += 1
    return keep[:n_keep]


def multi_hit(
    scene: RayScene,
    points: np.ndarray,
    dirs: np.ndarray,
    own_face: np.ndarray,
    launch: float,
    step: float,
    max_hits: int = 32,
    max_casts: int = MAX_CASTS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every face each ray crosses, in order, with the module's hygiene.

    Parameters
    ----------
    scene : RayScene
    points : (n, 3) float
        Ray start points (e.g. on the surface); the first cast starts ``launch`` past them.
    dirs : (n, 3) float
        Unit directions.
    own_face : (n,) int
        Face each ray starts on (its hits are skipped), or -1.
    launch, step : float
        Launch offset and re-cast step (see :func:`launch_distance`, :func:`step_distance`).
    max_hits : int
        Width of the fixed-shape result.
    max_casts : int
        Casts per ray before its walk is cut off.

    Returns
    -------
    hits : (n, max_hits) int64
        Distinct consecutive faces hit, -1 padded.
    dist : (n, max_hits) float64
        Their distances from ``points``, ``inf`` padded.
    n_hits : (n,) int64
    capped : (n,) bool
        Walks cut off by ``max_casts`` (not by ``max_hits`` or by leaving the mesh).
    """
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    d = np.ascontiguousarray(np.broadcast_to(dirs, p.shape), dtype=np.float64)
    own = np.ascontiguousarray(np.broadcast_to(own_face, (len(p),)), dtype=np.int64)
    n = len(p)
    hits = np.full((n, max_hits), -1, np.int64)
    dist = np.full((n, max_hits), np.inf)
    n_hits = np.zeros(n, np.int64)
    casts = np.zeros(n, np.int64)
    last = np.full(n, -1, np.int64)
    t_base = np.full(n, float(launch))
    capped = np.zeros(n, np.bool_)
    active = np.arange(n)
    while len(active):
        o = np.empty((len(active), 3), np.float32)
        ray_origins(p[active], d[active], t_base[active], o)
        dd = np.ascontiguousarray(d[active], dtype=np.float32)
        tf = np.full(len(active), np.finfo(np.float32).max, np.float32)
        face, t = scene.cast32(o, dd, tf)
        active = _advance_all(
            active, face, t.astype(np.float64), own, last, t_base, hits, dist, n_hits, casts,
            capped, float(step), int(max_casts),
        )  # fmt: skip
    if capped.any():
        log.warning("multi_hit: %d of %d rays cut off after %d casts", capped.sum(), n, max_casts)
    return hits, dist, n_hits, capped
