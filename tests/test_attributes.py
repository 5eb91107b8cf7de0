"""Cluster attributes (sums, oriented boxes, axis samples) and direction sets."""

from __future__ import annotations

import numpy as np
import pytest
from cluster_trees import chain_tree, median_split_tree

from harness.attributes import cluster_areas, compute_attributes
from harness.attributes_box import box_pass
from harness.directions import direction_weights, snap_directions, sphere_directions
from harness.errors import HarnessError
from harness.hierarchy import build_hierarchy
from harness.mesh import from_arrays
from harness.procedural import crinkled_sheet, grid, sphere, teacup

AXES6 = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def _brute(mesh, tree, attrs):
    """Per-cluster reference values by direct loops over each cluster's faces."""
    an = mesh.area_normals
    for c in range(tree.n_nodes):
        fs = tree.faces_of(c)
        yield c, fs, an[fs]


@pytest.fixture(scope="module", params=["teacup", "sphere", "crinkled"])
def case(request):
    mesh = {
        "teacup": lambda: teacup(),
        "sphere": lambda: sphere(2),
        "crinkled": lambda: crinkled_sheet(8, 8),
    }[request.param]()
    tree = median_split_tree(mesh)
    return mesh, tree, compute_attributes(mesh, tree)


def test_sums_equal_direct_sums(case):
    mesh, tree, at = case
    np.testing.assert_array_equal(at.n_faces, tree.sizes)
    for c, fs, an in _brute(mesh, tree, at):
        np.testing.assert_allclose(at.A[c], mesh.areas[fs].sum(), rtol=1e-12)
        np.testing.assert_allclose(at.S[c], an.sum(axis=0), rtol=1e-12, atol=1e-14)


def test_cluster_areas_are_the_attributes_areas(case):
    """What the Dask driver computes alone equals the full attributes' areas and counts."""
    mesh, tree, at = case
    A, n_faces = cluster_areas(mesh, tree)
    np.testing.assert_array_equal(A, at.A)
    np.testing.assert_array_equal(n_faces, tree.sizes)


def test_frames_orthonormal_right_handed(case):
    _, _, at = case
    f = at.frame
    np.testing.assert_allclose(
        np.einsum("cij,ckj->cik", f, f), np.broadcast_to(np.eye(3), f.shape), atol=1e-13
    )
    np.testing.assert_allclose(np.linalg.det(f), 1.0, atol=1e-13)
    assert (np.einsum("ij,ij->i", f[:, 2], at.S) >= 0).all()


def test_vertices_inside_box_and_side_areas(case):
    mesh, tree, at = case
    for c, fs, _an in _brute(mesh, tree, at):
        pts = mesh.vertices[mesh.faces[fs].ravel()]
        local = (pts - at.center[c]) @ at.frame[c].T
        assert (np.abs(local) <= at.half_extents[c] + 1e-12).all()
        # tight: some corner touches each face of the box
        np.testing.assert_allclose(np.abs(local).max(axis=0), at.half_extents[c], atol=1e-12)
    hx, hy, hz = at.half_extents.T
    np.testing.assert_allclose(at.side_areas, 4 * np.stack([hy * hz, hx * hz, hx * hy], 1))


def test_side_area_bounds_projected_area_of_convex_leaf(case):
    """For a single face the projection along each box axis is the face itself, inside the side."""
    mesh, _, at = case
    F = mesh.n_faces
    proj = np.abs(np.einsum("cij,cj->ci", at.frame[:F], mesh.area_normals))
    assert (proj <= at.side_areas[:F] + 1e-14).all()


