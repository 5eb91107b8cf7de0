"""Winding numbers of projected cluster boundaries (docs/math.md §6, Eqs. 50, 51)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from cluster_trees import median_split_tree

from harness import procedural as P
from harness.errors import HarnessError
from harness.mesh import from_arrays
from harness.winding import (
    cluster_boundary_loops,
    projection_basis,
    region_areas,
    winding_numbers,
)
from harness.winding_batch import diagnose_exceptions
from harness.winding_layers import diagnose, layer_counts


def shoelace(p: np.ndarray) -> float:
    """Signed area of a closed (L, 2) polygon."""
    q = np.roll(p, -1, axis=0)
    return 0.5 * float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))


def all_faces(mesh) -> np.ndarray:
    return np.arange(mesh.n_faces)


def random_dirs(n: int, seed: int) -> np.ndarray:
    d = np.random.default_rng(seed).standard_normal((n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# --- boundary loops ---------------------------------------------------------


def test_grid_boundary_is_one_counter_clockwise_loop():
    m = P.grid(4, 3, normalise=False)
    loops = cluster_boundary_loops(m, all_faces(m))
    assert len(loops) == 1
    assert len(loops[0]) == 2 * (4 + 3)
    np.testing.assert_allclose(shoelace(m.vertices[loops[0], :2]), 1.0)
    # Consecutive vertices are mesh edges traversed in the faces' direction.
    half = {(int(a), int(b)) for f in m.faces for a, b in zip(f, np.roll(f, -1), strict=True)}
    lp = loops[0]
    assert all((int(a), int(b)) in half for a, b in zip(lp, np.roll(lp, -1), strict=True))


def test_annulus_gives_outer_and_hole_loops_of_opposite_orientation():
    profile = np.stack([np.linspace(0.5, 1.0, 3), np.zeros(3)], 1)
    m = P.revolve(profile, 24, name="annulus", normalise=False)
    loops = cluster_boundary_loops(m, all_faces(m))
    assert sorted(len(lp) for lp in loops) == [24, 24]
    areas = sorted(shoelace(m.vertices[lp, :2]) for lp in loops)
    poly = 0.5 * 24 * np.sin(2 * np.pi / 24)  # regular 24-gon of radius 1
    np.testing.assert_allclose(areas, [-0.25 * poly, poly])


def test_pinched_corner_splits_into_one_loop_per_sheet():
    """Two triangles touching at one vertex: the walk turns through each fan, giving 2 loops."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], float)
    m = from_arrays(v, np.array([[0, 1, 2], [0, 3, 4]]), normalise=False)
    loops = cluster_boundary_loops(m, [0, 1])
    assert [lp.tolist() for lp in loops] == [[0, 1, 2], [0, 3, 4]]
    assert cluster_boundary_loops(m, [1, 0, 1])[1].tolist() == [0, 3, 4]  # order-free, deduped


def test_pinched_grid_subset_loops_close_and_keep_area():
    """A checkerboard of grid cells meets itself at corners; the loops still bound its area."""
    m = P.grid(4, 4, normalise=False)
    cell = np.arange(m.n_faces) % 16  # both triangles of a cell share the cell index
    i, j = cell // 4, cell % 4
    ids = np.flatnonzero((i + j) % 2 == 0)
    loops = cluster_boundary_loops(m, ids)
    assert len(loops) == 8  # every selected cell is its own square loop
    assert all(len(lp) == 4 for lp in loops)
    np.testing.assert_allclose(sum(shoelace(m.vertices[lp, :2]) for lp in loops), 0.5)


def test_closed_surface_has_no_boundary():
    m = P.sphere(2, normalise=False)
    assert cluster_boundary_loops(m, all_faces(m)) == []


def test_bad_face_ids_rejected():
    m = P.grid(2, 2)
    with pytest.raises(HarnessError, match="face ids outside"):
        cluster_boundary_loops(m, [0, 99])


# --- winding numbers of points ------------------------------------------------


