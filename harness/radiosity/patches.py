"""Gather patches: face clusters that share one set of final-gather rays.

A *patch* is a face cluster node of the solver's hierarchy (:mod:`.volume`) whose world
bounding box has a diagonal of at most ``size`` and whose faces' unit normals all lie
within ``cone`` degrees of its mean normal ``n̄ = S / |S|``; the patches are the highest
such nodes (top-down from every object root), and a single face always is one, so a
large or folded face stays its own patch. Their faces are contiguous in the global face
order (``gstart:gend``), and every face of positive area lies in exactly one patch.

A patch ``g`` casts its rays from area-uniform points on its faces in cosine-weighted
directions about ``n̄`` (density ``(n̄ · d) / π``). Face ``f`` of the patch takes its
reflected irradiance from them, reweighted to its own normal by the linear,
self-normalised estimate::

    H_f = (n_f · V_g) / (n_f · W_g),   V_g = Σ_r L_r u_r,   W_g = Σ_r u_r,
    u_r = n̄ + (d_r − (n̄ · d_r) n̄) / max(n̄ · d_r, COS_FLOOR),

per channel, ``L_r`` the radiosity at ray ``r``'s hit (0 for an escaped or back hit).
Without the floor, ``(π/R) Σ_r L_r d_r / (n̄ · d_r)`` is the unbiased irradiance vector
at the patch, and ``n_f ·`` it the irradiance of a plane of normal ``n_f``; the floor
bounds the tangential weight of grazing rays (a log-divergent variance otherwise). The
ratio makes a uniform ``L`` exact at every face whatever the weights (the furnace fixed
point), and ``n̄ · u_r = 1``: a one-face patch's ``H_f`` is the plain mean of its rays,
the per-face gather. Rays that leave below their origin face's plane (``n_o · d ≤ 0``,
possible where ``n_o ≠ n̄``) are dropped from both sums. A patch's faces see its rays'
shadowing as a whole: the cone and the size bound how far that is from their own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from harness.mesh import Mesh
from harness.radiosity.reference_rays import Coincident, trace_first_hits
from harness.radiosity.volume import SceneNodes
from harness.rays import RayScene, normal_offset, offset_origins, step_distance
from harness.sampling import paired_strata, triangle_point

COS_FLOOR = 0.1
"""Least ``n̄ · d`` in the tangential weight of a ray (module docstring)."""
PATCH_BOOST = 64
"""Largest area multiplier ``k_g`` of a patch's first light samples
(:func:`~harness.radiosity.reference_rays.ray_counts` over the patches, ``k_g =
(A_g / Ā)^(2/3)`` with ``Ā`` the mean patch area, the allocation that minimises the
area-weighted error for equal per-sample variances): the few large faces of a room, many
times a statue patch's area, get their share (measurements: CHANGELOG.md). The gather's
rays follow the variances too (:func:`~harness.radiosity.reference_rays.waterfill`)."""
RAYS_PER_BLOCK = 1 << 20
"""Rays traced per batch (whole patches per batch; results do not depend on it)."""


@dataclass(frozen=True, eq=False)
class Patches:
    """A partition of the faces into gather patches.

    Attributes
    ----------
    node : (G,) int64
        Global node id of each patch.
    start, end : (G,) int64
        Its range of global face positions (:attr:`SceneNodes.gorder`).
    area : (G,) float64
        Its area, scene units².
    normal : (G, 3) float64
        Its unit mean normal ``n̄``.
    of_face : (F,) int64
        Patch of each face.
    order : (F,) int64
        Face at each global position (:attr:`SceneNodes.gorder`).
    cum_area : (F + 1,) float64
        Cumulative face area over global positions (:attr:`SceneNodes.cum_area`).
    """

    node: np.ndarray
    start: np.ndarray
    end: np.ndarray
    area: np.ndarray
    normal: np.ndarray
    of_face: np.ndarray
    order: np.ndarray
    cum_area: np.ndarray


@numba.njit(cache=True)
def _select(  # noqa: PLR0913 (kernel on flat arrays)
    roots, left, right, is_face, lo, hi, gstart, gend, gorder, normals, S, size2, cos_cone
):
    out = []
    stack = list(roots[::-1])
    while len(stack):
        n = stack.pop()
        ok = is_face[n]
        if not ok:
            d2 = 0.0
            for k in range(3):
                d2 += (hi[n, k] - lo[n, k]) ** 2
            s = np.sqrt(S[n, 0] ** 2 + S[n, 1] ** 2 + S[n, 2] ** 2)
            ok = d2 <= size2 and s > 0.0
            if ok:
                for p in range(gstart[n], gend[n]):
                    f = gorder[p]
                    c = (normals[f, 0] * S[n, 0] + normals[f, 1] * S[n, 1]) + normals[f, 2] * S[
                        n, 2
                    ]
                    zero = normals[f, 0] == 0.0 and normals[f, 1] == 0.0 and normals[f, 2] == 0.0
                    if not zero and c < cos_cone * s:
                        ok = False
                        break
        if ok:
            out.append(n)
        else:
            stack.append(right[n])
            stack.append(left[n])
    return np.array(out, dtype=np.int64)


def make_patches(nodes: SceneNodes, size: float, cone_deg: float) -> Patches:
    """The highest nodes of diagonal ``<= size`` (scene units) and normal cone ``<= cone_deg``.

    ``size = 0`` makes every face its own patch (the per-face gather).
    """
    roots = np.asarray(nodes.object_roots, np.int64)
    sel = _select(
        roots, nodes.left, nodes.right, nodes.is_face, nodes.box_lo, nodes.box_hi,
        nodes.gstart, nodes.gend, nodes.gorder, nodes.normals, nodes.S,
        float(size) ** 2 if size > 0 else -1.0, float(np.cos(np.radians(cone_deg))),
    )  # fmt: skip
    sel = sel[np.argsort(nodes.gstart[sel], kind="stable")]
    start, end = nodes.gstart[sel], nodes.gend[sel]
    at_pos = np.repeat(np.arange(len(sel)), end - start)
    first = np.minimum.reduceat(nodes.gorder, start) if len(sel) else start
    rank = np.empty(len(sel), np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(sel))
    sel = sel[np.argsort(first, kind="stable")]
    start, end = nodes.gstart[sel], nodes.gend[sel]
    area = nodes.cum_area[end] - nodes.cum_area[start]
    S = nodes.S[sel]
    norm = np.linalg.norm(S, axis=1, keepdims=True)
    normal = np.where(norm > 0, S / np.where(norm > 0, norm, 1.0), 0.0)
    one = end - start == 1
    normal[one] = nodes.normals[nodes.gorder[start[one]]]
    of_face = np.empty(len(nodes.gorder), np.int64)
    of_face[nodes.gorder] = rank[at_pos]
    return Patches(sel, start, end, area, normal, of_face, nodes.gorder, nodes.cum_area)


def one_face_patches(
    patches: Patches, faces: np.ndarray, areas: np.ndarray, normals: np.ndarray
) -> Patches:
    """The given faces each as a patch of its own (the other faces in none).

    Parameters
    ----------
    patches : Patches
        Of the scene (for its global face order).
    faces : (k,) int64
    areas : (F,) float64
    normals : (F, 3) float64

    Returns
    -------
    Patches
        Patch ``i`` is ``faces[i]``; ``node`` is -1 and ``of_face`` -1 off ``faces``.
    """
    pos = np.empty(len(patches.order), np.int64)
    pos[patches.order] = np.arange(len(patches.order))
    start = pos[faces]
    of_face = np.full(len(patches.order), -1, np.int64)
    of_face[faces] = np.arange(len(faces))
    return Patches(
        np.full(len(faces), -1, np.int64), start, start + 1, areas[faces], normals[faces],
        of_face, patches.order, patches.cum_area,
    )  # fmt: skip


def patch_points(
    tri: np.ndarray, patches: Patches, g: np.ndarray, st: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform points on patches: the first coordinate picks the face by area.

    Parameters
    ----------
    tri : (F, 3, 3) float64
        Faces to place the points on (the traced mesh's).
    patches : Patches
    g : (b,) int64
        Patches.
    st : (b, n, 2) float64
        Unit-square samples (:func:`~harness.sampling.paired_strata`); on a one-face patch
        they are the face's own (the per-face samplers' points).

    Returns
    -------
    points : (b * n, 3) float64
    face : (b * n,) int64
        Face of each point.
    """
    st = np.ascontiguousarray(st, dtype=np.float64)
    points = np.empty((st.shape[0] * st.shape[1], 3))
    face = np.empty(len(points), np.int64)
    _patch_points(
        np.ascontiguousarray(tri, dtype=np.float64), patches.cum_area, patches.order,
        patches.start[g], patches.end[g], st, points, face,
    )  # fmt: skip
    return points, face


