"""Internal form factors and their bounds (docs/math.md §10, Eqs. 66–72)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from cluster_trees import median_split_tree
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.attributes import compute_attributes
from harness.directions import sphere_directions
from harness.errors import HarnessError
from harness.formfactor import (
    default_tolerance,
    form_factors,
    internal_form_factors,
    summarize_form_factors,
    width_histogram,
)
from harness.mesh import from_arrays
from harness.procedural import hemisphere, sphere

DIRS = sphere_directions(484)
D = len(DIRS)


def axis_nupa(area_normals: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
    """Exact NUPA along +x, −x, +y, −y, +z, −z of a frame (rows; default world axes), (6,)."""
    d = area_normals @ (np.eye(3) if frame is None else frame).T
    return np.stack([np.maximum(d, 0).sum(0), np.maximum(-d, 0).sum(0)], 1).ravel()


def random_rotation(seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return q


def test_flat_cluster_has_no_interreflection():
    """VPA = A cos⁺θ: A_ext = A and F_int = 0, within the quadrature tolerance."""
    areas = np.array([1.0, 2.5, 0.3])
    normals = random_rotation(0)  # three unit normals in general position
    S = areas[:, None] * normals
    vpa_sum = np.maximum(S @ DIRS.T, 0.0).sum(axis=1)
    P = np.stack([axis_nupa(s[None]) for s in S])
    df = internal_form_factors(areas, S, P, vpa_sum, D, supa_sum=vpa_sum)
    tol = default_tolerance(D)
    np.testing.assert_allclose(df["A_ext"], areas, rtol=tol)
    np.testing.assert_allclose(df["F_int"], 0.0, atol=tol)
    np.testing.assert_allclose(df["F_upper"], 0.0, atol=1e-15)  # |S| = A
    np.testing.assert_array_equal(df["F_lower"], 0.0)
    assert not df["outside"].any() and not df["above_disc"].any()
    np.testing.assert_allclose(df["F_upper_disc"], df["F_int"], atol=1e-15)


def test_flat_cluster_on_the_z_axis_is_exact_with_stratified_directions():
    """(cos θ)⁺ is linear in cos θ in every stratum of the 22 x 22 set: exact quadrature."""
    df = internal_form_factors(
        [2.0], [[0, 0, 2.0]], [[0, 0, 0, 0, 2.0, 0]], [np.maximum(2.0 * DIRS[:, 2], 0).sum()], D
    )
    np.testing.assert_allclose(df["F_int"], 0.0, atol=1e-14)


def test_sphere_exact_vpa_gives_no_interreflection_and_a_clipped_lower_bound():
    r = 0.7
    A = 4 * np.pi * r**2
    vpa_sum = np.full(1, D * np.pi * r**2)  # πr² in every direction
    P = np.full((1, 6), np.pi * r**2)  # Σ P_k = 1.5 A
    df = internal_form_factors([A], np.zeros((1, 3)), P, vpa_sum, D)
    np.testing.assert_allclose(df["A_ext"], A, rtol=1e-14)
    np.testing.assert_allclose(df["F_int"], 0.0, atol=1e-14)
    np.testing.assert_allclose(P.sum() / A, 1.5)
    assert df["F_lower"].iloc[0] == 0.0  # 1 − 1.5 clipped
    assert df["F_upper"].iloc[0] == 1.0  # S = 0
    assert not df["outside"].any()


def inward_bowl(rings: int = 8, sectors: int = 32):
    """Hemisphere with flipped faces: concave, seen from inside through the opening (z = 0)."""
    h = hemisphere(rings, sectors, normalise=False)
    return from_arrays(h.vertices, h.faces[:, ::-1], name="bowl", normalise=False)


def test_concave_bowl_exact_vpa_is_within_bounds():
    """Inside of a hemisphere: every ray through the opening meets the inside once and the
    outside hides it otherwise, so VPA(ω) = (S·ω)⁺ exactly, with S = −(opening area) z.
    Then F_int = 1 − |S|/A ≈ 1/2 (the bowl sees its opening with form factor 1/2)."""
    m = inward_bowl()
    tree = median_split_tree(m)
    attrs = compute_attributes(m, tree)
    root = tree.root
    S = attrs.S[root]
    opening = 0.5 * 32 * np.sin(2 * np.pi / 32)
    np.testing.assert_allclose(S, [0, 0, -opening], atol=1e-12)
    vpa_sum = np.maximum(DIRS @ S, 0).sum()
    df = internal_form_factors(
        attrs.A[[root]], S[None], attrs.nupa_obb[[root]], [vpa_sum], D, attrs.side_areas[[root]]
    )
    row = df.iloc[0]
    assert row["F_int"] > 0.4
    np.testing.assert_allclose(row["F_int"], 1 - opening / m.areas.sum(), atol=1e-12)
    np.testing.assert_allclose(row["F_int"], 0.5, atol=0.01)  # mesh vs continuous bowl
    assert row["F_lower"] <= row["F_lower_box"] <= row["F_int"] <= row["F_upper"] + 1e-12
    assert not row["outside"]


def test_concave_bowl_with_the_vpa_engine():
    """Same bowl, VPA traced by the ray engine (centroid estimator) for every cluster."""
    m = inward_bowl(6, 16)
    tree = median_split_tree(m)
    dirs = sphere_directions(100)
    df = form_factors(m, tree, dirs, threads=1)
    root = df.iloc[tree.root]
    opening = 0.5 * 16 * np.sin(2 * np.pi / 16)
    # Centroid rays count a face wholly visible or hidden: close to the exact 1 − |S|/A.
    np.testing.assert_allclose(root["F_int"], 1 - opening / m.areas.sum(), atol=0.03)
    assert root["F_int"] > 0.3
    assert not df["outside"].any()
    # A flat leaf face has no interreflection up to the quadrature error.
    leaves = df.iloc[: m.n_faces]
    assert (leaves["F_int"].abs() <= default_tolerance(100)).all()
    np.testing.assert_array_equal(df["depth"], tree.depth)


@settings(derandomize=True, deadline=None, max_examples=60)
@given(
    st.integers(1, 12),
    st.integers(0, 2**31 - 1),
)
def test_upper_bound_never_below_lower_bound(n, seed):
    """1 − |S|/A ≥ max(0, 1 − Σ P_k/A), and the NUPA lower bound is always 0 (Σ P_k ≥ A)."""
    rng = np.random.default_rng(seed)
    an = rng.standard_normal((n, 3)) * rng.uniform(0.01, 2.0, (n, 1))
    frame = random_rotation(seed)
    A = np.linalg.norm(an, axis=1).sum()
    P = axis_nupa(an, frame)
    df = internal_form_factors([A], an.sum(0)[None], P[None], [0.5 * D * A / 4], D)
    assert df["F_upper"].iloc[0] >= df["F_lower"].iloc[0]
    assert df["F_lower"].iloc[0] == 0.0
    assert P.sum() >= A * (1 - 1e-12)


def test_bounds_flags_and_tolerance():
    """A VPA sum that breaks each bound by more than the tolerance is flagged, and only then."""
    A = np.array([1.0, 1.0, 1.0])
    S = np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0.5]])
    P = np.tile([0.1, 0.1, 0.1, 0.1, 0.2, 0.1], (3, 1))  # Σ P = 0.7 → F_lower = 0.3
    tol = 0.01
    # F_int = 1 − 4/D Σ: pick F_int = 0.505 (above upper 0.5 but within tol), 0.6, 0.2.
    f = np.array([0.505, 0.6, 0.2])
    df = internal_form_factors(A, S, P, (1 - f) * D / 4, D, tol=tol)
    np.testing.assert_allclose(df["F_int"], f)
    np.testing.assert_allclose(df["F_lower"], 0.3)
    assert df["above"].tolist() == [False, True, False]
    assert df["below"].tolist() == [False, False, True]
    np.testing.assert_allclose(df["width"], 0.2)
    assert df.attrs["tol"] == tol


def test_box_capped_lower_bound_is_tighter():
    A = np.array([1.0])
    P = np.array([[0.4, 0.4, 0.4, 0.4, 0.6, 0.0]])  # deep grooves: big side-on NUPA
    side = np.array([[0.05, 0.05, 1.0]])  # thin box: small side areas ⊥ x, y
    df = internal_form_factors(A, [[0, 0, 0.6]], P, [0.7 * D / 4], D, side_areas=side)
    np.testing.assert_allclose(df["F_lower"], 0.0)
    np.testing.assert_allclose(df["F_lower_box"], 1 - (4 * 0.05 + 0.6))
    np.testing.assert_allclose(df["F_upper"], 0.4)
    np.testing.assert_allclose(df["width"], 0.2)
    assert not df["outside"].iloc[0]  # F_int = 0.3


def test_zero_area_clusters_are_nan_and_unflagged():
    df = internal_form_factors([0.0], [[0, 0, 0]], np.zeros((1, 6)), [0.0], D)
    assert np.isnan(df["F_int"].iloc[0]) and not df["outside"].iloc[0]


def test_bad_shapes_rejected():
    with pytest.raises(HarnessError, match=r"nupa_obb must have shape \(2, 6\)"):
        internal_form_factors([1, 1], np.zeros((2, 3)), np.zeros((2, 5)), [1, 1], D)
    with pytest.raises(HarnessError, match="n_dirs must be a positive integer"):
        internal_form_factors([1], np.zeros((1, 3)), np.zeros((1, 6)), [1], 0)


def test_summaries_per_model_and_depth():
    rows = []
    for model, f in (("a", [0.1, 0.9, 0.2, 0.3]), ("b", [0.0, 0.0, 0.0, 0.0])):
        df = internal_form_factors(
            np.ones(4), np.tile([0, 0, 0.5], (4, 1)), np.tile([0.2] * 6, (4, 1)),
            (1 - np.array(f)) * D / 4, D, tol=0.0,
        )  # fmt: skip
        df["model"] = model
        rows.append(df)
    df = pd.concat(rows, ignore_index=True)
    depth = np.array([0, 1, 1, 1] * 2)
    s = summarize_form_factors(df, depth)
    assert s[["model", "depth"]].values.tolist() == [["a", 0], ["a", 1], ["b", 0], ["b", 1]]
    np.testing.assert_allclose(s["frac_outside"], [0, 1 / 3, 0, 0])  # 0.9 > upper 0.5
    np.testing.assert_allclose(s["model_frac_outside"], [0.25, 0.25, 0, 0])
    np.testing.assert_allclose(s["width_mean"], 0.5)
    h = width_histogram(df, depth, bins=4)
    assert len(h) == 4 * 4
    assert h.groupby(["model", "depth"])["count"].sum().tolist() == [1, 3, 1, 3]
    assert h.loc[(h["bin_lo"] == 0.5), "count"].sum() == 8  # every width is 0.5
    with pytest.raises(HarnessError, match="no depth"):
        summarize_form_factors(df)


def test_sphere_mesh_clusters_close_to_no_interreflection():
    """A closed icosphere through the engine: the root's F_int ≈ 0 (convex, no self-view)."""
    m = sphere(1, normalise=False)
    tree = median_split_tree(m)
    df = form_factors(m, tree, sphere_directions(100), threads=1)
    root = df.iloc[tree.root]
    assert abs(root["F_int"]) <= default_tolerance(100)
    assert root["F_upper"] == pytest.approx(1.0)
    assert root["F_lower"] == 0.0