def test_winding_numbers_of_simple_and_doubled_loops():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    pts = np.array([[0.5, 0.5], [2.0, 0.5], [0.5, -0.5]])
    np.testing.assert_array_equal(winding_numbers([sq], pts), [1, 0, 0])
    np.testing.assert_array_equal(winding_numbers([sq[::-1]], pts), [-1, 0, 0])
    np.testing.assert_array_equal(winding_numbers([sq, sq], pts), [2, 0, 0])
    eight = np.array([[-1, -1], [1, 1], [1, -1], [-1, 1]], float)  # self-crossing bow-tie
    np.testing.assert_array_equal(winding_numbers([eight], [[0.5, 0], [-0.5, 0]]), [-1, 1])


def test_region_areas_of_a_doubly_wound_circle():
    t = np.linspace(0, 4 * np.pi, 400, endpoint=False)
    circle2 = np.stack([np.cos(t), np.sin(t)], 1)
    w, a = region_areas([circle2])
    big = a > 1e-12
    np.testing.assert_array_equal(w[big], [2])
    np.testing.assert_allclose(a[big], [0.5 * 200 * np.sin(2 * np.pi / 200)])


# --- diagnosis ------------------------------------------------------------------


def test_projection_basis_is_right_handed():
    for d in random_dirs(5, 3):
        u, v = projection_basis(d)
        np.testing.assert_allclose(np.cross(u, v), d, atol=1e-15)
    with pytest.raises(HarnessError, match="non-zero finite 3-vector"):
        projection_basis([0.0, 0.0, 0.0])


def test_disc_front_back_and_eq51():
    m = P.disc(normalise=False)
    ids = all_faces(m)
    dirs = random_dirs(12, 0)
    dirs[:, 2] = np.abs(dirs[:, 2]) + 0.05  # front side: ω·n > 0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    loops = cluster_boundary_loops(m, ids)
    for d in dirs:
        for sgn in (1, -1):
            uv = projection_basis(sgn * d)
            inside = m.centroids @ uv.T
            outside = 1.5 * m.vertices[loops[0]] @ uv.T  # beyond the rim
            w_in = winding_numbers([m.vertices[loops[0]] @ uv.T], inside)
            w_out = winding_numbers([m.vertices[loops[0]] @ uv.T], outside)
            np.testing.assert_array_equal(w_in, sgn)
            np.testing.assert_array_equal(w_out, 0)
            r = diagnose(m, ids, sgn * d, loops=loops)
            np.testing.assert_array_equal(r.winding, [sgn])
            assert (r.max_winding, r.min_winding) == ((1, 0) if sgn > 0 else (0, -1))
            np.testing.assert_allclose(r.signed_area, r.s_dot_w, rtol=1e-12)
            np.testing.assert_allclose(r.nonzero_area, abs(r.s_dot_w), rtol=1e-12)
            # Flat: the silhouette is the projected disc, and SUPA is exact.
            np.testing.assert_allclose(r.silhouette_area, abs(r.s_dot_w), rtol=1e-12)
            assert not r.has_w_ge_2


def test_overlapping_fold_seen_from_above_has_a_region_of_winding_two():
    m = P.overlapping_fold(turns=1.25, normalise=False)
    r = diagnose(m, all_faces(m), np.array([0.0, 0.0, 1.0]))
    assert r.has_w_ge_2 and r.max_winding == 2
    np.testing.assert_array_equal(r.winding, [1, 2])
    # The w = 2 sector is the quarter turn that lies over the start of the ramp.
    np.testing.assert_allclose(r.area_w_ge_2 / r.nonzero_area, 0.25, rtol=1e-12)
    # Two front layers there: the silhouette is the projected annulus, and SUPA overcounts it.
    np.testing.assert_allclose(r.silhouette_area, r.nonzero_area, rtol=1e-12)
    assert r.s_dot_w > 1.2 * r.silhouette_area
    assert r.samples_disagree == 0


