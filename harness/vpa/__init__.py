"""Visible projected area (VPA) of every cluster in every direction, from one set of rays.

``VPA_C(ω)`` is the projected area ``∫ (n·ω)⁺ dA`` of the part of cluster ``C``
that ``C`` itself does not hide, seen from infinitely far away along ``ω``
(``docs/math.md`` §2). ``exact`` computes it analytically (:mod:`harness.exact`);
two sampling estimators share one ray engine:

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
``d*`` and hidden in the others. One ray per (sample, direction) therefore
serves the whole chain. It is one embree traversal (in coherent packets of 8
neighbouring rays) whose filter callback sees every candidate hit along the ray
and keeps ``d*``, never a re-cast: no ray for faces with ``a_f·ω <= 0``; a hit
counts only if it lies in the subtree of the ancestor at depth ``d* + 1``;
each such hit shortens the ray to the exit of the new ancestor's axis-aligned
box (no hit beyond it can be inside it), so the rest is never traversed; and
traversal ends once ``d* = depth(f) − 1``. The scene holds the faces in DFS
order, so a hit's primitive id is its DFS position. The ray starts
:func:`harness.rays.launch_distance` past the sample and skips its own face by
id; no step past a hit is needed, so surfaces closer than any step still count.

Nothing costs O(depth) per (sample, direction): faces lie in DFS order, so
``LCA(f, g)`` and its depth are a range minimum over the splits between
neighbouring leaves (sparse table, O(1)), and the ancestor of ``f`` at depth
``d* + 1`` is the LCA's child on ``f``'s side; a sample adds ``+w`` at its leaf
and ``−w`` at the LCA, and one bottom-up pass per direction (over accumulators
in pre-order) turns these into subtree sums. An integer visible-sample count is
carried the same way and VPA is set to exactly 0 where it is 0 (otherwise the
``±1e-18`` residue of ``+w − w`` reads as a false exception). Sums run in a
fixed order (rays in (direction, DFS position, sample) order, each direction by
one thread), so results do not depend on the thread count.

The rays are traced from compiled, GIL-free loops that call embree directly
(:mod:`harness.embree`), split into ranges over the scene's threads.

Modules: this one dispatches on the estimator (:func:`vpa_blocks`: ``exact`` to
:func:`harness.exact.exact_blocks`, the sampling estimators to
:func:`harness.vpa.engine.shared_blocks`) and places the samples;
:mod:`harness.vpa.engine` is the shared walk; :mod:`harness.vpa.tree_queries` the
O(1) LCA, box and pre-order queries on the DFS-ordered tree; :mod:`harness.vpa.naive`
the per-cluster test oracle (one ray per (cluster, sample, direction), the same
visibility decisions sample by sample).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from harness.errors import HarnessError
from harness.mesh import Mesh
from harness.sampling import triangle_points
from harness.tree import ClusterTree

VPA_ESTIMATORS = ("centroid", "stratified", "exact")
"""The VPA estimators :func:`vpa_blocks` dispatches on."""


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
    check_estimator(estimator, samples)
    if estimator == "exact":
        raise HarnessError("vpa: the exact estimator takes no sample points")
    if estimator == "centroid":
        return mesh.centroids[:, None, :].copy()
    k = int(samples)
    a = max(d for d in range(1, math.isqrt(k) + 1) if k % d == 0)
    b = k // a
    jitter = np.random.default_rng(seed).random((mesh.n_faces, k, 2))
    cell = np.arange(k)
    u = (cell % a + jitter[..., 0]) / a
    v = (cell // a + jitter[..., 1]) / b
    return triangle_points(mesh.triangles, np.stack([u, v], -1))


def check_estimator(estimator: str, samples: int) -> None:
    """Raise :class:`HarnessError` unless ``estimator`` is one of :data:`VPA_ESTIMATORS` and
    ``samples`` a positive integer it accepts (1 for ``centroid`` and ``exact``)."""
    if estimator not in VPA_ESTIMATORS:
        known = ", ".join(VPA_ESTIMATORS)
        raise HarnessError(f"vpa: unknown estimator {estimator!r} (one of {known})")
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
        raise HarnessError(f"vpa: samples must be a positive integer, got {samples!r}")
    if estimator in ("centroid", "exact") and samples != 1:
        raise HarnessError(f"vpa: the {estimator} estimator takes samples=1, got {samples}")


def check_dirs(dirs: np.ndarray) -> np.ndarray:
    """``dirs`` as a (D, 3) float64 array of unit vectors with components below 1e-12
    snapped to 0; :class:`HarnessError` for any other shape, non-finite or non-unit rows."""
    from harness.directions import snap_directions

    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3 or len(d) == 0:
        raise HarnessError(f"vpa: dirs must be a (D, 3) array, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise HarnessError("vpa: dirs contain NaN or infinite values")
    if np.abs(np.linalg.norm(d, axis=1) - 1.0).max() > 1e-9:
        raise HarnessError("vpa: dirs must be unit vectors")
    return snap_directions(d)


def vpa_blocks(  # noqa: PLR0913 (the public signature: eight positionals and two keywords)
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str = "centroid",
    samples: int = 1,
    seed: int = 0,
    threads: int = 2,
    block: int = 32,
    *,
    with_counts: bool = False,
    reuse: Callable[[], None] | None = None,
    pre_order: bool = False,
) -> Iterator[tuple[slice, np.ndarray, np.ndarray | None, int]]:
    """VPA of every cluster, one block of directions at a time (one shared ray per sample).

    Parameters
    ----------
    mesh : Mesh
    tree : ClusterTree
        Over ``mesh``'s faces.
    dirs : (D, 3) float
        Unit directions (components below 1e-12 are snapped to 0).
    estimator : {"centroid", "stratified", "exact"}
        ``exact``: :func:`harness.exact.exact_blocks` (counts are visible faces, the last
        item is the number of (face, occluder) pairs clipped).
    samples : int
        Points per face (``stratified``); 1 for ``centroid`` and ``exact``.
    seed : int
        Sample jitter seed.
    threads : int
        Ray-casting threads; results do not depend on it.
    block : int
        Directions per yielded block (memory is O(C · block)).
    with_counts : bool
        Also yield the visible-sample counts (otherwise ``None``: writing them costs about as
        much as writing the VPA).
    reuse : callable, optional
        Write every block into the same arrays (memory: one block's result less for a caller
        that works on block j while block j + 1 is traced): ``reuse()`` is called before a
        block's results overwrite the previous one's and must return only once the caller
        is done with them.
    pre_order : bool
        Yield the VPA as :class:`VpaRows` (one row per direction, the clusters in the order
        of :func:`pre_order_nodes`): the sampling engine's own rows of the internal nodes,
        with no copy (the ``exact`` estimator's rows of every cluster, reordered), and the
        counts likewise.

    Yields
    ------
    dir_slice : slice
        The block's directions within ``dirs``.
    vpa : (C, d) float64
        Exactly 0 where no sample is visible (:class:`VpaRows` with ``pre_order``).
    n_visible : (C, d) int32 or None
        Visible samples per cluster and direction (with ``with_counts``).
    rays_cast : int
        Rays traced for the block (one traversal each).
    """
    if estimator == "exact":
        from harness.exact import exact_blocks

        check_estimator(estimator, samples)
        blocks = exact_blocks(mesh, tree, dirs, threads, block, with_counts=with_counts)
        if not pre_order:
            yield from blocks
            return
        node_at = pre_order_nodes(tree)
        for sl, v, n, pairs in blocks:
            rows = VpaRows(np.ascontiguousarray(v[node_at].T))
            yield sl, rows, None if n is None else np.ascontiguousarray(n[node_at].T), pairs
        return
    from harness.vpa.engine import shared_blocks

    yield from shared_blocks(
        mesh, tree, dirs, estimator, samples, seed, threads, block, with_counts, reuse,
        pre_order,
    )  # fmt: skip


@dataclass(frozen=True)
class VpaRows:
    """One block of VPA as an engine keeps it, read in place by the statistics
    (:meth:`harness.stats.ExceptionStats.add_estimators`).

    Attributes
    ----------
    rows : (d, n) float64
        One row per direction, the clusters in the order of :func:`pre_order_nodes`: every
        cluster (n = C), or only the internal nodes (n = C − F), a leaf's VPA then being
        :func:`harness.vpa.leaves.leaf_vpa` along ``dirs`` with ``samples``.
    dirs : (d, 3) float64 or None
        The engine's directions (:func:`check_dirs`), with internal rows only.
    samples : int
        Samples per face.
    """

    rows: np.ndarray
    dirs: np.ndarray | None = None
    samples: int = 1

    def part(self, a: int, b: int) -> VpaRows:
        """Directions ``a..b-1`` of the block."""
        return VpaRows(self.rows[a:b], None if self.dirs is None else self.dirs[a:b], self.samples)


def pre_order_nodes(tree: ClusterTree) -> np.ndarray:
    """(C,) int64: the node in each pre-order slot of the VPA engine's accumulators (a node,
    then its left subtree, then its right; :func:`harness.vpa.tree_queries.preorder`)."""
    from harness.vpa.tree_queries import preorder

    empty = np.empty(0, np.int64)
    return preorder(tree.left, tree.right, tree.root, tree.n_faces, empty)[0]


def vpa(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    estimator: str = "centroid",
    samples: int = 1,
    seed: int = 0,
    threads: int = 2,
    block: int = 32,
) -> np.ndarray:
    """VPA of every cluster in every direction, ``(C, D)`` float64 (see :func:`vpa_blocks`)."""
    blocks = vpa_blocks(mesh, tree, dirs, estimator, samples, seed, threads, block)
    return np.concatenate([v for _, v, _, _ in blocks], axis=1)
