"""Compiled kernels of the solver's sweep: gather over links, push-pull, per-face output.

The rules they implement (energy-consistent push by :func:`flux_share`, the leaf rules,
the per-face sharing of a leaf's flux) are described in :mod:`harness.radiosity.solver`.
"""

from __future__ import annotations

import numba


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


@numba.njit(cache=True)
def push_pull(sol, tree, geom, material, flux, B, mode):
    """Top-down push (clipped per channel), leaf radiosity, bottom-up pull over ``sol``.

    ``sol`` lists the solution nodes in descending id order (parents first).

    ``tree = (parent, left, right, expanded, is_volume, obj)``, ``geom = (S, A, fint)``
    per node, ``material = (E, rho)`` per object, ``flux = (Iown, Itot, Pown, Ptot, Pd)``
    per node (``Itot``, ``Ptot`` written), ``B`` (N, 3) written; ``Pd`` (N, 3): flux a
    leaf receives besides its links' (the direct light evaluated at its faces).
    """
    _push(sol, tree, geom, flux)
    _pull(sol, tree, geom, material, flux, B, mode)


@numba.njit(cache=True)
def _push(sol, tree, geom, flux):
    """Top-down: each node's total flux and irradiance vector, its own plus its parent's share."""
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
                wl = max(
                    Itot[p, ch, 0] * S[l, 0] + Itot[p, ch, 1] * S[l, 1] + Itot[p, ch, 2] * S[l, 2],
                    0.0,
                )
                wr = max(
                    Itot[p, ch, 0] * S[r, 0] + Itot[p, ch, 1] * S[r, 1] + Itot[p, ch, 2] * S[r, 2],
                    0.0,
                )
                wc = wl if c == l else wr
                Ptot[c, ch] += flux_share(Ptot[p, ch], wc, wl + wr, A[c], A[l] + A[r])
                if wc > 0:
                    for j in range(3):
                        Itot[c, ch, j] += Itot[p, ch, j]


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
def face_output(leaves, nodes, faces, material, flux, mode, out):
    """Per-face radiosity ``Bf`` and irradiance ``Hf`` of the solution leaves (solver doc).

    ``nodes = (gstart, gend, gorder, A, fint, obj)`` per node, ``faces = (an, areas, Df)``
    per face (area-weighted normal, area, ``Df`` (F, 3): irradiance besides its leaf's
    links', its direct light), ``material = (E, rho)`` per object, ``flux = (Itot, Ptot)``
    per node; ``out = (Bf, Hf, leaf_of)`` per face, written.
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
                f = gorder[p]
                d = (
                    Itot[c, ch, 0] * an[f, 0]
                    + Itot[c, ch, 1] * an[f, 1]
                    + Itot[c, ch, 2] * an[f, 2]
                )
                sw += max(d, 0.0)
            e, r, fi = E[o, ch], rho[o, ch], fint[c]
            aext = A[c] * (1.0 - fi)
            for p in range(gstart[c], gend[c]):
                f = gorder[p]
                leaf_of[f] = c
                d = (
                    Itot[c, ch, 0] * an[f, 0]
                    + Itot[c, ch, 1] * an[f, 1]
                    + Itot[c, ch, 2] * an[f, 2]
                )
                h = 0.0
                if areas[f] > 0:
                    h = flux_share(phi, max(d, 0.0), sw, areas[f], A[c]) / areas[f]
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
