"""Choosing clusters for the per-cluster figures, and the per-cluster quantities the rules read.

The thesis shows hand-picked clusters ("cup bottom, three levels deep" and its
"considerably less planar" parent; a "smaller, flat cluster from level five"
and a "larger cluster from level three" of the pipes). Greedy clustering makes
deep, lopsided trees, so levels do not transfer between hierarchies; these
rules pick equivalent clusters reproducibly instead.

Rules
-----
* **minimal clusters with ≥ N faces** (:func:`minimal_clusters`): clusters
  with at least ``N`` faces whose children both have fewer. They are the
  deepest clusters of that size on every root-to-leaf path, each of
  ``N .. 2N − 2`` faces, and they do not overlap.
* **small flat** (:func:`small_flat`): among the minimal clusters with ≥ N
  faces that do not join separate components and are not exactly planar
  (RMS lower-bound error > ``min_error``: a planar cluster's bounds are
  exact and would plot as zero), the one with the smallest RMS lower-bound
  error (``nupa − supa``, over all directions, / A). Ties: deeper first,
  then smaller id.
* **less planar ancestor**: either the ancestor ``k`` levels up
  (:func:`ancestor`; the thesis's cup pair is ``k = 1``, its pipes pair
  ``k = 2`` in a near-balanced tree), or — the default in the configs, as
  greedy trees are lopsided and a parent may add a single face — the nearest
  ancestor with at least ``factor`` times the faces (:func:`grown_ancestor`;
  two levels of a balanced tree are ``factor = 4``).
* **the figures' pair** (:func:`choose_pair`): the small flat cluster and
  its grown ancestor, as Figs. 60–65 use them.
* **largest exceptions** (:func:`largest_exceptions`): the top ``k`` clusters
  by ``dx_max`` among those with ≥ 16 faces (the thesis's cut for the
  largest maximum), ties by smaller id.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from harness.attributes import ClusterAttrs
from harness.errors import HarnessError
from harness.estimators import ESTIMATORS
from harness.mesh import Mesh, from_arrays
from harness.tree import ClusterTree, from_merges


def _estimator(name: str):
    if name not in ESTIMATORS:
        raise HarnessError(f"estimator {name!r}: unknown (one of {', '.join(ESTIMATORS)})")
    return ESTIMATORS[name]


def rms_bound_errors(
    attrs: ClusterAttrs,
    dirs: np.ndarray,
    upper: str = "upper_obb",
    lower: str = "supa",
    actual: str = "nupa",
    block: int = 64,
) -> dict[str, np.ndarray]:
    """RMS over directions of each bound's error, relative to cluster area (Figs. 56, 57).

    Parameters
    ----------
    attrs : ClusterAttrs
        C clusters.
    dirs : (D, 3) float
        Equal-area directions (the RMS weights them equally).
    upper, lower, actual : estimator names (:data:`harness.estimators.ESTIMATORS`).
    block : directions per block (memory is O(C · block)).

    Returns
    -------
    dict of (C,) arrays
        ``rms_upper`` = RMS(upper − actual) / A, ``rms_lower`` = RMS(actual − lower) / A,
        ``rms_width`` = RMS(upper − lower) / A (NaN where A = 0), and the counts
        ``upper_violations`` / ``lower_violations`` of directions where a bound
        is on the wrong side of ``actual`` by more than 1e-12 · A.
    """
    fu, fl, fa = _estimator(upper), _estimator(lower), _estimator(actual)
    n = attrs.n_clusters
    su, sl, sw = np.zeros(n), np.zeros(n), np.zeros(n)
    vu, vl = np.zeros(n, np.int64), np.zeros(n, np.int64)
    tol = 1e-12 * attrs.A[:, None]
    for s in range(0, len(dirs), block):
        d = dirs[s : s + block]
        a, u, lo = fa(attrs, d), fu(attrs, d), fl(attrs, d)
        su += ((u - a) ** 2).sum(axis=1)
        sl += ((a - lo) ** 2).sum(axis=1)
        sw += ((u - lo) ** 2).sum(axis=1)
        vu += (u < a - tol).sum(axis=1)
        vl += (lo > a + tol).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(attrs.A > 0, 1.0 / attrs.A, np.nan)
    k = len(dirs)
    return {
        "rms_upper": np.sqrt(su / k) * inv,
        "rms_lower": np.sqrt(sl / k) * inv,
        "rms_width": np.sqrt(sw / k) * inv,
        "upper_violations": vu,
        "lower_violations": vl,
    }


def chosen_cluster_areas(
    attrs: ClusterAttrs,
    dirs: np.ndarray,
    clusters: np.ndarray,
    estimators: tuple[str, ...],
    block: int = 256,
) -> dict[str, np.ndarray]:
    """Estimator values for a few clusters over many directions.

    Parameters
    ----------
    clusters : (k,) int
        Cluster ids.
    estimators : names in :data:`harness.estimators.ESTIMATORS`.

    Returns
    -------
    dict name -> (k, D) float64
    """
    clusters = np.asarray(clusters, dtype=np.int64)
    fns = {name: _estimator(name) for name in estimators}
    out = {name: np.empty((len(clusters), len(dirs))) for name in estimators}
    for s in range(0, len(dirs), block):
        d = dirs[s : s + block]
        for name, fn in fns.items():
            out[name][:, s : s + len(d)] = fn(attrs, d)[clusters]
    return out


def cos_to_up(attrs: ClusterAttrs, clusters: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(k, D) cosine between each direction and each cluster's box up (z) axis."""
    z = attrs.frame[np.asarray(clusters, dtype=np.int64), 2]
    return z @ np.asarray(dirs, dtype=np.float64).T


