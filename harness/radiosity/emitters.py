"""A scene's emitters for light sampling, and their exact unoccluded light at points.

The unoccluded direct irradiance at a point is ``Σ_j E_j F(x, j)`` over the emitter
triangles, ``F`` Lambert's point-to-triangle form factor with its clipping rule
(:mod:`harness.radiosity.kernels`). The emitter triangles are also grouped into polygons:
the triangles of one plane, front normal and emission (a ceiling light's ``n²``
triangles are one square), each given by its boundary loops. For a point in front of a
polygon's plane the triangles' sum is the loops' sum, each loop clipped to the receiver's
half-space as a triangle is (:func:`~harness.radiosity.kernels.polygon_form_factor`: the
2×2 ceiling light's 24 triangle edges become its 4 sides); behind it, nothing; within
:data:`PLANE_TOLERANCE` of its plane or on one of its faces, its triangles are summed one
by one. The two agree to rounding (``tests/test_emitters.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from harness.radiosity.kernels import point_form_factor, polygon_form_factor
from harness.radiosity.scene import Scene

PLANE_TOLERANCE = 1e-9
"""A point nearer a polygon's plane than this times the polygon's diameter takes the
per-triangle sum (whose side test is per triangle)."""
COLLINEAR = 1e-13
"""Boundary edges in a row are merged when the sine of their angle is at most this."""


@dataclass(frozen=True, eq=False)
class Emitters:
    """A scene's emitter faces for light sampling (traced mesh's units), and their polygons.

    Attributes
    ----------
    faces : (m,) int64
    tri : (m, 3, 3) float64
    normals, emission : (m, 3) float64
    cdf : (m,) float64
        Cumulative emitter area.
    members : (m,) int64
        Emitter indices by polygon: polygon ``p``'s are ``members[tri_ptr[p]:tri_ptr[p+1]]``.
    tri_ptr, poly_ptr : (P + 1,) int64
    loops : (V, 3) float64
        Corners of the boundary loops, loop ``k`` ``loops[loop_ptr[k]:loop_ptr[k+1]]``,
        polygon ``p``'s the loops ``poly_ptr[p] … poly_ptr[p+1] − 1``.
    loop_ptr : (L + 1,) int64
    poly_normal, poly_emission : (P, 3) float64
    poly_offset, poly_tol : (P,) float64
        Plane ``n · y = offset`` and the side tolerance (:data:`PLANE_TOLERANCE` × diameter).
    """

    faces: np.ndarray
    tri: np.ndarray
    normals: np.ndarray
    emission: np.ndarray
    cdf: np.ndarray
    members: np.ndarray
    tri_ptr: np.ndarray
    loops: np.ndarray
    loop_ptr: np.ndarray
    poly_ptr: np.ndarray
    poly_normal: np.ndarray
    poly_emission: np.ndarray
    poly_offset: np.ndarray
    poly_tol: np.ndarray


def emitters_of(scene: Scene) -> Emitters | None:
    """The emitters of ``scene``, faces of positive area and emission (None if none)."""
    em = np.flatnonzero((scene.emission.max(axis=1) > 0) & (scene.areas > 0))
    if not len(em):
        return None
    m = scene.mesh
    tri = np.ascontiguousarray(m.triangles[em])
    normals = np.ascontiguousarray(m.normals[em])
    emission = np.ascontiguousarray(scene.emission[em])
    return Emitters(em, tri, normals, emission, np.cumsum(m.areas[em]),
                    *_polygons(tri, normals, emission))  # fmt: skip


def _polygons(tri: np.ndarray, normals: np.ndarray, emission: np.ndarray) -> tuple:
    """The polygons of :class:`Emitters` (its fields from ``members`` on).

    Triangles group by their normal and plane offset rounded to 12 digits and their exact
    emission (a group split by the rounding only costs speed); a group's boundary loops
    are :func:`_loops`.
    """
    scale = max(float(np.abs(tri).max()), 1e-300)
    offset = np.einsum("ij,ij->i", normals, tri[:, 0])
    key = np.column_stack([np.round(normals, 12), np.round(offset / scale, 12), emission])
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    members = np.argsort(group, kind="stable")
    tri_ptr = np.searchsorted(group[members], np.arange(group.max() + 2))
    corners, loop_ptr, poly_ptr, pn, pe, po, pt = [], [0], [0], [], [], [], []
    for p in range(len(tri_ptr) - 1):
        js = members[tri_ptr[p] : tri_ptr[p + 1]]
        for loop in _loops(tri[js]):
            corners.extend(loop)
            loop_ptr.append(len(corners))
        poly_ptr.append(len(loop_ptr) - 1)
        n = normals[js[0]]
        pn.append(n)
        pe.append(emission[js[0]])
        po.append(float(n @ tri[js[0], 0]))
        pt.append(PLANE_TOLERANCE * float(np.ptp(tri[js].reshape(-1, 3), axis=0).max()))
    return (
        members.astype(np.int64), tri_ptr.astype(np.int64),
        np.array(corners, dtype=np.float64).reshape(-1, 3), np.array(loop_ptr, np.int64),
        np.array(poly_ptr, np.int64), np.array(pn), np.array(pe), np.array(po), np.array(pt),
    )  # fmt: skip


def _loops(tri: np.ndarray) -> list[list[np.ndarray]]:
    """Closed boundary loops (lists of corners) of coplanar triangles (k, 3, 3), wound as
    they are: a directed edge met both ways cancels (a shared edge), what is left is cut
    into closed walks (every corner has as many edges in as out), and a corner where the
    walk goes straight on (:data:`COLLINEAR`) is dropped."""
    point: dict[bytes, np.ndarray] = {}
    count: dict[tuple[bytes, bytes], int] = {}
    for t in tri:
        for i in range(3):
            a, b = t[i].tobytes(), t[(i + 1) % 3].tobytes()
            point[a], point[b] = t[i], t[(i + 1) % 3]
            if count.get((b, a), 0):
                count[(b, a)] -= 1
            else:
                count[(a, b)] = count.get((a, b), 0) + 1
    out_of: dict[bytes, list[bytes]] = {}
    for (a, b), c in count.items():
        out_of.setdefault(a, []).extend([b] * c)
    loops = []
    for start in list(out_of):
        while out_of[start]:
            walk, v = [start], out_of[start].pop()
            while v != start:
                walk.append(v)
                v = out_of[v].pop()
            corners = [point[k] for k in walk]
            keep = [
                c for i, c in enumerate(corners)
                if not _collinear(corners[i - 1], c, corners[(i + 1) % len(corners)])
            ]  # fmt: skip
            if len(keep) >= 3:
                loops.append(keep)
    return loops


def _collinear(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> bool:
    u, v = b - a, c - b
    return float(u @ v) > 0 and np.linalg.norm(np.cross(u, v)) <= COLLINEAR * float(
        np.linalg.norm(u) * np.linalg.norm(v)
    )


@numba.njit(cache=True)
def _unoccluded(  # noqa: PLR0913 (kernel on flat arrays)
    points, normals, own, etri, enorm, eface, emission, members, tri_ptr, loops, loop_ptr,
    poly_ptr, pnorm, pemit, poff, ptol, out,
):  # fmt: skip
    phi = np.empty(3)
    for i in range(len(points)):
        x, nx = points[i], normals[i]
        s0 = s1 = s2 = 0.0
        for p in range(len(tri_ptr) - 1):
            side = pnorm[p, 0] * x[0] + pnorm[p, 1] * x[1] + pnorm[p, 2] * x[2] - poff[p]
            if side < -ptol[p]:
                continue  # behind the polygon: every triangle gives 0
            whole = side > ptol[p]
            for k in range(tri_ptr[p], tri_ptr[p + 1]):
                if eface[members[k]] == own[i]:
                    whole = False
            if whole:
                f = polygon_form_factor(loops, loop_ptr, poly_ptr[p], poly_ptr[p + 1], x, nx, phi)
                s0 += pemit[p, 0] * f
                s1 += pemit[p, 1] * f
                s2 += pemit[p, 2] * f
                continue
            for k in range(tri_ptr[p], tri_ptr[p + 1]):
                j = members[k]
                if eface[j] == own[i]:
                    continue
                f = point_form_factor(etri[j], enorm[j], x, nx, phi)
                s0 += emission[j, 0] * f
                s1 += emission[j, 1] * f
                s2 += emission[j, 2] * f
        out[i, 0] = s0
        out[i, 1] = s1
        out[i, 2] = s2


def unoccluded_light(
    lights: Emitters, points: np.ndarray, normals: np.ndarray, own: np.ndarray, out: np.ndarray
) -> None:
    """Unoccluded direct irradiance ``Σ_j E_j F(x, j)`` at points (module docstring).

    Parameters
    ----------
    lights : Emitters
    points, normals : (n, 3) float64
        Receiver points and their unit normals.
    own : (n,) int64
        Face each point lies on (an emitter face equal to it is skipped), or -1.
    out : (n, 3) float64
        Written with the irradiance; a point counts only in front of an emitter's plane.
    """
    L = lights
    _unoccluded(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(normals, dtype=np.float64), np.asarray(own, dtype=np.int64),
        L.tri, L.normals, L.faces, L.emission, L.members, L.tri_ptr, L.loops, L.loop_ptr,
        L.poly_ptr, L.poly_normal, L.poly_emission, L.poly_offset, L.poly_tol, out,
    )  # fmt: skip