def test_closed_sphere_winding_zero_everywhere():
    m = P.sphere(3, normalise=False)
    for d in random_dirs(4, 1):
        r = diagnose(m, all_faces(m), d)
        assert r.n_loops == 0 and r.max_winding == 0 and r.min_winding == 0
        assert r.signed_area == 0.0
        np.testing.assert_allclose(r.s_dot_w, 0.0, atol=1e-14)
        # The silhouette is still there (an inscribed polyhedron's shadow, a bit under π).
        assert 0.97 * np.pi < r.silhouette_area < np.pi
        assert r.samples_disagree == 0


def test_hemisphere_windings_and_side_on_undercount():
    """Fig. 49: seen from above the windings are {0, 1}; SUPA misses the dome outside the rim."""
    m = P.hemisphere(normalise=False)
    ids = all_faces(m)
    loops = cluster_boundary_loops(m, ids)
    for elev in (0.0, 10.0, 45.0, 80.0):
        e = np.radians(elev)
        r = diagnose(m, ids, np.array([np.cos(e), 0.3 * np.sin(e), np.sin(e)]), loops=loops)
        assert set(r.winding.tolist()) <= {1}
        assert r.min_winding == 0 and r.max_winding <= 1
    e = np.radians(10.0)
    r = diagnose(m, ids, np.array([np.cos(e), 0.0, np.sin(e)]), loops=loops, samples=3)
    # Continuous hemisphere: silhouette π/2 (1 + sin e), equator ellipse π sin e.
    np.testing.assert_allclose(r.nonzero_area, np.pi * np.sin(e), rtol=0.01)
    np.testing.assert_allclose(r.silhouette_area, 0.5 * np.pi * (1 + np.sin(e)), rtol=0.01)
    r = diagnose(m, ids, np.array([0.2, 0.1, -1.0]), loops=loops)
    assert set(r.winding.tolist()) == {-1}


@pytest.mark.parametrize(
    "mesh",
    [
        P.crinkled_sheet(16, 16, amplitude=0.3, normalise=False),
        P.hemisphere(8, 24, normalise=False),
        P.overlapping_fold(n_around=24, n_radial=2, normalise=False),
    ],
    ids=["crinkled", "hemisphere", "fold"],
)
def test_eq51_signed_area_equals_s_dot_omega(mesh):
    """Σ w_j α_j = S·ω on random directions. The region areas are exact, so the
    tolerance is rounding only (1e-11 of the area); the sampled winding numbers
    agree exactly with front − back layer counts."""
    ids = all_faces(mesh)
    loops = cluster_boundary_loops(mesh, ids)
    A = mesh.areas.sum()
    for d in random_dirs(6, 7):
        r = diagnose(mesh, ids, d, loops=loops)
        np.testing.assert_allclose(r.signed_area, r.s_dot_w, atol=1e-11 * A)
        assert r.samples_disagree == 0
        # The silhouette (estimated) contains every region of non-zero winding.
        assert r.silhouette_area >= 0.99 * r.nonzero_area
        assert r.silhouette_area <= A


def test_winding_equals_front_minus_back_layers_at_random_points():
    """Stokes, checked by two independent computations at points of the plane."""
    m = P.overlapping_fold(n_around=24, normalise=False)
    loops = cluster_boundary_loops(m, all_faces(m))
    rng = np.random.default_rng(5)
    for d in random_dirs(3, 11):
        uv = projection_basis(d)
        v2 = m.vertices @ uv.T
        sign = np.sign(m.area_normals @ d).astype(np.int64)
        pts = rng.uniform(v2.min(0), v2.max(0), size=(2000, 2))
        front, back, _ = layer_counts(v2[m.faces], sign, m.vertices[m.faces] @ d, pts)
        w = winding_numbers([v2[lp] for lp in loops], pts)
        np.testing.assert_array_equal(w, front - back)


