"""Compiled kernels of the solver's sweep: gather over links, push-pull, per-face output.

The rules they implement (energy-consistent push by :func:`flux_share`, the leaf rules,
the per-face sharing of a leaf's flux) are described in :mod:`harness.radiosity.solver`.
A part's weight in its node's split is its SUPA along the irradiance vector,
``(I · S)⁺``, unless weights are given: :class:`ExactSplit` (the solver's
``split_vpa="exact"``) gives each part its exact visible projected area within the node
along ``I`` (:func:`harness.exact_layers.face_visible_fraction`), times ``|I|``.
"""

from __future__ import annotations

import numba
import numpy as np

from harness.exact_layers import face_visible_fraction


@numba.njit(cache=True)
def gather_flux(a, b, Tab, Tba, Kab, Kba, B, I, P):
    """Per link and channel: flux ``P`` and irradiance vector ``I`` of both ends, from ``B``."""
    for i in range(len(a)):
        for ch in range(3):
            ba = B[a[i], ch]
            bb = B[b[i], ch]
            P[b[i], ch] += ba * Kab[i]
            P[a[i], ch] += bb * Kba[i]
            for j in range(3):
                I[b[i], ch, j] += ba * Tab[i, j]
                I[a[i], ch, j] += bb * Tba[i, j]


@numba.njit(cache=True)
def _leaf_b(phi, E, rho, A, fint, mode):
    if mode == 0:
        aext = A * (1.0 - fint)
        return E + rho * phi / aext if aext > 0 else E
    if A <= 0:
        return E
    if mode == 1:
        return (E + rho * phi / A) / (1.0 - rho * fint)
    return E + rho * phi / A


NO_WEIGHTS = np.zeros((0, 3))
"""Weights argument meaning "SUPA along the irradiance vector" (module doc)."""


@numba.njit(cache=True)
def push_pull(sol, tree, geom, material, flux, B, mode, W):
    """Top-down push (clipped per channel), leaf radiosity, bottom-up pull over ``sol``.

    ``sol`` lists the solution nodes in descending id order (parents first).

    ``tree = (parent, left, right, expanded, is_volume, obj)``, ``geom = (S, A, fint)``
    per node, ``material = (E, rho)`` per object, ``flux = (Iown, Itot, Pown, Ptot, Pd)``
    per node (``Itot``, ``Ptot`` written), ``B`` (N, 3) written; ``Pd`` (N, 3): flux a
    leaf receives besides its links' (the direct light evaluated at its faces); ``W``
    (N, 3) each node's weight in its parent's split, or :data:`NO_WEIGHTS` (SUPA).
    """
    _push(sol, tree, geom, flux, W)
    _pull(sol, tree, geom, material, flux, B, mode)


@numba.njit(cache=True)
def _push(sol, tree, geom, flux, W):
    """Top-down: each node's total flux and irradiance vector, its own plus its parent's
    share (``W`` as :func:`push_pull`)."""
    parent, left, right, _, is_volume, _ = tree
    S, A, _ = geom
    Iown, Itot, Pown, Ptot, _ = flux
    for c in sol:
        p = parent[c]
        for ch in range(3):
            Ptot[c, ch] = Pown[c, ch]
            for j in range(3):
                Itot[c, ch, j] = Iown[c, ch, j]
        if p >= 0 and not is_volume[p]:
            l, r = left[p], right[p]
            for ch in range(3):
                if W.shape[0] > 0:
                    wl, wr = W[l, ch], W[r, ch]
                else:
                    wl = max(_dot(Itot[p, ch], S[l]), 0.0)
                    wr = max(_dot(Itot[p, ch], S[r]), 0.0)
                wc = wl if c == l else wr
                Ptot[c, ch] += flux_share(Ptot[p, ch], wc, wl + wr, A[c], A[l] + A[r])
                if wc > 0:
                    for j in range(3):
                        Itot[c, ch, j] += Itot[p, ch, j]


@numba.njit(cache=True)
def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@numba.njit(cache=True)
def _pull(sol, tree, geom, material, flux, B, mode):
    """Bottom-up: leaf radiosity from its flux, a parent's the area mean of its children's."""
    _, left, right, expanded, _, obj = tree
    _, A, fint = geom
    E, rho = material
    Ptot, Pd = flux[3], flux[4]
    for idx in range(len(sol) - 1, -1, -1):
        c = sol[idx]
        if expanded[c]:
            l, r = left[c], right[c]
            for ch in range(3):
                if A[c] > 0:
                    B[c, ch] = (B[l, ch] * A[l] + B[r, ch] * A[r]) / A[c]
                else:
                    B[c, ch] = 0.5 * (B[l, ch] + B[r, ch])
        else:
            o = obj[c]
            for ch in range(3):
                phi = Ptot[c, ch] + Pd[c, ch]
                B[c, ch] = _leaf_b(phi, E[o, ch], rho[o, ch], A[c], fint[c], mode)


@numba.njit(cache=True)
def flux_share(phi, w, w_sum, area, a_sum):
    """Share of flux ``phi`` of a part with clipped vector flux ``w`` and area ``area``.

    The parts of a node (its two children, or a leaf's faces) with clipped vector
    fluxes ``w_i = (I · S_i)⁺`` (summing to ``w_sum``) and areas ``A_i`` (summing to
    ``a_sum``) share ``phi`` as ``phi w_i / w_sum`` when ``phi <= w_sum`` (as the vector
    says, scaled down), else ``w_i + (phi − w_sum) A_i / a_sum`` (the excess, light the
    vector sum cancelled, by area). The shares sum to ``phi``; none exceeds the part's own
    vector flux plus its area times the node's mean irradiance.
    """
    if phi <= 0.0:
        return 0.0
    if phi <= w_sum:
        return phi * w / w_sum
    if a_sum > 0:
        return w + (phi - w_sum) * area / a_sum
    return w


