"""Coincident faces (harness.radiosity.coincident.coincident_faces) against a brute-force oracle
of their definition, on a scene where covers are searched from either side, and against the
former k-d tree search of every face (bit for bit) on rooms with statues, sheets, coincident
objects and plane keys on both sides of the search radius."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial import cKDTree
from test_reference import obj, square

from harness.mesh import from_arrays
from harness.procedural import sphere
from harness.radiosity.coincident import (
    _CELL,
    PARALLEL,
    _cells,
    _close_pairs,
    _margin,
    coincident_faces,
)
from harness.radiosity.reference_rays import coincident_of, coincident_tol
from harness.radiosity.rooms import ceiling_light, room
from harness.radiosity.scene import make_scene, transform_mesh


def brute_force(tri, normals, face_object, tol):
    """Test oracle, independent of the k-d tree: every pair of faces tested as the
    docstring defines covers (same facing, a later object) and twins (facing back)."""
    F = len(tri)
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    L = float(np.linalg.norm(hi.max(axis=0) - lo.min(axis=0)))
    live = np.linalg.norm(normals, axis=1) > 0.5
    key = np.column_stack([L * normals, np.einsum("ij,ij->i", normals, tri.mean(axis=1))])
    covers, twins = [[] for _ in range(F)], [[] for _ in range(F)]
    for f in range(F):
        for g in range(F):
            if f == g or not (live[f] and live[g]):
                continue
            if not ((lo[f] <= hi[g] + tol) & (lo[g] <= hi[f] + tol)).all():
                continue
            d_fg = np.abs((tri[f] - tri[g][0]) @ normals[g]).max()
            d_gf = np.abs((tri[g] - tri[f][0]) @ normals[f]).max()
            if min(d_fg, d_gf) > tol:
                continue
            r = 2.0 * PARALLEL * L
            if face_object[g] > face_object[f] and np.linalg.norm(key[f] - key[g]) <= r:
                covers[f].append(g)
            if np.linalg.norm(key[f] + key[g]) <= r:
                twins[f].append(g)

    def csr(lists):
        return np.cumsum([0] + [len(x) for x in lists]), np.array(
            [g for x in lists for g in x], np.int64
        )

    return (*csr(covers), *csr(twins))


def kdtree_search(tri, normals, face_object, tol):
    """Test oracle, independent of the grid of cells: the former ``coincident_faces``, one
    k-d tree of every face's plane key queried per object for covers, and that tree against
    the tree of the negated keys for twins (no pre-filter); the same later filters."""
    F = len(tri)
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    L = float(np.linalg.norm(hi.max(axis=0) - lo.min(axis=0))) if F else 0.0
    live = np.flatnonzero(np.linalg.norm(normals, axis=1) > 0.5)
    nl = normals[live]
    key = np.column_stack([L * nl, np.einsum("ij,ij->i", nl, tri[live].mean(axis=1))])
    obj = face_object[live]
    r = 2.0 * PARALLEL * L
    tree = cKDTree(key) if len(live) and L > 0 else None

    def near(q):
        found = tree.query_ball_point(key[q], r)
        n = np.fromiter(map(len, found), np.int64, len(found))
        return np.repeat(q, n), np.fromiter(itertools.chain.from_iterable(found), np.int64, n.sum())

    def covers_of(o):
        mine, other = np.flatnonzero(obj == o), np.flatnonzero(obj > o)
        if not len(mine) or not len(other):
            return np.zeros((0, 2), np.int64)
        if len(mine) <= len(other):
            i, j = near(mine)
            i, j = i[obj[j] > o], j[obj[j] > o]
        else:
            j, i = near(other)
            i, j = i[obj[i] == o], j[obj[i] == o]
        return np.stack([live[i], live[j]], axis=1).astype(np.int64)

    covers, twins = [], []
    if tree is not None:
        covers = [covers_of(o) for o in np.unique(obj)[:-1]]
        hits = tree.sparse_distance_matrix(cKDTree(-key), r, output_type="ndarray")
        twins = [np.stack([live[hits["i"].astype(np.int64)], live[hits["j"].astype(np.int64)]], 1)]

    def csr(parts):
        p = np.concatenate([np.zeros((0, 2), np.int64), *parts])
        f, g = p[:, 0], p[:, 1]
        keep = (f != g) & np.all((lo[f] <= hi[g] + tol) & (lo[g] <= hi[f] + tol), axis=1)
        p, f, g = p[keep], f[keep], g[keep]
        d_fg = np.abs(np.einsum("pkj,pj->pk", tri[f] - tri[g][:, None, 0], normals[g])).max(1)
        d_gf = np.abs(np.einsum("pkj,pj->pk", tri[g] - tri[f][:, None, 0], normals[f])).max(1)
        p = p[np.minimum(d_fg, d_gf) <= tol]
        p = p[np.lexsort((p[:, 1], p[:, 0]))]
        ptr = np.zeros(F + 1, np.int64)
        np.add.at(ptr, p[:, 0] + 1, 1)
        return np.cumsum(ptr), np.ascontiguousarray(p[:, 1], dtype=np.int64)

    return (*csr(covers), *csr(twins))


def four_sheets():
    """Four sheets in one plane (below float32 resolution apart) and a far square."""
    x, y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    small = square([0.2, 0.2, 0.0], 0.3 * x, 0.3 * y, n=1, name="small")
    big = square([0.0, 0.0, 1e-9], x, y, n=6, name="big")
    flipped = square([0.0, 0.0, 0.0], y, x, n=6, name="flipped")
    tiny = square([0.5, 0.5, 2e-9], 0.1 * y, 0.1 * x, n=1, name="tiny")
    far = square([0.0, 0.0, 1.0], x, y, n=1, name="far")
    return make_scene([obj(m.name, m, e=float(m is far)) for m in (small, big, flipped, tiny, far)])


def room_with_statue():
    """The room of room_buddha.toml with its light and an icosphere statue (1280 faces)."""
    statue = transform_mesh(sphere(3), 0.6, [10.0, 20.0, 30.0], [2.0, 2.0, 0.7], "statue")
    return make_scene(
        [obj("room", room(), 0.6), obj("light", ceiling_light(), e=20.0), obj("statue", statue)]
    )


def coincident_objects():
    """A room with a rug on its floor (covers), a statue, its flipped copy (twins across
    objects) and an exact copy (covers), and a wall's back sheet (twins of the wall)."""
    statue = transform_mesh(sphere(2), 0.5, [5.0, 0.0, 0.0], [1.0, 1.0, 1.0], "statue")
    rug = transform_mesh(square([0, 0, 0], [1, 0, 0], [0, 1, 0], 4), 1.0, None, [1.0, 1.5, 0.0])
    back = transform_mesh(room(sides=("left",)), flip=True, name="back")  # faces outward
    parts = [room(), rug, statue, transform_mesh(statue, flip=True, name="flip"), statue, back]
    lit = [obj("light", ceiling_light(), e=20.0)]
    return make_scene(lit + [obj(f"o{k}", m, 0.5) for k, m in enumerate(parts)])


