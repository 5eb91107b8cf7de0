"""Final gather: each face's irradiance from the converged solution, face by face.

The hierarchical solution gives a link's flux to a whole receiver node, shared among
the node's faces by its irradiance vector and areas (:mod:`.solver`), and a leaf's
internal light by ``F_int``; both assume the faces of a node see the source alike. The
gather re-evaluates, once, the irradiance of every face ``f`` from the sources it is
linked to (the links of its solution leaf and of all its ancestors, both directions,
and the leaf itself for its internal light):

* ``m`` points ``x_k`` on ``f`` (R2 sequence, area-uniform), the same for all of ``f``'s
  sources, so that in a closed, unoccluded scene the point form factors of the sources
  sum to exactly 1 at each ``x_k``;
* a source node ``s`` is visited down its hierarchy while ``f`` is near it (box distance
  below :data:`NEAR` times its box diagonal or ``f``'s radius), nodes wholly behind
  ``f``'s plane skipped; a single face is taken exactly, a far node by ``m`` area-uniform
  points ``y_k`` whose face ``g`` gives ``(A_s / A_g) F(x_k ← g)``, ``F`` the exact
  unoccluded point-to-triangle form factor (Lambert, :func:`~.kernels.lambert_vector`);
* visibility of ``x_k → y_k`` by a ray that ignores only ``f`` and ``g`` (the source's and
  receiver's own clusters shadow like any other surface), coincident covers as in
  :mod:`.links`.

Each visible pair becomes a fixed coefficient, ``H_f = Σ coef B_g``, and
:func:`gather_passes` iterates ``B = E + ρ H`` on them from the solver's per-face
radiosity. The estimate per pair is bounded, unlike the links' 1/r² point kernel.
"""

from __future__ import annotations

import numba
import numpy as np

from harness.radiosity.coincident import on_faces
from harness.radiosity.kernels import lambert_vector
from harness.radiosity.links import _R2_1, _R2_2, _point, _u01
from harness.radiosity.volume import SceneNodes
from harness.sampling import triangle_point

_SALT = 0x5EED5EED
"""Hash key of a receiving face's own points (shared by all its sources)."""
NEAR = 1.0
"""A source node is sampled as a whole when the receiving face's centroid is at least this
many times its box diagonal (and the face's radius) away from its box; nearer, its children
are visited, down to single faces (exact Lambert)."""


@numba.njit(cache=True)
def _box_dist2(x, lo, hi):
    d2 = 0.0
    for j in range(3):
        if x[j] < lo[j]:
            d2 += (lo[j] - x[j]) ** 2
        elif x[j] > hi[j]:
            d2 += (x[j] - hi[j]) ** 2
    return d2


@numba.njit(cache=True)
def _in_front(f, c, tri, normals, box_lo, box_hi):
    """Some corner of node c's box lies strictly in front of face f's plane."""
    best = -np.inf
    for q in range(8):
        d = 0.0
        for j in range(3):
            v = box_hi[c, j] if (q >> j) & 1 else box_lo[c, j]
            d += (v - tri[f, 0, j]) * normals[f, j]
        best = max(best, d)
    return best > 1e-9 * (box_hi[c] - box_lo[c]).max()


@numba.njit(cache=True)
def _centre_radius(tri, f, cen):
    """Face ``f``'s centroid (into ``cen``) and its distance to the farthest corner."""
    for j in range(3):
        cen[j] = (tri[f, 0, j] + tri[f, 1, j] + tri[f, 2, j]) / 3.0
    rf = 0.0
    for q in range(3):
        d = 0.0
        for j in range(3):
            d += (tri[f, q, j] - cen[j]) ** 2
        rf = max(rf, np.sqrt(d))
    return rf


