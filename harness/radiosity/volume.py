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
* Coincident faces (:func:`coincident_faces`): where faces of two objects lie
  in one plane within :data:`COINCIDENT` of the scene diagonal, facing the same
  way, and overlap, the later object in the scene lies on top: it *covers* the
  earlier one's faces there. Rays cannot order such faces (float32 rounding
  picks one at random, differently for every ray), so the solver decides by
  this rule instead (:mod:`harness.radiosity.links`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

from harness.attributes import compute_attributes
from harness.config import HierarchyConfig
from harness.hierarchy import cached_hierarchy
from harness.mesh import from_arrays
from harness.radiosity.scene import Scene

log = logging.getLogger(__name__)

COINCIDENT = 1e-7
"""Faces whose planes agree within this fraction of the scene diagonal are coincident (the
ray re-cast step, :data:`harness.rays.STEP`, is the same fraction)."""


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


PARALLEL = 1e-4
"""Faces whose unit normals, and plane offsets over the scene diagonal, agree within this are
candidates for coincident faces (then checked by the distance of their corners)."""


_MIX = np.array([1, 1 << 13, 1 << 26, 1 << 39], np.int64)
"""Weights of a 4-D grid cell's integer coordinates in its int64 code (wrapping: equal cells
have equal codes; two cells sharing a code only add candidates)."""


def _code(c: np.ndarray) -> np.ndarray:
    """(n,) int64 codes of (n, 4) integer-valued float cell coordinates."""
    c = np.clip(c, -(2.0**62), 2.0**62).astype(np.int64)
    return c[:, 0] * _MIX[0] + c[:, 1] * _MIX[1] + c[:, 2] * _MIX[2] + c[:, 3] * _MIX[3]


def _in(a: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Whether each of the int64 ``a`` is in the sorted ``table`` (fast when that is small)."""
    if not len(table):
        return np.zeros(len(a), bool)
    bits = np.zeros(1 << 16, bool)  # a pre-check by a Fibonacci hash: most of ``a`` misses
    bits[(table * -7046029254386353131).view(np.uint64) >> np.uint64(48)] = True
    out = bits[(a * -7046029254386353131).view(np.uint64) >> np.uint64(48)]
    i = np.flatnonzero(out)
    out[i] = table[np.minimum(np.searchsorted(table, a[i]), len(table) - 1)] == a[i]
    return out


def _unique(a: np.ndarray) -> np.ndarray:
    """The sorted distinct values of the int64 ``a`` (``np.unique`` hashes: slower here)."""
    a = np.sort(a)
    keep = np.ones(len(a), bool)
    keep[1:] = a[1:] != a[:-1]
    return a[keep]


_CELL = 16.0
"""Grid cell width of :func:`_close_pairs`, over its grown radius (at least 2)."""


def _margin(r: float, x: np.ndarray) -> float:
    """``r`` grown past the rounding of the trees' test and of ``(x -+ m) / s`` (x: all keys)."""
    return r * (1.0 + 1e-3) + 16.0 * np.finfo(float).eps * float(np.abs(x).max())


def _cells(x: np.ndarray, m: float) -> np.ndarray:
    """(n,) int64 codes of the grid cells of the (n, 4) points ``x`` (:func:`_close_pairs`)."""
    return _code(np.floor(x / (_CELL * m)))


def _close_pairs(
    a: np.ndarray, b: np.ndarray, r: float, m: float, cb: np.ndarray, same: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, j) with ``a[i]``, ``b[j]`` within ``r``, as the k-d tree tests it.

    Only the rows of ``a`` whose grid cell grown by ``m`` (:func:`_margin` of all keys)
    meets the cell of a row of ``b``, and those rows of ``b``, go into the two trees
    (cells ``_CELL · m`` wide: every pair within ``r`` has both). ``same``: ``b`` is
    ``-a``, whose pairs are symmetric (those rows of ``b`` serve for ``a``).

    Parameters
    ----------
    a, b : (n, 4), (k, 4) float
    cb : (k,) int64
        ``_cells(b, m)``.

    Returns
    -------
    i, j : (p,) int64
    """
    s = _CELL * m
    lo = np.floor((a - m) / s)
    up = (np.floor((a + m) / s) > lo).astype(np.int64)  # also the next cell in that axis
    base, bits = _code(lo), up[:, 0] | up[:, 1] << 1 | up[:, 2] << 2 | up[:, 3] << 3
    rows, codes, split = [np.arange(len(a))], [base], np.flatnonzero(bits)
    for step in range(1, 16):  # the 2-16 cells around each row, by the axes stepped
        i = split[bits[split] & step == step]
        rows.append(i)
        codes.append(base[i] + _MIX[[k for k in range(4) if step >> k & 1]].sum())
    row, code = np.concatenate(rows), np.concatenate(codes)
    ua = _unique(code)
    if 8 * len(ua) < len(cb):  # few cells around a: look b's cells up in them
        hit = _unique(cb[_in(cb, ua)])
    else:
        both = np.sort(np.concatenate([ua, _unique(cb)]), kind="stable")  # a merge
        hit = both[:-1][both[1:] == both[:-1]]
    jb = np.flatnonzero(_in(cb, hit))
    ia = jb if same else np.flatnonzero(np.bincount(row[_in(code, hit)], minlength=len(a)))
    if not len(ia) or not len(jb):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    h = cKDTree(a[ia]).sparse_distance_matrix(cKDTree(b[jb]), r, output_type="ndarray")
    return ia[h["i"]], jb[h["j"]]


def coincident_faces(
    tri: np.ndarray, normals: np.ndarray, face_object: np.ndarray, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Candidate coincident faces: covers (same facing, a later object) and twins (facing back).

    Two faces are candidates when their planes agree: ``(L n, n·c)`` within
    ``PARALLEL · L`` (Euclidean, 4-D; ``L`` the faces' bounding-box diagonal, ``c`` the
    centroid; opposite normals and offsets for twins), the three corners of one lie
    within ``tol`` of the other's plane, and their bounding boxes grown by ``tol``
    overlap. Whether a given point lies on a candidate is decided per point
    (:func:`on_faces`).

    * A *cover* of face ``f`` faces the same way and belongs to a later object
      than ``f``'s: where it lies on ``f``, it is on top (module docstring).
    * A *twin* of ``f`` faces the other way (any object, also ``f``'s own): the
      two are the front and back of one sheet; a ray reaching ``f``'s back there
      reaches the twin's front.

    The plane keys within ``PARALLEL · L`` are found by k-d trees of only the faces that
    a grid of cells admits (:func:`_close_pairs`).

    Parameters
    ----------
    tri : (F, 3, 3) float
    normals : (F, 3) float
        Unit normals (zero for degenerate faces, which are never candidates).
    face_object : (F,) int
    tol : float
        Coincidence distance, the units of ``tri``.

    Returns
    -------
    cover_ptr, cover_idx, twin_ptr, twin_idx : int64
        CSR lists: the covers of face ``f`` are ``cover_idx[cover_ptr[f]:cover_ptr[f + 1]]``
        in increasing face id, likewise the twins.
    """
    F = len(tri)
    t0, t1, t2 = tri[:, 0], tri[:, 1], tri[:, 2]
    lo, hi = np.minimum(np.minimum(t0, t1), t2), np.maximum(np.maximum(t0, t1), t2)
    L = float(np.linalg.norm(hi.max(axis=0) - lo.min(axis=0))) if F else 0.0
    live = np.flatnonzero(np.linalg.norm(normals, axis=1) > 0.5)
    nl = normals[live]
    centre = ((t0 + t1 + t2) / 3.0)[live]  # tri.mean(axis=1), the same sum order
    key = np.column_stack([L * nl, np.einsum("ij,ij->i", nl, centre)])
    obj = face_object[live]

    r = 2.0 * PARALLEL * L
    covers, twins = [], []
    if len(live) and L > 0:
        m = _margin(r, key)
        cells = _cells(key, m)
        for o in np.unique(obj)[:-1]:  # pairs (f in object o, g in a later object)
            mine, other = np.flatnonzero(obj == o), np.flatnonzero(obj > o)
            if len(mine) <= len(other):  # grow the cells of the smaller side
                i, j = _close_pairs(key[mine], key[other], r, m, cells[other])
            else:
                j, i = _close_pairs(key[other], key[mine], r, m, cells[mine])
            covers.append(np.stack([live[mine[i]], live[other[j]]], axis=1))
        i, j = _close_pairs(key, -key, r, m, _cells(-key, m), same=True)
        twins = [np.stack([live[i], live[j]], axis=1)]

    def csr(parts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        p = np.concatenate([np.zeros((0, 2), np.int64), *parts])
        f, g = p[:, 0], p[:, 1]
        keep = (f != g) & np.all((lo[f] <= hi[g] + tol) & (lo[g] <= hi[f] + tol), axis=1)
        p, f, g = p[keep], f[keep], g[keep]
        # Corners of one within tol of the other's plane (either way round).
        d_fg = np.abs(np.einsum("pkj,pj->pk", tri[f] - tri[g][:, None, 0], normals[g])).max(1)
        d_gf = np.abs(np.einsum("pkj,pj->pk", tri[g] - tri[f][:, None, 0], normals[f])).max(1)
        p = p[np.minimum(d_fg, d_gf) <= tol]
        p = p[np.lexsort((p[:, 1], p[:, 0]))]
        ptr = np.zeros(F + 1, np.int64)
        np.add.at(ptr, p[:, 0] + 1, 1)
        return np.cumsum(ptr), np.ascontiguousarray(p[:, 1], dtype=np.int64)

    return (*csr(covers), *csr(twins))


@numba.njit(cache=True)
def on_faces(points, faces, ptr, idx, tri, tol):
    """The last candidate face (highest id) that each point lies on, or -1.

    Parameters
    ----------
    points : (n, 3) float64
        Points on (or near) their faces.
    faces : (n,) int64
        The face of each point (-1: none, result -1).
    ptr, idx : int64
        CSR candidate lists per face (:func:`coincident_faces`).
    tri : (F, 3, 3) float64
        In the units of ``points``.
    tol : float
        A point lies on a candidate when within ``tol`` of its plane and inside it (edges
        included).

    Returns
    -------
    (n,) int64
    """
    n = len(faces)
    out = np.full(n, -1, np.int64)
    nrm = np.empty(3)
    for i in range(n):
        f = faces[i]
        if f < 0:
            continue
        for q in range(ptr[f], ptr[f + 1]):
            g = idx[q]
            e1 = tri[g, 1] - tri[g, 0]
            e2 = tri[g, 2] - tri[g, 0]
            nrm[0] = e1[1] * e2[2] - e1[2] * e2[1]
            nrm[1] = e1[2] * e2[0] - e1[0] * e2[2]
            nrm[2] = e1[0] * e2[1] - e1[1] * e2[0]
            ln = np.sqrt(nrm[0] ** 2 + nrm[1] ** 2 + nrm[2] ** 2)
            if ln <= 0.0:
                continue
            h = 0.0
            for k in range(3):
                h += (points[i, k] - tri[g, 0, k]) * nrm[k] / ln
            if abs(h) > tol:
                continue
            inside = True
            for j in range(3):
                a0 = tri[g, j]
                a1 = tri[g, (j + 1) % 3]
                ex, ey, ez = a1[0] - a0[0], a1[1] - a0[1], a1[2] - a0[2]
                px = points[i, 0] - a0[0]
                py = points[i, 1] - a0[1]
                pz = points[i, 2] - a0[2]
                cx = ey * pz - ez * py
                cy = ez * px - ex * pz
                cz = ex * py - ey * px
                if cx * nrm[0] + cy * nrm[1] + cz * nrm[2] < 0.0:
                    inside = False
                    break
            if inside:
                out[i] = g
    return out


def coincident_tol(vertices: np.ndarray) -> float:
    """:data:`COINCIDENT` times the diagonal of the vertices' bounding box."""
    if not len(vertices):
        return 0.0
    return COINCIDENT * float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))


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
