"""Exact VPA: against a GEOS oracle per cluster, closed forms, height fields, numerical stress,
invariance, thread counts, and the sampling estimators' convergence to it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from cluster_trees import median_split_tree, scan_crop
from conftest import real_model_path
from exact_oracle import oracle_vpa
from test_vpa import SAW, _sawtooth_exact, _xz

from harness.directions import sphere_directions
from harness.errors import HarnessError
from harness.exact import exact_vpa
from harness.hierarchy import build_hierarchy
from harness.mesh import from_arrays
from harness.procedural import (
    crinkled_sheet,
    extrude_profile,
    overlapping_fold,
    sawtooth_sheet,
    teacup,
)
from harness.vpa import vpa, vpa_blocks


def _fib(n):
    return sphere_directions(n, method="fibonacci")


def _front_area(mesh, tree, dirs):
    """Σ_{f ∈ C} (a_f·ω)⁺ per cluster and direction: the most a cluster can show (summed
    range by range: the prefix sums of ``tree.range_sums`` round relative to the total)."""
    per_face = np.clip(mesh.area_normals[tree.order] @ dirs.T, 0.0, None)
    return np.array([per_face[s:e].sum(axis=0) for s, e in zip(tree.start, tree.end, strict=True)])


def _special_dirs(mesh, n=16):
    """Fibonacci directions plus the axes, a direction in the plane of face 0 and one along an
    edge of it (edge-on faces, directions in face planes)."""
    t = mesh.triangles[0]
    e = t[1] - t[0]
    inplane = np.cross(mesh.area_normals[0], e) + e
    extra = np.array([[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0, 1.0, 0]])
    d = np.concatenate([_fib(n), extra, [inplane], [e]])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _two_sheets():
    """Two 6×6 grids crossing at 30° through each other, and a copy of part of the first
    lying exactly on it (coincident faces), one mesh."""
    a = crinkled_sheet(6, 6, amplitude=0.0, normalise=False)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    rot = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    b_v = (a.vertices - 0.5) @ rot.T + 0.5
    v = np.concatenate([a.vertices, b_v])
    f = np.concatenate([a.faces, a.faces + len(a.vertices), a.faces[:20]])
    return from_arrays(v, f, name="two_sheets")


def _v_groove(depth=0.8, segments=3):
    return extrude_profile(np.array([[0.0, 0.0], [1.0, -depth], [2.0, 0.0]]), 2.0, segments,
                           "groove", normalise=False)  # fmt: skip


ORACLE_MESHES = {
    "fold": (lambda: overlapping_fold(), 16),
    "sawtooth": (lambda: sawtooth_sheet(teeth=4, segments=3), 16),
    "teacup": (lambda: teacup(10), 4),
    "two_sheets": (_two_sheets, 16),
}


def _assert_equals_oracle(mesh, tree, dirs):
    got = exact_vpa(mesh, tree, dirs)
    tol = 1e-9 * tree.range_sums(mesh.areas)
    occluded = 0
    for j, w in enumerate(dirs):
        want = oracle_vpa(mesh, tree, w)
        bad = np.abs(got[:, j] - want) > tol
        assert not bad.any(), (j, np.flatnonzero(bad)[:5], got[bad, j][:5], want[bad][:5])
        occluded += int((want < _front_area(mesh, tree, w[None])[:, 0] - tol).sum())
    return got, occluded


@pytest.mark.parametrize("name", sorted(ORACLE_MESHES))
def test_exact_equals_geos_oracle_on_every_cluster(name):
    make, n_dirs = ORACLE_MESHES[name]
    mesh = make()
    tree = build_hierarchy(mesh)
    _, occluded = _assert_equals_oracle(mesh, tree, _special_dirs(mesh, n_dirs))
    assert occluded > 0  # the meshes hide something from some direction


def test_exact_equals_geos_oracle_on_a_median_split_tree():
    mesh = overlapping_fold(turns=1.6, n_around=20)
    _assert_equals_oracle(mesh, median_split_tree(mesh), _fib(12))


@pytest.mark.real
def test_exact_equals_geos_oracle_on_a_crop_of_a_scan():
    mesh = scan_crop(real_model_path("stanford_bunny_69k"))
    assert 1500 < mesh.n_faces < 5000
    tree = build_hierarchy(mesh)
    _, occluded = _assert_equals_oracle(mesh, tree, _fib(3))
    assert occluded > 0


# ------------------------------------------------------------------- closed forms


def test_height_field_seen_from_above_shows_s_dot_omega_in_every_cluster():
    mesh = crinkled_sheet(12, 12, amplitude=0.02, normalise=False)
    tree = build_hierarchy(mesh)
    dirs = sphere_directions(100)
    dirs = dirs[(mesh.area_normals @ dirs.T > 0).all(axis=0)]  # every face front-facing
    assert len(dirs) > 20
    s_dot_w = tree.range_sums(mesh.area_normals @ dirs.T)
    got = exact_vpa(mesh, tree, dirs)
    np.testing.assert_allclose(got, s_dot_w, rtol=1e-12, atol=0)


@pytest.mark.parametrize("theta", [0.0, 20.0, -30.0, 45.0, 62.0, -70.0, 80.0])
def test_sawtooth_root_equals_closed_form(theta):
    mesh = sawtooth_sheet(**SAW, segments=3, normalise=False)
    tree = build_hierarchy(mesh)
    want, _ = _sawtooth_exact(theta)
    got = exact_vpa(mesh, tree, _xz(theta))[tree.root, 0]
    np.testing.assert_allclose(got, want, rtol=1e-12)


@pytest.mark.parametrize("theta", [0.0, 25.0, 50.0, -60.0, 75.0])
def test_v_groove_root_equals_closed_form(theta):
    """A V groove of half-width 1, depth d, length W: whatever the tilt, the near wall's rim
    (or, past tan θ = 1/d, the back of the near wall) bounds the visible far wall, so the
    visible projected width is the rims' distance 2 cos θ: VPA = 2 W cos θ."""
    mesh = _v_groove()
    tree = build_hierarchy(mesh)
    got = exact_vpa(mesh, tree, _xz(theta))[tree.root, 0]
    np.testing.assert_allclose(got, 2 * 2.0 * np.cos(np.radians(theta)), rtol=1e-12)
    front = _front_area(mesh, tree, _xz(theta))[tree.root, 0]
    if abs(theta) > np.degrees(np.arctan(1 / 0.8)):  # the far wall shows less than its area
        assert got < front - 0.1
    else:  # both walls front-facing, neither hides the other
        np.testing.assert_allclose(got, front, rtol=1e-12)


