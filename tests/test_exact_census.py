"""Exact census: the winding identity with every term exact, analytic layer areas, and an
exact classification with no class left unexplained."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import real_model_path
from test_exact import _stress_mesh, _two_sheets

from harness.attributes import compute_attributes
from harness.census import (
    Convergence,
    diagnose_and_classify,
    exception_pairs,
    pair_verdicts,
    sample_pairs,
)
from harness.config import Config, DirectionsConfig, StatsConfig, VpaConfig
from harness.directions import sphere_directions
from harness.estimators import supa
from harness.exact import exact_vpa
from harness.exact_layers import exact_layers
from harness.hierarchy import build_hierarchy
from harness.mesh import from_arrays, load_mesh
from harness.procedural import overlapping_fold, sawtooth_sheet, teacup
from harness.tree import from_merges

THR = (0.0, 0.001, 0.01)


def _all_pairs(mesh, tree, n_dirs):
    c = np.arange(mesh.n_faces, tree.n_nodes)
    return pd.DataFrame(
        {"cluster": np.repeat(c, n_dirs), "direction": np.tile(np.arange(n_dirs), len(c))}
    )


def _identity_gap(lay):
    """(S·ω − VPA) − (Σ_{w≥2}(w−1)α + covered − Σ_{w<0}(−w)α − front_w_le_0)."""
    lhs = lay["s_dot_w_exact"] - lay["vpa_exact"]
    rhs = (lay["excess_w_ge_2_exact"] + lay["covered_exact"] - lay["neg_winding"]
           - lay["front_w_le_0"])  # fmt: skip
    return (lhs - rhs).to_numpy()


def _without_duplicates(mesh):
    """The mesh without faces that coincide with an earlier one (either orientation): the
    identity counts one nearest layer per point, the VPA every coincident front face."""
    key = np.sort(mesh.faces, axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    return from_arrays(mesh.vertices, mesh.faces[np.sort(first)], normalise=False)


MESHES = {
    "fold": overlapping_fold,
    "teacup": lambda: teacup(12),
    "sawtooth": lambda: sawtooth_sheet(teeth=4, segments=3),
    "two_sheets": lambda: _without_duplicates(_two_sheets()),
    "stress": lambda: _without_duplicates(_stress_mesh()),
}


@pytest.mark.parametrize("name", sorted(MESHES))
def test_winding_identity_holds_exactly_on_every_cluster(name):
    mesh = MESHES[name]()
    tree = build_hierarchy(mesh)
    dirs = sphere_directions(16)
    lay = exact_layers(mesh, tree, _all_pairs(mesh, tree, len(dirs)), dirs)
    area = tree.range_sums(mesh.areas)[lay["cluster"]]
    # 1e-9 of the cluster's area, or the areas' absolute rounding (1e-15 of the unit box
    # the normalised mesh fits) for the slivers of the stress mesh
    assert (np.abs(_identity_gap(lay)) <= 1e-9 * area + 1e-15).all()
    # the layer map's VPA is the exact engine's (the whole tree in one pass)
    ex = exact_vpa(mesh, tree, dirs)[lay["cluster"], lay["direction"]]
    np.testing.assert_allclose(lay["vpa_exact"], ex, rtol=0, atol=1e-12 * area.max())
    s_dot_w = tree.range_sums(mesh.area_normals @ dirs.T)[lay["cluster"], lay["direction"]]
    np.testing.assert_allclose(lay["s_dot_w_exact"], s_dot_w, rtol=0, atol=1e-12 * area.max())
    for col in ("covered_exact", "front_w_le_0", "silhouette_exact", "neg_winding"):
        assert (lay[col] >= 0).all()
    assert (lay["silhouette_exact"] >= lay["vpa_exact"] - 1e-9 * area - 1e-15).all()
    if name in ("fold", "teacup"):
        assert (lay["covered_exact"] > 1e-6 * area).any() or (lay["excess_w_ge_2_exact"] > 0).any()


def test_stacked_squares_covered_by_a_back_sheet():
    """Two front unit squares (z = 0, 0.5) under a back-facing one (z = 1), seen from +z:
    w = 1 everywhere, the nearest face is the back one, so covered = 1, VPA = 0, S·ω = 1,
    silhouette 1. With the back sheet shifted by 1/2 in x: w = 2 on the uncovered half
    (VPA 1/2), w = 1 under the back sheet (covered 1/2), w = −1 beyond (silhouette 3/2)."""
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    for shift, want in ((0.0, dict(covered=1.0, vpa=0.0, sil=1.0)),
                        (0.5, dict(covered=0.5, vpa=0.5, sil=1.5))):  # fmt: skip
        v = np.concatenate([sq, sq + np.array([0, 0, 0.5]), sq + np.array([shift, 0, 1.0])])
        f = np.concatenate([quad, quad + 4, quad[:, ::-1] + 8])
        mesh = from_arrays(v, f, normalise=False)
        tree = from_merges(6, np.array([0, 2, 4, 6, 8]), np.array([1, 3, 5, 7, 9]))
        up = np.array([[0.0, 0.0, 1.0]])
        lay = exact_layers(mesh, tree, pd.DataFrame({"cluster": [tree.root], "direction": [0]}), up)
        r = lay.iloc[0]
        np.testing.assert_allclose(
            [r["covered_exact"], r["vpa_exact"], r["silhouette_exact"]],
            [want["covered"], want["vpa"], want["sil"]],
            atol=1e-12,
        )
        np.testing.assert_allclose(r["s_dot_w_exact"], 1.0, atol=1e-12)
        assert abs(_identity_gap(lay)[0]) < 1e-12


def _config(n_dirs):
    return Config(
        experiment="exceptions",
        name="t",
        directions=DirectionsConfig(count=n_dirs, method="stratified"),
        vpa=VpaConfig(estimator="centroid"),
        stats=StatsConfig(thresholds=THR, block=16),
    )


def _exact_census(mesh, tree, n_dirs, sample=0):
    dirs = sphere_directions(n_dirs)
    attrs = compute_attributes(mesh, tree)
    pairs = exception_pairs(mesh, tree, attrs, dirs, _config(n_dirs))
    pairs = sample_pairs(pairs, sample, 0).reset_index(drop=True)
    diag = diagnose_and_classify(mesh, tree, pairs, dirs, THR, Convergence(), exact=True)
    return dirs, diag


def _assert_no_bad_vpa(mesh, tree, dirs, vpa):
    """Over every (cluster, direction) pair: no NaN, no negative VPA, none above the
    cluster's projected front area Σ (a_f·ω)⁺ (up to the prefix sums' rounding)."""
    per_face = np.clip(mesh.area_normals[tree.order] @ dirs.T, 0, None)
    csum = np.vstack([np.zeros(len(dirs)), np.cumsum(per_face, axis=0)])
    front = csum[tree.end] - csum[tree.start]
    counts = (np.isnan(vpa).sum(), (vpa < 0).sum(), (vpa > front + 1e-12 * csum[-1]).sum())
    assert counts == (0, 0, 0), counts


def _check_census(mesh, tree, dirs, diag):
    assert len(diag) > 0
    area = diag["area"].to_numpy()
    assert (np.abs(_identity_gap(diag)) <= 1e-9 * area).all()
    full = exact_vpa(mesh, tree, dirs)
    _assert_no_bad_vpa(mesh, tree, dirs, full)
    ex = full[diag["cluster"], diag["direction"]]
    np.testing.assert_allclose(diag["vpa_exact"], ex, rtol=0, atol=1e-12 * area.max())
    dx_true = (np.maximum(diag["s_dot_w_exact"], 0) - ex) / area
    for t in THR:
        cls = diag[f"class_gt_{t:g}"]
        exc = diag[f"exc_gt_{t:g}"]
        assert (cls[exc] != "").all() and (cls[~exc] == "").all()
        assert not (cls == "neither").any()
        # artifacts are exactly the pairs the true VPA does not make exceptions
        np.testing.assert_array_equal(cls[exc] == "artifact", dx_true[exc] <= t + 1e-9)
    return diag


def test_exact_census_classifies_every_exception_of_a_teacup():
    mesh = teacup()
    tree = build_hierarchy(mesh)
    dirs, diag = _exact_census(mesh, tree, 64)
    diag = _check_census(mesh, tree, dirs, diag)
    cls = diag["class_gt_0"]
    assert (cls == "artifact").any() and (cls != "artifact").any()


@pytest.mark.real
def test_exact_census_on_sampled_exception_pairs_of_a_statue():
    """The identity and the classes on 150 exception pairs of the Buddha, and no NaN,
    negative or above-front exact VPA over all its (cluster, direction) pairs (16 dirs)."""
    mesh = load_mesh(real_model_path("happy_buddha_100k"))
    tree = build_hierarchy(mesh)
    dirs, diag = _exact_census(mesh, tree, 16, sample=150)
    _check_census(mesh, tree, dirs, diag)


def _run_table4_on_teacup(tmp_path, params):
    """The table4 experiment on the procedural teacup, 16 directions; its output folder."""
    from experiments.table4 import run

    cfg = Config(
        experiment="table4",
        name="t",
        models=("procedural:teacup",),
        out=str(tmp_path),
        directions=DirectionsConfig(count=16, method="stratified"),
        stats=StatsConfig(thresholds=THR, block=16),
        params=params,
    )
    return run(cfg).parent


def test_table4_experiment_with_exact_rows_and_exact_census(tmp_path):
    """configs/table4_exact.toml's settings on a procedural model: centroid, stratified and
    exact rows in one table4.csv, the numerical stress counters zero on each, and the
    census exact by default with no `neither`."""
    from experiments.table4 import Table4Params

    out = _run_table4_on_teacup(
        tmp_path,
        Table4Params(stratified_models=("procedural:teacup",), stratified_samples=4,
                     exact_models=("procedural:teacup",), crosscheck=5, form_factors=False),
    )  # fmt: skip
    table = pd.read_csv(out / "table4.csv")
    assert table["estimator"].tolist() == ["centroid", "stratified", "exact"]
    assert table.loc[2, "rays"] == 0 and table.loc[2, "pairs_clipped"] > 0
    assert table.loc[1, "rays"] == 4 * table.loc[0, "rays"] > 0  # K = 4 points per face
    assert (table[["vpa_nan", "vpa_negative", "vpa_above_front"]] == 0).all().all()
    diag = pd.read_csv(out / "diagnosis.csv", keep_default_na=False)
    assert len(diag) and not (diag.filter(like="class_gt_") == "neither").any().any()
    assert "vpa_exact" in diag.columns
    report = (out / "report.md").read_text()
    assert "no tolerance beyond float rounding" in report
    assert "median Δx exact" in report and "median Δx converged" not in report


def test_table4_sampled_census_on_request(tmp_path):
    """``exact_census = false``: the sampled census (2D layers, a stated tolerance)."""
    from experiments.table4 import Table4Params

    out = _run_table4_on_teacup(
        tmp_path, Table4Params(exact_census=False, crosscheck=0, form_factors=False)
    )
    diag = pd.read_csv(out / "diagnosis.csv", keep_default_na=False)
    assert len(diag) and "vpa_layers" in diag.columns and "vpa_exact" not in diag.columns
    assert (diag["vpa_layers"] > 0).all() and "refined" in diag.columns
    report = (out / "report.md").read_text()
    assert "within the converged estimate's resolution 0.002·A" in report
    assert "median Δx converged" in report and "median Δx exact" not in report


@pytest.mark.parametrize("name", ["table4", "table4_exact", "table4_pairs"])
def test_shipped_table4_configs_run_the_exact_census(name):
    """No shipped Table 4 config falls back to the sampled census (its 0.002·A tolerance)."""
    import experiments.table4  # noqa: F401  (registers the experiment's params)
    from harness.config import load_config

    cfg = load_config(Path(__file__).parents[1] / "configs" / f"{name}.toml")
    assert cfg.params.exact_census


def test_exact_pass_has_no_nan_negative_or_excess_vpa_on_the_stress_mesh():
    """The pipeline's exact pass counts NaN, negative and above-front VPA values (0 here:
    edge-on faces, slivers, zero-area, coincident and interpenetrating faces), over
    directions that include ones lying in face planes."""
    from harness.pipeline import run_exceptions

    mesh = _stress_mesh()
    tree = build_hierarchy(mesh)
    cfg = Config(
        experiment="exceptions",
        name="t",
        directions=DirectionsConfig(count=64, method="stratified"),
        vpa=VpaConfig(estimator="exact"),
        stats=StatsConfig(thresholds=THR, block=16),
    )
    s, _, _ = run_exceptions(mesh, cfg, progress=False, tree=tree)
    assert (s["vpa_nan"], s["vpa_negative"], s["vpa_above_front"]) == (0, 0, 0)
    assert s["directions"] == 64 and s["pairs_clipped"] > 0


def test_stress_counters_catch_bad_vpa_blocks():
    """A VPA block with one NaN, two negative values and one value above the projected front
    area is counted as such, on the fused and the array path alike, and across a merge."""
    from harness.estimators import ESTIMATORS, nupa, pack
    from harness.stats import ExceptionStats

    mesh = teacup()
    tree = build_hierarchy(mesh)
    attrs = compute_attributes(mesh, tree)
    dirs = sphere_directions(9)
    good = nupa(attrs, dirs)
    bad = good.copy()
    c = int(np.argmax(attrs.A))
    bad[c, 0], bad[c, 1], bad[c + 1 if c + 1 < len(bad) else 0, 2] = np.nan, -1e-9, -0.5
    bad[c, 3] = good[c, 3] + 1e-6 * attrs.A[c]
    cfg = StatsConfig(thresholds=THR)
    counts = []
    for path in ("fused", "arrays", "merged"):
        st = ExceptionStats(attrs.A, attrs.n_faces, len(dirs), cfg)
        if path == "fused":
            st.add_estimators(0, pack(attrs), dirs, bad)
        elif path == "arrays":
            st.add(0, {n: f(attrs, dirs) for n, f in ESTIMATORS.items()} | {"vpa": bad})
        else:
            for lo, hi in ((0, 3), (3, 9)):
                part = ExceptionStats(attrs.A, attrs.n_faces, len(dirs), cfg)
                part.add_estimators(lo, pack(attrs), dirs[lo:hi], bad[:, lo:hi])
                st.merge(part.state())
        s = st.summary()
        counts.append((s["vpa_nan"], s["vpa_negative"], s["vpa_above_front"]))
    assert counts == [(1, 2, 1)] * 3
    st = ExceptionStats(attrs.A, attrs.n_faces, len(dirs), cfg)
    st.add_estimators(0, pack(attrs), dirs, good)
    assert (st.summary()["vpa_nan"], st.summary()["vpa_negative"]) == (0, 0)
    assert st.summary()["vpa_above_front"] == 0


def test_pair_verdicts_agree_with_the_exact_census_on_every_pair():
    """The lockstep verdict (two VPA passes, no layers) and the exact census of every
    exception pair of a teacup give the same violated / artifact counts, and its missed
    pairs are the exact exceptions outside the centroid estimator's list."""
    mesh = teacup()
    tree = build_hierarchy(mesh)
    dirs, diag = _exact_census(mesh, tree, 64)
    attrs = compute_attributes(mesh, tree)
    v = pair_verdicts(mesh, tree, attrs, dirs, _config(64)).set_index("threshold")
    full = exact_vpa(mesh, tree, dirs)
    dx_true = np.where(attrs.A[:, None] > 0, (supa(attrs, dirs) - full) / attrs.A[:, None], 0)
    listed = np.zeros_like(dx_true, dtype=bool)
    for t in THR:
        cls = diag[f"class_gt_{t:g}"]
        row = v.loc[f"{t:g}"]
        assert row["exceptions"] == (cls != "").sum() > 0
        assert row["artifact"] == (cls == "artifact").sum() > 0
        assert row["violated"] == cls.isin(["w_ge_2", "covered"]).sum()
        listed[:] = False
        exc = diag[diag[f"exc_gt_{t:g}"]]
        listed[exc["cluster"], exc["direction"]] = True
        assert row["missed"] == (~listed & (dx_true > t + 1e-9)).sum()
        assert row["pairs"] == dx_true.size
    assert v.loc["0", "violated"] > 0
