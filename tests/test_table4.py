"""Table 4 experiment pieces on a small procedural model: diagnosis, classes, form factors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from harness.census import CLASSES, classify, diagnose_pairs, diagnosis_fractions, worst_pairs
from harness.config import Config, DirectionsConfig, StatsConfig, VpaConfig
from harness.directions import sphere_directions
from harness.errors import HarnessError

THR = (0.0, 0.001, 0.01)


def _cfg() -> Config:
    """The centroid exception pass of the tests: 64 stratified directions."""
    return Config(
        experiment="exceptions",
        name="t",
        directions=DirectionsConfig(count=64, method="stratified"),
        vpa=VpaConfig(estimator="centroid"),
        stats=StatsConfig(thresholds=THR, block=16),
    )


@pytest.fixture(scope="module")
def cup():
    from cluster_trees import median_split_tree

    from harness.pipeline import run_exceptions
    from harness.procedural import teacup

    mesh = teacup()
    tree = median_split_tree(mesh)
    _, clusters, _ = run_exceptions(mesh, _cfg(), progress=False, tree=tree)
    return mesh, tree, clusters, sphere_directions(64, "stratified")


def test_diagnose_pairs_samples_by_cluster_size_and_keeps_row_order(cup):
    mesh, tree, cl, dirs = cup
    pairs = worst_pairs(cl, tree.range_sums(mesh.areas), THR).sample(frac=1.0, random_state=1)
    diag = diagnose_pairs(mesh, tree, pairs, dirs, 4, 16, min_faces=8)
    np.testing.assert_array_equal(diag["cluster"], pairs["cluster"])
    big = diag["faces"] >= 8
    live = mesh.area_normals @ dirs.T != 0  # faces not edge-on along each direction
    assert big.any() and (~big).any()
    for mask, k in ((big, 4), (~big, 16)):
        sub = diag[mask]
        n_live = [
            live[tree.faces_of(c), d].sum()
            for c, d in zip(sub["cluster"], sub["direction"], strict=True)
        ]
        np.testing.assert_array_equal(sub["n_samples"], k * np.asarray(n_live))
    # Eq. 51 on every pair, and the refined bound with the converged VPA (2% slack)
    np.testing.assert_allclose(diag["signed_area"], diag["s_dot_w"], atol=1e-12)
    e = np.maximum(diag["s_dot_w"], 0) - diag["vpa_layers"]
    assert (e <= diag["excess_w_ge_2"] + diag["covered_w_pos_area"] + 0.02 * diag["area"]).all()
    with pytest.raises(HarnessError, match="square number"):
        diagnose_pairs(mesh, tree, pairs, dirs, 8, 16)


def test_classify_by_magnitude_not_presence():
    d = pd.DataFrame(
        {
            "area": 1.0,
            "dx": [0.05, 0.05, 0.05, 0.05, 0.05, 0.0005],
            "s_dot_w": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
            # converged excess e = 0.03 except the artifact (0.0005)
            "vpa_layers": [0.97, 0.97, 0.97, 0.9995, 0.97, 0.9995],
            "excess_w_ge_2": [0.05, 0.01, 0.01, 0.05, 0.005, 0.0],
            "covered_w_pos_area": [0.0, 0.03, 0.0, 0.0, 0.0, 0.0],
            **{f"exc_gt_{t:g}": [True] * 5 + [t < 0.001] for t in THR},
        }
    )
    out = classify(d, THR, tol=0.002)
    # w≥2 large enough / needs the covered area / w≥2 present but too small / gone when
    # converged / w≥2 present but too small again; last: artifact below the resolution
    assert out["class_gt_0"].tolist() == [
        "w_ge_2", "covered", "neither", "artifact", "neither", "artifact"
    ]  # fmt: skip
    assert out["class_gt_0.01"].tolist()[-1] == ""
    # at threshold 0.03 + tol the converged excess (0.03) is no exception any more
    at = classify(d.assign(**{"exc_gt_0.029": d["dx"] > 0.029}), (0.029,), tol=0.002)
    assert at["class_gt_0.029"].tolist() == ["artifact"] * 5 + [""]
    np.testing.assert_allclose(out["dx_converged"][:3], 0.03)
    fr = diagnosis_fractions(
        out.assign(model="m", has_w_ge_2=out["excess_w_ge_2"] > 0, faces=[20, 20, 1, 1, 1, 1]),
        THR,
        min_faces=16,
    )
    np.testing.assert_allclose(fr[list(CLASSES)].sum(axis=1), 100.0)
    assert fr["clusters"].tolist() == [6, 2, 5, 2, 5, 2]
    assert fr["size"].tolist() == ["all", ">=16"] * 3
    np.testing.assert_allclose(fr.loc[0, "w_ge_2_present"], 500 / 6)
    np.testing.assert_allclose(fr.loc[1, ["w_ge_2", "covered"]].tolist(), [50.0, 50.0])


def test_form_factors_from_the_pass_sums_equal_a_second_pass(cup):
    from harness.attributes import compute_attributes
    from harness.formfactor import form_factors, internal_form_factors

    mesh, tree, cl, dirs = cup
    a = compute_attributes(mesh, tree)
    ff = internal_form_factors(
        a.A, a.S, a.nupa_obb, cl["vpa_sum"], len(dirs), a.side_areas, cl["supa_sum"]
    )
    ref = form_factors(mesh, tree, dirs, threads=2, block=16)
    for col in ("F_int", "F_upper", "F_lower_box", "F_upper_disc"):
        np.testing.assert_allclose(ff[col], ref[col], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(ff["outside"], ref["outside"])


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"converge_samples": 10}, "square number >= 1, got 10"),
        ({"converge_samples_small": 0}, "square number >= 1, got 0"),
        ({"converge_tol": -0.1}, "converge_tol must be >= 0"),
        ({"crosscheck": -1}, "crosscheck must be >= 0"),
        ({"pair_census_models": ("dragon_100k",)}, "pair_census_models lists dragon_100k, not"),
        ({"pair_sample": -1}, "pair_sample must be >= 0"),
    ],
)
def test_bad_diagnosis_settings_fail_before_any_model_is_run(tmp_path, params, message):
    from experiments.table4 import Table4Params, run

    cfg = Config(
        experiment="table4",
        name="t",
        models=("procedural:teacup",),
        out=str(tmp_path),
        params=Table4Params(**params),
    )
    with pytest.raises(HarnessError, match=message):
        run(cfg)
    assert not (tmp_path / "t").exists()


def test_crosscheck_converged_vpa_against_the_ray_engine(cup):
    from harness.census import crosscheck_vpa

    mesh, tree, cl, dirs = cup
    diag = classify(
        diagnose_pairs(mesh, tree, worst_pairs(cl, tree.range_sums(mesh.areas), THR), dirs, 16, 64),
        THR,
        0.002,
    )
    chk = crosscheck_vpa(mesh, tree, diag, dirs, 12, 64, THR, 0.002, rng=0)
    assert len(chk) == 12 and chk.index.is_monotonic_increasing
    pd.testing.assert_frame_equal(
        chk, crosscheck_vpa(mesh, tree, diag, dirs, 12, 64, THR, 0.002, 0)
    )
    # two estimators of one VPA: 2D layers (16-64 points per face) and traced rays (64)
    assert chk["diff"].abs().median() < 0.01
    np.testing.assert_allclose(chk["vpa_rays"], chk["vpa_layers"], atol=0.05 * chk["area"].max())
    assert chk["same_class"].dtype == bool


def test_exception_pairs_are_exactly_the_pairs_table4_counts(cup):
    """Every (cluster, direction) exception, found again from the VPA blocks and the public
    SUPA, agrees with the streamed statistics: per-cluster counts at every threshold, the
    maximum Δx and its first direction."""
    from harness.attributes import compute_attributes
    from harness.census import exception_pairs

    mesh, tree, cl, dirs = cup
    pairs = exception_pairs(mesh, tree, compute_attributes(mesh, tree), dirs, _cfg())
    assert len(pairs) == cl["n_exc_gt_0"].sum() > 0
    for t in THR:
        got = pairs.groupby("cluster")[f"exc_gt_{t:g}"].sum()
        want = cl.set_index("cluster")[f"n_exc_gt_{t:g}"]
        np.testing.assert_array_equal(got.reindex(want.index, fill_value=0), want)
    worst = pairs.sort_values(["cluster", "dx", "direction"], ascending=[True, False, True])
    worst = worst.drop_duplicates("cluster").set_index("cluster")
    exc = cl.set_index("cluster").loc[worst.index]
    np.testing.assert_array_equal(worst["dx"], exc["dx_max"])
    np.testing.assert_array_equal(worst["direction"], exc["dx_argmax"])