@numba.njit(cache=True)
def face_output(leaves, nodes, faces, material, flux, mode, out, wf):
    """Per-face radiosity ``Bf`` and irradiance ``Hf`` of the solution leaves (solver doc).

    ``nodes = (gstart, gend, gorder, A, fint, obj)`` per node, ``faces = (an, areas, Df)``
    per face (area-weighted normal, area, ``Df`` (F, 3): irradiance besides its leaf's
    links', its direct light), ``material = (E, rho)`` per object, ``flux = (Itot, Ptot)``
    per node; ``out = (Bf, Hf, leaf_of)`` per face, written; ``wf`` (F, 3) each face's
    weight in its leaf's split, or :data:`NO_WEIGHTS` (SUPA, ``(I · a_f)⁺``).
    """
    gstart, gend, gorder, A, fint, obj = nodes
    an, areas, Df = faces
    E, rho = material
    Itot, Ptot = flux
    Bf, Hf, leaf_of = out
    for c in leaves:
        o = obj[c]
        for ch in range(3):
            phi = Ptot[c, ch]
            sw = 0.0
            for p in range(gstart[c], gend[c]):
                sw += _face_w(Itot[c, ch], an, wf, gorder[p], ch)
            e, r, fi = E[o, ch], rho[o, ch], fint[c]
            aext = A[c] * (1.0 - fi)
            for p in range(gstart[c], gend[c]):
                f = gorder[p]
                leaf_of[f] = c
                h = 0.0
                if areas[f] > 0:
                    w = _face_w(Itot[c, ch], an, wf, f, ch)
                    h = flux_share(phi, w, sw, areas[f], A[c]) / areas[f]
                h += Df[f, ch]
                if mode == 0:
                    H = h * A[c] / aext if aext > 0 else 0.0
                    b = e + r * H
                elif mode == 1:
                    b = (e + r * h) / (1.0 - r * fi)
                    H = h + fi * b
                else:
                    H = h
                    b = e + r * H
                Bf[f, ch] = b
                Hf[f, ch] = H


@numba.njit(cache=True)
def _face_w(I, an, wf, f, ch):
    """Weight of face ``f`` in its leaf's split (``wf`` as :func:`face_output`)."""
    if wf.shape[0] > 0:
        return wf[f, ch]
    return max(_dot(I, an[f]), 0.0)


class ExactSplit:
    """Split weights from exact visible projected areas (module doc), for one scene.

    Each part of a node ``c`` (its children, or a leaf's faces) weighs
    ``|I| Σ_f (a_f · d)⁺ v_f`` over its faces, ``d = I / |I|`` the node's irradiance
    vector per channel and ``v_f`` the exact visible fraction of face ``f`` among ``c``'s
    faces along ``d``: the parts' weights sum to ``c``'s exact VPA times ``|I|``, and the
    shares of :func:`flux_share` still sum to the node's flux. Faces that all face ``d``
    unhidden (a flat cluster) weigh exactly their SUPA. Python-level: per sweep one
    visibility pass per expanded node and channel, meant for small scenes (ablation).
    """

    def __init__(self, mesh, nodes) -> None:
        self.mesh, self.nodes = mesh, nodes
        depth = np.zeros(nodes.n_nodes, np.int64)
        up = nodes.parent.copy()
        while (up >= 0).any():
            depth += up >= 0
            up = np.where(up >= 0, nodes.parent[np.maximum(up, 0)], -1)
        self.depth = depth

    def part_weights(self, c: int, I: np.ndarray) -> np.ndarray:
        """Weights (n,) of node ``c``'s faces (global positions ``gstart..gend``) along
        ``I`` (3,)."""
        n = self.nodes
        f = n.gorder[n.gstart[c] : n.gend[c]]
        size = float(np.sqrt(I @ I))
        if not size > 0.0:
            return np.zeros(len(f))
        d = I / size
        vis = face_visible_fraction(self.mesh, f, d)
        return size * np.maximum(n.area_normals[f] @ d, 0.0) * vis

    def push_pull(self, sol, tree, geom, material, flux, B, mode) -> None:
        """:func:`push_pull` with exact weights: the push one tree depth at a time, each
        level's children weighed from their parent's final irradiance vector."""
        n = self.nodes
        expanded, Itot = tree[3], flux[1]
        W = np.zeros((n.n_nodes, 3))
        d = self.depth[sol]
        for k in np.unique(d):
            level = sol[d == k]
            _push(level, tree, geom, flux, W)
            for p in level[expanded[level]]:
                l, r, s0 = n.left[p], n.right[p], n.gstart[p]
                for ch in range(3):
                    w = self.part_weights(p, Itot[p, ch])
                    W[l, ch] = w[n.gstart[l] - s0 : n.gend[l] - s0].sum()
                    W[r, ch] = w[n.gstart[r] - s0 : n.gend[r] - s0].sum()
        _pull(sol, tree, geom, material, flux, B, mode)

    def face_weights(self, leaves: np.ndarray, Itot: np.ndarray) -> np.ndarray:
        """Weights (F, 3) of the faces of ``leaves`` in their leaf's split (other faces 0)."""
        n = self.nodes
        wf = np.zeros((len(n.gorder), 3))
        for c in leaves:
            f = n.gorder[n.gstart[c] : n.gend[c]]
            for ch in range(3):
                wf[f, ch] = self.part_weights(c, Itot[c, ch])
        return wf
