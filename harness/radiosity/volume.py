"""The solver's node space: every object's face cluster hierarchy under one volume hierarchy.

Global node ids: object ``o``'s face cluster node ``c`` (local id in its
:class:`~harness.tree.ClusterTree`) is ``node_base[o] + c``; the volume nodes
come after all face cluster nodes. Children ids are below their parent's
within an object, so a descending sort of an object's nodes is a top-down order.

* Face cluster hierarchy: :func:`harness.hierarchy.cached_hierarchy` of the
  object's mesh *normalised* and rounded to 1e-10 (so the tree does not depend
  on the scene's unit: exactly planar grids have cost ties, which rounding
  noise from a rescale would otherwise break differently),
  attributes (:func:`harness.attributes.compute_attributes`) on the scene-unit
  mesh, for every node once (prefix/bottom-up sums: cheap; no rays).
* Volume hierarchy: binary, over the object roots, by recursive median split:
  sort the objects' bounding-box centres along the longest axis of their
  extent and cut at the median (the first half gets ``n // 2`` objects). Each
  volume node stores the union box of its objects. A single-object scene has
  no volume node; its root is the object's root.
* Global face order: object ``o``'s faces appear in its tree order, shifted to
  combined face ids, objects one after another; node ``n`` covers positions
  ``gstart[n]:gend[n]`` (volume nodes: empty range).
* Coincident faces (:mod:`harness.radiosity.coincident`): each face's covers, in the
  scene's units.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from harness.attributes import compute_attributes
from harness.config import HierarchyConfig
from harness.hierarchy import cached_hierarchy
from harness.mesh import from_arrays
from harness.radiosity.coincident import coincident_faces, coincident_tol
from harness.radiosity.scene import Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class SceneNodes:
    """Flat per-node arrays over all objects' face clusters and the volume nodes.

    Attributes
    ----------
    n_cluster_nodes : int
        Face cluster nodes (all objects); volume nodes are ``n_cluster_nodes..N-1``.
    root : int
        Top node (volume root, or the only object's root).
    object_roots : (n_obj,) int64
    node_base : (n_obj,) int64
        Global id of each object's local node 0.
    left, right, parent : (N,) int64
        Global ids, -1 where absent.
    obj : (N,) int64
        Object of each face cluster node (-1 for volume nodes).
    is_volume : (N,) bool
    is_face : (N,) bool
        Single-face leaves (no self-interaction, cannot be split).
    S : (N, 3) float64
        Sum-area normal, scene units² (zero for volume nodes).
    A : (N,) float64
        Area (zero for volume nodes).
    frame : (N, 3, 3) float64
        OBB axes as rows.
    caps : (N, 6) float64
        Six OBB-axis NUPA samples capped by the facing box side (Eq. 52), order
        ``+x, -x, +y, -y, +z, -z``.
    box_lo, box_hi : (N, 3) float64
        World-axis bounding box (face clusters: of their OBB; volume: union).
    fint_lo, fint_hi : (N,) float64
        Internal form factor bounds (Eqs. 72, 69); 0 for single faces.
    gstart, gend : (N,) int64
        Range of global face positions.
    gorder : (F,) int64
        Combined face id at each global position.
    gpos : (F,) int64
        Global position of each combined face id.
    cum_area : (F + 1,) float64
        Cumulative face area over global positions (for area-uniform sampling).
    tri : (F, 3, 3) float64
        Face corners by combined face id, scene units.
    area_normals : (F, 3) float64
    normals : (F, 3) float64
        Unit normals (zero for degenerate faces).
    cover_ptr : (F + 1,) int64
    cover_idx : (K,) int64
        Faces that may cover face ``f`` (:func:`coincident_faces`):
        ``cover_idx[cover_ptr[f]:cover_ptr[f + 1]]``.
    coincident_tol : float
        Coincidence distance, scene units.
    """

    n_cluster_nodes: int
    root: int
    object_roots: np.ndarray
    node_base: np.ndarray
    left: np.ndarray
    right: np.ndarray
    parent: np.ndarray
    obj: np.ndarray
    is_volume: np.ndarray
    is_face: np.ndarray
    S: np.ndarray
    A: np.ndarray
    frame: np.ndarray
    caps: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    fint_lo: np.ndarray
    fint_hi: np.ndarray
    gstart: np.ndarray
    gend: np.ndarray
    gorder: np.ndarray
    gpos: np.ndarray
    cum_area: np.ndarray
    tri: np.ndarray
    area_normals: np.ndarray
    normals: np.ndarray
    cover_ptr: np.ndarray
    cover_idx: np.ndarray
    coincident_tol: float
    seconds_hierarchy: float = 0.0
    seconds_attributes: float = 0.0

    @property
    def n_nodes(self) -> int:
        return len(self.parent)


def internal_form_factor_bounds(
    S: np.ndarray, A: np.ndarray, caps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on F_int from SUPA (upper, Eq. 69) and the six capped samples (lower, Eq. 72).

    Parameters
    ----------
    S : (C, 3) float
    A : (C,) float
    caps : (C, 6) float

    Returns
    -------
    lo, hi : (C,) float64 in [0, 1]; both 0 where ``A == 0``.
    """
    safe = np.where(A > 0, A, 1.0)
    hi = np.clip(1.0 - np.linalg.norm(S, axis=1) / safe, 0.0, 1.0)
    lo = np.clip(1.0 - caps.sum(axis=1) / safe, 0.0, 1.0)
    lo = np.minimum(lo, hi)
    return np.where(A > 0, lo, 0.0), np.where(A > 0, hi, 0.0)


def _median_split(centres: np.ndarray, ids: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Recursive median split; returns the merges bottom-up as (left ids, right ids) lists."""
    if len(ids) == 1:
        return []
    c = centres[ids]
    axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
    srt = ids[np.argsort(c[:, axis], kind="stable")]
    half = len(srt) // 2
    a, b = srt[:half], srt[half:]
    return [*_median_split(centres, a), *_median_split(centres, b), (a, b)]


def build_nodes(
    scene: Scene, weights: HierarchyConfig | None = None, cache_dir: str | None = None
) -> SceneNodes:
    """Hierarchies, attributes and the volume hierarchy of a scene (module docstring)."""
    weights = weights or HierarchyConfig()
    t0 = time.perf_counter()
    trees, attrs = [], []
    t_h = t_a = 0.0
    for o in scene.objects:
        m = o.mesh
        th = time.perf_counter()
        unit = from_arrays(m.vertices, m.faces, name=o.name)
        unit = from_arrays(np.round(unit.vertices, 10), m.faces, name=o.name, normalise=False)
        tree, cached = cached_hierarchy(unit, weights, cache_dir)
        t_h += time.perf_counter() - th
        ta = time.perf_counter()
        attrs.append(compute_attributes(m, tree))
        t_a += time.perf_counter() - ta
        trees.append(tree)
        log.info("%s: %d faces, hierarchy %s", o.name, m.n_faces, "cached" if cached else "built")
    n_obj = len(trees)
    sizes = np.array([t.n_nodes for t in trees], dtype=np.int64)
    node_base = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    n_cl = int(sizes.sum())
    n_vol = n_obj - 1
    N = n_cl + n_vol
    ranges = scene.object_ranges

    left = np.full(N, -1, np.int64)
    right = np.full(N, -1, np.int64)
    parent = np.full(N, -1, np.int64)
    obj = np.full(N, -1, np.int64)
    is_face = np.zeros(N, bool)
    S = np.zeros((N, 3))
    A = np.zeros(N)
    frame = np.tile(np.eye(3), (N, 1, 1))
    caps = np.zeros((N, 6))
    box_lo = np.zeros((N, 3))
    box_hi = np.zeros((N, 3))
    gstart = np.zeros(N, np.int64)
    gend = np.zeros(N, np.int64)
    gorder = np.empty(scene.n_faces, np.int64)
    for o, (tree, at) in enumerate(zip(trees, attrs, strict=True)):
        b, C = node_base[o], tree.n_nodes
        sl = slice(b, b + C)
        for src, dst in ((tree.left, left), (tree.right, right), (tree.parent, parent)):
            dst[sl] = np.where(src >= 0, src + b, -1)
        obj[sl] = o
        is_face[b : b + tree.n_faces] = True
        S[sl], A[sl], frame[sl] = at.S, at.A, at.frame
        caps[sl] = np.minimum(at.nupa_obb, np.repeat(at.side_areas, 2, axis=1))
        # World box of the OBB: centre ± Σ_k |axis_k| h_k.
        ext = np.einsum("cki,ck->ci", np.abs(at.frame), at.half_extents)
        box_lo[sl], box_hi[sl] = at.center - ext, at.center + ext
        f0 = ranges[o, 0]
        gstart[sl], gend[sl] = tree.start + f0, tree.end + f0
        gorder[f0 : f0 + tree.n_faces] = tree.order + f0
    object_roots = node_base + sizes - 1

    # Volume hierarchy over the object roots.
    vol_box = {int(r): (box_lo[r], box_hi[r]) for r in object_roots}
    centres = 0.5 * (box_lo[object_roots] + box_hi[object_roots])
    node_of = {o: int(object_roots[o]) for o in range(n_obj)}
    top: dict[tuple[int, ...], int] = {(o,): node_of[o] for o in range(n_obj)}
    nxt = n_cl
    for a, b in _median_split(centres, np.arange(n_obj)):
        ka, kb = tuple(sorted(a.tolist())), tuple(sorted(b.tolist()))
        na, nb = top[ka], top[kb]
        v = nxt
        nxt += 1
        left[v], right[v] = na, nb
        parent[na] = parent[nb] = v
        lo = np.minimum(vol_box[na][0], vol_box[nb][0])
        hi = np.maximum(vol_box[na][1], vol_box[nb][1])
        vol_box[v] = (lo, hi)
        box_lo[v], box_hi[v] = lo, hi
        top[tuple(sorted(ka + kb))] = v
    root = nxt - 1 if n_vol else int(object_roots[0])
    is_volume = np.zeros(N, bool)
    is_volume[n_cl:] = True

    fint_lo, fint_hi = internal_form_factor_bounds(S, A, caps)
    fint_lo[is_face | is_volume] = 0.0
    fint_hi[is_face | is_volume] = 0.0
    gpos = np.empty_like(gorder)
    gpos[gorder] = np.arange(len(gorder))
    cum_area = np.concatenate([[0.0], np.cumsum(scene.areas[gorder])])
    tri = np.ascontiguousarray(scene.triangles)
    tol = coincident_tol(scene.vertices)
    cover_ptr, cover_idx, _, _ = coincident_faces(tri, scene.normals, scene.face_object, tol)
    if len(cover_idx):
        log.info("%d face pairs of different objects may cover each other", len(cover_idx))
    log.info(
        "nodes: %d face cluster nodes, %d volume nodes in %.2f s",
        n_cl,
        n_vol,
        time.perf_counter() - t0,
    )
    return SceneNodes(
        n_cluster_nodes=n_cl,
        root=int(root),
        object_roots=object_roots,
        node_base=node_base,
        left=left,
        right=right,
        parent=parent,
        obj=obj,
        is_volume=is_volume,
        is_face=is_face,
        S=S,
        A=A,
        frame=frame,
        caps=caps,
        box_lo=box_lo,
        box_hi=box_hi,
        fint_lo=fint_lo,
        fint_hi=fint_hi,
        gstart=gstart,
        gend=gend,
        gorder=gorder,
        gpos=gpos,
        cum_area=cum_area,
        tri=tri,
        area_normals=np.ascontiguousarray(scene.area_normals),
        normals=np.ascontiguousarray(scene.normals),
        cover_ptr=cover_ptr,
        cover_idx=cover_idx,
        coincident_tol=tol,
        seconds_hierarchy=t_h,
        seconds_attributes=t_a,
    )