@numba.njit(cache=True)
def _patch_points(tri, ca, order, start, end, st, points, face):
    """:func:`patch_points`: the face of cumulative area ``t = a0 + s (a1 − a0)`` (the last
    position within the patch whose cumulative area is at most ``t``), the point at ``s``
    rescaled within it."""
    n = st.shape[1]
    below_one = np.nextafter(1.0, 0.0)
    for i in range(len(start)):
        lo, hi = start[i], end[i]
        a0, a1 = ca[lo], ca[hi]
        for j in range(n):
            k = i * n + j
            s = st[i, j, 0]
            pos = lo
            if hi - lo > 1:
                t = a0 + s * (a1 - a0)
                a, b = lo, hi - 1
                while a < b:
                    m = (a + b + 1) // 2
                    if ca[m] <= t:
                        a = m
                    else:
                        b = m - 1
                pos = a
                fa = ca[pos + 1] - ca[pos]
                s = min(max((t - ca[pos]) / (fa if fa > 0 else 1.0), 0.0), below_one)
            f = order[pos]
            face[k] = f
            triangle_point(tri[f], s, st[i, j, 1], points[k])


@numba.njit(cache=True)
def _cosine_rays(nb, uv, cs, face_normals, cos_floor, dirs, u, keep):
    """Cosine-weighted directions about each patch's ``n̄`` (``nb[i]``, from the unit-square
    samples ``uv[i]``; ``cs[i, j]`` = ``√u (cos φ, sin φ)``, ``φ = 2π v``, numpy's), their
    weight vectors ``u_r`` (module docstring), and whether each leaves above its origin
    face (``face_normals``, one row per ray)."""
    n = uv.shape[1]
    e1 = np.empty(3)
    e2 = np.empty(3)
    ax = np.empty(3)
    for i in range(nb.shape[0]):
        x, y, z = nb[i, 0], nb[i, 1], nb[i, 2]
        ax[:] = 0.0
        ax[0 if abs(x) < 0.9 else 1] = 1.0
        e1[0] = y * ax[2] - z * ax[1]
        e1[1] = z * ax[0] - x * ax[2]
        e1[2] = x * ax[1] - y * ax[0]
        ln = np.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
        for a in range(3):
            e1[a] /= ln
        e2[0] = y * e1[2] - z * e1[1]
        e2[1] = z * e1[0] - x * e1[2]
        e2[2] = x * e1[1] - y * e1[0]
        for j in range(n):
            k = i * n + j
            up = np.sqrt(max(0.0, 1.0 - uv[i, j, 0]))
            c, sn = cs[i, j, 0], cs[i, j, 1]
            for a in range(3):
                dirs[k, a] = c * e1[a] + sn * e2[a] + up * nb[i, a]
            ln = np.sqrt(dirs[k, 0] ** 2 + dirs[k, 1] ** 2 + dirs[k, 2] ** 2)
            for a in range(3):
                dirs[k, a] /= ln
            cb = dirs[k, 0] * x + dirs[k, 1] * y + dirs[k, 2] * z
            w = max(cb, cos_floor)
            for a in range(3):
                u[k, a] = nb[i, a] + (dirs[k, a] - cb * nb[i, a]) / w
            fn = face_normals[k]
            keep[k] = dirs[k, 0] * fn[0] + dirs[k, 1] * fn[1] + dirs[k, 2] * fn[2] > 0.0