def latlong_directions(n_lat: int, n_lon: int) -> np.ndarray:
    """A closed latitude-longitude grid of unit directions, for surface plots over the sphere.

    Returns
    -------
    (n_lat, n_lon + 1, 3) float64
        Row ``i`` at polar angle ``π i / (n_lat − 1)`` (from +z to −z), column ``j``
        at azimuth ``2π j / n_lon``; the last column repeats the first.
    """
    if n_lat < 2 or n_lon < 3:
        raise HarnessError(f"latlong grid: need n_lat >= 2 and n_lon >= 3, got {n_lat}, {n_lon}")
    theta = np.linspace(0.0, np.pi, n_lat)[:, None]
    phi = np.linspace(0.0, 2.0 * np.pi, n_lon + 1)[None, :]
    return np.stack(
        np.broadcast_arrays(
            np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)
        ),
        axis=-1,
    )


def minimal_clusters(tree: ClusterTree, min_faces: int) -> np.ndarray:
    """Clusters with ≥ ``min_faces`` faces whose children both have fewer (sorted ids)."""
    sizes = tree.sizes
    big = sizes >= min_faces
    internal = tree.left >= 0
    small_kids = np.ones(tree.n_nodes, bool)
    small_kids[internal] = (sizes[tree.left[internal]] < min_faces) & (
        sizes[tree.right[internal]] < min_faces
    )
    return np.flatnonzero(big & small_kids)


def small_flat(
    tree: ClusterTree, rms_lower: np.ndarray, min_faces: int, min_error: float = 1e-6
) -> int:
    """The "small flat" cluster (module docstring rule).

    Parameters
    ----------
    tree : ClusterTree
    rms_lower : (C,) float
        RMS lower-bound error / A of every cluster (:func:`rms_bound_errors`).
    min_faces : int
        N.
    min_error : clusters at or below this error count as exactly planar and are skipped.

    Raises
    ------
    HarnessError
        No cluster satisfies the rule.
    """
    cand = minimal_clusters(tree, min_faces)
    err = np.asarray(rms_lower, dtype=np.float64)[cand]
    keep = ~tree.joined[cand] & np.isfinite(err) & (err > min_error)
    cand, err = cand[keep], err[keep]
    if len(cand) == 0:
        raise HarnessError(f"small flat: no non-planar cluster with >= {min_faces} faces")
    # lexsort: last key is primary -> error, then deeper first, then smaller id.
    best = np.lexsort((cand, -tree.depth[cand], err))[0]
    return int(cand[best])


def ancestor(tree: ClusterTree, c: int, k: int) -> int:
    """The ancestor of ``c`` ``k`` levels up (the root if the tree is shallower)."""
    for _ in range(k):
        p = int(tree.parent[c])
        if p < 0:
            break
        c = p
    return int(c)


def largest_exceptions(clusters: pd.DataFrame, k: int, min_faces: int = 16) -> pd.DataFrame:
    """Top ``k`` rows by ``dx_max`` among clusters with ≥ ``min_faces`` faces and ``dx_max > 0``.

    Parameters
    ----------
    clusters : DataFrame
        One row per cluster with columns ``cluster, faces, dx_max`` (as
        :func:`harness.pipeline.run_exceptions` returns).
    """
    for col in ("cluster", "faces", "dx_max"):
        if col not in clusters.columns:
            raise HarnessError(f"largest exceptions: clusters table lacks column {col!r}")
    sub = clusters[(clusters["faces"] >= min_faces) & (clusters["dx_max"] > 0)]
    return sub.sort_values(["dx_max", "cluster"], ascending=[False, True]).head(k)