@numba.njit(cache=True)
def _pairs(f, s, n, m, seed, groups, faces, out):
    """Write the ``m`` sample pairs of face ``f`` and source node ``s`` at row ``n`` on."""
    gstart, gend, gorder, cum = groups
    tri, _, areas = faces
    out_x, out_y, out_f, out_g, out_w = out
    h1 = _u01(seed, f, _SALT, 0)
    h2 = _u01(seed, f, _SALT, 1)
    h3 = _u01(seed, s, f, 2)
    h4 = _u01(seed, s, f, 3)
    tot = cum[gend[s]] - cum[gstart[s]]
    for k in range(m):
        u1 = (h1 + k * _R2_1) % 1.0
        u2 = (h2 + k * _R2_2) % 1.0
        triangle_point(tri[f], u1, u2, out_x[n])
        v1 = (h3 + k * _R2_1) % 1.0
        v2 = (h4 + k * _R2_2) % 1.0
        g = _point(s, v1, v2, gstart, gend, gorder, cum, tri, out_y[n])
        out_f[n] = f
        out_g[n] = g
        ag = areas[g]
        out_w[n] = tot / ag / m if (ag > 0 and g != f) else 0.0
        n += 1
    return n


@numba.njit(cache=True)
def _walk(links, m, seed, tree, groups, faces, out, fill):
    """Sample pairs of directed links ``src[i] → rcv[i]`` for i in [lo, hi) (module doc).

    ``links = (src, rcv, lo, hi)``; ``tree = (left, right, is_face, box_lo, box_hi)`` the
    scene nodes' children and boxes; ``groups = (gstart, gend, gorder, cum)`` their face
    ranges and cumulative face areas; ``faces = (tri, normals, areas)``; ``out = (x, y, f,
    g, w)`` the pairs' rows, written only with ``fill`` (else only counted).
    """
    src, rcv, lo, hi = links
    left, right, is_face, box_lo, box_hi = tree
    gstart, gend, gorder, _ = groups
    tri, normals, areas = faces
    near = NEAR
    n = 0
    stack = np.empty(256, np.int64)
    cen = np.empty(3)
    for i in range(lo, hi):
        s0, c = src[i], rcv[i]
        for p in range(gstart[c], gend[c]):
            f = gorder[p]
            if areas[f] <= 0:
                continue
            rf = _centre_radius(tri, f, cen)
            top = 0
            stack[0] = s0
            top = 1
            while top > 0:
                top -= 1
                s = stack[top]
                if not _in_front(f, s, tri, normals, box_lo, box_hi):
                    continue
                diag2 = 0.0
                for j in range(3):
                    diag2 += (box_hi[s, j] - box_lo[s, j]) ** 2
                far = _box_dist2(cen, box_lo[s], box_hi[s]) >= near * near * diag2 + 0.0
                far = far and np.sqrt(_box_dist2(cen, box_lo[s], box_hi[s])) > near * rf
                if not (is_face[s] or far) and top + 2 <= len(stack):
                    stack[top] = left[s]
                    stack[top + 1] = right[s]
                    top += 2
                    continue
                if not fill:
                    n += m
                    continue
                n = _pairs(f, s, n, m, seed, groups, faces, out)
    return n


@numba.njit(cache=True)
def _coefficients(x, f, g, w, vis, tri, normals):
    """Per sample pair, its weight times the point form factor (zero where hidden)."""
    out = np.zeros(len(f))
    vec = np.zeros(3)
    for n in range(len(f)):
        if w[n] <= 0.0 or not vis[n]:
            continue
        ff_, gg = f[n], g[n]
        lambert_vector(tri[gg], normals[gg], x[n], normals[ff_], vec)
        F = vec[0] * normals[ff_, 0] + vec[1] * normals[ff_, 1] + vec[2] * normals[ff_, 2]
        out[n] = w[n] * F if F > 0.0 else 0.0
    return out


@numba.njit(cache=True)
def _apply(f, g, coef, B, H):
    H[:] = 0.0
    for n in range(len(f)):
        for ch in range(3):
            H[f[n], ch] += coef[n] * B[g[n], ch]