def patch_hits(
    rays: RayScene,
    mesh: Mesh,
    patches: Patches,
    counts: np.ndarray,
    rng: np.random.Generator,
    coincident: Coincident | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Cast every patch's rays (module docstring) and record their first hits.

    Parameters
    ----------
    rays : RayScene
    mesh : Mesh
        The traced (normalised) mesh.
    patches : Patches
    counts : (G,) int64
        Rays per patch (0: none).
    rng : Generator
    coincident : Coincident, optional

    Returns
    -------
    hits : (R,) int32
        Front-hit face, or negative (escaped, back, or dropped below its origin face).
    offsets : (G + 1,) int64
        Patch ``g``'s rays at ``offsets[g]:offsets[g + 1]``.
    u : (R, 3) float64
        The rays' weight vectors ``u_r`` (zero for dropped rays).
    cast : int
    """
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    hits = np.full(offsets[-1], -3, np.int32)
    u_all = np.zeros((offsets[-1], 3))
    mesh_tri, mesh_normals = mesh.triangles, mesh.normals
    launch, step = normal_offset(mesh), step_distance(mesh)
    total = 0
    for c in np.unique(counts[counts > 0]):
        group = np.flatnonzero(counts == c)
        block = max(1, RAYS_PER_BLOCK // int(c))
        for b0 in range(0, len(group), block):
            g = group[b0 : b0 + block]
            n = int(c)
            pts, face = patch_points(mesh_tri, patches, g, paired_strata(rng, len(g), n))
            uv = paired_strata(rng, len(g), n)
            rad, phi = np.sqrt(uv[..., 0]), 2.0 * np.pi * uv[..., 1]
            cs = np.stack([rad * np.cos(phi), rad * np.sin(phi)], -1)
            dirs, u = np.empty((len(g) * n, 3)), np.empty((len(g) * n, 3))
            keep = np.empty(len(g) * n, np.bool_)
            fn = mesh_normals[face]
            _cosine_rays(
                np.ascontiguousarray(patches.normal[g]), uv, cs, fn, COS_FLOOR, dirs, u, keep
            )
            idx = (offsets[g, None] + np.arange(n)).ravel()
            if not keep.all():  # rays below their origin face (a patch of several faces)
                k = np.flatnonzero(keep)
                pts, fn, dirs, face, u, idx = pts[k], fn[k], dirs[k], face[k], u[k], idx[k]
            origins = offset_origins(pts, fn, dirs, launch)
            h, cast = trace_first_hits(rays, mesh_normals, origins, dirs, face, step, coincident)
            hits[idx] = h
            u_all[idx] = u
            total += cast
    return hits, offsets, u_all, total


@numba.njit(cache=True)
def patch_weights(offsets, u, start, end, gorder, normals, out):
    """``out[f] = n_f · W_g`` of the module docstring for every face of every patch.

    Parameters
    ----------
    offsets : (G + 1,) int64
    u : (R, 3) float64
    start, end : (G,) int64
    gorder : (F,) int64
    normals : (F, 3) float64
    out : (F,) float64
        Written for the patches' faces (the rays' weights do not change between passes).
    """
    W = np.empty(3)
    for g in range(len(start)):
        W[:] = 0.0
        for k in range(offsets[g], offsets[g + 1]):
            for a in range(3):
                W[a] += u[k, a]
        for p in range(start[g], end[g]):
            f = gorder[p]
            out[f] = normals[f, 0] * W[0] + normals[f, 1] * W[1] + normals[f, 2] * W[2]


@numba.njit(cache=True)
def patch_irradiance(hits, offsets, u, w, R, start, end, gorder, normals, out):  # noqa: PLR0913
    """``out[f]`` = ``H_f`` of the module docstring for every face of every patch.

    Parameters
    ----------
    hits : (R,) int32
    offsets : (G + 1,) int64
    u : (R, 3) float64
    w : (F,) float64
        ``n_f · W_g`` per face (:func:`patch_weights`).
    R : (F, 3) float64
        Radiosity gathered at the hits.
    start, end : (G,) int64
    gorder : (F,) int64
    normals : (F, 3) float64
    out : (F, 3) float64
        Written for the patches' faces.
    """
    V = np.empty((3, 3))
    for g in range(len(start)):
        if end[g] - start[g] == 1:  # n_f = n̄ and n̄ · u_r = 1: n_f · V is the plain sum
            f = gorder[start[g]]
            wf = w[f]
            s0 = s1 = s2 = 0.0
            for k in range(offsets[g], offsets[g + 1]):
                j = hits[k]
                if j >= 0:
                    s0 += R[j, 0]
                    s1 += R[j, 1]
                    s2 += R[j, 2]
            out[f, 0] = max(0.0, s0 / wf) if wf > 0.0 else 0.0
            out[f, 1] = max(0.0, s1 / wf) if wf > 0.0 else 0.0
            out[f, 2] = max(0.0, s2 / wf) if wf > 0.0 else 0.0
            continue
        V[:] = 0.0
        for k in range(offsets[g], offsets[g + 1]):
            j = hits[k]
            if j >= 0:
                for c in range(3):
                    for a in range(3):
                        V[c, a] += R[j, c] * u[k, a]
        for p in range(start[g], end[g]):
            f = gorder[p]
            wf = w[f]
            for c in range(3):
                v = normals[f, 0] * V[c, 0] + normals[f, 1] * V[c, 1] + normals[f, 2] * V[c, 2]
                out[f, c] = max(0.0, v / wf) if wf > 0.0 else 0.0