def largest_disagreements(
    exact: np.ndarray,
    other: np.ndarray,
    area: np.ndarray,
    sizes: np.ndarray,
    k: int,
    min_faces: int = 16,
) -> pd.DataFrame:
    """The ``k`` clusters (≥ ``min_faces`` faces) where an estimated VPA is furthest from the
    exact one, each at its worst direction.

    Parameters
    ----------
    exact, other : (C, D) float
        Exact and estimated VPA of every cluster in every direction.
    area : (C,) float
        Cluster areas A.
    sizes : (C,) int
        Faces per cluster.

    Returns
    -------
    DataFrame
        ``cluster, direction`` (column of the arrays), ``exact``, ``other`` and
        ``error`` = (other − exact) / A, by decreasing ``|error|`` (ties: lower cluster id).
    """
    ex, ot = np.asarray(exact, np.float64), np.asarray(other, np.float64)
    if ex.shape != ot.shape or ex.ndim != 2 or len(area) != len(ex):
        raise HarnessError(
            f"largest disagreements: shapes {ex.shape}, {ot.shape} and {len(area)} areas differ"
        )
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.where(np.asarray(area)[:, None] > 0, (ot - ex) / np.asarray(area)[:, None], 0.0)
    cols = np.argmax(np.abs(err), axis=1) if ex.shape[1] else np.zeros(len(ex), np.int64)
    rows = np.arange(len(ex))
    df = pd.DataFrame({
        "cluster": rows, "direction": cols, "exact": ex[rows, cols], "other": ot[rows, cols],
        "error": err[rows, cols], "faces": np.asarray(sizes),
    })  # fmt: skip
    df = df[(df["faces"] >= min_faces) & (df["error"] != 0)]
    df = df.assign(size=df["error"].abs())
    return df.sort_values(["size", "cluster"], ascending=[False, True]).head(k).drop(columns="size")


def side_view(omega: np.ndarray, up: np.ndarray) -> np.ndarray:
    """A unit view direction perpendicular to ω, as close to ``up`` as possible (the
    side-on view of the Fig. 66 figures)."""
    v = up - (up @ omega) * omega
    if np.linalg.norm(v) < 1e-6:
        v = np.cross(omega, np.eye(3)[int(np.argmin(np.abs(omega)))])
    return v / np.linalg.norm(v)


def grown_ancestor(tree: ClusterTree, c: int, factor: float) -> int:
    """The nearest ancestor of ``c`` with at least ``factor`` × its faces (else the root)."""
    need = factor * tree.sizes[c]
    while tree.parent[c] >= 0 and tree.sizes[c] < need:
        c = int(tree.parent[c])
    return int(c)


def choose_pair(
    tree: ClusterTree, attrs: ClusterAttrs, dirs: np.ndarray, min_faces: int, factor: float
) -> tuple[int, int, dict[str, np.ndarray]]:
    """The per-cluster figures' pair: (small flat, grown ancestor) and the RMS errors used.

    ``small flat`` (:func:`small_flat`) ranks clusters by their RMS lower-bound
    error over ``dirs`` (:func:`rms_bound_errors`); the ancestor is
    :func:`grown_ancestor` with ``factor``.
    """
    r = rms_bound_errors(attrs, dirs)
    flat = small_flat(tree, r["rms_lower"], min_faces)
    return flat, grown_ancestor(tree, flat, factor), r


def cluster_submesh(mesh: Mesh, face_ids: np.ndarray) -> tuple[Mesh, ClusterTree]:
    """The faces of one cluster as a mesh of their own (same coordinates), with a chain tree.

    The VPA counts self-occlusion only, so a cluster's VPA is the VPA of the
    root of this sub-mesh: the cluster can be re-measured (another estimator,
    per-face visibility) without tracing rays for the whole model.

    Returns
    -------
    sub : Mesh
        ``len(face_ids)`` faces in the given order, not re-normalised.
    tree : ClusterTree
        Faces merged one at a time; its root is the whole cluster.
    """
    ids = np.asarray(face_ids, dtype=np.int64)
    used, inv = np.unique(mesh.faces[ids], return_inverse=True)
    sub = from_arrays(
        mesh.vertices[used], inv.reshape(-1, 3), name=f"{mesh.name}[cluster]", normalise=False
    )
    n = len(ids)
    left = np.concatenate([[0], n + np.arange(n - 2)]) if n > 1 else np.zeros(0, np.int64)
    right = np.arange(1, n)
    return sub, from_merges(n, left, right)


def cluster_vpa(
    mesh: Mesh,
    face_ids: np.ndarray,
    dirs: np.ndarray,
    estimator: str = "stratified",
    samples: int = 16,
    seed: int = 0,
) -> np.ndarray:
    """(D,) VPA of one cluster (its faces ``face_ids``) with :func:`harness.vpa.vpa`."""
    from harness.vpa import vpa

    sub, tree = cluster_submesh(mesh, face_ids)
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    return vpa(sub, tree, d, estimator=estimator, samples=samples, seed=seed, threads=1)[tree.root]


def face_visibility(mesh: Mesh, face_ids: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Which faces of a cluster count in its centroid-estimated VPA along ω.

    A face counts when it faces ω (``a_f·ω > 0``) and the ray from its
    centroid along ω hits no other face of the cluster (the thesis's
    estimator, with :mod:`harness.rays` hygiene).

    Returns
    -------
    (n,) bool, in the order of ``face_ids``.
    """
    from harness.rays import RayScene, launch_distance, multi_hit, step_distance

    sub, _ = cluster_submesh(mesh, face_ids)
    w = np.asarray(direction, dtype=np.float64).reshape(3)
    w = w / np.linalg.norm(w)
    front = sub.area_normals @ w > 0
    with RayScene(sub, threads=1) as scene:
        _, _, n_hits, _ = multi_hit(
            scene, sub.centroids, w, np.arange(sub.n_faces), launch_distance(sub),
            step_distance(sub), max_hits=1,
        )  # fmt: skip
    return front & (n_hits == 0)