def final_gather(nodes: SceneNodes, rays, to_unit, step: float, src: np.ndarray,
                 rcv: np.ndarray, areas: np.ndarray, m: int,
                 seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:  # fmt: skip
    """Sample pairs of the final gather over directed links ``src → rcv`` (module docstring).

    Parameters
    ----------
    src, rcv : (L,) int64
        Directed links (a link in both directions, leaf self-terms as ``(c, c)``).
    m : int
        Sample pairs per (face, link).

    Returns
    -------
    f, g, coef : (P,) int64, int64, float64
        Receiving face, source face and weight of each visible sample pair:
        ``H_f = Σ coef B_g`` over the pairs of ``f`` (:func:`gather_passes`).
    rays : int
    """
    from harness.radiosity.linkvis import Segments, visibility

    F = len(areas)
    face_node = np.full(F, -1, np.int64)
    fn = np.flatnonzero(nodes.is_face)
    face_node[nodes.gorder[nodes.gstart[fn]]] = fn
    parts = []
    tree = (nodes.left, nodes.right, nodes.is_face, nodes.box_lo, nodes.box_hi)
    groups = (nodes.gstart, nodes.gend, nodes.gorder, nodes.cum_area)
    faces = (nodes.tri, nodes.normals, areas)
    e3, e1 = np.empty((0, 3)), np.empty(0, np.int64)
    cast = 0
    lo = 0
    per = max(1, len(src) // 64)
    while lo < len(src):
        hi = min(lo + per, len(src))
        links = (src, rcv, lo, hi)
        empty = (e3, e3, e1, e1, np.empty(0))
        n = _walk(links, m, seed, tree, groups, faces, empty, False)
        x = np.empty((n, 3))
        y = np.empty((n, 3))
        ff = np.empty(n, np.int64)
        gg = np.empty(n, np.int64)
        w = np.empty(n)
        _walk(links, m, seed, tree, groups, faces, (x, y, ff, gg, w), True)
        vis = np.zeros(n, bool)
        ii = np.flatnonzero(w > 0)
        if len(ii):
            seg = Segments(x[ii], y[ii], face_node[ff[ii]], face_node[gg[ii]],
                           nodes.normals[ff[ii]], nodes.normals[gg[ii]])  # fmt: skip
            v, _, _, c, _ = visibility(rays, nodes, to_unit, seg, step)
            vis[ii] = v
            cast += c
        if len(nodes.cover_idx) and n:
            cov = on_faces(x, ff, nodes.cover_ptr, nodes.cover_idx, nodes.tri,
                           nodes.coincident_tol)  # fmt: skip
            vis &= cov < 0
        coef = _coefficients(x, ff, gg, w, vis, nodes.tri, nodes.normals)
        keep = coef > 0
        parts.append((ff[keep], gg[keep], coef[keep]))
        lo = hi
    f_all = np.concatenate([p[0] for p in parts]) if parts else e1
    g_all = np.concatenate([p[1] for p in parts]) if parts else e1
    c_all = np.concatenate([p[2] for p in parts]) if parts else np.empty(0)
    return f_all, g_all, c_all, cast


def gather_passes(f: np.ndarray, g: np.ndarray, coef: np.ndarray, B: np.ndarray,
                  E: np.ndarray, rho: np.ndarray, passes: int, tol: float):  # fmt: skip
    """Jacobi passes ``B ← E + ρ H(B)`` on the fixed gather pairs, from the solver's ``B``.

    Returns ``B``, ``H`` (F, 3) and the number of passes made (at most ``passes``; fewer
    once the largest change is at most ``tol`` times the largest radiosity).
    """
    H = np.zeros_like(B)
    done = 0
    for _ in range(max(int(passes), 1)):
        _apply(f, g, coef, B, H)
        new = E + rho * H
        change = float(np.abs(new - B).max()) / max(float(new.max()), 1e-300)
        B = new
        done += 1
        if change <= tol:
            break
    return B, H, done
