"""The naive per-cluster VPA: a test oracle for the shared engine (:mod:`harness.vpa.engine`).

Deliberately naive and kept only to check the engine (tests/test_vpa.py) and to measure
what sharing saves (experiments/bench_vpa.py): one ray per (cluster, sample, direction)
against the whole mesh, an occlusion query up to the cluster's box whose filter accepts
only the cluster's other faces. With the same samples and launch points it makes the same
visibility decisions as the shared engine, sample by sample.
"""

from __future__ import annotations

import itertools

import numba
import numpy as np

from harness.embree import (
    HIT_PRIM_ID,
    aligned,
    filter_arguments,
    occluded1,
    occlusion_buffer,
    ptr_i64,
)
from harness.mesh import Mesh
from harness.rays import RayScene
from harness.tree import ClusterTree
from harness.vpa import check_dirs
from harness.vpa.engine import MAX_RAYS, Setup, area_dot, pmap, ray_ranges
from harness.vpa.tree_queries import BOX_PAD, box_exit


@numba.njit(cache=True)
def _front(af, dirs):
    out = np.zeros((len(af), len(dirs)), np.bool_)
    for j in range(len(dirs)):
        w = dirs[j]
        for f in range(len(af)):
            out[f, j] = area_dot(af, f, w) > 0.0
    return out


def naive_ray_count(mesh: Mesh, tree: ClusterTree, dirs: np.ndarray, samples: int = 1) -> int:
    """Rays the per-cluster method casts: Σ over clusters of front-facing samples × directions.

    Each front-facing (face, direction) pair counts once per cluster containing the face
    (``depth + 1`` clusters), times ``samples``.
    """
    front = _front(np.ascontiguousarray(mesh.area_normals), check_dirs(dirs))
    per_face = front.sum(axis=1) * (tree.depth[: mesh.n_faces] + 1)
    return int(per_face.sum()) * int(samples)


# ---------------------------------------------------------------------------- naive walk


@numba.njit(cache=True)
def _naive_rays(c0, c1, start, end, af, dirs, k):
    """Rays of clusters c0..c1-1: cluster, direction and sample (DFS position · k + index)."""
    n = 0
    for c in range(c0, c1):
        for j in range(len(dirs)):
            for i in range(start[c], end[c]):
                if area_dot(af, i, dirs[j]) > 0.0:
                    n += k
    rclus = np.empty(n, np.int64)
    rdir = np.empty(n, np.int64)
    rsamp = np.empty(n, np.int64)
    r = 0
    for c in range(c0, c1):
        for j in range(len(dirs)):
            for i in range(start[c], end[c]):
                if area_dot(af, i, dirs[j]) > 0.0:
                    for s in range(k):
                        rclus[r] = c
                        rdir[r] = j
                        rsamp[r] = i * k + s
                        r += 1
    return rclus, rdir, rsamp


_N_POS, _N_FIRST, _N_STOP = range(8, 11)
"""Filter context of the naive walk (int64 words after embree's part)."""


@numba.cfunc(numba.types.void(numba.types.int64), cache=True)
def _naive_filter(args):
    """Accept exactly the candidate hits on the cluster's faces other than the ray's own
    (primitive ids are DFS positions)."""
    valid, context, _, _, hit_u, n = filter_arguments(args)
    c = numba.carray(ptr_i64(context), 16)
    for i in range(n):
        g = np.int64(hit_u[HIT_PRIM_ID * n + i])
        if valid[i] == -1 and (g == c[_N_POS] or not c[_N_FIRST] <= g < c[_N_STOP]):
            valid[i] = 0


@numba.njit(cache=True, nogil=True)
def _naive_walk(  # noqa: PLR0913 (kernel on flat arrays)
    fn, scene, filter_fn, rclus, rdir, rsamp, hidden, pts, k, rdirs, box, start, end, launch, pad,
    r0, r1,
):  # fmt: skip
    """For rays r0..r1-1, one occlusion query each against the whole mesh (primitive ids
    are DFS positions), up to the cluster's box exit, accepting only hits on the cluster's
    other faces (``hidden[r]``)."""
    c, context = aligned(16, np.int64, 64)
    c[0] = -1  # embree's instance ids: none
    f32, u32, addr = occlusion_buffer(filter_fn, np.int64(context))
    for r in range(r0, r1):
        c[_N_POS], c[_N_FIRST], c[_N_STOP] = rsamp[r] // k, start[rclus[r]], end[rclus[r]]
        p = pts[rsamp[r]]
        w = rdirs[rdir[r]]
        tfar = box_exit(p, w, box[rclus[r]]) - launch + pad
        o0, o1, o2 = p[0] + launch * w[0], p[1] + launch * w[1], p[2] + launch * w[2]
        hidden[r] = occluded1(fn, scene, f32, u32, addr, o0, o1, o2, w[0], w[1], w[2], tfar)


@numba.njit(cache=True)
def _naive_sum(rclus, rdir, rsamp, hidden, af, dirs, k, val, cnt):
    for r in range(len(rclus)):
        if not hidden[r]:
            c, j = rclus[r], rdir[r]
            val[c, j] += area_dot(af, rsamp[r] // k, dirs[j]) / k
            cnt[c, j] += 1


def vpa_naive(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str = "centroid",
    samples: int = 1,
    seed: int = 0,
    threads: int = 2,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The per-cluster oracle: one ray per (cluster, sample, direction).

    Each ray is an occlusion query against the whole mesh from the same launch
    point as the shared engine's, up to the cluster's box exit, whose filter
    accepts only the cluster's faces other than the ray's own: the sample is
    hidden in the cluster exactly when the query is occluded. VPA sums the
    visible samples' ``(a_f·ω)⁺ / K`` cluster by cluster, faces in DFS order.

    Returns
    -------
    vpa : (C, D) float64
    n_visible : (C, D) int64
    rays_cast : int
    """
    setup = Setup(mesh, tree, dirs, estimator, samples, seed)
    tr = tree
    n_dirs = len(setup.dirs)
    val = np.zeros((tr.n_nodes, n_dirs))
    cnt = np.zeros((tr.n_nodes, n_dirs), np.int64)
    front = _front(np.ascontiguousarray(mesh.area_normals), setup.dirs)
    per_cluster = tr.range_sums(front.astype(np.float64)).sum(axis=1) * setup.k
    chunk = (np.cumsum(per_cluster) - 1) // MAX_RAYS
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(chunk)) + 1, [tr.n_nodes]])
    with RayScene(mesh, threads, order=tr.order) as scene:
        for c0, c1 in itertools.pairwise(cuts):
            rclus, rdir, rsamp = _naive_rays(
                int(c0), int(c1), tr.start, tr.end, setup.af, setup.dirs, setup.k
            )
            n = len(rclus)
            hidden = np.zeros(n, np.bool_)
            pmap(
                scene, _naive_walk, ray_ranges(scene, n), scene.occluded, scene.handle,
                _naive_filter.address, rclus, rdir, rsamp, hidden, setup.pts, setup.k,
                setup.rdirs, setup.box, tr.start, tr.end, setup.launch, BOX_PAD,
            )  # fmt: skip
            scene.count(n)
            _naive_sum(rclus, rdir, rsamp, hidden, setup.af, setup.dirs, setup.k, val, cnt)
        rays = scene.rays_cast
    return val, cnt, rays