def test_diagnosis_invariant_under_rigid_motion():
    m = P.overlapping_fold(n_around=24, normalise=False)
    q, _ = np.linalg.qr(np.random.default_rng(2).standard_normal((3, 3)))
    moved = from_arrays(m.vertices @ q.T + [3.0, -1.0, 2.0], m.faces, normalise=False)
    d = np.array([0.3, -0.2, 0.9])
    a = diagnose(m, all_faces(m), d)
    b = diagnose(moved, all_faces(moved), q @ d)
    np.testing.assert_array_equal(a.winding, b.winding)
    np.testing.assert_allclose(b.area, a.area, rtol=1e-9)
    np.testing.assert_allclose(b.silhouette_area, a.silhouette_area, rtol=1e-9)


def test_diagnose_exceptions_adds_columns_per_pair():
    m = P.overlapping_fold(n_around=24, normalise=False)
    tree = median_split_tree(m)
    dirs = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    leaf = 0
    ex = pd.DataFrame(
        {"cluster": [tree.root, tree.root, leaf], "direction": [0, 1, 0], "dx": [0.1, 0.2, 0.3]}
    )
    out = diagnose_exceptions(m, tree, ex, dirs)
    assert out["dx"].tolist() == [0.1, 0.2, 0.3]
    assert out["has_w_ge_2"].tolist() == [True, False, False]
    assert out["max_winding"].tolist() == [2, 0, 1]
    assert out["min_winding"].tolist() == [0, -2, 0]
    np.testing.assert_allclose(out["signed_area"], out["s_dot_w"], atol=1e-12)
    renamed = ex.rename(columns={"direction": "dx_argmax"})
    alt = diagnose_exceptions(m, tree, renamed, dirs, direction_column="dx_argmax")
    np.testing.assert_array_equal(alt["max_winding"], out["max_winding"])
    with pytest.raises(HarnessError, match="missing column"):
        diagnose_exceptions(m, tree, ex.drop(columns="direction"), dirs)
    with pytest.raises(HarnessError, match="direction indices outside"):
        diagnose_exceptions(m, tree, ex.assign(direction=[0, 1, 3]), dirs)


def test_visible_area_is_the_front_nearest_area():
    """Outward hemisphere: front faces of a convex dome are never hidden, so the VPA is the
    NUPA, while the silhouette also counts the inside seen (back faces) through the rim."""
    m = P.hemisphere(normalise=False)
    ids = all_faces(m)
    loops = cluster_boundary_loops(m, ids)
    for d in random_dirs(4, 9):
        d[2] = abs(d[2])
        r = diagnose(m, ids, d, loops=loops, samples=3)
        nupa = np.maximum(m.area_normals @ d, 0).sum()
        np.testing.assert_allclose(r.visible_area, nupa, rtol=0.01)
        assert r.visible_area <= r.silhouette_area
    r = diagnose(m, ids, np.array([0.0, 0.0, -1.0]), loops=loops)  # from below: all inside
    assert r.visible_area == 0.0 and r.covered_w_pos_area == 0.0


def capped_fold():
    """The fold plus a back-facing annulus above it: w ≤ 1 everywhere, yet SUPA > VPA = 0."""
    f = P.overlapping_fold(turns=1.25, n_around=24, normalise=False)
    profile = np.stack([np.linspace(0.4, 1.0, 4), np.zeros(4)], 1)
    cap = P.revolve(profile, 24, name="cap", normalise=False)
    v = np.concatenate([f.vertices, cap.vertices + np.array([0.0, 0.0, 1.0])])
    faces = np.concatenate([f.faces, cap.faces[:, ::-1] + len(f.vertices)])
    return from_arrays(v, faces, name="capped_fold", normalise=False)


def test_supa_can_exceed_vpa_without_winding_two_when_a_back_face_covers():
    m = capped_fold()
    r = diagnose(m, all_faces(m), np.array([0.0, 0.0, 1.0]))
    assert not r.has_w_ge_2 and r.max_winding == 1
    assert r.visible_area == 0.0  # the cap, facing down, is nearest everywhere
    assert r.s_dot_w > 0.1 * r.nonzero_area  # SUPA > VPA
    np.testing.assert_allclose(r.covered_w_pos_area, r.nonzero_area, rtol=1e-9)