def test_axis_samples_equal_brute_force(case):
    mesh, tree, at = case
    for c, _fs, an in _brute(mesh, tree, at):
        world = np.clip(an @ AXES6.T, 0, None).sum(axis=0)
        own = np.clip(an @ (AXES6 @ at.frame[c]).T, 0, None).sum(axis=0)
        np.testing.assert_allclose(at.nupa_world[c], world, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(at.nupa_obb[c], own, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("tree_of", ["greedy", "chain"])
@pytest.mark.parametrize(("tile", "small"), [(1, 0), (7, 0), (64, 5), (2048, 0)])
def test_box_pass_in_tiles_over_first_used_vertices_gives_the_one_pass_bits(tree_of, tile, small):
    """Clusters above ``small`` faces project the vertices first used in their rows and their
    rows' corners first used before them, tile by tile; with ``small`` above F every cluster
    projects all its corners in one pass (:func:`harness.attributes_box._cluster_box`). Both give
    the same bits: the extents are minima and maxima of the same values, the NUPA samples
    the same sums in the same order, on deep trees (a chain) too."""
    mesh = sphere(2)
    tree = build_hierarchy(mesh) if tree_of == "greedy" else chain_tree(mesh.n_faces, 3)
    at = compute_attributes(mesh, tree)
    one_pass = box_pass(mesh, tree, at.frame, _means(mesh, tree), small=mesh.n_faces)
    tiled = box_pass(mesh, tree, at.frame, _means(mesh, tree), tile=tile, small=small)
    for a, b in zip(one_pass, tiled, strict=True):
        np.testing.assert_array_equal(a, b)
    lo, hi, _ = tiled
    means = _means(mesh, tree)
    for c in range(0, tree.n_nodes, 7):  # and the extents are those of every corner
        q = mesh.triangles[tree.faces_of(c)].reshape(-1, 3) - means[c]
        f = at.frame[c]
        u = f[:, 0] * q[:, :1] + f[:, 1] * q[:, 1:2] + f[:, 2] * q[:, 2:]
        np.testing.assert_array_equal(lo[c], u.min(axis=0))
        np.testing.assert_array_equal(hi[c], u.max(axis=0))


def _means(mesh, tree):
    """Each cluster's mean corner, as the attributes compute it."""
    from harness.attributes import _bottom_up_moments

    return _bottom_up_moments(np.ascontiguousarray(mesh.triangles), tree.left, tree.right)[0]


def test_tilted_flat_patch_z_is_plane_normal():
    """A 2 x 1 rectangle, rotated and moved: z = its normal, x along the long side, box = it."""
    g = grid(6, 6, normalise=False)
    rot = np.linalg.qr(np.random.default_rng(3).standard_normal((3, 3)))[0]
    v = (g.vertices * [2.0, 1.0, 1.0]) @ rot.T + np.array([0.3, -2.0, 5.0])
    mesh = from_arrays(v, g.faces, normalise=False)
    at = compute_attributes(mesh, median_split_tree(mesh))
    normal = mesh.normals[0]
    np.testing.assert_allclose(
        mesh.normals, np.broadcast_to(normal, mesh.normals.shape), atol=1e-12
    )
    np.testing.assert_allclose(
        at.frame[:, 2], np.broadcast_to(normal, at.frame[:, 2].shape), atol=1e-9
    )
    np.testing.assert_allclose(at.half_extents[:, 2], 0.0, atol=1e-12)
    # corner-weighted PCA: the one-way diagonals tilt x a little off the long side
    assert np.abs(at.frame[-1, 0] @ rot[:, 0]) > 0.999  # within 2.6 degrees
    np.testing.assert_allclose(at.side_areas[-1, :2], 0.0, atol=1e-11)
    assert 2.0 - 1e-12 <= at.side_areas[-1, 2] <= 2.0 * 1.05
    np.testing.assert_allclose(at.nupa_obb[-1], [0, 0, 0, 0, 2.0, 0], atol=1e-12)


def test_degenerate_clusters_give_orthonormal_frames():
    """Zero-area faces, a collinear face, a duplicate vertex face: no NaN, frames orthonormal."""
    v = np.array(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [1e-9, 0, 0], [5, 5, 5]], float
    )
    f = np.array([[0, 1, 2], [0, 3, 4], [6, 6, 6], [0, 1, 5], [1, 3, 2]])
    mesh = from_arrays(v, f, normalise=False)
    tree = chain_tree(len(f), 1)
    at = compute_attributes(mesh, tree)
    for arr in (at.frame, at.center, at.half_extents, at.side_areas, at.nupa_obb):
        assert np.isfinite(arr).all()
    assert (at.half_extents >= 0).all() and (at.A >= 0).all()
    fr = at.frame
    np.testing.assert_allclose(
        np.einsum("cij,ckj->cik", fr, fr), np.broadcast_to(np.eye(3), fr.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(fr), 1.0, atol=1e-12)


def test_far_translated_small_model_keeps_box_accuracy():
    """1e5 offset, 1e-4 scale, no normalisation: boxes as tight as for the centred model."""
    cup = teacup(normalise=False)  # jittered: no in-plane eigenvalue ties, so the frames agree
    jitter = 1e-3 * np.random.default_rng(0).standard_normal(cup.vertices.shape)
    base = from_arrays(cup.vertices + jitter, cup.faces, normalise=False)
    near = compute_attributes(base, tree := median_split_tree(base))
    far_mesh = from_arrays(base.vertices * 1e-4 + 1e5, base.faces, normalise=False)
    far = compute_attributes(far_mesh, tree)
    # coordinates 1e5 + 1e-4 p resolve p to ~1e-7: compare at 5e-5 of the model's size
    np.testing.assert_allclose(far.half_extents, near.half_extents * 1e-4, rtol=0, atol=5e-9)
    np.testing.assert_allclose(far.A, near.A * 1e-8, rtol=1e-5)
    np.testing.assert_allclose(far.frame[:, 2], near.frame[:, 2], atol=1e-4)


def _scatter_cases():
    """Symmetric PSD 3x3 matrices: random, flat, needle, repeated and near-repeated eigenvalues."""
    rng = np.random.default_rng(11)
    rot = np.linalg.qr(rng.standard_normal((400, 3, 3)))[0]
    ev = rng.uniform(0, 1, (400, 3))
    ev[:50, 0] = 0.0  # flat
    ev[50:100, :2] = 0.0  # needle (rank 1)
    ev[100:150, 1] = ev[100:150, 2]  # two largest equal
    ev[150:200, 1] = ev[150:200, 0]  # two smallest equal
    ev[200:250] = 0.7  # isotropic
    ev[250:300, 1] = ev[250:300, 2] * (1 - 1e-9)  # near ties
    ev[300:350] *= 10.0 ** rng.uniform(-12, 12, (50, 1))  # any scale
    m = np.einsum("cij,cj,ckj->cik", rot, ev, rot)
    diag = np.zeros((6, 3, 3))
    for k, d in enumerate([(1, 2, 3), (3, 2, 1), (2, 2, 1), (1, 2, 2), (1, 1, 1), (0, 0, 0)]):
        diag[k] = np.diag(d)
    return np.concatenate([m, diag]), ev


def test_frames_are_eigenvectors_and_agree_with_eigh():
    """Compiled 3x3 eigen-solver vs LAPACK: same axes where the eigenvalues are apart."""
    from harness.attributes import _frames

    m, _ = _scatter_cases()
    S = np.random.default_rng(12).standard_normal((len(m), 3))
    f = _frames(m, S)
    np.testing.assert_allclose(
        np.einsum("cij,ckj->cik", f, f), np.broadcast_to(np.eye(3), f.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(f), 1.0, atol=1e-14)
    assert (np.einsum("ij,ij->i", f[:, 2], S) >= 0).all()
    # each row is an eigenvector: residual of M v against its Rayleigh quotient
    scale = np.maximum(np.abs(m).max(axis=(1, 2)), 1e-300)[:, None]
    mv = np.einsum("cik,cjk->cji", m, f)
    lam = np.einsum("cji,cji->cj", mv, f)
    resid = np.linalg.norm(mv - lam[..., None] * f, axis=2) / scale
    assert resid.max() < 1e-14
    assert (lam[:, 2] <= lam[:, 1] + 1e-14 * scale[:, 0]).all()  # z: smallest
    assert (lam[:, 1] <= lam[:, 0] + 1e-14 * scale[:, 0]).all()  # x: largest
    w, vec = np.linalg.eigh(m)
    gap = np.diff(w, axis=1) / scale
    apart = (gap > 1e-3).all(axis=1)
    assert apart.sum() > 150
    np.testing.assert_allclose(
        np.abs(np.einsum("ci,ci->c", f[:, 2], vec[:, :, 0]))[apart], 1, 1e-12
    )
    np.testing.assert_allclose(
        np.abs(np.einsum("ci,ci->c", f[:, 0], vec[:, :, 2]))[apart], 1, 1e-12
    )
    # diagonal scatters (1,2,3), (3,2,1), (2,2,1), (1,2,2), (1,1,1), 0: world axes
    np.testing.assert_array_equal(
        np.abs(f[-6:, 2]), [[1, 0, 0], [0, 0, 1], [0, 0, 1], [1, 0, 0], [0, 0, 1], [0, 0, 1]]
    )
    np.testing.assert_array_equal(f, _frames(m, S))  # deterministic


# --- directions ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n", "method"),
    [(484, "stratified"), (100, "stratified"), (500, "fibonacci"), (37, "fibonacci")],
)
def test_directions_equal_area(n, method):
    d = sphere_directions(n, method)
    assert d.shape == (n, 3) and d.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-15)
    tol = 3.0 / n if method == "fibonacci" else 1e-12
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=tol)
    np.testing.assert_allclose(d.T @ d / n, np.eye(3) / 3, atol=max(tol, 2.0 / n))
    np.testing.assert_array_equal(d, sphere_directions(n, method))
    np.testing.assert_allclose(direction_weights(n).sum(), 4 * np.pi)


def test_directions_snapped():
    d = sphere_directions(484)
    small = np.abs(d)[np.abs(d) < 1e-6]
    assert len(small) > 0 and (small == 0).all()  # cos(pi/2) snapped to exactly 0
    s = snap_directions(np.array([[6e-17, 1.0, -1e-13], [0.6, 0.8, 0.0]]))
    np.testing.assert_array_equal(s, [[0.0, 1.0, 0.0], [0.6, 0.8, 0.0]])


def test_directions_bad_input():
    with pytest.raises(HarnessError, match="stratified needs a square count"):
        sphere_directions(500, "stratified")
    with pytest.raises(HarnessError, match="unknown method 'random'"):
        sphere_directions(16, "random")
    with pytest.raises(HarnessError, match="positive integer"):
        sphere_directions(0)
