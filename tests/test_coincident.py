"""Coincident faces (harness.radiosity.volume.coincident_faces) against a brute-force oracle
of their definition, on a scene where covers are searched from either side."""

from __future__ import annotations

import numpy as np
from test_reference import obj, square

from harness.radiosity.reference_rays import coincident_tol
from harness.radiosity.scene import make_scene
from harness.radiosity.volume import PARALLEL, coincident_faces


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


def test_coincident_faces_match_the_brute_force_oracle():
    """Four sheets in one plane (below float32 resolution apart): a small early square
    under a large grid (the covers searched from the small side), a flipped grid (twins
    of both, and covered by the later tiny square: searched from the tiny side), and a
    far square that meets nothing; every list equals the oracle's."""
    x, y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    small = square([0.2, 0.2, 0.0], 0.3 * x, 0.3 * y, n=1, name="small")
    big = square([0.0, 0.0, 1e-9], x, y, n=6, name="big")
    flipped = square([0.0, 0.0, 0.0], y, x, n=6, name="flipped")
    tiny = square([0.5, 0.5, 2e-9], 0.1 * y, 0.1 * x, n=1, name="tiny")
    far = square([0.0, 0.0, 1.0], x, y, n=1, name="far")
    scene = make_scene(
        [obj(m.name, m, e=float(m is far)) for m in (small, big, flipped, tiny, far)]
    )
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
