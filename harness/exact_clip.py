"""Convex polygons in the plane: clipping by linear functions and subtraction (float64).

The exact VPA (:mod:`harness.exact`) needs three operations on convex polygons,
held as vertex arrays ``xs``, ``ys`` (counter-clockwise, ``n`` used entries):

* :func:`clip_keep`: the part where a linear function is positive. The function
  is given by its values at the vertices (a half-plane's signed distance, or a
  depth difference); its zero crossing on an edge is interpolated from those
  values, so a crossing is computed once and shared by the pieces on both sides.
* :func:`subtract`: a list of disjoint convex polygons minus one convex region
  ``H`` given as an intersection of half-planes: each polygon meeting ``H`` is cut
  along ``H``'s lines in turn, the part outside each line is kept and the rest
  carried on; what is left at the end lies inside ``H`` and is dropped. Polygons
  outside ``H``'s box, or wholly on the outer side of one of its lines, are copied
  unchanged. Each polygon of a list carries its area and box, so a copied one costs
  no arithmetic.
* :func:`area`: the shoelace formula, relative to the first vertex.

Pieces of area at most ``tiny`` are dropped (slivers from cuts through shared
vertices and edges; they would only multiply the pieces).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, inline="always")
def area(xs, ys, n):
    """Signed area of the polygon ``xs[:n], ys[:n]`` (positive counter-clockwise)."""
    if n < 3:
        return 0.0
    x0, y0 = xs[0], ys[0]
    s = 0.0
    for i in range(1, n - 1):
        s += (xs[i] - x0) * (ys[i + 1] - y0) - (xs[i + 1] - x0) * (ys[i] - y0)
    return 0.5 * s


@numba.njit(cache=True, nogil=True, inline="always")
def clip_keep(buf, n):
    """The part of the convex polygon ``buf[0, :n], buf[1, :n]`` where the linear function
    with vertex values ``buf[4, :n]`` is >= 0, into ``buf[2], buf[3]`` (capacity ``n + 1``;
    rows of one array, as views would cost refcounts in the callers' loops). Returns its
    vertex count (the result may have no area: callers drop such pieces by area)."""
    m = 0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        si, sj = buf[4, i], buf[4, j]
        if si >= 0.0:
            buf[2, m], buf[3, m] = buf[0, i], buf[1, i]
            m += 1
        if (si > 0.0 and sj < 0.0) or (si < 0.0 and sj > 0.0):
            t = si / (si - sj)
            buf[2, m] = buf[0, i] + t * (buf[0, j] - buf[0, i])
            buf[3, m] = buf[1, i] + t * (buf[1, j] - buf[1, i])
            m += 1
    return m


@numba.njit(cache=True, nogil=True, inline="always")
def _split(xs, ys, n, vals, ix, iy, qx, qy):
    """Both sides of a convex polygon cut where ``vals`` (vertex values of a linear function)
    changes sign: ``vals >= 0`` into ``ix, iy``, ``vals <= 0`` into ``qx, qy``; returns both
    counts. A crossing point is computed once and goes to both sides."""
    m_in = m_out = 0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        si, sj = vals[i], vals[j]
        if si >= 0.0:
            ix[m_in], iy[m_in] = xs[i], ys[i]
            m_in += 1
        if si <= 0.0:
            qx[m_out], qy[m_out] = xs[i], ys[i]
            m_out += 1
        if (si > 0.0 and sj < 0.0) or (si < 0.0 and sj > 0.0):
            t = si / (si - sj)
            x = xs[i] + t * (xs[j] - xs[i])
            y = ys[i] + t * (ys[j] - ys[i])
            ix[m_in], iy[m_in] = x, y
            qx[m_out], qy[m_out] = x, y
            m_in += 1
            m_out += 1
    return m_in, m_out


@numba.njit(cache=True, nogil=True, inline="always")
def _append(out, start, n_out, xs, ys, n):
    """Append a polygon to the flat list ``out`` (2, cap) with offsets ``start``, growing
    both as needed; returns them."""
    if n_out + 2 > len(start):
        grown = np.empty(2 * len(start), np.int64)
        grown[: n_out + 1] = start[: n_out + 1]
        start = grown
    s = start[n_out]
    if s + n > out.shape[1]:
        grown2 = np.empty((2, 2 * (s + n)))
        grown2[:, :s] = out[:, :s]
        out = grown2
    out[0, s : s + n] = xs[:n]
    out[1, s : s + n] = ys[:n]
    start[n_out + 1] = s + n
    return out, start


@numba.njit(cache=True, nogil=True, inline="always")
def _keep(dst, n_out, xs, ys, n, a, box):
    """Append a polygon with its area ``a`` and box ``box`` (x0, x1, y0, y1) to the flat
    list ``dst = (out, start, oarea, obox)`` (``oarea`` (cap,), ``obox`` (cap, 4)), growing
    its arrays as needed; returns it."""
    out, start, oarea, obox = dst
    out, start = _append(out, start, n_out, xs, ys, n)
    if n_out >= len(oarea):
        cap = len(start)
        grown = np.empty(cap)
        grown[:n_out] = oarea[:n_out]
        oarea = grown
        grown2 = np.empty((cap, 4))
        grown2[:n_out] = obox[:n_out]
        obox = grown2
    oarea[n_out] = a
    for k in range(4):
        obox[n_out, k] = box[k]
    return out, start, oarea, obox


@numba.njit(cache=True, nogil=True, inline="always")
def box_of(xs, ys, n, box):
    """The box (x0, x1, y0, y1) of ``xs[:n], ys[:n]`` into ``box`` (4,)."""
    box[0], box[1], box[2], box[3] = xs[0], xs[0], ys[0], ys[0]
    for i in range(1, n):
        box[0], box[1] = min(box[0], xs[i]), max(box[1], xs[i])
        box[2], box[3] = min(box[2], ys[i]), max(box[3], ys[i])


@numba.njit(cache=True, nogil=True, inline="always")
def subtract(src, n_poly, region, dst, tiny, scratch):
    """Polygons ``0..n_poly-1`` of the flat list ``src = (poly, pstart, parea, pbox)``
    (vertices ``poly`` (2, cap), offsets ``pstart``, areas ``parea`` and boxes ``pbox``
    (cap, 4)) minus the convex region ``region = (hp, hn, hbox)``: ``{A x + B y + C >= 0}``
    over the rows ``(A, B, C)`` of ``hp[:hn]``, whose part in the polygons lies in the box
    ``hbox`` (x0, x1, y0, y1); into the flat list ``dst`` of the same form (its arrays grown
    if needed). ``scratch`` (8, S) is working space (a larger one is made if a polygon
    needs it). Returns ``dst, n_out, area_out``.

    The region is given by its lines, not its vertices: a short edge between two nearly
    coincident vertices would give a line of arbitrary direction. Inlined into its callers
    (a call passes and returns a dozen arrays, which cost more than the small cases)."""
    poly, pstart, parea, pbox = src
    hp, hn, hbox = region
    cap = 8
    for p in range(n_poly):
        cap = max(cap, pstart[p + 1] - pstart[p] + hn + 2)
    if cap > scratch.shape[1]:
        scratch = np.empty((8, 2 * cap))
    cx, cy, ix, iy = scratch[0], scratch[1], scratch[2], scratch[3]
    qx, qy, vals, box = scratch[4], scratch[5], scratch[6], scratch[7]
    dst[1][0] = 0
    n_out = 0
    total = 0.0
    for p in range(n_poly):
        s0, s1 = pstart[p], pstart[p + 1]
        n = s1 - s0
        if (
            pbox[p, 1] <= hbox[0] or pbox[p, 0] >= hbox[1]
            or pbox[p, 3] <= hbox[2] or pbox[p, 2] >= hbox[3]
        ):  # fmt: skip
            dst = _keep(dst, n_out, poly[0, s0:s1], poly[1, s0:s1], n, parea[p], pbox[p])
            n_out += 1
            total += parea[p]
            continue
        cx[:n] = poly[0, s0:s1]
        cy[:n] = poly[1, s0:s1]
        whole = True
        for e in range(hn):
            lo = hi = 0.0
            for i in range(n):
                vals[i] = hp[e, 0] * cx[i] + hp[e, 1] * cy[i] + hp[e, 2]
                lo, hi = min(lo, vals[i]), max(hi, vals[i])
            if lo >= 0.0:  # wholly on the inner side of this line
                continue
            if hi <= 0.0:  # wholly outside the region
                if whole:
                    a = parea[p]
                    box[:4] = pbox[p]
                else:
                    a = area(cx, cy, n)
                    box_of(cx, cy, n, box)
                dst = _keep(dst, n_out, cx, cy, n, a, box)
                n_out += 1
                total += a
                break
            whole = False
            m_in, m_out = _split(cx, cy, n, vals, ix, iy, qx, qy)
            a_out = area(qx, qy, m_out)
            if a_out > tiny:
                box_of(qx, qy, m_out, box)
                dst = _keep(dst, n_out, qx, qy, m_out, a_out, box)
                n_out += 1
                total += a_out
            if area(ix, iy, m_in) <= tiny:
                break
            n = m_in
            cx[:n] = ix[:n]
            cy[:n] = iy[:n]
    return dst, n_out, total