def tilted_pairs(n=400, seed=0):
    """Tiny triangles (1e-4 of the diagonal) at random places and facings, each with a
    partner rotated about its centroid by up to twice the search radius's angle: flipped
    (a twin) or of a later object (a cover); their corners within tol either way, so the
    plane-key distance alone decides, on either side of the radius and of grid cells."""
    rng = np.random.default_rng(seed)
    size = 1e-4 * np.linalg.norm([4.0, 4.0, 3.0])
    base = rng.normal(size=(n, 3, 3))
    base = base / np.linalg.norm(base, axis=2, keepdims=True) * size
    centre = rng.uniform([0.5, 0.5, 0.5], [3.5, 3.5, 2.5], (n, 1, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0.0, 4.0 * PARALLEL, n)
    k = np.cross(np.eye(3)[None], axis[:, None])  # k[i] @ v = axis × v
    rot = (
        np.eye(3) + np.sin(angle)[:, None, None] * k + (1 - np.cos(angle))[:, None, None] * (k @ k)
    )
    tilted = np.einsum("nij,nkj->nki", rot, base)
    twin = rng.uniform(size=n) < 0.5
    tilted[twin] = tilted[twin][:, ::-1]  # reversed winding: facing back

    def mesh(t, name):
        return from_arrays(
            t.reshape(-1, 3), np.arange(3 * len(t)).reshape(-1, 3), name=name, normalise=False
        )

    first, second = mesh(base + centre, "first"), mesh(tilted + centre, "second")
    return make_scene([obj("room", room(), 0.5, 1.0), obj("first", first), obj("second", second)])


@pytest.mark.parametrize(
    "make",
    [four_sheets, room_with_statue, coincident_objects, tilted_pairs],
    ids=lambda f: f.__name__,
)
def test_coincident_faces_match_the_kdtree_search_bit_for_bit(make):
    """The four CSR arrays equal the former search's (values and dtype) on each scene; the
    scenes with coincidences have covers and twins, and on the tilted pairs the search
    radius decides (some partners within it, some beyond)."""
    scene = make()
    m = scene.mesh
    c = coincident_of(scene)
    want = kdtree_search(c.tri, m.normals, scene.face_object, c.tol)
    for a, b in zip((c.cover_ptr, c.cover_idx, c.twin_ptr, c.twin_idx), want, strict=True):
        assert a.dtype == b.dtype == np.int64
        np.testing.assert_array_equal(a, b)
    if make is room_with_statue:
        return
    assert c.cover_ptr[-1] > 0 and c.twin_ptr[-1] > 0
    if make is tilted_pairs:
        lo, hi = scene.object_ranges[1]  # the first triangles
        paired = np.diff(c.cover_ptr)[lo:hi] + np.diff(c.twin_ptr)[lo:hi]
        assert 0.2 < (paired > 0).mean() < 0.8


@pytest.mark.parametrize("case", ["two sets", "few against many", "negated"])
def test_cell_filter_drops_no_pair(case):
    """Pairs 0.9–1.1 r apart across the corners of the grid's cells (any of the
    coordinates into the next cell, either way, or not; in one axis only for half of them;
    the two sets far from 0): the pairs after the cell pre-filter equal the full trees'."""
    rng = np.random.default_rng(3)
    r, n = 0.01, 4000
    s = _CELL * r * (1.0 + 1e-3)
    corner = rng.integers(-30, 31, (n, 4)) * s  # mostly one pair per corner
    if case != "negated":
        corner[:, 3] += np.round(50.0 / s) * s
    sign = rng.choice([-1.0, 1.0], (n, 4))
    p = corner - sign * rng.uniform(0.0, r, (n, 4))  # near a cell corner
    d = np.abs(rng.normal(size=(n, 4)))
    d[: n // 2] = np.eye(4)[rng.integers(0, 4, n // 2)]
    d *= sign * rng.uniform(0.9 * r, 1.1 * r, (n, 1)) / np.linalg.norm(d, axis=1, keepdims=True)
    if case == "negated":
        a = np.concatenate([p, -(p + d)])
        b = -a
    else:
        a, b = p[: n // 200] if case == "few against many" else p, p + d  # 20: few cells
    h = cKDTree(a).sparse_distance_matrix(cKDTree(b), r, output_type="ndarray")
    m = _margin(r, np.concatenate([a, b]))
    i, j = _close_pairs(a, b, r, m, _cells(b, m), case == "negated")
    assert len(h) > len(a) / 3
    got = np.sort(i * len(b) + j)
    np.testing.assert_array_equal(got, np.sort(h["i"].astype(np.int64) * len(b) + h["j"]))


def test_coincident_faces_match_the_brute_force_oracle():
    """Four sheets in one plane (below float32 resolution apart): a small early square
    under a large grid (the covers searched from the small side), a flipped grid (twins
    of both, and covered by the later tiny square: searched from the tiny side), and a
    far square that meets nothing; every list equals the oracle's."""
    scene = four_sheets()
    m = scene.mesh
    tri = np.ascontiguousarray(m.triangles)
    tol = coincident_tol(m.vertices)
    got = coincident_faces(tri, m.normals, scene.face_object, tol)
    want = brute_force(tri, m.normals, scene.face_object, tol)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
    cover_ptr, _, twin_ptr, _ = got
    assert cover_ptr[-1] > 0 and twin_ptr[-1] > 0
    lo, hi = scene.object_ranges[0]  # the small square is covered by the big grid
    assert (np.diff(cover_ptr)[lo:hi] > 0).all()
    lo, hi = scene.object_ranges[2]  # the flipped grid: covered by the tiny square (facing down)
    assert np.diff(cover_ptr)[lo:hi].sum() > 0
