"""Unoccluded projected-area estimators: analytic oracles, theorem bounds, numerical stress."""

from __future__ import annotations

import numpy as np
import pytest
from cluster_trees import chain_tree, median_split_tree
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from harness.attributes import compute_attributes
from harness.directions import direction_weights, sphere_directions
from harness.estimators import (
    ESTIMATORS,
    nupa,
    projected_box,
    supa,
    upper_aabb,
    upper_obb,
    upper_obb_box,
)
from harness.mesh import from_arrays
from harness.procedural import disc, grid, sphere, teacup

DIRS = sphere_directions(484)
AXES6 = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def _attrs(mesh, tree=None):
    return compute_attributes(mesh, tree if tree is not None else median_split_tree(mesh))


def assert_theorems(at, dirs, rtol=1e-12):
    """supa <= nupa <= upper_obb, nupa <= upper_aabb, all finite and >= 0 (to rounding)."""
    tol = rtol * at.A[:, None] + 1e-300
    vals = {k: f(at, dirs) for k, f in ESTIMATORS.items()}
    for k, v in vals.items():
        assert v.shape == (at.n_clusters, len(dirs)), k
        assert np.isfinite(v).all() and (v >= 0).all(), k
    assert (vals["supa"] <= vals["nupa"] + tol).all()
    assert (vals["nupa"] <= vals["upper_obb"] + tol).all()
    assert (vals["nupa"] <= vals["upper_aabb"] + tol).all()
    assert (vals["upper_obb_box"] <= vals["upper_obb"] + tol).all()
    return vals


