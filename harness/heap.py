"""Addressable binary min-heap of (key, item) with tolerant key comparison, in flat arrays.

``hk[h]``, ``hi[h]`` are the key and the item at heap position ``h``; ``pos[item]`` is the
position of ``item`` (-1 once removed). Items are ints ``0 .. n-1``. A changed key moves its
item in place (:func:`heap_set`), so the heap never holds stale entries.

Keys within :data:`RTOL` / :data:`ATOL` of each other tie, and ties go to the smaller item
(:func:`less`): the face cluster hierarchy (:mod:`harness.hierarchy`) keys dual edges by
their merge cost, and costs equal in exact arithmetic (symmetric meshes) then compare equal
however they round, so its tree does not change with a rotation, translation or scale.
"""

from __future__ import annotations

import numba

#: Keys closer than ``RTOL·max(|k1|, |k2|) + ATOL`` tie (then the smaller item wins), so that
#: costs equal in exact arithmetic (symmetric meshes) compare equal however they round. A
#: translation by 1e6 moves a normalised vertex by ~1e-10, which changes the costs of small
#: faces by up to ~1e-7 relative; 1e-6 covers that (measured on the procedural models).
RTOL = 1e-6
ATOL = 1e-9


@numba.njit(cache=True)
def less(k1, i1, k2, i2):
    """``(k1, i1)`` before ``(k2, i2)``: the key smaller beyond the tolerance, else the item."""
    tol = RTOL * max(abs(k1), abs(k2)) + ATOL
    if k1 < k2 - tol:
        return True
    if k1 > k2 + tol:
        return False
    return i1 < i2


@numba.njit(cache=True)
def sift_up(hk, hi, pos, h):
    """Move the entry at position ``h`` up to its place."""
    k, item = hk[h], hi[h]
    while h > 0:
        up = (h - 1) >> 1
        if not less(k, item, hk[up], hi[up]):
            break
        hk[h], hi[h] = hk[up], hi[up]
        pos[hi[h]] = h
        h = up
    hk[h], hi[h] = k, item
    pos[item] = h


@numba.njit(cache=True)
def sift_down(hk, hi, pos, h, size):
    """Move the entry at position ``h`` down to its place among the first ``size``."""
    k, item = hk[h], hi[h]
    while True:
        c = 2 * h + 1
        if c >= size:
            break
        if c + 1 < size and less(hk[c + 1], hi[c + 1], hk[c], hi[c]):
            c += 1
        if not less(hk[c], hi[c], k, item):
            break
        hk[h], hi[h] = hk[c], hi[c]
        pos[hi[h]] = h
        h = c
    hk[h], hi[h] = k, item
    pos[item] = h


@numba.njit(cache=True)
def heap_remove(hk, hi, pos, item, size):
    """Remove ``item``; returns the new size."""
    h = pos[item]
    pos[item] = -1
    size -= 1
    if h != size:
        k_old = hk[h]
        hk[h], hi[h] = hk[size], hi[size]
        if less(hk[h], hi[h], k_old, item):
            sift_up(hk, hi, pos, h)
        else:
            sift_down(hk, hi, pos, h, size)
    return size


@numba.njit(cache=True)
def heap_set(hk, hi, pos, item, key, size):
    """Change the key of ``item`` (in the heap) to ``key``."""
    h = pos[item]
    old = hk[h]
    hk[h] = key
    if less(key, item, old, item):
        sift_up(hk, hi, pos, h)
    else:
        sift_down(hk, hi, pos, h, size)


@numba.njit(cache=True)
def heap_push(hk, hi, pos, item, key, size):
    """Insert ``item``; returns the new size."""
    hk[size], hi[size] = key, item
    sift_up(hk, hi, pos, size)
    return size + 1


@numba.njit(cache=True)
def heapify(hk, hi, pos, size):
    """Make the first ``size`` entries a heap and fill ``pos``."""
    for h in range(size):
        pos[hi[h]] = h
    for h in range(size // 2 - 1, -1, -1):
        sift_down(hk, hi, pos, h, size)
