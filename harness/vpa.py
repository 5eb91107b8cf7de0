"""Visible projected area (VPA) of every cluster in every direction, from one set of rays.

``VPA_C(ω)`` is the projected area ``∫ (n·ω)⁺ dA`` of the part of cluster ``C``
that ``C`` itself does not hide, seen from infinitely far away along ``ω``
(``chapter4-math.md`` §2). Two estimators share one engine:

* ``centroid`` (the thesis's): one ray per face from its centre; a face that
  reaches no other face of ``C`` counts with its clipped projected area ``(a_f·ω)⁺``.
* ``stratified``: ``K`` area-uniform points per face, one per cell of an
  ``a × b`` grid (``a·b = K``) of the unit square mapped to the triangle by the
  area-preserving square-root warp, jittered deterministically from ``seed``;
  each carries ``(a_f·ω)⁺ / K``.

Shared rays. The clusters containing face ``f`` form its chain leaf → root. A
ray from a sample on ``f`` is blocked inside ``C`` exactly when it hits a face
of ``C``, so with ``d*`` the deepest depth of ``LCA(f, g)`` over the faces
``g`` it hits, the sample is visible in the ancestors of ``f`` deeper than
``d*`` and hidden in the others. One multi-hit walk per (sample, direction)
therefore serves the whole chain, and three rules cut the walk short: no ray
for faces with ``a_f·ω <= 0``; stop once ``d* = depth(f) − 1``; stop once the
ray leaves the axis-aligned box of the ancestor at depth ``d* + 1`` (no later
hit can be inside it; after the first hit the box also bounds each cast's ``tfar``).

Nothing costs O(depth) per (sample, direction): faces lie in DFS order, so
``LCA(f, g)`` and its depth are a range minimum over the splits between
neighbouring leaves (sparse table, O(1)), and the ancestor of ``f`` at depth
``d* + 1`` is the LCA's child on ``f``'s side; a sample adds ``+w`` at its leaf
and ``−w`` at that ancestor's parent, and one bottom-up pass per
direction turns these into subtree sums. An integer visible-sample count is
carried the same way and VPA is set to exactly 0 where it is 0 (otherwise the
``±1e-18`` residue of ``+w − w`` reads as a false exception). Sums run in a
fixed order (rays in (direction, DFS position, sample) order, single thread),
so results do not depend on the thread count.

:func:`vpa_naive` is the deliberately naive oracle: one walk per
(cluster, sample, direction) against the whole mesh, stopping at the first hit
inside the cluster. With the same samples and the same ray hygiene it makes
the same visibility decisions as the shared engine, sample by sample.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Iterator

import numba
import numpy as np

from harness.errors import HarnessError
from harness.mesh import Mesh
from harness.rays import MAX_CASTS, RayScene, launch_distance, step_distance
from harness.tree import ClusterTree

log = logging.getLogger(__name__)

ESTIMATORS = ("centroid", "stratified")
BOX_PAD = 1e-6
"""Padding of cluster boxes and of each cast's ``tfar`` (normalised units): float32 hit
distances are within ~1e-7 of the float64 geometry, so a hit beyond the padded exit is
certainly outside the box."""
MAX_RAYS = 2_000_000
"""Rays walked at once (bounds memory: about 100 bytes per ray)."""


# ---------------------------------------------------------------------------- preparation


def sample_points(mesh: Mesh, estimator: str = "centroid", samples: int = 1, seed: int = 0):
    """Sample points on every face.

    Parameters
    ----------
    mesh : Mesh
    estimator : {"centroid", "stratified"}
    samples : int
        K points per face (1 for ``centroid``).
    seed : int
        Jitter seed for ``stratified``.

    Returns
    -------
    (F, K, 3) float64
    """
    _check_estimator(estimator, samples)
    if estimator == "centroid":
        return mesh.centroids[:, None, :].copy()
    k = int(samples)
    a = max(d for d in range(1, math.isqrt(k) + 1) if k % d == 0)
    b = k // a
    jitter = np.random.default_rng(seed).random((mesh.n_faces, k, 2))
    cell = np.arange(k)
    u = (cell % a + jitter[..., 0]) / a
    v = (cell // a + jitter[..., 1]) / b
    su = np.sqrt(u)
    t = mesh.triangles
    w0, w1, w2 = 1.0 - su, su * (1.0 - v), su * v
    return (
        w0[..., None] * t[:, None, 0]
        + w1[..., None] * t[:, None, 1]
        + w2[..., None] * t[:, None, 2]
    )


def _check_estimator(estimator: str, samples: int) -> None:
    if estimator not in ESTIMATORS:
        raise HarnessError(f"vpa: unknown estimator {estimator!r} (one of {', '.join(ESTIMATORS)})")
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
        raise HarnessError(f"vpa: samples must be a positive integer, got {samples!r}")
    if estimator == "centroid" and samples != 1:
        raise HarnessError(f"vpa: the centroid estimator takes samples=1, got {samples}")


def _check_dirs(dirs: np.ndarray) -> np.ndarray:
    from harness.directions import snap_directions

    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3 or len(d) == 0:
        raise HarnessError(f"vpa: dirs must be a (D, 3) array, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise HarnessError("vpa: dirs contain NaN or infinite values")
    if np.abs(np.linalg.norm(d, axis=1) - 1.0).max() > 1e-9:
        raise HarnessError("vpa: dirs must be unit vectors")
    return snap_directions(d)


@numba.njit(cache=True)
def _boxes(tri, left, right, n_faces, pad):
    n = len(left)
    lo = np.empty((n, 3))
    hi = np.empty((n, 3))
    for f in range(n_faces):
        for k in range(3):
            lo[f, k] = min(tri[f, 0, k], tri[f, 1, k], tri[f, 2, k]) - pad
            hi[f, k] = max(tri[f, 0, k], tri[f, 1, k], tri[f, 2, k]) + pad
    for c in range(n_faces, n):
        a, b = left[c], right[c]
        for k in range(3):
            lo[c, k] = min(lo[a, k], lo[b, k])
            hi[c, k] = max(hi[a, k], hi[b, k])
    return lo, hi


def cluster_boxes(mesh: Mesh, tree: ClusterTree, pad: float = BOX_PAD):
    """World axis-aligned box of every cluster, padded.

    Returns
    -------
    lo, hi : (C, 3) float64
    """
    return _boxes(mesh.triangles, tree.left, tree.right, mesh.n_faces, float(pad))


@numba.njit(cache=True)
def _lca_table(left, right, end, depth, n_faces):
    """Sparse table for range minima over the DFS-neighbour splits, packed ``depth << 32 | m``.

    Split ``m`` (0 <= m < F - 1) lies between the leaves at DFS positions ``m`` and
    ``m + 1``; it belongs to the internal node whose left child ends there
    (``node_at[m]``) and carries that node's depth. The minimum over splits
    ``i..j-1`` is the LCA of the leaves at ``i < j``: the packed value gives its
    depth and, as only one split of the range has that depth, the node itself.

    Returns
    -------
    st : (K, max(F - 1, 1)) int64
    lg : (F + 1,) int64
        ``floor(log2)`` table.
    node_at : (max(F - 1, 1),) int64
    """
    m = max(n_faces - 1, 1)
    adj = np.zeros(m, np.int64)
    node_at = np.zeros(m, np.int64)
    for c in range(n_faces, len(left)):
        split = end[left[c]] - 1
        adj[split] = (depth[c] << 32) | split
        node_at[split] = c
    levels = 1
    while (1 << levels) <= m:
        levels += 1
    st = np.empty((levels, m), np.int64)
    st[0] = adj
    for k in range(1, levels):
        h = 1 << (k - 1)
        for i in range(m):
            j = i + h
            st[k, i] = min(st[k - 1, i], st[k - 1, j]) if j < m else st[k - 1, i]
    lg = np.zeros(n_faces + 1, np.int64)
    for i in range(2, n_faces + 1):
        lg[i] = lg[i // 2] + 1
    return st, lg, node_at


@numba.njit(cache=True)
def _lca_split(st, lg, pos, f, g):
    """Packed ``depth << 32 | split`` of the LCA of distinct leaves ``f``, ``g``, in O(1)."""
    i, j = pos[f], pos[g]
    if i > j:
        i, j = j, i
    k = lg[j - i]
    return min(st[k, i], st[k, j - (1 << k)])


@numba.njit(cache=True)
def _deciding(st, lg, node_at, left, right, pos, f, g):
    """``depth(LCA(f, g))`` and the LCA's child on ``f``'s side (f's ancestor one deeper)."""
    lca = _lca_split(st, lg, pos, f, g)
    split = lca & 0xFFFFFFFF
    node = node_at[split]
    return lca >> 32, left[node] if pos[f] <= split else right[node]


def lca_and_child(tree: ClusterTree, f: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth of the lowest common ancestor of face pairs (distinct faces), and the ancestor of
    ``f`` one level deeper (the LCA's child containing ``f``), in O(1) each.

    Parameters
    ----------
    f, g : (n,) int

    Returns
    -------
    depth : (n,) int64
    child : (n,) int64
    """
    st, lg, node_at = _lca_table(tree.left, tree.right, tree.end, tree.depth, tree.n_faces)
    f, g = np.asarray(f, np.int64), np.asarray(g, np.int64)
    return _lca_and_child(st, lg, node_at, tree.left, tree.right, tree.position, f, g)


@numba.njit(cache=True)
def _lca_and_child(st, lg, node_at, left, right, pos, f, g):
    depth = np.empty(len(f), np.int64)
    child = np.empty(len(f), np.int64)
    for i in range(len(f)):
        depth[i], child[i] = _deciding(st, lg, node_at, left, right, pos, f[i], g[i])
    return depth, child


@numba.njit(cache=True)
def _dot(a, f, w):
    return a[f, 0] * w[0] + a[f, 1] * w[1] + a[f, 2] * w[2]


@numba.njit(cache=True)
def _box_exit(p, d, lo, hi):
    """Distance along ``d`` from ``p`` (inside the box) to the box's far side."""
    t = np.inf
    for k in range(3):
        if d[k] > 0.0:
            t = min(t, (hi[k] - p[k]) / d[k])
        elif d[k] < 0.0:
            t = min(t, (lo[k] - p[k]) / d[k])
    return t


class _Setup:
    """Everything both walks need, in flat arrays."""

    def __init__(self, mesh, tree, dirs, estimator, samples, seed):
        if tree.n_faces != mesh.n_faces:
            raise HarnessError(
                f"vpa: tree has {tree.n_faces} faces but mesh {mesh.name} has {mesh.n_faces}"
            )
        _check_estimator(estimator, samples)
        self.dirs = _check_dirs(dirs)
        # Rays travel along the float32 directions; float64 arithmetic uses those exact values.
        self.rdirs = self.dirs.astype(np.float32).astype(np.float64)
        self.k = int(samples)
        self.pts = np.ascontiguousarray(
            sample_points(mesh, estimator, samples, seed).reshape(-1, 3)
        )
        self.af = np.ascontiguousarray(mesh.area_normals)
        self.pos = tree.position
        self.lo, self.hi = cluster_boxes(mesh, tree)
        self.launch = launch_distance(mesh)
        self.step = step_distance(mesh)


@numba.njit(cache=True)
def _front(af, dirs):
    out = np.zeros((len(af), len(dirs)), np.bool_)
    for j in range(len(dirs)):
        w = dirs[j]
        for f in range(len(af)):
            out[f, j] = _dot(af, f, w) > 0.0
    return out


def naive_ray_count(mesh: Mesh, tree: ClusterTree, dirs: np.ndarray, samples: int = 1) -> int:
    """Rays the per-cluster method casts: Σ over clusters of front-facing samples × directions.

    Each front-facing (face, direction) pair counts once per cluster containing the face
    (``depth + 1`` clusters), times ``samples``.
    """
    front = _front(np.ascontiguousarray(mesh.area_normals), _check_dirs(dirs))
    per_face = front.sum(axis=1) * (tree.depth[: mesh.n_faces] + 1)
    return int(per_face.sum()) * int(samples)


# ---------------------------------------------------------------------------- shared walk


@numba.njit(cache=True, nogil=True)
def _front_pairs(af, order, dirs, j0, j1):
    """(direction, face) pairs with ``a_f·ω > 0`` for directions j0..j1-1, direction-major,
    faces in DFS order."""
    n = 0
    for j in range(j0, j1):
        for i in range(len(order)):
            if _dot(af, order[i], dirs[j]) > 0.0:
                n += 1
    pj = np.empty(n, np.int64)
    pf = np.empty(n, np.int64)
    n = 0
    for j in range(j0, j1):
        for i in range(len(order)):
            f = order[i]
            if _dot(af, f, dirs[j]) > 0.0:
                pj[n] = j
                pf[n] = f
                n += 1
    return pj, pf


@numba.njit(cache=True, nogil=True)
def _init_rays(pj, pf, k, launch, rdir, rface, rsamp, tb, tex, r0, r1):
    """Rays r0..r1-1 of the (pair, sample) list: ids and launch distance. The first cast is
    unbounded (every face lies in the root's box); its first hit sets the box limit."""
    for r in range(r0, r1):
        i = r // k
        f = pf[i]
        rdir[r] = pj[i]
        rface[r] = f
        rsamp[r] = f * k + r % k
        tb[r] = launch
        tex[r] = np.inf


@numba.njit(cache=True, nogil=True)
def _prepare(active, rsamp, rdir, t_base, texit, pts, rdirs, pad, o32, d32, tf32):
    for a in range(len(active)):
        r = active[a]
        p = pts[rsamp[r]]
        w = rdirs[rdir[r]]
        tb = t_base[r]
        for k in range(3):
            o32[a, k] = p[k] + tb * w[k]
            d32[a, k] = w[k]
        tf32[a] = texit[r] - tb + pad


@numba.njit(cache=True, nogil=True)
def _shared_round(
    active, face, t, rface, rsamp, rdir, t_base, last, nxt, texit, casts,
    pts, rdirs, lo, hi, depth, left, right, node_at, pos, st, lg, step, pad, max_casts,
):  # fmt: skip
    """Advance every active ray by one cast; returns the still-active rays and the capped count.

    A ray continues only while it is inside the box of ``nxt``, the ancestor of its face at
    depth d* + 1 (no later hit outside that box can raise d*).
    """
    keep = np.empty(len(active), np.int64)
    n_keep = 0
    n_capped = 0
    for a in range(len(active)):
        r = active[a]
        casts[r] += 1
        g = face[a]
        if g < 0:
            continue
        f = rface[r]
        th = t_base[r] + t[a]
        if g != f and g != last[r]:
            last[r] = g
            d, c = _deciding(st, lg, node_at, left, right, pos, f, g)
            if d >= depth[nxt[r]]:
                nxt[r] = c
                if c == f:
                    continue
                texit[r] = _box_exit(pts[rsamp[r]], rdirs[rdir[r]], lo[c], hi[c])
        t_base[r] = th + step
        if t_base[r] > texit[r] + pad:
            continue
        if casts[r] >= max_casts:
            n_capped += 1
            continue
        keep[n_keep] = r
        n_keep += 1
    return keep[:n_keep], n_capped


@numba.njit(cache=True, nogil=True)
def _accumulate(rface, rdir, nxt, parent, af, dirs, k, val, cnt, j0, j1):
    """Add each ray's ``+w`` at its leaf and ``−w`` at its hiding ancestor, directions j0..j1-1.

    ``val``, ``cnt`` are (C, d); rays are direction-major, summed in ray order.
    """
    r = np.searchsorted(rdir, j0)
    while r < len(rdir) and rdir[r] < j1:
        f, j = rface[r], rdir[r]
        w = _dot(af, f, dirs[j]) / k
        val[f, j] += w
        cnt[f, j] += 1
        p = parent[nxt[r]]
        if p >= 0:
            val[p, j] -= w
            cnt[p, j] -= 1
        r += 1


@numba.njit(cache=True, nogil=True)
def _subtree_sums(val, cnt, left, right, n_faces, j0, j1):
    """Subtree sums of columns j0..j1-1 of (C, d) arrays, in place; VPA set to exactly 0 where
    no sample is visible (and clipped at 0)."""
    for c in range(n_faces, len(left)):
        a, b = left[c], right[c]
        for j in range(j0, j1):
            val[c, j] += val[a, j] + val[b, j]
            cnt[c, j] += cnt[a, j] + cnt[b, j]
    for c in range(len(left)):
        for j in range(j0, j1):
            if cnt[c, j] == 0 or val[c, j] < 0.0:
                val[c, j] = 0.0


def _split(n: int, parts: int, align: int = 1) -> list[tuple[int, int]]:
    """Up to ``parts`` contiguous ranges covering 0..n-1, cut at multiples of ``align``."""
    units = -(-n // align)
    cuts = np.linspace(0, units, max(1, min(parts, units)) + 1).astype(np.int64) * align
    cuts[-1] = n
    return [(int(a), int(b)) for a, b in itertools.pairwise(cuts) if b > a]


def _pmap(scene, kernel, ranges, *args):
    """``kernel(*args, lo, hi)`` for each range, on the scene's threads; results in order."""
    return scene.map(lambda r: kernel(*args, *r), ranges)


def _walk(scene, n, rsamp, rdir, t_base, texit, pts, rdirs, round_fn, extra, max_casts):
    """Walk ``n`` rays to the end, in contiguous parts on the scene's threads.

    Each part alternates one serial embree cast with one compiled (GIL-free) round, so both
    cores stay busy without a barrier per round. Rays are independent: the split does not
    change any result. Returns the number of capped rays.
    """

    def run(bounds):
        active = np.arange(bounds[0], bounds[1])
        n_capped = 0
        while len(active):
            m = len(active)
            o32 = np.empty((m, 3), np.float32)
            d32 = np.empty((m, 3), np.float32)
            tf32 = np.empty(m, np.float32)
            _prepare(active, rsamp, rdir, t_base, texit, pts, rdirs, BOX_PAD, o32, d32, tf32)
            face, t = scene.cast32(o32, d32, tf32, threaded=False)
            active, capped = round_fn(active, face, t, *extra, max_casts)
            n_capped += capped
        return n_capped

    return sum(scene.map(run, _split(n, max(1, min(4 * scene.threads, n // 4096)))))


def vpa_blocks(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str = "centroid",
    samples: int = 1,
    seed: int = 0,
    threads: int = 2,
    block: int = 32,
    max_casts: int = MAX_CASTS,
) -> Iterator[tuple[slice, np.ndarray, np.ndarray, int]]:
    """VPA of every cluster, one block of directions at a time (shared multi-hit rays).

    Parameters
    ----------
    mesh : Mesh
    tree : ClusterTree
        Over ``mesh``'s faces.
    dirs : (D, 3) float
        Unit directions (components below 1e-12 are snapped to 0).
    estimator : {"centroid", "stratified"}
    samples : int
        Points per face (``stratified``); 1 for ``centroid``.
    seed : int
        Sample jitter seed.
    threads : int
        Ray-casting threads; results do not depend on it.
    block : int
        Directions per yielded block (memory is O(C · block)).
    max_casts : int
        Casts per ray before a walk is cut off (logged).

    Yields
    ------
    dir_slice : slice
        The block's directions within ``dirs``.
    vpa : (C, d) float64
        Exactly 0 where no sample is visible.
    n_visible : (C, d) int64
        Visible samples per cluster and direction.
    rays_cast : int
        Rays traced for the block.
    """
    setup = _Setup(mesh, tree, dirs, estimator, samples, seed)
    tr = tree
    st, lg, node_at = _lca_table(tr.left, tr.right, tr.end, tr.depth, tr.n_faces)
    block = max(1, int(block))
    pairs_per_chunk = max(1, MAX_RAYS // setup.k)
    with RayScene(mesh, threads) as scene:
        for j0 in range(0, len(setup.dirs), block):
            t0 = time.perf_counter()
            sl = slice(j0, min(j0 + block, len(setup.dirs)))
            dblk = np.ascontiguousarray(setup.dirs[sl])
            rblk = np.ascontiguousarray(setup.rdirs[sl])
            val = np.zeros((tr.n_nodes, len(dblk)))
            cnt = np.zeros((tr.n_nodes, len(dblk)), np.int64)
            # column ranges per thread, 8 columns (one cache line of val) apart
            jparts = _split(len(dblk), scene.threads, align=8)
            found = _pmap(scene, _front_pairs, jparts, setup.af, tr.order, dblk)
            pj = np.concatenate([x[0] for x in found])
            pf = np.concatenate([x[1] for x in found])
            before = scene.rays_cast
            n_capped = 0
            for p0 in range(0, len(pj), pairs_per_chunk):
                cj, cf = pj[p0 : p0 + pairs_per_chunk], pf[p0 : p0 + pairs_per_chunk]
                n = len(cj) * setup.k
                rdir, rface, rsamp = (np.empty(n, np.int64) for _ in range(3))
                t_base, texit = np.empty(n), np.empty(n)
                _pmap(
                    scene, _init_rays, _split(n, scene.threads), cj, cf, setup.k, setup.launch,
                    rdir, rface, rsamp, t_base, texit,
                )  # fmt: skip
                nxt = np.full(n, tr.root, np.int64)
                last = np.full(n, -1, np.int64)
                casts = np.zeros(n, np.int64)
                extra = (
                    rface, rsamp, rdir, t_base, last, nxt, texit, casts, setup.pts, rblk,
                    setup.lo, setup.hi, tr.depth, tr.left, tr.right, node_at, setup.pos, st, lg,
                    setup.step, BOX_PAD,
                )  # fmt: skip
                n_capped += _walk(
                    scene, n, rsamp, rdir, t_base, texit, setup.pts, rblk, _shared_round, extra,
                    max_casts,
                )  # fmt: skip
                _pmap(
                    scene, _accumulate, jparts, rface, rdir, nxt, tr.parent, setup.af, dblk,
                    float(setup.k), val, cnt,
                )  # fmt: skip
            _pmap(scene, _subtree_sums, jparts, val, cnt, tr.left, tr.right, tr.n_faces)
            cast = scene.rays_cast - before
            if n_capped:
                log.warning(
                    "%s: %d rays cut off after %d casts (directions %d..%d)",
                    mesh.name, n_capped, max_casts, sl.start, sl.stop - 1,
                )  # fmt: skip
            log.debug(
                "%s: directions %d..%d, %d rays in %.2f s",
                mesh.name, sl.start, sl.stop - 1, cast, time.perf_counter() - t0,
            )  # fmt: skip
            yield sl, val, cnt, cast


def vpa(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str = "centroid",
    samples: int = 1,
    seed: int = 0,
    threads: int = 2,
    block: int = 32,
    max_casts: int = MAX_CASTS,
) -> np.ndarray:
    """VPA of every cluster in every direction, ``(C, D)`` float64 (see :func:`vpa_blocks`)."""
    parts = [
        v
        for _, v, _, _ in vpa_blocks(
            mesh, tree, dirs, estimator, samples, seed, threads, block, max_casts
        )
    ]
    return np.concatenate(parts, axis=1)


# ---------------------------------------------------------------------------- naive walk


@numba.njit(cache=True)
def _naive_rays(c0, c1, start, end, order, af, dirs, k):
    n = 0
    for c in range(c0, c1):
        for j in range(len(dirs)):
            for i in range(start[c], end[c]):
                if _dot(af, order[i], dirs[j]) > 0.0:
                    n += k
    rclus = np.empty(n, np.int64)
    rdir = np.empty(n, np.int64)
    rface = np.empty(n, np.int64)
    rsamp = np.empty(n, np.int64)
    r = 0
    for c in range(c0, c1):
        for j in range(len(dirs)):
            for i in range(start[c], end[c]):
                f = order[i]
                if _dot(af, f, dirs[j]) > 0.0:
                    for s in range(k):
                        rclus[r] = c
                        rdir[r] = j
                        rface[r] = f
                        rsamp[r] = f * k + s
                        r += 1
    return rclus, rdir, rface, rsamp


@numba.njit(cache=True)
def _naive_start(rsamp, rdir, rclus, pts, rdirs, lo, hi, launch):
    n = len(rsamp)
    t_base = np.full(n, launch)
    texit = np.empty(n)
    for r in range(n):
        c = rclus[r]
        texit[r] = _box_exit(pts[rsamp[r]], rdirs[rdir[r]], lo[c], hi[c])
    return t_base, texit


@numba.njit(cache=True, nogil=True)
def _naive_round(
    active, face, t, rclus, rface, t_base, last, hidden, texit, casts, start, end, pos,
    step, pad, max_casts,
):  # fmt: skip
    keep = np.empty(len(active), np.int64)
    n_keep = 0
    n_capped = 0
    for a in range(len(active)):
        r = active[a]
        casts[r] += 1
        g = face[a]
        if g < 0:
            continue
        f = rface[r]
        th = t_base[r] + t[a]
        if g != f and g != last[r]:
            last[r] = g
            c = rclus[r]
            if start[c] <= pos[g] < end[c]:
                hidden[r] = True
                continue
        t_base[r] = th + step
        if t_base[r] > texit[r] + pad:
            continue
        if casts[r] >= max_casts:
            n_capped += 1
            continue
        keep[n_keep] = r
        n_keep += 1
    return keep[:n_keep], n_capped


@numba.njit(cache=True)
def _naive_sum(rclus, rdir, rface, hidden, af, dirs, k, val, cnt):
    for r in range(len(rclus)):
        if not hidden[r]:
            c, j = rclus[r], rdir[r]
            val[c, j] += _dot(af, rface[r], dirs[j]) / k
            cnt[c, j] += 1


def vpa_naive(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str = "centroid",
    samples: int = 1,
    seed: int = 0,
    threads: int = 2,
    max_casts: int = MAX_CASTS,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The per-cluster oracle: one walk per (cluster, sample, direction).

    Each walk runs against the whole mesh with the shared engine's hygiene and
    stops at the first hit on a face of the cluster (hidden), on leaving the
    cluster's box, or on a miss (visible). VPA sums the visible samples'
    ``(a_f·ω)⁺ / K`` cluster by cluster, faces in DFS order.

    Returns
    -------
    vpa : (C, D) float64
    n_visible : (C, D) int64
    rays_cast : int
    """
    setup = _Setup(mesh, tree, dirs, estimator, samples, seed)
    tr = tree
    n_dirs = len(setup.dirs)
    val = np.zeros((tr.n_nodes, n_dirs))
    cnt = np.zeros((tr.n_nodes, n_dirs), np.int64)
    front = _front(setup.af, setup.dirs)
    per_cluster = tr.range_sums(front.astype(np.float64)).sum(axis=1) * setup.k
    chunk = (np.cumsum(per_cluster) - 1) // MAX_RAYS
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(chunk)) + 1, [tr.n_nodes]])
    n_capped = 0
    with RayScene(mesh, threads) as scene:
        for c0, c1 in itertools.pairwise(cuts):
            rclus, rdir, rface, rsamp = _naive_rays(
                int(c0), int(c1), tr.start, tr.end, tr.order, setup.af, setup.dirs, setup.k
            )
            n = len(rclus)
            t_base, texit = _naive_start(
                rsamp, rdir, rclus, setup.pts, setup.rdirs, setup.lo, setup.hi, setup.launch
            )
            last = np.full(n, -1, np.int64)
            hidden = np.zeros(n, np.bool_)
            casts = np.zeros(n, np.int64)
            extra = (
                rclus, rface, t_base, last, hidden, texit, casts, tr.start, tr.end, setup.pos,
                setup.step, BOX_PAD,
            )  # fmt: skip
            n_capped += _walk(
                scene, n, rsamp, rdir, t_base, texit, setup.pts, setup.rdirs, _naive_round,
                extra, max_casts,
            )  # fmt: skip
            _naive_sum(rclus, rdir, rface, hidden, setup.af, setup.dirs, float(setup.k), val, cnt)
        rays = scene.rays_cast
    if n_capped:
        log.warning("%s: naive walk cut off %d rays after %d casts", mesh.name, n_capped, max_casts)
    return val, cnt, rays
