"""The one area-uniform triangle sampler (harness.sampling): uniform, in range, stratified
pairs, deterministic by seed, and the VPA's stratified points unchanged by the switch."""

from __future__ import annotations

import numpy as np
import pytest

from harness.sampling import paired_strata, square_to_triangle, triangle_points

TRI = np.array([[[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.5, 1.5, 0.3]]])


def test_barycentric_weights_in_range_and_sum_to_one():
    g = np.linspace(0.0, 1.0, 41)
    for u in g:
        for v in g:
            b = np.array(square_to_triangle(u, v))
            assert (b >= 0.0).all() and (b <= 1.0).all()
            assert abs(b.sum() - 1.0) <= 4.5e-16  # two ulps
    assert square_to_triangle(0.0, 0.3) == (1.0, 0.0, 0.0)  # u = 0 is corner 0
    assert square_to_triangle(1.0, 0.0) == (0.0, 1.0, 0.0)
    assert square_to_triangle(1.0, 1.0) == (0.0, 0.0, 1.0)


@pytest.mark.parametrize("stratified", [False, True], ids=["uniform", "paired_strata"])
def test_mean_is_the_centroid_and_quarters_get_a_quarter(stratified):
    """Mean of 65,536 points = centroid within 4 standard errors (of iid points: an upper
    bound under stratification); the four mid-edge sub-triangles get 1/4 each (4σ)."""
    n = 1 << 16
    rng = np.random.default_rng(5)
    st = paired_strata(rng, 1, n) if stratified else rng.random((1, n, 2))
    p = triangle_points(TRI, st)[0]
    se = p.std(axis=0) / np.sqrt(n)
    assert (np.abs(p.mean(axis=0) - TRI[0].mean(axis=0)) <= 4 * se + 1e-15).all()
    # barycentric coordinates of the points: sub-triangle k (k < 3) is b_k > 1/2
    t = TRI[0]
    m = np.stack([t[1] - t[0], t[2] - t[0]], 1)
    b12 = np.linalg.lstsq(m, (p - t[0]).T, rcond=None)[0].T
    b = np.column_stack([1 - b12.sum(1), b12])
    assert (b > -1e-12).all()
    share = np.array([(b[:, k] > 0.5).mean() for k in range(3)] + [(b <= 0.5).all(1).mean()])
    np.testing.assert_allclose(share, 0.25, atol=4 * np.sqrt(0.25 * 0.75 / n))


def test_paired_strata_deterministic_pairs_are_neighbours():
    a = paired_strata(np.random.default_rng(3), 5, 10)
    np.testing.assert_array_equal(a, paired_strata(np.random.default_rng(3), 5, 10))
    assert not np.array_equal(a, paired_strata(np.random.default_rng(4), 5, 10))
    assert a.shape == (5, 10, 2) and (a >= 0).all() and (a < 1).all()
    # nx = 3, ny = 4 for n = 10: one sample per used cell; pairs in neighbouring cells
    nx, ny = 3, 4
    cell = np.floor(a[..., 0] * nx) * ny + np.floor(a[..., 1] * ny)
    assert all(len(set(row)) == 10 for row in cell)
    rank = np.argsort(np.argsort(cell, axis=1), axis=1).reshape(5, 5, 2)
    assert (np.abs(rank[..., 0] - rank[..., 1]) == 1).all()  # consecutive used cells
    assert (rank.min(axis=2) % 2 == 0).all()  # cut into pairs (0, 1), (2, 3), …


def test_vpa_stratified_points_bit_identical_to_the_former_numpy_map():
    """Independent oracle: the √-map written in numpy as the VPA had it before the one
    sampler; the stratified estimator's points must not change by a bit."""
    from harness.procedural import sphere
    from harness.vpa import sample_points

    mesh = sphere(2)
    k, seed = 12, 7
    a, b = 3, 4
    jitter = np.random.default_rng(seed).random((mesh.n_faces, k, 2))
    cell = np.arange(k)
    u = (cell % a + jitter[..., 0]) / a
    v = (cell // a + jitter[..., 1]) / b
    su = np.sqrt(u)
    t = mesh.triangles
    w0, w1, w2 = 1.0 - su, su * (1.0 - v), su * v
    old = (
        w0[..., None] * t[:, None, 0]
        + w1[..., None] * t[:, None, 1]
        + w2[..., None] * t[:, None, 2]
    )
    np.testing.assert_array_equal(sample_points(mesh, "stratified", k, seed), old)


def numpy_strata(rng, n_faces, n):
    """Test oracle: :func:`paired_strata` composed of numpy steps (``take_along_axis``)."""
    nx = max(1, int(np.sqrt(n)))
    ny = -(-n // nx)
    if nx * ny == n:
        cells = np.broadcast_to(np.arange(n), (n_faces, n))
    else:
        cells = np.sort(rng.permuted(np.tile(np.arange(nx * ny), (n_faces, 1)), axis=1)[:, :n])
    pairs = n // 2
    first = 2 * rng.permuted(np.tile(np.arange(pairs), (n_faces, 1)), axis=1)
    flip = rng.integers(0, 2, (n_faces, pairs))
    order = np.full((n_faces, n), n - 1)
    order[:, 0 : 2 * pairs : 2] = first + flip
    order[:, 1 : 2 * pairs : 2] = first + 1 - flip
    cells = np.take_along_axis(cells, order, axis=1)
    jitter = rng.random((n_faces, n, 2))
    return np.stack([(cells // ny + jitter[..., 0]) / nx, (cells % ny + jitter[..., 1]) / ny], -1)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 16, 29, 58, 64])
def test_paired_strata_bit_identical_to_the_numpy_composition(n):
    """The compiled pairing draws the same random numbers and gives the same points."""
    got = paired_strata(np.random.default_rng([n, 1]), 37, n)
    np.testing.assert_array_equal(got, numpy_strata(np.random.default_rng([n, 1]), 37, n))