def test_fold_from_above_shows_one_turn():
    """The helical ramp over 1.25 turns seen along +z: the upper layer hides the lower one
    exactly (their projections coincide), so the root shows one turn of the polygonal annulus,
    n/2 · sin(2π/n) · (r_o² − r_i²), while S·ω counts 1.25 turns."""
    n, r_i, r_o = 32, 0.4, 1.0
    mesh = overlapping_fold(turns=1.25, r_inner=r_i, r_outer=r_o, n_around=n, normalise=False)
    tree = build_hierarchy(mesh)
    up = np.array([[0.0, 0.0, 1.0]])
    got = exact_vpa(mesh, tree, up)[tree.root, 0]
    turn = n / 2 * np.sin(2 * np.pi / n) * (r_o**2 - r_i**2)
    np.testing.assert_allclose(got, turn, rtol=1e-12)
    np.testing.assert_allclose(mesh.area_normals[:, 2].sum(), 1.25 * turn, rtol=1e-12)


# ------------------------------------------------------------------- numerical stress


def _stress_mesh():
    """Shared edges and vertices, an edge-on wall, slivers, zero-area faces, duplicated and
    interpenetrating faces, in one mesh."""
    v = [
        [0, 0, 0],
        [1, 0, 0],
        [1, 1, 0],
        [0, 1, 0],  # square (2 faces, shared edge)
        [0, 0, 0.5],
        [1, 0, 0.5],
        [0.5, 1, 0.5],  # a triangle above it
        [0, 0.5, -0.2],
        [1, 0.5, 0.6],
        [0.5, 0.5, 0.9],  # one cutting through both
        [0.2, 0.2, 0],
        [0.2, 0.2, 1.0],
        [0.8, 0.8, 1.0],  # a wall, edge-on from +z
        [0.1, 0.1, 0.3],
        [0.9, 0.1 + 1e-9, 0.3],
        [0.9, 0.1, 0.3 + 1e-12],  # slivers
        [0.3, 0.3, 0.2],
        [0.6, 0.6, 0.2],
        [0.9, 0.9, 0.2],
    ]  # collinear: zero area
    f = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12], [13, 14, 15], [13, 15, 14],
         [16, 17, 18], [0, 1, 2], [2, 1, 0], [4, 5, 6], [16, 16, 17]]  # fmt: skip
    return from_arrays(np.array(v, float), np.array(f), name="stress")