@pytest.mark.parametrize("name", ["fold", "capped", "hemisphere"])
def test_refined_rule_bounds_supa_minus_vpa(name):
    """S·ω − VPA ≤ Σ_{w≥2} (w − 1) α + area{w ≥ 1, back face nearest} (module docstring);
    the sampled areas are estimates, so allow 2% of the cluster area."""
    m = {
        "fold": P.overlapping_fold(n_around=24, normalise=False),
        "capped": capped_fold(),
        "hemisphere": P.hemisphere(8, 24, normalise=False),
    }[name]
    ids = all_faces(m)
    loops = cluster_boundary_loops(m, ids)
    A = m.areas.sum()
    for d in random_dirs(6, 4):
        r = diagnose(m, ids, d, loops=loops)
        over = float(np.sum(np.maximum(r.winding - 1, 0) * r.area))
        assert max(r.s_dot_w, 0.0) - r.visible_area <= over + r.covered_w_pos_area + 0.02 * A


def test_visible_area_agrees_with_the_ray_engine():
    """Two independent VPAs of a self-occluding cluster: 2D layers vs traced rays."""
    from harness.vpa import vpa

    m = P.overlapping_fold(n_around=24, normalise=False)
    tree = median_split_tree(m)
    dirs = random_dirs(4, 13)
    rays = vpa(m, tree, dirs, estimator="stratified", samples=16, threads=1)[tree.root]
    ours = [diagnose(m, all_faces(m), d, samples=4).visible_area for d in dirs]
    np.testing.assert_allclose(ours, rays, atol=0.02 * m.areas.sum())


# --- the compiled batch diagnosis -------------------------------------------------


def stacked_sheets():
    """Two front-facing 2 × 1 sheets (z = 0, 0.5) under a back-facing unit sheet (z = 1).

    Seen from +z: on x ∈ [0, 1] w = 2 − 1 = 1 with the back sheet nearest (covered
    area 1); on x ∈ [1, 2] w = 2 with a front sheet nearest (Σ (w − 1) α = 1).
    S·ω = 2 + 2 − 1 = 3 and VPA = 1, so SUPA − VPA = 2 = 1 + 1 exactly. Every
    triangle lies in one of the two regions, so the sampled areas are exact too.
    """
    verts, faces = [], []

    def sheet(x0: int, x1: int, z: float, back: bool) -> None:
        for x in range(x0, x1):
            b = len(verts)
            verts.extend([[x, 0, z], [x + 1, 0, z], [x + 1, 1, z], [x, 1, z]])
            quad = [[b, b + 1, b + 2], [b, b + 2, b + 3]]
            faces.extend([q[::-1] for q in quad] if back else quad)

    sheet(0, 2, 0.0, False)
    sheet(0, 2, 0.5, False)
    sheet(0, 1, 1.0, True)
    return from_arrays(np.array(verts, float), np.array(faces), name="stacked", normalise=False)


def _batch(mesh, samples, dirs):
    tree = median_split_tree(mesh)
    ex = pd.DataFrame({"cluster": tree.root, "direction": np.arange(len(dirs))})
    return diagnose_exceptions(mesh, tree, ex, dirs, samples=samples)


def test_second_mechanism_front_region_under_a_back_sheet_analytic_areas():
    out = _batch(stacked_sheets(), 3, np.array([[0.0, 0.0, 1.0]])).iloc[0]
    assert out["max_winding"] == 2 and out["min_winding"] == 0
    np.testing.assert_allclose(out["s_dot_w"], 3.0, rtol=1e-12)
    np.testing.assert_allclose(out["signed_area"], 3.0, rtol=1e-12)
    np.testing.assert_allclose(out["excess_w_ge_2"], 1.0, rtol=1e-12)
    np.testing.assert_allclose(out["covered_w_pos_area"], 1.0, rtol=1e-12)
    np.testing.assert_allclose(out["vpa_layers"], 1.0, rtol=1e-12)
    np.testing.assert_allclose(out["visible_area"], 1.0, rtol=1e-12)
    # SUPA − VPA is the sum of the two mechanisms, and neither alone suffices.
    excess = out["s_dot_w"] - out["vpa_layers"]
    np.testing.assert_allclose(excess, out["excess_w_ge_2"] + out["covered_w_pos_area"])
    assert excess > out["excess_w_ge_2"] + 0.5 and excess > out["covered_w_pos_area"] + 0.5


