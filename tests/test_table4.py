"""Table 4 experiment pieces on a small procedural model: diagnosis scope, form factors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from experiments.table4 import diagnose_pairs, diagnosis_fractions, diagnosis_sample
from harness.config import Config, DirectionsConfig, StatsConfig, VpaConfig
from harness.directions import sphere_directions
from harness.errors import HarnessError

THR = (0.0, 0.001, 0.01)


@pytest.fixture(scope="module")
def cup():
    from cluster_trees import median_split_tree

    from harness.pipeline import run_exceptions
    from harness.procedural import teacup

    mesh = teacup()
    tree = median_split_tree(mesh)
    cfg = Config(
        experiment="exceptions",
        name="t",
        directions=DirectionsConfig(count=64, method="stratified"),
        vpa=VpaConfig(estimator="centroid"),
        stats=StatsConfig(thresholds=THR, block=16),
    )
    _, clusters, _ = run_exceptions(mesh, cfg, progress=False, tree=tree)
    return mesh, tree, clusters, sphere_directions(64, "stratified")


def test_scope_every_big_exception_cluster_and_seeded_samples(cup):
    _, _, cl, _ = cup
    top, low, big = cl["n_exc_gt_0.01"] > 0, cl["n_exc_gt_0"] > 0, cl["faces"] >= 4
    pop = {"exc_big": top & big, "exc_small": top & ~big, "below": low & ~top}
    assert all(m.sum() > 5 for m in pop.values())  # the model exercises every stratum
    pairs = diagnosis_sample(cl, THR, 4, 5, 1000, rng=3)
    by = dict(tuple(pairs.groupby("stratum")))
    # every cluster with an exception and >= 4 faces, and the whole (smaller) below stratum
    for s in ("exc_big", "below"):
        np.testing.assert_array_equal(by[s]["cluster"], np.flatnonzero(pop[s]))
        assert (by[s]["weight"] == 1).all()
    small = by["exc_small"]
    assert len(small) == 5 and pop["exc_small"][small["cluster"]].all()
    np.testing.assert_allclose(small["weight"] * len(small), pop["exc_small"].sum())
    # each at its worst direction
    np.testing.assert_array_equal(pairs["direction"], cl["dx_argmax"][pairs["cluster"]])
    pd.testing.assert_frame_equal(pairs, diagnosis_sample(cl, THR, 4, 5, 1000, rng=3))
    other = diagnosis_sample(cl, THR, 4, 5, 1000, rng=4)
    assert not np.array_equal(other["cluster"], pairs["cluster"])
    with pytest.raises(HarnessError, match="sample sizes must be >= 0"):
        diagnosis_sample(cl, THR, 4, -1, 0, rng=0)


def test_diagnosis_same_with_a_process_pool_and_weighted_fractions(cup):
    mesh, tree, cl, dirs = cup
    pairs = diagnosis_sample(cl, THR, 4, 6, 6, rng=0)
    one = diagnose_pairs(mesh, tree, pairs, dirs, 4, workers=1)
    two = diagnose_pairs(mesh, tree, pairs, dirs, 4, workers=2)
    pd.testing.assert_frame_equal(one, two, check_exact=True)
    np.testing.assert_array_equal(one["cluster"], pairs["cluster"])
    # Eq. 51 on every diagnosed pair
    np.testing.assert_allclose(one["signed_area"], one["s_dot_w"], atol=1e-9)
    assert (one["vpa_converged"] >= 0).all()
    d = one.assign(
        model="cup",
        dx_converged=0.0,
        disappears=one["cluster"] % 2 == 0,
        neither=~one["has_w_ge_2"] & (one["cluster"] % 2 == 1),
    )
    fr = diagnosis_fractions(d, "0.01", "0").set_index("scope")
    sub = d[d["stratum"] != "below"]
    w = sub["weight"]
    np.testing.assert_allclose(
        fr.loc["Δx > 0.01", "neither"], 100 * (w * sub["neither"]).sum() / w.sum()
    )
    assert fr.loc["Δx > 0", "clusters"] == pairs.groupby("stratum")["population"].first().sum()
    assert fr.loc["exc_big", "diagnosed"] == (pairs["stratum"] == "exc_big").sum()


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
