"""A leaf's VPA in the shared-ray engine, written once for the engine and the statistics.

A single face never hides its own samples (the walk skips the ray's own face), so the
VPA of a leaf is the sum of its visible samples' ``(a_f·ω)⁺ / K``: all ``K`` of them when
``a_f·ω > 0``, none otherwise. The engine (:mod:`harness.vpa.engine`) keeps no leaf rows:
it computes them with :func:`leaf_vpa` where its subtree sums need them, and so does the
statistics kernel (:func:`harness.stats_kernels.fused_block`), with the same operations in
the same order as the rays' ``+w`` they stand for.
"""

from __future__ import annotations

import numba


@numba.njit(cache=True, _nrt=False)
def area_dot(a, f, w):
    """``a[f]·w``: face ``f``'s projected area along ``w`` (``a``: (F, 3) area normals)."""
    return a[f, 0] * w[0] + a[f, 1] * w[1] + a[f, 2] * w[2]


@numba.njit(cache=True, _nrt=False)
def leaf_vpa(a, f, w, k):
    """VPA and visible-sample count of the leaf of face ``f`` (row ``f`` of the area normals
    ``a``) along ``w`` with ``k`` samples per face: ``0 + w/k + ... + w/k`` (``k`` terms, one
    per ray, in ray order) and ``k`` for a front face, ``0.0, 0`` otherwise."""
    d = area_dot(a, f, w)
    if not d > 0.0:
        return 0.0, 0
    x = d / k
    v = 0.0
    for _ in range(k):
        v += x
    return v, k