def test_flat_disc_supa_equals_nupa_equals_cosine():
    mesh = disc(6, 24, normalise=False)
    at = _attrs(mesh)
    cos = np.clip(DIRS[:, 2], 0, None)
    expect = at.A[:, None] * cos[None, :]
    np.testing.assert_allclose(supa(at, DIRS), expect, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(nupa(at, DIRS), expect, rtol=1e-12, atol=1e-15)
    # planar cluster: integral of NUPA over the sphere is pi * A
    integral = nupa(at, DIRS) @ direction_weights(len(DIRS))
    np.testing.assert_allclose(integral, np.pi * at.A, rtol=2e-3)
    # the box of a flat cluster is the cluster: all upper bounds agree with NUPA on +-z
    z = np.array([[0, 0, 1.0], [0, 0, -1.0]])
    np.testing.assert_allclose(upper_obb(at, z), nupa(at, z), rtol=1e-12, atol=1e-15)


def test_closed_sphere_root_supa_zero_and_cauchy():
    mesh = sphere(3, normalise=False)
    at = _attrs(mesh)
    root = at.n_clusters - 1
    np.testing.assert_allclose(supa(at, DIRS)[root], 0.0, atol=1e-13)
    mean_nupa = nupa(at, DIRS)[root].mean()
    np.testing.assert_allclose(mean_nupa, at.A[root] / 4, rtol=2e-3)  # Cauchy
    # Eq. 71: the sum of the six OBB samples of a closed surface is about 1.5 A for a sphere
    np.testing.assert_allclose(at.nupa_obb[root].sum(), 1.5 * at.A[root], rtol=2e-2)


def test_upper_bounds_exact_at_their_sample_directions():
    mesh = teacup()
    at = _attrs(mesh)
    tol = 1e-12 * at.A[:, None]
    np.testing.assert_allclose(upper_aabb(at, AXES6), nupa(at, AXES6), rtol=0, atol=0)
    np.testing.assert_allclose(upper_aabb(at, AXES6), at.nupa_world, rtol=1e-12)
    for c in np.linspace(0, at.n_clusters - 1, 25).astype(int):
        axes = AXES6 @ at.frame[c]  # +x, -x, +y, -y, +z, -z of cluster c's own box
        got = upper_obb(at, axes)[c]
        assert (np.abs(got - nupa(at, axes)[c]) <= 4 * tol[c]).all()
        assert (np.abs(got - at.nupa_obb[c]) <= 4 * tol[c]).all()
        capped = np.minimum(at.nupa_obb[c], np.repeat(at.side_areas[c], 2))
        np.testing.assert_allclose(upper_obb_box(at, axes)[c], capped, rtol=1e-12, atol=1e-15)


def test_projected_box_at_least_convex_hull_projection():
    mesh = teacup()
    at = _attrs(mesh)
    tree = median_split_tree(mesh)
    pb = projected_box(at, DIRS[::11])
    for c in np.linspace(mesh.n_faces, at.n_clusters - 1, 12).astype(int):
        pts = mesh.vertices[np.unique(mesh.faces[tree.faces_of(c)])]
        for k, w in enumerate(DIRS[::11]):
            u = np.cross(w, [1.0, 0, 0] if abs(w[0]) < 0.9 else [0, 1.0, 0])
            u /= np.linalg.norm(u)
            v = np.cross(w, u)
            hull = ConvexHull(np.stack([pts @ u, pts @ v], 1))
            assert pb[c, k] >= hull.volume * (1 - 1e-9)


def test_projected_box_can_be_below_supa_for_stacked_sheets():
    """Not a theorem: two stacked same-facing squares have SUPA = 2 x the box's shadow."""
    g = grid(2, 2, normalise=False)
    r = g.vertices * [3.0, 1.0, 1.0]  # a 3 x 1 rectangle: no in-plane PCA tie
    v = np.concatenate([r, r + np.array([0, 0, 1e-3])])
    f = np.concatenate([g.faces, g.faces + len(g.vertices)])
    at = _attrs(from_arrays(v, f, normalise=False))
    z = np.array([[0, 0, 1.0]])
    np.testing.assert_allclose(supa(at, z)[-1], 6.0, rtol=1e-12)
    assert 3.0 <= projected_box(at, z)[-1, 0] < 0.7 * supa(at, z)[-1, 0]


def _random_mesh(seed: int, n_faces: int, flat: float):
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((n_faces + 2, 3)) * [1.0, 1.0, flat]
    f = np.stack([rng.permutation(n_faces + 2)[:3] for _ in range(n_faces)])
    return from_arrays(v, f, normalise=False)


@settings(derandomize=True, deadline=None, max_examples=40)
@given(
    seed=st.integers(0, 2**31),
    n_faces=st.integers(1, 40),
    flat=st.sampled_from([1.0, 0.1, 1e-6, 0.0]),
    deep=st.booleans(),
)
def test_theorem_bounds_random_meshes(seed, n_faces, flat, deep):
    mesh = _random_mesh(seed, n_faces, flat)
    tree = chain_tree(n_faces, seed) if deep and n_faces > 1 else median_split_tree(mesh)
    at = compute_attributes(mesh, tree)
    rng = np.random.default_rng(seed + 1)
    d = rng.standard_normal((16, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # plus directions exactly on world axes and exactly grazing face 0
    n0 = mesh.normals[0]
    graze = np.cross(n0, [1.0, 0, 0] if abs(n0[0]) < 0.9 else [0, 1.0, 0])
    if np.linalg.norm(graze) > 0:
        d = np.concatenate([d, graze[None] / np.linalg.norm(graze)])
    assert_theorems(at, np.concatenate([d, AXES6]))


@pytest.mark.parametrize(
    ("shift", "scale"), [(0.0, 1.0), (1e5, 1.0), (0.0, 1e-4), (0.0, 1e4), (1e5, 1e-4)]
)
def test_stress_slivers_flat_far_and_scaled(shift, scale):
    """Raw coordinates (no normalisation): slivers, near-zero faces, nearly flat bumps."""
    g = grid(8, 8, bumps=1e-9, seed=2, normalise=False)
    v = g.vertices.copy()
    v[5, 0] += 1e-7  # near-degenerate neighbourhood
    sliver_v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1e-12, 0], [0.5, 0.5, 1e-14]], float)
    faces = np.concatenate([g.faces, np.array([[0, 1, 2], [0, 1, 3], [2, 2, 3]]) + len(v)])
    v = np.concatenate([v, sliver_v]) * scale + shift
    mesh = from_arrays(v, faces, normalise=False)
    at = compute_attributes(mesh, median_split_tree(mesh))
    assert np.isfinite(at.frame).all() and (at.A >= 0).all()
    dirs = np.concatenate([DIRS[::7], AXES6, [[1.0, 0, 0], [0, 1.0, 0]]])
    for c in (mesh.n_faces, at.n_clusters - 1):
        dirs = np.concatenate([dirs, AXES6 @ at.frame[c]])
    vals = assert_theorems(at, dirs, rtol=1e-9)
    # grazing the (nearly) flat grid: projected areas along x are tiny relative to A
    root = at.n_clusters - 1
    assert vals["supa"][root, len(DIRS[::7])] <= 1e-6 * at.A[root]


def test_estimators_independent_of_blocking():
    at = _attrs(teacup())
    for name, f in ESTIMATORS.items():
        whole = f(at, DIRS[:40])
        parts = np.concatenate([f(at, DIRS[i : min(i + 7, 40)]) for i in range(0, 40, 7)], axis=1)
        np.testing.assert_array_equal(whole, parts, err_msg=name)