def test_fold_excess_fully_accounted_for_by_the_w2_region():
    """Fig. 50 fold from above: every point's nearest layer faces the viewer, so the VPA is
    the annulus and SUPA − VPA is exactly the w = 2 sector's area (no covered area)."""
    m = P.overlapping_fold(turns=1.25, n_around=24, normalise=False)
    out = _batch(m, 4, np.array([[0.0, 0.0, 1.0]])).iloc[0]
    assert out["covered_w_pos_area"] == 0.0
    np.testing.assert_allclose(out["vpa_layers"], out["nonzero_area"], rtol=1e-9)
    np.testing.assert_allclose(out["s_dot_w"] - out["vpa_layers"], out["excess_w_ge_2"], rtol=1e-9)
    np.testing.assert_allclose(out["excess_w_ge_2"], 0.25 * out["nonzero_area"], rtol=1e-9)


@pytest.mark.parametrize("name", ["fold", "capped", "stacked", "hemisphere"])
def test_batch_agrees_with_the_loop_based_diagnosis(name):
    """Unchained boundary edges (compiled) vs chained loops (Python): same regions and
    samples; and the refined bound with the batch's own VPA on random directions."""
    m = {
        "fold": P.overlapping_fold(n_around=24, normalise=False),
        "capped": capped_fold(),
        "stacked": stacked_sheets(),
        "hemisphere": P.hemisphere(8, 24, normalise=False),
    }[name]
    dirs = random_dirs(6, 21)
    out = _batch(m, 3, dirs)
    A = m.areas.sum()
    for d, r in zip(dirs, out.itertuples(), strict=True):
        ref = diagnose(m, all_faces(m), d, samples=3)
        assert (r.max_winding, r.min_winding) == (ref.max_winding, ref.min_winding)
        for k in ("s_dot_w", "signed_area", "nonzero_area", "area_w_ge_2", "silhouette_area",
                  "visible_area", "covered_w_pos_area"):  # fmt: skip
            np.testing.assert_allclose(getattr(r, k), getattr(ref, k), rtol=1e-9, atol=1e-12 * A)
        over = float(np.sum(np.maximum(ref.winding - 1, 0) * ref.area))
        np.testing.assert_allclose(r.excess_w_ge_2, over, rtol=1e-9, atol=1e-12 * A)
        assert max(r.s_dot_w, 0.0) - r.vpa_layers <= over + r.covered_w_pos_area + 0.02 * A


def test_batch_vpa_converges_to_the_ray_engine_and_ignores_thread_count():
    import numba

    from harness.vpa import vpa

    m = P.overlapping_fold(n_around=24, normalise=False)
    tree = median_split_tree(m)
    dirs = random_dirs(4, 13)
    rays = vpa(m, tree, dirs, estimator="stratified", samples=64, threads=1)[tree.root]
    ex = pd.DataFrame({"cluster": tree.root, "direction": np.arange(len(dirs))})
    ours = diagnose_exceptions(m, tree, ex, dirs, samples=8)
    np.testing.assert_allclose(ours["vpa_layers"], rays, atol=0.01 * m.areas.sum())
    previous = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = diagnose_exceptions(m, tree, ex, dirs, samples=8)
    finally:
        numba.set_num_threads(previous)
    pd.testing.assert_frame_equal(one, ours, check_exact=True)
    none = diagnose_exceptions(m, tree, ex, dirs, samples=0)
    assert none["vpa_layers"].isna().all() and (none["n_samples"] == 0).all()
    np.testing.assert_array_equal(none["excess_w_ge_2"], ours["excess_w_ge_2"])
    with pytest.raises(HarnessError, match="samples must be >= 0"):
        diagnose_exceptions(m, tree, ex, dirs, samples=-1)
