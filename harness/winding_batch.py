"""The winding diagnosis of many (cluster, direction) pairs, compiled and threaded.

:func:`diagnose_exceptions` runs the same computation
compiled and threaded over (cluster, direction) pairs, without chaining the
boundary into loops (the region areas need only its directed edges; the
winding of a sample point is taken as front − back layers, Stokes), and adds
the VPA of the cluster alone from the same sample points: a front face counts
``a_f·ω / n²`` for each of its points on which it is the nearest layer (the
stratified estimator with deterministic points; no ray offsets).
"""

from __future__ import annotations

import logging

import numba
import numpy as np
import pandas as pd

from harness.errors import HarnessError
from harness.mesh import Mesh
from harness.tree import ClusterTree
from harness.winding import (
    AREA_TOL,
    _boundary_segments,
    _slab_areas,
    check_pairs,
    projected_segments,
    projection_basis,
    run_pairs,
)
from harness.winding_layers import _layer_counts, _subtriangle_barycentrics

log = logging.getLogger(__name__)

#: Per-pair float results of :func:`_diagnose_batch`, in column order.
BATCH_FLOATS = (
    "s_dot_w",
    "signed_area",
    "nonzero_area",
    "area_w_ge_2",
    "excess_w_ge_2",
    "silhouette_area",
    "visible_area",
    "covered_w_pos_area",
    "vpa_layers",
)
#: Per-pair integer results of :func:`_diagnose_batch`, in column order.
BATCH_INTS = ("max_winding", "min_winding", "n_boundary_edges", "n_samples")


@numba.njit(cache=True, inline="always")
def _region_terms(p0, p1, a_tot, out_f, out_i):
    """The exact region areas of the projected boundary p0→p1 into ``out_f[1:5]``
    (signed, non-zero, w ≥ 2, Σ_{w≥2}(w − 1)α) and ``out_i[0:3]`` (max, min w, edges)."""
    n_e = p0.shape[0]
    signed = nonzero = ge2 = over = 0.0
    w_max = w_min = 0
    if n_e:
        reg = _slab_areas(p0, p1)
        tol = AREA_TOL * max(a_tot, 1e-300)
        for k in range(reg.shape[0]):
            wk = k - n_e
            if wk == 0 or not reg[k] > tol:
                continue
            signed += wk * reg[k]
            nonzero += reg[k]
            w_max, w_min = max(w_max, wk), min(w_min, wk)
            if wk >= 2:
                ge2 += reg[k]
                over += (wk - 1) * reg[k]
    out_f[1], out_f[2], out_f[3], out_f[4] = signed, nonzero, ge2, over
    out_i[0], out_i[1], out_i[2] = w_max, w_min, n_e


@numba.njit(cache=True, inline="always")
def _projected_faces(vertices, fv, proj, areas, ids, frame):
    """Projected corners (n, 3, 2), corner depths (n, 3) and facing sign (n,) of the faces
    ``fv`` (0 where edge-on), with the number of faces not edge-on."""
    u, v, w = frame[0], frame[1], frame[2]
    n = fv.shape[0]
    tri = np.empty((n, 3, 2))
    depth = np.empty((n, 3))
    sign = np.zeros(n, np.int64)
    n_live = 0
    for i in range(n):
        for c in range(3):
            x = vertices[fv[i, c]]
            tri[i, c, 0] = x[0] * u[0] + x[1] * u[1] + x[2] * u[2]
            tri[i, c, 1] = x[0] * v[0] + x[1] * v[1] + x[2] * v[2]
            depth[i, c] = x[0] * w[0] + x[1] * w[1] + x[2] * w[2]
        if abs(proj[i]) > 1e-15 * areas[ids[i]]:
            sign[i] = 1 if proj[i] > 0 else -1
            n_live += 1
    return tri, depth, sign, n_live


@numba.njit(cache=True, inline="always")
def _sample_points(tri, sign, n_live, bary):
    """The ``bary`` points (k_s, 3) of every face not edge-on, and the face of each."""
    k_s = bary.shape[0]
    pts = np.empty((n_live * k_s, 2))
    owner = np.empty(n_live * k_s, np.int64)
    q = 0
    for i in range(tri.shape[0]):
        if sign[i] == 0:
            continue
        for s in range(k_s):
            for d in range(2):
                pts[q, d] = bary[s, 0] * tri[i, 0, d] + bary[s, 1] * tri[i, 1, d]
                pts[q, d] += bary[s, 2] * tri[i, 2, d]
            owner[q] = i
            q += 1
    return pts, owner


@numba.njit(cache=True, inline="always")
def _sample_terms(proj, sign, k_s, owner, layers, out_f):
    """Silhouette, visible, covered areas and the VPA from the sample points' ``layers``
    (front, back, top) into ``out_f[5:9]``."""
    front, back, top = layers
    sil = vis = cov = vpa = 0.0
    for q in range(owner.shape[0]):
        i = owner[q]
        wt = abs(proj[i]) / k_s / max(front[q] + back[q], 1)
        ts = sign[top[q]] if top[q] >= 0 else 0
        sil += wt
        if ts > 0:
            vis += wt
        elif ts < 0 and front[q] - back[q] >= 1:
            cov += wt
        if sign[i] > 0 and top[q] == i:
            vpa += proj[i] / k_s
    out_f[5], out_f[6], out_f[7], out_f[8] = sil, vis, cov, vpa