def test_stress_mesh_matches_oracle_and_stays_in_bounds():
    mesh = _stress_mesh()
    tree = build_hierarchy(mesh)
    dirs = np.concatenate([_special_dirs(mesh, 30), [[0.0, 0.0, 1.0]], [[1.0, -1.0, 0.0]]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    got, _ = _assert_equals_oracle(mesh, tree, dirs)
    assert np.isfinite(got).all()
    assert (got >= 0).all()
    assert (
        got <= _front_area(mesh, tree, dirs) + 1e-14 * tree.range_sums(mesh.areas)[:, None]
    ).all()


def test_exact_stays_in_bounds_on_a_random_soup():
    rng = np.random.default_rng(3)
    v = rng.random((300, 3))
    mesh = from_arrays(v, rng.integers(0, 300, (200, 3)), name="soup")
    tree = median_split_tree(mesh)
    dirs = _fib(40)
    got = exact_vpa(mesh, tree, dirs)
    front = _front_area(mesh, tree, dirs)
    slack = 1e-14 * tree.range_sums(mesh.areas)[:, None]  # rounding of a·ω (cancellation)
    assert np.isfinite(got).all() and (got >= 0).all()
    assert (got <= front + slack).all()
    assert (got[tree.root] < 0.9 * front[tree.root]).all()  # a soup hides a lot
    np.testing.assert_allclose(got[: mesh.n_faces], front[: mesh.n_faces], rtol=0,
                               atol=slack[: mesh.n_faces].max())  # fmt: skip


# ------------------------------------------------------------------- invariance, threads


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.mark.parametrize(
    "transform",
    ["rotation", "scale_1e-6", "scale_1e6", "translation_1e6"],
)
def test_exact_is_invariant(transform):
    mesh = teacup(10)
    tree = build_hierarchy(mesh)
    dirs = _fib(8)
    base = exact_vpa(mesh, tree, dirs)
    v, d = mesh.vertices, dirs
    if transform == "rotation":
        r = _rotation(1)
        v, d = v @ r.T, dirs @ r.T
    elif transform.startswith("scale"):
        v = v * float(transform.split("_")[1])
    else:
        v = v + 1e6
    moved = from_arrays(v, mesh.faces, name="moved")  # normalised again
    got = exact_vpa(moved, tree, d)
    np.testing.assert_allclose(
        got, base, rtol=0, atol=1e-9 * tree.range_sums(mesh.areas)[:, None].max()
    )
    assert not np.array_equal(got, np.zeros_like(got))


def test_exact_is_identical_across_thread_counts_and_blocks():
    mesh = teacup(10)
    tree = build_hierarchy(mesh)
    dirs = _fib(10)
    one = exact_vpa(mesh, tree, dirs, threads=1, block=10)
    two = exact_vpa(mesh, tree, dirs, threads=2, block=3)
    np.testing.assert_array_equal(one, two)


def test_exact_through_vpa_dispatch_and_bad_input():
    mesh = sawtooth_sheet(teeth=3, segments=2)
    tree = build_hierarchy(mesh)
    dirs = _fib(5)
    np.testing.assert_array_equal(
        vpa(mesh, tree, dirs, estimator="exact"), exact_vpa(mesh, tree, dirs)
    )
    ((_, v, n, _),) = list(
        vpa_blocks(mesh, tree, dirs, estimator="exact", block=8, with_counts=True)
    )
    np.testing.assert_array_equal(v[n == 0], 0.0)
    assert (n[tree.root] <= n[: mesh.n_faces].sum(axis=0)).all()
    with pytest.raises(HarnessError, match="samples=1"):
        vpa(mesh, tree, dirs, estimator="exact", samples=4)


# ------------------------------------------------------------------- convergence


def test_stratified_converges_to_exact():
    """Mean |stratified − exact| over the occluded (cluster, direction) pairs falls with K
    like K^-r; jittered sampling of the piecewise-linear visible boundaries gives r near 3/4
    (between Monte Carlo's 1/2 and a smooth integrand's 1 or more)."""
    mesh = teacup(12)
    tree = build_hierarchy(mesh)
    dirs = _fib(12)
    ex = exact_vpa(mesh, tree, dirs)
    occluded = ex < _front_area(mesh, tree, dirs) - 1e-9
    assert occluded.sum() > 100
    ks = np.array([1, 4, 16, 64, 256])
    err = []
    for k in ks:
        est = vpa(mesh, tree, dirs, estimator="stratified", samples=int(k), seed=5)
        err.append(np.abs(est - ex)[occluded].mean())
    err = np.array(err)
    rate = -np.polyfit(np.log(ks), np.log(err), 1)[0]
    assert 0.55 < rate < 1.1, (rate, err)
    assert np.all(np.diff(err) < 0)
    centroid = np.abs(vpa(mesh, tree, dirs) - ex)[occluded].mean()
    assert err[-1] < centroid / 20


def test_exact_through_the_cli_and_config(tmp_path, capsys):
    """``harness exceptions --estimator exact --areas``: a ``vpa_exact`` array equal to the
    engine's, a table row with no rays and the pairs clipped, and Δx from it; a bad sample
    count is a one-line error."""
    from harness.cli import main
    from harness.models import resolve_model

    out, npz = tmp_path / "o", tmp_path / "a.npz"
    argv = ["exceptions", "procedural:teacup", "--directions", "16", "--estimator", "exact"]
    assert main([*argv, "--out", str(out), "--areas", str(npz)]) == 0
    table = pd.read_csv(out / "table4.csv")
    assert table["estimator"].tolist() == ["exact"]
    assert table["rays"].tolist() == [0] and table["pairs_clipped"].iloc[0] > 0
    arrays = np.load(npz)
    mesh = resolve_model("procedural:teacup")
    tree = build_hierarchy(mesh)
    np.testing.assert_array_equal(arrays["order"], tree.order)
    np.testing.assert_array_equal(arrays["vpa_exact"], exact_vpa(mesh, tree, arrays["directions"]))
    assert main([*argv, "--samples", "4", "--out", str(tmp_path / "bad")]) == 2
    assert "exact estimator uses 1" in capsys.readouterr().err