@numba.njit(cache=True)
def _diagnose_one(vertices, faces, area_normals, areas, ids, frame, bary, out_f, out_i):
    """One pair of :func:`_diagnose_batch`: fill ``out_f`` (BATCH_FLOATS) and ``out_i``."""
    w = frame[2]
    n = ids.shape[0]
    fv = np.empty((n, 3), np.int64)
    a_tot = 0.0
    s_dot_w = 0.0
    proj = np.empty(n)
    for i in range(n):
        f = ids[i]
        fv[i] = faces[f]
        a_tot += areas[f]
        proj[i] = area_normals[f, 0] * w[0] + area_normals[f, 1] * w[1] + area_normals[f, 2] * w[2]
        s_dot_w += proj[i]
    out_f[0] = s_dot_w
    # Exact region areas of the projected algebraic boundary.
    src, dst = _boundary_segments(fv, vertices.shape[0])
    p0, p1 = projected_segments(vertices, src, dst, frame)
    _region_terms(p0, p1, a_tot, out_f, out_i)
    k_s = bary.shape[0]
    if k_s == 0 or n == 0:
        return
    # Layers over sample points (k_s per face, on every face that is not edge-on).
    tri, depth, sign, n_live = _projected_faces(vertices, fv, proj, areas, ids, frame)
    pts, owner = _sample_points(tri, sign, n_live, bary)
    _sample_terms(proj, sign, k_s, owner, _layer_counts(tri, sign, depth, pts), out_f)
    out_i[3] = pts.shape[0]


@numba.njit(cache=True, nogil=True)
def _diagnose_rows(mesh_arrays, tree_arrays, nodes, frames, bary, out_f, out_i, rows):
    """Pairs ``rows`` of :func:`diagnose_exceptions` into their rows of ``out_f``, ``out_i``;
    ``mesh_arrays = (vertices, faces, area_normals, areas)``, ``tree_arrays = (order, start,
    end)``.

    Releases the GIL, so threads can share the pairs; each pair is computed by the
    same sequential code whichever thread runs it. ``frames`` (P, 3, 3): rows u, v, ω.
    """
    vertices, faces, area_normals, areas = mesh_arrays
    order, start, end = tree_arrays
    for p in rows:
        c = nodes[p]
        ids = order[start[c] : end[c]]
        _diagnose_one(vertices, faces, area_normals, areas, ids, frames[p], bary,
                      out_f[p], out_i[p])  # fmt: skip


def diagnose_exceptions(
    mesh: Mesh,
    tree: ClusterTree,
    exceptions: pd.DataFrame,
    dirs: np.ndarray,
    samples: int = 2,
    direction_column: str = "direction",
) -> pd.DataFrame:
    """Winding diagnosis of many (cluster, direction) pairs, compiled and threaded.

    The same quantities as :func:`diagnose` without chaining the boundary into
    loops (the region areas need only its directed edges), plus the VPA of
    the cluster alone estimated from the same sample points.

    Parameters
    ----------
    mesh : Mesh
    tree : ClusterTree
    exceptions : DataFrame
        Columns ``cluster`` (node id) and ``direction`` (row of ``dirs``); other
        columns (e.g. ``dx``) are kept.
    dirs : (D, 3) float
    samples : int
        Each projected face is split into ``samples²`` sub-triangles, one point
        in each (as in :func:`diagnose`); 0 skips the sampled columns (NaN).
    direction_column : str
        Name of the direction-index column (e.g. ``dx_argmax`` for the
        per-cluster table of :func:`harness.pipeline.run_exceptions`).

    Returns
    -------
    DataFrame
        ``exceptions`` with columns added: ``max_winding``, ``min_winding``,
        ``has_w_ge_2``, ``area_w_ge_2``, ``excess_w_ge_2`` (Σ_{w≥2} (w − 1) α_j,
        exact), ``signed_area``, ``s_dot_w``, ``nonzero_area``,
        ``silhouette_area``, ``visible_area``, ``covered_w_pos_area`` (as in
        :class:`WindingDiagnosis`), ``vpa_layers`` (the stratified VPA of the
        cluster alone: Σ over front faces of a_f·ω × the fraction of the face's
        sample points on which it is the nearest layer; converges to the VPA
        as ``samples`` grows), ``n_boundary_edges``, ``n_samples``. Areas are
        in normalised mesh units (divide by the cluster's area to compare with Δx).
    """
    if samples < 0:
        raise HarnessError(f"samples must be >= 0, got {samples}")
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    cl, di = check_pairs(tree, exceptions, len(d), direction_column, "exceptions")
    frames = np.zeros((len(d), 3, 3))
    for k in np.unique(di):
        uv = projection_basis(d[k])
        frames[k] = [uv[0], uv[1], np.cross(uv[0], uv[1])]
    bary = _subtriangle_barycentrics(samples) if samples else np.zeros((0, 3))
    out_f = np.full((len(cl), len(BATCH_FLOATS)), np.nan)
    out_i = np.zeros((len(cl), len(BATCH_INTS)), np.int64)
    args = ((mesh.vertices, mesh.faces, mesh.area_normals, mesh.areas),
            (tree.order, tree.start, tree.end), cl, np.ascontiguousarray(frames[di]),
            np.ascontiguousarray(bary), out_f, out_i)  # fmt: skip
    run_pairs(_diagnose_rows, tree, cl, numba.get_num_threads(), args)
    out = exceptions.copy()
    for j, name in enumerate(BATCH_INTS):
        out[name] = out_i[:, j]
    for j, name in enumerate(BATCH_FLOATS):
        out[name] = out_f[:, j]
    out["has_w_ge_2"] = out["max_winding"] >= 2
    if not samples:
        out["n_samples"] = 0
    log.info("diagnosed %d exceptions, %d with w >= 2", len(out), int(out["has_w_ge_2"].sum()))
    return out
